"""The error-state filter's algebra against closed forms (nav.eskf)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.nav import earth, eskf
from firmware_py.nav.errors import NavInputError

LAT = math.radians(34.0)


def _params(**kw: float) -> eskf.FilterParams:
    base = {"gyro_noise": 0.0, "accel_noise": 0.0, "gyro_bias_sigma": 0.0,
            "gyro_bias_tau_s": 100.0, "accel_bias_rw": 0.0, "odo_scale_rw": 0.0}
    base.update(kw)
    return eskf.FilterParams(**base)


def _at_rest(dt: float, p: eskf.FilterParams) -> tuple[np.ndarray, np.ndarray]:
    c = np.eye(3)[None]
    g = earth.gravity(LAT, 0.0)
    return eskf.transition(c, np.array([[0.0, 0.0, g]]), np.zeros((1, 3)), np.array([LAT]),
                           np.zeros(1), dt, p)


def test_scalar_update_is_the_closed_form_kalman_update() -> None:
    # One measured state of variance P, measurement variance R: gain P/(P+R), posterior PR/(P+R).
    cov = np.diag(np.arange(1.0, eskf.N_STATES + 1.0))[None]
    h = np.zeros((1, 1, eskf.N_STATES))
    h[0, 0, 4] = 1.0
    z = np.array([[0.3]])
    u = eskf.update(cov, z, h, np.array([2.0]), np.array([True]), 1e-9)
    p, r = cov[0, 4, 4], 2.0
    assert u.applied[0]
    assert u.dx[0, 4] == pytest.approx(p / (p + r) * 0.3, rel=1e-12)
    assert u.cov[0, 4, 4] == pytest.approx(p * r / (p + r), rel=1e-12)
    assert np.delete(u.dx[0], 4) == pytest.approx(np.zeros(eskf.N_STATES - 1))
    assert u.nis[0] == pytest.approx(0.3**2 / (p + r))


def test_gate_rejects_with_the_stated_probability() -> None:
    rng = np.random.default_rng(1)
    n, m, prob = 20000, 2, 0.05
    cov = np.broadcast_to(np.eye(eskf.N_STATES) * 0.5, (n, eskf.N_STATES, eskf.N_STATES)).copy()
    h = np.zeros((n, m, eskf.N_STATES))
    h[:, 0, 0] = 1.0
    h[:, 1, 1] = 1.0
    var = np.array([0.25, 0.25])
    z = rng.standard_normal((n, m)) * math.sqrt(0.75)  # innovations drawn from S = HPHᵀ + R
    u = eskf.update(cov, z, h, var, np.ones(n, dtype=bool), prob)
    rejected = u.gated.mean()
    assert abs(rejected - prob) < 4 * math.sqrt(prob * (1 - prob) / n)
    assert np.all(u.cov[u.gated] == cov[u.gated])  # a rejected update changes nothing
    assert np.all(u.dx[u.gated] == 0.0)


def test_inactive_runs_are_left_alone() -> None:
    cov = np.stack([np.eye(eskf.N_STATES)] * 2)
    h = np.zeros((2, 1, eskf.N_STATES))
    h[:, 0, 0] = 1.0
    u = eskf.update(cov, np.array([[1.0], [1.0]]), h, np.array([1.0]), np.array([True, False]),
                    1e-6)
    assert u.applied.tolist() == [True, False]
    assert np.array_equal(u.cov[1], cov[1]) and not u.dx[1].any()


def test_tilt_error_follows_the_schuler_loop() -> None:
    # A tilt error at rest oscillates with ω_s = √(g/R): ε(t) = ε0 cos ω_s t (Earth rate aside).
    g = earth.gravity(LAT, 0.0)
    rm, rn = earth.radii(LAT)
    ws = math.sqrt(g / math.sqrt(rm * rn))
    dt = 1.0
    phi, _ = _at_rest(dt, _params())
    x = np.zeros(eskf.N_STATES)
    x[6] = 1e-4  # ε_E
    period = 2 * math.pi / ws
    quarter = round(period / 4 / dt)
    xs = [x]
    for _ in range(2 * quarter):
        xs.append(phi[0] @ xs[-1])
    # After a quarter period the tilt has gone into velocity: |δv_N| = ε0 √(gR).
    assert abs(xs[quarter][6]) < 0.05 * 1e-4
    assert abs(xs[quarter][4]) == pytest.approx(1e-4 * g / ws, rel=0.05)
    assert xs[2 * quarter][6] == pytest.approx(-1e-4, rel=0.05)


def test_vertical_channel_diverges_as_cosh() -> None:
    # δḧ = (2g/R) δh: δh(t) = δh0 cosh(t √(2g/R)).
    g = earth.gravity(LAT, 0.0)
    rm, rn = earth.radii(LAT)
    k = math.sqrt(2 * g / math.sqrt(rm * rn))
    phi, _ = _at_rest(1.0, _params())
    x = np.zeros(eskf.N_STATES)
    x[2] = 1.0
    for _ in range(1200):
        x = phi[0] @ x
    # Coriolis couples the vertical to the east channel and slows the growth by ~(2Ω cosL/k)².
    assert x[2] == pytest.approx(math.cosh(1200 * k), rel=5e-3)


def test_process_noise_integrates_to_a_random_walk() -> None:
    # Velocity variance from white accelerometer noise N over T: N² T (tilt and Schuler aside).
    n = 1e-3
    phi, qd = _at_rest(0.5, _params(accel_noise=n))
    cov = np.zeros((1, eskf.N_STATES, eskf.N_STATES))
    for _ in range(200):
        cov = eskf.propagate(cov, phi, qd)
    assert cov[0, 3, 3] == pytest.approx(n * n * 100.0, rel=0.02)


@pytest.mark.parametrize("field,value", [("gyro_noise", -1.0), ("gyro_bias_tau_s", 0.0),
                                         ("gate_prob", 1.5), ("accel_noise", math.nan),
                                         ("odo_slip_tau_s", 0.0), ("odo_slip_sigma", -0.1)])
def test_bad_parameters_name_the_field(field: str, value: float) -> None:
    with pytest.raises(NavInputError, match=field):
        _params(**{field: value})


def test_odometer_residual_grows_as_scale_times_distance() -> None:
    # A constant scale error δs at a constant forward speed v: the residual of the distance
    # the odometer reads grows as ξ(t) = δs v t / (1 + ŝ), and its variance as (v t σ_s)²/(1+ŝ)²
    # (the slip the same, decaying with its τ), whatever the interval.
    from firmware_py.nav import aiding

    v, s_hat, ds, dm, dt, n = 0.15, 0.01, 0.004, 0.003, 0.5, 40
    tau = 60.0
    p = _params(odo_slip_sigma=0.0, odo_slip_tau_s=tau)
    h_fwd = np.zeros((1, eskf.N_STATES))
    h_fwd[0, 4] = 1.0  # the forward velocity error: δv_N (body y = north)
    row = aiding.odometer_residual_rate(h_fwd, np.array([s_hat]), np.array([v]))
    c = np.eye(3)[None]
    g = earth.gravity(LAT, 0.0)
    phi, qd = eskf.transition(c, np.array([[0.0, 0.0, g]]), np.array([[0.0, v, 0.0]]),
                              np.array([LAT]), np.zeros(1), dt, p, row)
    x = np.zeros(eskf.N_STATES)
    x[eskf.SCALE], x[eskf.SLIP] = ds, dm
    cov = np.zeros((1, eskf.N_STATES, eskf.N_STATES))
    cov[0, eskf.SCALE, eskf.SCALE] = 1e-4
    for _ in range(n):
        x = phi[0] @ x
        cov = eskf.propagate(cov, phi, qd)
    t = n * dt
    slip_area = dm * tau * (1.0 - math.exp(-t / tau))  # ∫ δm e^{−t/τ} dt
    assert x[eskf.ODO] == pytest.approx(v * (ds * t + slip_area) / (1.0 + s_hat), rel=1e-4)
    assert cov[0, eskf.ODO, eskf.ODO] == pytest.approx((v * t * 0.01 / (1 + s_hat)) ** 2,
                                                       rel=1e-9)


def test_a_rebased_residual_forgets_its_value_and_starts_with_the_reading_noise() -> None:
    from firmware_py.nav import aiding

    p = _params()
    h_fwd = np.zeros((2, eskf.N_STATES))
    row = aiding.odometer_residual_rate(h_fwd, np.zeros(2), np.zeros(2))
    c = np.broadcast_to(np.eye(3), (2, 3, 3))
    g = earth.gravity(LAT, 0.0)
    phi, qd = eskf.transition(c, np.tile([0.0, 0.0, g], (2, 1)), np.zeros((2, 3)),
                              np.full(2, LAT), np.zeros(2), 0.5, p, row,
                              np.array([True, False]), 4e-6)
    cov = np.broadcast_to(np.eye(eskf.N_STATES) * 1e-2, (2, eskf.N_STATES, eskf.N_STATES))
    new = eskf.propagate(cov.copy(), phi, qd)
    assert new[0, eskf.ODO, eskf.ODO] == pytest.approx(4e-6)
    assert new[1, eskf.ODO, eskf.ODO] == pytest.approx(1e-2)


def test_slip_is_a_gauss_markov_state() -> None:
    p = _params(odo_slip_sigma=0.005, odo_slip_tau_s=60.0)
    phi, qd = _at_rest(0.5, p)
    cov = np.zeros((1, eskf.N_STATES, eskf.N_STATES))
    for _ in range(2000):  # 1000 s ≫ τ: the stationary variance
        cov = eskf.propagate(cov, phi, qd)
    assert math.sqrt(cov[0, eskf.SLIP, eskf.SLIP]) == pytest.approx(0.005, rel=0.01)
    assert phi[0, eskf.SLIP, eskf.SLIP] == pytest.approx(math.exp(-0.5 / 60.0), rel=1e-6)
