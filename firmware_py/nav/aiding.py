"""What a shearer's motion tells the filter: measurement models with their Jacobians.

Each function returns a ``Measurement``: the innovation ``z`` = predicted − measured (so that
``z = H δx + noise`` for the error state of ``nav.eskf``, estimate minus truth), the Jacobian
``h`` and the variances. All are batched over R runs. ``Ĉ`` is ``C_b^n`` of the nominal state;
with the velocity error ``ξ_v = v̂ − ΔC v``, ``ΔC = ĈCᵀ`` (``nav.eskf``), a body-frame velocity
is exactly linear in it, ``Ĉᵀv̂ − Cᵀv = Ĉᵀ ξ_v`` (no attitude term: used by every body-frame
velocity model below), and a ZUPT is exactly ``v̂ = ξ_v``.

References: zero-velocity and zero-angular-rate updates, the non-holonomic constraint and the
odometer: Groves 2013 (Principles of GNSS, Inertial and Multisensor Integrated Navigation
Systems, 2nd ed.) §15.3 (ZVU, ZARU) and §16.2 (odometer, NHC with the lever arm of the contact
point); Shin 2005 (UCGE 20213, Calgary) §4. Position fixes: Groves §14.3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_py.nav import earth, eskf

AIDING_KINDS = ("zupt", "nhc", "odometer", "fixes")


@dataclass(frozen=True)
class Measurement:
    z: np.ndarray  # (R, m)
    h: np.ndarray  # (R, m, N_STATES)
    var: np.ndarray  # (m,) or (R, m)


def _blank(r: int, m: int) -> np.ndarray:
    return np.zeros((r, m, eskf.N_STATES))


def zero_velocity(v_enu: np.ndarray, sd_mps: float) -> Measurement:
    """ZUPT: the machine stands, v^n = 0. ``z = v̂ = ξ_v`` exactly, ``H = [0 I 0 …]``."""
    h = _blank(len(v_enu), 3)
    h[:, :, eskf.VEL] = np.eye(3)
    return Measurement(v_enu.copy(), h, np.full(3, sd_mps**2))


def zero_rate(
    gyro_b: np.ndarray, c_bn: np.ndarray, lat_rad: np.ndarray, noise_var: float
) -> Measurement:
    """ZARU: standing, the bias-corrected gyros read the Earth rate, ``Cᵀ ω_ie^n``.

    ``z = ω̂ − Ĉᵀω_ie``; with ``ω̂ = Cᵀω_ie − δb_g`` and ``Ĉᵀ = Cᵀ(I − [ε×])``:
    ``z = −(δb_g + δm_g) − Ĉᵀ[ω_ie×] ε``. ``gyro_b`` is the mean over the interval, ``noise_var`` its
    variance (density² / interval).
    """
    r = len(gyro_b)
    w_ie = earth.earth_rate_n_array(lat_rad)
    c_nb = c_bn.transpose(0, 2, 1)
    z = gyro_b - np.einsum("rij,rj->ri", c_nb, w_ie)
    h = _blank(r, 3)
    h[:, :, eskf.ATT] = -c_nb @ eskf.skew(w_ie)
    h[:, :, eskf.BG] = -np.eye(3)
    h[:, :, eskf.BGM] = -np.eye(3)
    return Measurement(z, h, np.full(3, noise_var))


def body_velocity(
    v_enu: np.ndarray, c_bn: np.ndarray, omega_nb_b: np.ndarray, lever_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity of the point at ``lever_m`` (body axes) in body axes, and its Jacobian (R,3,N):
    its rows are the F rows of the odometer's and the NHC's residuals (``nav.eskf``).

    ``v_p = Ĉᵀ v̂ + ω̂_nb × l``; ``v̂_p − v_p = Ĉᵀ ξ_v + [l×] δb_g``, exact for any attitude
    error (a gyro bias error −δb_g in ω̂ moves ``ω × l`` by ``l × δb_g``).
    """
    c_nb = c_bn.transpose(0, 2, 1)
    lever = np.broadcast_to(lever_m, v_enu.shape)
    v_p = np.einsum("rij,rj->ri", c_nb, v_enu) + np.cross(omega_nb_b, lever)
    h = _blank(len(v_enu), 3)
    h[:, :, eskf.VEL] = c_nb
    h[:, :, eskf.BG] = eskf.skew(lever)
    h[:, :, eskf.BGM] = h[:, :, eskf.BG]
    return v_p, h


def nhc_residual(residual_m: np.ndarray, wobble_m: float) -> Measurement:
    """NHC: the rack contact point does not leave its rack, in body x (lateral) and z
    (vertical). The residuals ``ζ̂ = ∫ (v̂_p,x, v̂_p,z) dt`` since their last re-reference (the
    navigator's nominal, (R,2); ``v_p`` from ``body_velocity``) are measured to be zero:
    ``z = ζ̂``, ``H = [e_ζx, e_ζz]``. The noise is the contact point's deviation from the
    rack's line, a bounded wobble of 1σ ``wobble_m`` (guide clearance, the rack's teeth and
    joints), a position as the odometer's rack error is (``odometer_distance``): taken as
    white velocity noise its integral would grow as √t, where the rack holds it bounded."""
    h = _blank(len(residual_m), 2)
    h[:, 0, eskf.NHC.start] = 1.0
    h[:, 1, eskf.NHC.start + 1] = 1.0
    return Measurement(residual_m.copy(), h, np.full(2, wobble_m**2))


