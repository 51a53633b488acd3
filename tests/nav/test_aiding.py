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
    """The estimate for the error dx (estimate minus truth): Ĉ = ΔC C with ΔC = exp([ε×]),
    v̂ = ΔC v + ξ_v, ω̂ = ω − (δb_g + δm_g)."""
    dc = _rot(dx[eskf.ATT])
    return dc @ t["c"], dc @ t["v"] + dx[eskf.VEL], t["w"] - dx[eskf.BG] - dx[eskf.BGM]


def _finite_dx(rng: np.random.Generator) -> np.ndarray:
    """A large error: 3° of attitude about a random axis, cm/s of velocity, 0.1 °/s of bias."""
    dx = np.zeros(eskf.N_STATES)
    axis = rng.standard_normal(3)
    dx[eskf.ATT] = math.radians(3.0) * axis / np.linalg.norm(axis)
    dx[eskf.VEL] = 0.02 * rng.standard_normal(3)
    dx[eskf.BG] = math.radians(0.1) * rng.standard_normal(3)
    dx[eskf.BGM] = math.radians(0.05) * rng.standard_normal(3)
    return dx


def _errors_of(t: dict, c_hat: np.ndarray, v_hat: np.ndarray, w_hat: np.ndarray) -> np.ndarray:
    """The error state of an estimate, from the definitions alone (nav.eskf): ε = log(ĈCᵀ),
    ξ_v = v̂ − ĈCᵀ v, δb = ω − ω̂ (here all in the constant part)."""
    dc = c_hat @ t["c"].T
    a = math.acos(0.5 * (np.trace(dc) - 1.0))
    w = 0.5 * np.array([dc[2, 1] - dc[1, 2], dc[0, 2] - dc[2, 0], dc[1, 0] - dc[0, 1]])
    dx = np.zeros(eskf.N_STATES)
    dx[eskf.ATT] = w * a / math.sin(a)
    dx[eskf.VEL] = v_hat - dc @ t["v"]
    dx[eskf.BG] = t["w"] - w_hat
    return dx


def test_body_velocity_is_exactly_linear_in_the_error_state(truth: dict) -> None:
    # A finite error (3° of attitude): the predicted minus the true body velocity of the
    # lever-arm point equals H δx to rounding, δx formed from the definitions; the δv form's
    # linearisation (H_att = Ĉᵀ[v̂×], H_vel = Ĉᵀ, δv = v̂ − v) misses the bilinear Ĉᵀ[δv×]ε.
    rng = np.random.default_rng(11)
    lever = np.array([-0.5, 2.0, -0.8])
    v_true = truth["c"].T @ truth["v"] + np.cross(truth["w"], lever)
    for _ in range(5):
        c_hat, v_hat, w_hat = _perturbed(truth, _finite_dx(rng))
        dx = _errors_of(truth, c_hat, v_hat, w_hat)
        v_p, h = aiding.body_velocity(v_hat[None], c_hat[None], w_hat[None], lever)
        assert v_p[0] - v_true == pytest.approx(h[0] @ dx, rel=0.0, abs=1e-15)
        dv_form = c_hat.T @ (v_hat - truth["v"] + eskf.skew(v_hat) @ dx[eskf.ATT])
        assert np.abs(c_hat.T @ v_hat - truth["c"].T @ truth["v"] - dv_form).max() > 1e-5


def test_nhc_residual_rates_and_zupt_innovations_are_exactly_h_dx(truth: dict) -> None:
    # NHC: the true contact point moves only along body y, so the rates of the residuals ζ
    # (its predicted lateral and vertical body velocity, the truth's being zero) are their F
    # rows times δx; ZUPT: the truth stands. Both exact for a 3° error.
    rng = np.random.default_rng(12)
    lever = np.array([0.3, -1.2, -0.9])
    c = truth["c"]
    v_fwd = c @ (np.array([0.0, 0.15, 0.0]) - np.cross(truth["w"], lever))
    moving = dict(truth, v=v_fwd)
    standing = dict(truth, v=np.zeros(3))
    for _ in range(5):
        err = _finite_dx(rng)
        c_hat, v_hat, w_hat = _perturbed(moving, err)
        dx = _errors_of(moving, c_hat, v_hat, w_hat)
        v_p, h = aiding.body_velocity(v_hat[None], c_hat[None], w_hat[None], lever)
        assert v_p[0, ::2] == pytest.approx(h[0, ::2] @ dx, rel=0.0, abs=1e-15)
        c_hat, v_hat, w_hat = _perturbed(standing, err)
        dx = _errors_of(standing, c_hat, v_hat, w_hat)
        m = aiding.zero_velocity(v_hat[None], 0.001)
        assert m.z[0] == pytest.approx(m.h[0] @ dx, rel=0.0, abs=1e-15)


