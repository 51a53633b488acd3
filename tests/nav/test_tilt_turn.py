"""The heading's and the tilt's wander turn the levelled pair (tilt, horizontal accelerometer
bias) together in truth, the first-order model turns only the bias's ``Ĉδb_a``:
``aided.tilt_turn_noise`` must be the variance of what the linear model then gets wrong,
here found from exact rotations over drawn biases."""

from __future__ import annotations

import math

import numpy as np

from firmware_py.nav import aided, eskf
from firmware_py.nav import attitude as att

G = 9.8
SD_B = 0.2  # m/s², one MPU-6050's horizontal turn-on bias (20 mg)


def _rot(v: np.ndarray) -> np.ndarray:
    """exp([v×]) by Rodrigues."""
    a = np.linalg.norm(v)
    k = eskf.skew((v / a)[None])[0]
    return np.eye(3) + math.sin(a) * k + (1.0 - math.cos(a)) * k @ k


def _mismatch(theta: np.ndarray, n: int = 4000) -> np.ndarray:
    """(n,3) the exact change of the specific-force error the nominal's turn ``theta``
    (rotation vector, nav axes) makes, less the first-order model's, over drawn biases."""
    rng = np.random.default_rng(7)
    z = np.array([0.0, 0.0, G])
    r = _rot(theta)
    out = np.empty((n, 3))
    for i in range(n):
        b_n = np.append(SD_B * rng.standard_normal(2), 0.0)  # Ĉδb_a, horizontal
        eps = np.cross([0.0, 0.0, 1.0], b_n) / G  # the tilt the levelling hid it in
        e = _rot(eps)
        exact = (r @ e - e) @ z - (r - np.eye(3)) @ b_n
        linear = np.cross(theta, z) - (r - np.eye(3)) @ b_n  # ε + θ, Ĉ turned by R
        out[i] = exact - linear
    return out


def _model(turn: tuple[float, float]) -> np.ndarray:
    """The nav-axes covariance ``Ĉ Q Ĉᵀ`` of the noise for a tilted, headed nominal."""
    c = np.asarray(att.dcm_from_quat(att.quat_from_angles(*np.radians([40.0, 3.0, -2.0]))))
    q = aided.tilt_turn_noise(np.array([turn]), c[None], SD_B)[0]
    return c @ q @ c.T


def test_a_heading_turn_parts_the_pair_horizontally_by_psi_times_the_bias() -> None:
    psi = 0.05
    m = np.cov(_mismatch(np.array([0.0, 0.0, psi])).T)
    want = _model((psi**2, 0.0))
    assert abs(m[0, 0] / want[0, 0] - 1.0) < 0.1 and abs(m[1, 1] / want[1, 1] - 1.0) < 0.1
    assert m[2, 2] < 1e-3 * want[0, 0] and want[2, 2] < 1e-12


def test_a_tilt_turn_parts_the_pair_vertically() -> None:
    tau = 0.02
    m = np.cov(_mismatch(np.array([tau, 0.0, 0.0])).T)
    want = _model((0.0, tau**2))
    assert abs(m[2, 2] / want[2, 2] - 1.0) < 0.1
    assert max(m[0, 0], m[1, 1]) < 0.05 * want[2, 2]