def odometer_speed(
    v_fwd_mean: np.ndarray,
    h_fwd: np.ndarray,
    odo_speed: np.ndarray,
    scale: np.ndarray,
    sd_mps: float,
    v_lin: np.ndarray,
) -> Measurement:
    """The odometer's speed: the drive reads ``(1 + s + m_s)`` × the contact point's forward
    (body y) speed. The navigator tests the odometer's health with it (its update is the
    distance's, ``odometer_distance``).

    ``v_fwd_mean`` (R,) is the predicted mean forward speed over the interval, ``h_fwd``
    (R,N) its Jacobian (from ``body_velocity``), ``odo_speed`` (R,) the drive's distance
    increment over the interval divided by its length, ``scale`` (R,) the nominal ŝ + m̂_s.
    ``z = v̂ − v_odo/(1+ŝ)``; since ``v_odo/(1+ŝ) ≈ v − v δs/(1+ŝ)``, ``∂z/∂δs = v/(1+ŝ)``
    (the same for the slip), evaluated at ``v_lin`` (R,), a speed whose error is independent
    of this interval's innovation (a smoothed speed of earlier intervals). Evaluated at this
    interval's measured or predicted speed, the Jacobian would share the innovation's error:
    the gain times the innovation then has a mean of σ² / v and walks the scale estimate off
    (measured: −3 % over a pass from white accelerometer noise alone).
    """
    corr = odo_speed / (1.0 + scale)
    h = odometer_residual_rate(h_fwd, scale, v_lin)[:, None, :]
    return Measurement((v_fwd_mean - corr)[:, None], h, np.full(1, sd_mps**2))


def odometer_residual_rate(h_fwd: np.ndarray, scale: np.ndarray, v_lin: np.ndarray) -> np.ndarray:
    """The row of F of the odometer residual ξ (``eskf``), (R,N): its rate
    ``ξ̇ = v̂_fwd − v_odo/(1+ŝ+m̂_s)`` linearised, ``δv_fwd + v (δs + δm_s)/(1+ŝ+m̂_s)``.

    ``h_fwd`` (R,N) the forward row of ``body_velocity``'s Jacobian, ``scale`` (R,) the nominal
    ŝ + m̂_s, ``v_lin`` (R,) the speed the scale's columns are taken at (``odometer_speed``).
    """
    row = h_fwd.copy()
    row[:, eskf.SCALE] = v_lin / (1.0 + scale)
    row[:, eskf.SLIP] = row[:, eskf.SCALE]
    return row


def odometer_distance(residual_m: np.ndarray, noise_m: float, count_m: float) -> Measurement:
    """The odometer's distance: the residual ``x̂ = ∫ v̂_fwd dt − Σ Δd_odo/(1+ŝ+m̂_s)`` since
    its last re-reference (the navigator's nominal, R,) is measured to be zero: ``z = x̂``,
    ``H = e_ξ``. Its noise is the reading's *position* error, the rack's pitch and backlash
    (``noise_m``, bounded along the travel) and the count's rounding (``count_m²/12``), not a
    differenced speed's (Groves 2013 §16.2.1; Shin 2005 §4.2)."""
    h = _blank(len(residual_m), 1)
    h[:, 0, eskf.ODO] = 1.0
    return Measurement(residual_m[:, None].copy(), h,
                       np.full(1, noise_m**2 + count_m**2 / 12.0))


def position_fix(d_enu: np.ndarray, fix_enu: np.ndarray, sd_m: np.ndarray | float) -> Measurement:
    """A surveyed position (displacement from the start point, ENU): ``z = d̂ − d_fix``."""
    r = len(d_enu)
    h = _blank(r, 3)
    h[:, :, eskf.POS] = np.eye(3)
    var = np.broadcast_to(np.asarray(sd_m, dtype=float) ** 2, (r,))[:, None] * np.ones(3)
    return Measurement(d_enu - fix_enu, h, var)


def standstill_statistic(
    gyro_b: np.ndarray, accel_b: np.ndarray, gyro_sd: float, accel_sd: float
) -> np.ndarray:
    """Inertial stand-still test over a window of W samples (R,W,3) → statistic (R,).

    The SHOE/GLRT form of Skog et al. 2010 (IEEE TBME 57(11)): the mean over the window of
    ``|f_k − g û|²/σ_f² + |ω_k|²/σ_ω²`` with ``û`` the mean specific-force direction; at rest it
    follows χ²(6)/1 per sample on average (≈ 6), and grows with any acceleration or rotation.
    It cannot see constant-velocity motion: the odometer decides that.
    """
    f_mean = accel_b.mean(axis=1, keepdims=True)
    u = f_mean / np.linalg.norm(f_mean, axis=-1, keepdims=True)
    g = np.linalg.norm(f_mean, axis=-1, keepdims=True)
    ta = np.sum((accel_b - g * u) ** 2, axis=-1) / accel_sd**2
    tg = np.sum(gyro_b**2, axis=-1) / gyro_sd**2
    return (ta + tg).mean(axis=1)
