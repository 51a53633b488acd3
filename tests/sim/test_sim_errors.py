"""Sensor error model: each term against its definition, statistics with fixed seeds and bounds."""

import dataclasses
import math

import numpy as np
import pytest

from firmware_py.nav import fusion
from firmware_py.sim import errors

DEG = math.pi / 180.0
G0 = 9.80665


def _ideal(units=4, n=1000):
    rng = np.random.default_rng(99)
    return rng.normal(0.0, 0.1, (units, n, 3)), rng.normal(0.0, 1.0, (units, n, 3))


def _only(**fields):
    """A preset with the given gyro fields and nothing else."""
    return errors.ErrorPreset("t", "t", gyro=errors.SensorModel(**fields))


def test_none_is_the_identity():
    g, a = _ideal()
    g2, a2 = errors.apply(g, a, "none", np.random.default_rng(0), 100.0)
    assert np.array_equal(g, g2) and np.array_equal(a, a2)


def test_deterministic_drift_is_identical_in_unit_axes_and_cancels_in_the_fusion():
    rots, arms = fusion.paper_layout()
    g = np.zeros((4, 50, 3))
    a = np.zeros((4, 50, 3))
    a[..., 2] = 9.8
    preset = errors.ErrorPreset(
        "d",
        "d",
        gyro=errors.SensorModel(drift=(1e-3, -2e-3, 3e-3)),
        accel=errors.SensorModel(drift=(0.01, 0.02, -0.03)),
    )
    g2, a2 = errors.apply(g, a, preset, np.random.default_rng(0), 100.0)
    for k in range(4):
        np.testing.assert_array_equal(g2[k] - g[k], np.tile([1e-3, -2e-3, 3e-3], (50, 1)))
    w, _ = fusion.fuse_array(g2, a2, rots, arms, 100.0)
    assert np.abs(w).max() < 1e-18  # Σ R_kᵀ = 0 exactly
    w1, _ = fusion.fuse_array(g2, a2, rots, arms, 100.0, units=[0])
    np.testing.assert_allclose(w1, np.tile([1e-3, -2e-3, 3e-3], (50, 1)))


def test_white_noise_sigma_is_density_times_root_rate():
    density = 0.005 * DEG  # rad/s/√Hz
    g = np.zeros((4, 50_000, 3))
    g2, _ = errors.apply(g, g, _only(noise_density=density), np.random.default_rng(1), 100.0)
    sigma = density * 10.0
    # 600k samples: the sample std has relative standard error 1/√(2·6e5) ≈ 0.09 %; allow 0.5 %.
    assert np.std(g2) == pytest.approx(sigma, rel=5e-3)
    # Independent between units: correlation of unit 1 and 2 consistent with 0 (σ ≈ 0.0026).
    c = np.corrcoef(g2[0, :, 0], g2[1, :, 0])[0, 1]
    assert abs(c) < 0.015


def test_per_unit_bias_spread_and_constancy():
    preset = errors.PRESETS["mpu6050"]
    quiet = dataclasses.replace(
        preset,
        gyro=dataclasses.replace(
            preset.gyro, noise_density=0.0, instability_sigma=0.0, lsb=None, scale_sigma=0.0
        ),
    )
    g = np.zeros((4000, 3, 3))
    g2, _ = errors.apply(g, g, quiet, np.random.default_rng(2), 100.0)
    assert np.all(g2[:, 0] == g2[:, 2])  # constant over time
    # ±20 °/s taken as 3σ; 12000 draws: std of the std ≈ 0.65 %, allow 3 %.
    assert np.std(g2[:, 0]) == pytest.approx(20.0 / 3.0 * DEG, rel=0.03)


def test_scale_factor_multiplies_the_true_value():
    g, a = _ideal(units=2000, n=5)
    g2, _ = errors.apply(g, a, _only(scale_sigma=0.01), np.random.default_rng(3), 100.0)
    ratio = g2 / g
    assert np.allclose(ratio, ratio[:, :1])  # one factor per unit and axis
    assert np.std(ratio[:, 0]) == pytest.approx(0.01, rel=0.05)


def test_gauss_markov_variance_and_correlation_across_blocks():
    sigma, tau, dt = 0.3, 0.05, 0.01  # a block is 250 samples: 1000 samples span four
    x = errors.gauss_markov(np.random.default_rng(4), (4000, 1), 1000, sigma, tau, dt)
    assert x.shape == (4000, 1000, 1)
    for j in (0, 249, 250, 999):  # stationary everywhere, block edges included
        assert np.var(x[:, j, 0]) == pytest.approx(sigma**2, rel=0.08)
    for j, lag in ((249, 1), (245, 10), (100, 5)):
        rho = np.mean(x[:, j, 0] * x[:, j + lag, 0]) / sigma**2
        assert rho == pytest.approx(math.exp(-lag * dt / tau), abs=0.06)


