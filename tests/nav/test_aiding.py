"""Each measurement's Jacobian against its own nonlinear prediction (finite differences)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.nav import aided, aiding, earth, eskf
from firmware_py.nav import attitude as att
from firmware_py.nav.errors import NavInputError

LAT = math.radians(34.0)


def _rot(v: np.ndarray) -> np.ndarray:
    """The exact rotation matrix of rotation vector v (Rodrigues)."""
    return np.asarray(att.dcm_from_quat(att.quat_from_rotvec(v.tolist())))


@pytest.fixture
def truth() -> dict[str, np.ndarray]:
    c = np.asarray(att.dcm_from_quat(att.quat_from_angles(0.4, 0.03, -0.02)))
    return {"c": c, "v": np.array([-0.06, 0.14, 0.004]), "w": np.array([0.002, -0.001, 0.01])}


def _perturbed(t: dict, dx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The estimate for the error dx (estimate minus truth): Ĉ = exp([ε×]) C, v̂ = v + δv,
    ω̂ = ω − (δb_g + δm_g)."""
    c_hat = _rot(dx[eskf.ATT]) @ t["c"]
    return c_hat, t["v"] + dx[eskf.VEL], t["w"] - dx[eskf.BG] - dx[eskf.BGM]


def _random_dx(rng: np.random.Generator) -> np.ndarray:
    dx = np.zeros(eskf.N_STATES)
    dx[eskf.VEL] = 1e-4 * rng.standard_normal(3)
    dx[eskf.ATT] = 1e-5 * rng.standard_normal(3)
    dx[eskf.BG] = 1e-6 * rng.standard_normal(3)
    dx[eskf.BGM] = 1e-6 * rng.standard_normal(3)
    return dx


def test_body_velocity_jacobian(truth: dict) -> None:
    rng = np.random.default_rng(3)
    lever = np.array([-0.5, 2.0, -0.8])
    v0, h = aiding.body_velocity(truth["v"][None], truth["c"][None], truth["w"][None], lever)
    for _ in range(5):
        dx = _random_dx(rng)
        c_hat, v_hat, w_hat = _perturbed(truth, dx)
        v1 = c_hat.T @ v_hat + np.cross(w_hat, lever)
        lin = h[0] @ dx
        assert v1 - v0[0] == pytest.approx(lin, rel=1e-3, abs=1e-12)


def test_zero_rate_jacobian(truth: dict) -> None:
    # Standing: the true body rate is Cᵀ ω_ie; the innovation is ω̂ − Ĉᵀ ω_ie.
    rng = np.random.default_rng(4)
    w_ie = np.asarray(earth.earth_rate_n(LAT))
    w_true = truth["c"].T @ w_ie
    for _ in range(5):
        dx = _random_dx(rng)
        c_hat = _rot(dx[eskf.ATT]) @ truth["c"]
        w_hat = w_true - dx[eskf.BG] - dx[eskf.BGM]
        m = aiding.zero_rate(w_hat[None], c_hat[None], np.array([LAT]), 1.0)
        assert m.z[0] == pytest.approx(m.h[0] @ dx, rel=1e-3, abs=1e-15)


def test_odometer_jacobian_includes_the_scale(truth: dict) -> None:
    lever = np.zeros(3)
    v_true = (truth["c"].T @ truth["v"])[1]
    s_true = 0.01
    for ds in (0.002, -0.003):
        dx = np.zeros(eskf.N_STATES)
        dx[eskf.SCALE] = ds
        v_p, h_p = aiding.body_velocity(truth["v"][None], truth["c"][None], truth["w"][None],
                                        lever)
        m = aiding.odometer_speed(v_p[:, 1], h_p[:, 1], np.array([(1 + s_true) * v_true]),
                                  np.array([s_true + ds]), 0.01, np.array([v_true]))
        assert m.z[0, 0] == pytest.approx(m.h[0, 0] @ dx, rel=0.01)


def test_odometer_residual_rate_jacobian(truth: dict) -> None:
    # The residual's rate ξ̇ = v̂_fwd − v_odo/(1+ŝ+m̂_s), the drive reading (1+s+m_s)× the true
    # forward speed of the contact point: its change for an error dx against the row of F.
    rng = np.random.default_rng(6)
    lever = np.array([-0.5, 2.0, -0.8])
    s_true, m_true = 0.01, 0.004
    v_true = truth["c"].T @ truth["v"] + np.cross(truth["w"], lever)
    v_odo = (1.0 + s_true + m_true) * v_true[1]
    _, h = aiding.body_velocity(truth["v"][None], truth["c"][None], truth["w"][None], lever)
    for _ in range(5):
        dx = _random_dx(rng)
        dx[eskf.SCALE] = 1e-3 * rng.standard_normal()
        dx[eskf.SLIP] = 1e-3 * rng.standard_normal()
        s_hat, m_hat = s_true + dx[eskf.SCALE], m_true + dx[eskf.SLIP]
        row = aiding.odometer_residual_rate(h[:, 1], np.array([s_hat + m_hat]),
                                            np.array([v_true[1]]))
        c_hat, v_hat, w_hat = _perturbed(truth, dx)
        rate = (c_hat.T @ v_hat + np.cross(w_hat, lever))[1] - v_odo / (1.0 + s_hat + m_hat)
        rate0 = v_true[1] - v_odo / (1.0 + s_true + m_true)
        assert rate - rate0 == pytest.approx(row[0] @ dx, rel=2e-3, abs=1e-12)


def test_odometer_distance_measures_the_residual_with_the_reading_position_noise() -> None:
    m = aiding.odometer_distance(np.array([0.003, -0.001]), 0.002, 0.001)
    assert m.z[:, 0] == pytest.approx([0.003, -0.001])
    assert m.h[:, 0, eskf.ODO] == pytest.approx([1.0, 1.0])
    assert np.count_nonzero(m.h) == 2
    assert m.var[0] == pytest.approx(0.002**2 + 0.001**2 / 12.0)


def test_nhc_is_zero_for_motion_along_the_body_forward_axis() -> None:
    c = np.asarray(att.dcm_from_quat(att.quat_from_angles(1.1, 0.02, 0.01)))
    v = c @ np.array([0.0, 0.15, 0.0])
    m = aiding.nonholonomic(v[None], c[None], np.zeros((1, 3)), np.zeros(3), 0.02)
    assert m.z[0] == pytest.approx([0.0, 0.0], abs=1e-15)


def test_standstill_statistic_is_about_six_at_rest_and_large_in_motion() -> None:
    rng = np.random.default_rng(5)
    sg, sa = 1e-3, 1e-2
    g = sg * rng.standard_normal((1, 2000, 3))
    a = np.array([0.0, 0.0, 9.8]) + sa * rng.standard_normal((1, 2000, 3))
    assert aiding.standstill_statistic(g, a, sg, sa)[0] == pytest.approx(6.0, rel=0.05)
    turning = g + 0.02
    assert aiding.standstill_statistic(turning, a, sg, sa)[0] > 100.0


@pytest.mark.parametrize("text,kinds", [("none", set()), ("zupt, nhc", {"zupt", "nhc"}),
                                        ("zupt,nhc,odometer,fixes",
                                         {"zupt", "nhc", "odometer", "fixes"})])
def test_parse_kinds(text: str, kinds: set) -> None:
    assert aided.parse_kinds(text) == kinds


@pytest.mark.parametrize("text", ["", "zupt,gps", "none,zupt"])
def test_parse_kinds_refuses_what_it_does_not_know(text: str) -> None:
    with pytest.raises(NavInputError, match="aiding"):
        aided.parse_kinds(text)