def test_odometer_innovation_is_exactly_h_dx(truth: dict) -> None:
    # The drive reads (1 + s) × the contact point's true forward speed; with the scale's
    # Jacobian taken at that speed the innovation is H δx exactly, for a 3° attitude error
    # and a 0.5 % scale error.
    rng = np.random.default_rng(13)
    lever = np.array([0.2, 0.4, -1.1])
    s_true = 0.01
    v_fwd = (truth["c"].T @ truth["v"] + np.cross(truth["w"], lever))[1]
    for ds in (0.005, -0.004):
        c_hat, v_hat, w_hat = _perturbed(truth, _finite_dx(rng))
        dx = _errors_of(truth, c_hat, v_hat, w_hat)
        dx[eskf.SCALE] = ds
        v_p, h_p = aiding.body_velocity(v_hat[None], c_hat[None], w_hat[None], lever)
        m = aiding.odometer_speed(v_p[:, 1], h_p[:, 1], np.array([(1 + s_true) * v_fwd]),
                                  np.array([s_true + ds]), 0.01, np.array([v_fwd]))
        assert m.z[0, 0] == pytest.approx(m.h[0, 0] @ dx, rel=0.0, abs=1e-15)


def test_feed_back_is_the_exact_inverse_of_the_error_definition(truth: dict) -> None:
    # Feeding back a finite error state (3°, cm/s) recovers the truth's attitude and velocity.
    rng = np.random.default_rng(14)
    dx = _finite_dx(rng)
    c_hat, v_hat, _ = _perturbed(truth, dx)
    lead = (1,)
    nom = {k: np.zeros(lead + (w,)) for k, w in (("d", 3), ("bg", 3), ("mg", 3), ("ba", 3))}
    nom.update(lat=np.full(lead, LAT), lon=np.zeros(lead), h=np.zeros(lead),
               scale=np.zeros(lead), slip=np.zeros(lead), odo_x=np.zeros(lead),
               nhc_x=np.zeros(lead + (2,)), v=v_hat[None],
               q=np.array([att.quat_from_dcm(c_hat)]))
    out = aided.feed_back(nom, dx[None])
    assert out["v"][0] == pytest.approx(truth["v"], rel=0.0, abs=1e-15)
    assert att.dcm_from_quat_array(out["q"])[0] == pytest.approx(truth["c"], rel=0.0, abs=1e-14)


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


def test_nhc_residual_rate_is_zero_for_motion_along_the_body_forward_axis() -> None:
    c = np.asarray(att.dcm_from_quat(att.quat_from_angles(1.1, 0.02, 0.01)))
    v = c @ np.array([0.0, 0.15, 0.0])
    v_p, _ = aiding.body_velocity(v[None], c[None], np.zeros((1, 3)), np.zeros(3))
    assert v_p[0, ::2] == pytest.approx([0.0, 0.0], abs=1e-15)


def test_nhc_measures_its_residuals_with_the_wobble_as_position_noise() -> None:
    m = aiding.nhc_residual(np.array([[0.003, -0.001], [0.0, 0.002]]), 0.004)
    assert m.z == pytest.approx(np.array([[0.003, -0.001], [0.0, 0.002]]))
    assert m.h[:, 0, eskf.NHC.start] == pytest.approx([1.0, 1.0])
    assert m.h[:, 1, eskf.NHC.start + 1] == pytest.approx([1.0, 1.0])
    assert np.count_nonzero(m.h) == 4
    assert m.var == pytest.approx([0.004**2, 0.004**2])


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