def test_quantisation_to_the_lsb_and_clipping_at_full_scale():
    preset = errors.PRESETS["mpu6050"]
    g = np.full((4, 100, 3), 0.1)
    g[0, :, 0] = 300.0 * DEG  # beyond ±250 °/s
    a = np.full((4, 100, 3), 1.0)
    g2, a2 = errors.apply(g, a, preset, np.random.default_rng(5), 100.0)
    lsb_g = DEG / 131.0
    lsb_a = G0 / 16384.0
    assert np.allclose(g2 / lsb_g, np.round(g2 / lsb_g), atol=1e-6)
    assert np.allclose(a2 / lsb_a, np.round(a2 / lsb_a), atol=1e-6)
    assert np.max(np.abs(g2)) <= 250.0 * DEG + lsb_g
    g3, _ = errors.apply(g, a, preset, np.random.default_rng(5), 100.0, quantise=False)
    assert not np.allclose(g3 / lsb_g, np.round(g3 / lsb_g), atol=1e-6)
    assert np.max(np.abs(g3)) > 250.0 * DEG


def test_adis_lsb():
    g = np.full((4, 10, 3), 0.1)
    g2, a2 = errors.apply(g, g, "adis16448", np.random.default_rng(6), 100.0)
    assert np.allclose(g2 / (0.04 * DEG), np.round(g2 / (0.04 * DEG)), atol=1e-6)
    assert np.allclose(a2 / (G0 / 1200.0), np.round(a2 / (G0 / 1200.0)), atol=1e-6)


def test_same_seed_same_data():
    g, a = _ideal()
    r1 = errors.apply(g, a, "paper", np.random.default_rng(7), 100.0)
    r2 = errors.apply(g, a, "paper", np.random.default_rng(7), 100.0)
    assert np.array_equal(r1[0], r2[0]) and np.array_equal(r1[1], r2[1])


def test_paper_preset_has_no_per_unit_constant_bias_or_quantisation():
    p = errors.PRESETS["paper"]
    for m in (p.gyro, p.accel):
        assert m.bias_sigma == (0.0, 0.0, 0.0) and m.lsb is None and m.scale_sigma == 0.0
        assert any(m.drift)


def test_unknown_preset_and_bad_shapes():
    g, a = _ideal()
    with pytest.raises(errors.PresetError, match="choose from: none, paper, mpu6050, adis16448"):
        errors.apply(g, a, "bmi088", np.random.default_rng(0), 100.0)
    with pytest.raises(ValueError, match="units, N, 3"):
        errors.apply(g[0], a[0], "none", np.random.default_rng(0), 100.0)
    assert set(errors.list_presets()) == {"none", "paper", "mpu6050", "adis16448", "adis16448-uncal"}


def test_misalignment_and_scale_are_the_linear_map_reported():
    # Noise-free, unquantised: every output is exactly diag(1+s)(I+N)·x + b for the drawn
    # constants, and each column of the map is what a unit input along that axis reads.
    base = errors.PRESETS["adis16448-uncal"]
    quiet = errors.ErrorPreset(
        "quiet", "test",
        gyro=errors.replace(base.gyro, instability_sigma=0.0, noise_density=0.0),
        accel=errors.replace(base.accel, instability_sigma=0.0, noise_density=0.0),
    )
    x = np.broadcast_to(np.eye(3), (2, 3, 3)).copy()  # unit k, sample j = axis j
    g, a, gc, ac = errors.apply_detailed(x, 9.8 * x, quiet, np.random.default_rng(5), 100.0,
                                         quantise=False)
    for k in range(2):
        np.testing.assert_allclose(a[k].T - ac.bias[k][:, None], 9.8 * ac.matrix()[k],
                                   atol=1e-12)
        np.testing.assert_allclose(g[k].T - gc.bias[k][:, None], gc.matrix()[k], atol=1e-12)
    off = ac.misalignment[:, ~np.eye(3, dtype=bool)]
    assert 0.0 < np.abs(off).max() < 6 * base.accel.misalignment_sigma


def test_given_constants_are_the_same_units_again():
    # A second record of the units the first call drew: the same linear map and bias, and
    # only the time-varying errors drawn (here none), whatever the random stream.
    base = errors.PRESETS["adis16448-uncal"]
    quiet = errors.ErrorPreset(
        "quiet", "test",
        gyro=errors.replace(base.gyro, instability_sigma=0.0, noise_density=0.0),
        accel=errors.replace(base.accel, instability_sigma=0.0, noise_density=0.0),
    )
    x = np.broadcast_to(np.eye(3), (2, 3, 3)).copy()
    _, _, gc, ac = errors.apply_detailed(x, x, quiet, np.random.default_rng(5), 100.0,
                                         quantise=False)
    y = np.random.default_rng(6).normal(0.0, 1.0, (2, 7, 3))
    g, a, _, ac2 = errors.apply_detailed(y, y, quiet, np.random.default_rng(7), 100.0,
                                           quantise=False, constants=(gc, ac))
    for k in range(2):
        np.testing.assert_allclose(a[k], y[k] @ ac.matrix()[k].T + ac.bias[k], atol=1e-12)
        np.testing.assert_allclose(g[k], y[k] @ gc.matrix()[k].T + gc.bias[k], atol=1e-12)
    np.testing.assert_array_equal(ac2.matrix(), ac.matrix())
    with pytest.raises(errors.PresetError, match="constants for 2 units"):
        errors.apply_detailed(y[:1], y[:1], quiet, np.random.default_rng(7), 100.0,
                              constants=(gc, ac))
