"""The feedback keeps the levelled tilt and the horizontal accelerometer bias one unobservable
direction: after a tilt correction the combination the velocity sees, ``[gⁿ×]ε − Ĉ'δb_a``
(horizontal and vertical), still has the variance zero the alignment gave it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.nav import aided, earth, eskf
from firmware_py.nav import attitude as att
from firmware_py.sim import aided as sim_aided
from firmware_py.sim import errors as sim_errors


def _start() -> tuple[aided.Start, float]:
    lat = math.radians(35.0)
    w = earth.OMEGA_IE_RPS
    g = earth.gravity(lat, 0.0)
    # Pitched 3°, rolled −2°, heading 40°: the body's horizontal is not the nav's.
    c = np.asarray(att.dcm_from_quat(att.quat_from_angles(*np.radians([40.0, 3.0, -2.0]))))
    wb = np.tile(c.T @ [0.0, w * math.cos(lat), w * math.sin(lat)], (200, 1))
    fb = np.tile(c.T @ [0.0, 0.0, g], (200, 1))
    model = sim_errors.get_preset("adis16448")
    params = sim_aided.filter_params(model, 4, 100.0)
    return aided.align_start(wb, fb, 100.0, 2.0, 35.0, 110.0, 0.0, 40.0, 0.1, params,
                             sim_aided.turn_on_accel_sd(model, 4), 0.01), g


def _combination_sd(cov: np.ndarray, c_bn: np.ndarray, g: float) -> np.ndarray:
    """1σ of [gⁿ×]ε − Ĉδb_a (E, N, U), m/s², from the covariance and the attitude given."""
    a = np.zeros((3, eskf.N_STATES))
    a[:, eskf.ATT] = eskf.skew(np.array([[0.0, 0.0, -g]]))[0]
    a[:, eskf.BA] = -c_bn
    return np.sqrt(np.diag(a @ cov @ a.T))


def test_a_tilt_feedback_leaves_the_levelled_direction_unobservable() -> None:
    start, g = _start()
    c0 = np.asarray(att.dcm_from_quat(start.state.q))
    bias_sd = math.sqrt(start.cov[eskf.BA, eskf.BA].trace())  # the horizontal turn-on bias
    # What the levelling leaves of it: the averages' noise over the window, far below.
    floor = _combination_sd(start.cov, c0, g).max()
    assert floor < 0.01 * bias_sd
    d_eps = np.radians([2.0, -1.5, 0.0])  # a tilt correction of the filter's own
    dx = np.zeros((1, eskf.N_STATES))
    dx[0, eskf.ATT] = d_eps
    nom = {k: np.zeros((1, 3)) for k in ("d", "v", "bg", "mg", "ba")}
    nom.update(lat=np.array([math.radians(35.0)]), lon=np.zeros(1), h=np.zeros(1),
               q=np.array([start.state.q]), scale=np.zeros(1), slip=np.zeros(1), odo_x=np.zeros(1),
               nhc_x=np.zeros((1, 2)))
    c1 = np.asarray(att.dcm_from_quat(aided.feed_back(nom, dx)["q"][0]))
    # The covariance the update left (the error now of what the correction did not know)
    # with the nominal rotated: as it was, the bias leaks into the vertical by ≈ dε·δb_a...
    kept = _combination_sd(start.cov, c1, g)
    assert kept[2] > 0.5 * np.linalg.norm(d_eps) * bias_sd / math.sqrt(2.0) > 3.0 * floor
    # ...re-expressed by the feedback, the direction stays unobservable.
    reset = aided.rotate_error(start.cov[None], eskf.BA,
                               aided.bias_reset_rotation(c0[None], d_eps[None]))[0]
    assert _combination_sd(reset, c1, g).max() < 1.05 * floor
    # A rotation of the bias error only: its size and the tilt's σ are what they were.
    assert np.trace(reset[eskf.BA, eskf.BA]) == pytest.approx(np.trace(start.cov[eskf.BA, eskf.BA]))
    np.testing.assert_array_equal(reset[eskf.ATT, eskf.ATT], start.cov[eskf.ATT, eskf.ATT])


def test_the_feedback_turns_the_velocity_error_left_exactly() -> None:
    # Truth and estimate 3° and 0.7 m/s apart; an update corrects part of it (dε, dξ_v). From
    # the definitions (nav.eskf), ξ_v = v̂ − ĈCᵀv before and after the feedback: what is left
    # is the error less the correction, turned by exp(−[dε×]) (velocity_reset_rotation).
    c = np.asarray(att.dcm_from_quat(att.quat_from_angles(*np.radians([40.0, 3.0, -2.0]))))
    v = np.array([0.03, 0.05, 0.001])
    q_hat = att.quat_mul(att.quat_from_rotvec(tuple(np.radians([1.5, -2.0, 1.8]))),
                         att.quat_from_angles(*np.radians([40.0, 3.0, -2.0])))
    v_hat = v + np.array([0.4, -0.5, 0.2])

    def xi(q: tuple, vh: np.ndarray) -> np.ndarray:
        return vh - np.asarray(att.dcm_from_quat(q)) @ c.T @ v

    dx = np.zeros((1, eskf.N_STATES))
    dx[0, eskf.ATT] = np.radians([0.8, -1.1, 0.6])
    dx[0, eskf.VEL] = [0.1, -0.3, 0.05]
    nom = {k: np.zeros((1, 3)) for k in ("d", "bg", "mg", "ba")}
    nom.update(lat=np.array([math.radians(35.0)]), lon=np.zeros(1), h=np.zeros(1),
               q=np.array([q_hat]), v=v_hat[None], scale=np.zeros(1), slip=np.zeros(1),
               odo_x=np.zeros(1), nhc_x=np.zeros((1, 2)))
    out = aided.feed_back(nom, dx)
    left = xi(tuple(out["q"][0]), out["v"][0])
    rot = aided.velocity_reset_rotation(dx[:, eskf.ATT])[0]
    np.testing.assert_allclose(left, rot @ (xi(q_hat, v_hat) - dx[0, eskf.VEL]), atol=1e-12)
    # ... which the covariance follows: G P Gᵀ with G's velocity block that rotation.
    p = np.diag(np.arange(1.0, eskf.N_STATES + 1.0))[None]
    turned = aided.rotate_error(p, eskf.VEL, rot[None])[0]
    np.testing.assert_allclose(turned[eskf.VEL, eskf.VEL], rot @ p[0, eskf.VEL, eskf.VEL] @ rot.T)
    np.testing.assert_array_equal(turned[eskf.ATT, eskf.ATT], p[0, eskf.ATT, eskf.ATT])
