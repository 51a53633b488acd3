"""The rack's wobble: the contact point's lateral and vertical deviation from the rack's line.

A scenario's machine runs exactly on its track (``scenarios``: no motion along body x or z at
the reference point). A real shearer's guide shoes have clearance on the conveyor's rack, the
pinion rattles over its teeth and the pans meet at joints, so the point the NHC constrains
deviates from the rack's smooth line by a few millimetres, bounded, as a function of where on
the rack it is, not of time. ``wobbled`` moves a trajectory's body by such a deviation
``W(s) = (w_x(s), 0, w_z(s))`` in body axes, s the chainage (the whole body translates: no
tilt), each component a cubic B-spline of independent normal knots every ``WOBBLE_STEP_M`` of
chainage (C², so the IMU sees continuous accelerations; its 1σ along the travel within 2 % of
the figure asked for). The knots are a quarter of a metre apart: the shoe's clearance taken up
over a few teeth, a shaking of the body of 0.3–0.5 mg RMS at 0.15–0.2 m/s (at 5 cm it was
6–11 mg, and the MPU-6050's roll error/σ rose to 2.7 with four units, not understood). Values a
filter interval of travel apart are then correlated (ρ ≈ 0.9 at 0.15 m/s), which the NHC
residuals' white measurement noise does not model. Exactly, with Ċ = C[ω_nb×]:

    Δd = C W − C₀ W₀,   Δv = C (ω × W + Ẇ),   Δv̇ = C (ω × (ω × W + Ẇ) + ω̇ × W + ω × Ẇ + Ẅ),

Ẇ = W'(s) ṡ, Ẅ = W''(s) ṡ² + W'(s) s̈; the height, latitude and longitude move by Δd (to
(Δd/R)²), and the chainage (the body's forward distance) by ∫ (ω × W)_y dt. At a stand Δv = 0:
the machine still stands exactly still.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from firmware_py.nav import attitude as att
from firmware_py.nav import earth
from firmware_py.recording import FaceEnd
from firmware_py.sim import inverse
from firmware_py.sim.scenarios import Trajectory

WOBBLE_STEP_M = 0.25  # chainage between the spline's knots
# ∫₀¹ Σ B_m(t)² dt of the cubic B-spline: the mean variance of a unit-knot spline.
_SPLINE_VAR = 2416.0 / 5040.0


def _spline(s: np.ndarray, knots: np.ndarray, s0: float, step: float) -> tuple[np.ndarray, ...]:
    """(w, dw/ds, d²w/ds²) at chainages ``s`` of the uniform cubic B-spline of ``knots``."""
    u = (s - s0) / step
    j = np.floor(u).astype(int)
    t = u - j
    t2, t3, mt = t * t, t * t * t, 1.0 - t
    basis = ((mt**3 / 6.0, -0.5 * mt * mt, mt),
             ((3.0 * t3 - 6.0 * t2 + 4.0) / 6.0, 1.5 * t2 - 2.0 * t, 3.0 * t - 2.0),
             ((-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0, -1.5 * t2 + t + 0.5, 1.0 - 3.0 * t),
             (t3 / 6.0, 0.5 * t2, t))
    out = [np.zeros(s.shape + knots.shape[1:]) for _ in range(3)]
    for m, b in enumerate(basis):
        c = knots[j + m]
        for k in range(3):
            out[k] += c * b[k][..., None]
    return out[0], out[1] / step, out[2] / step**2


def wobbled(truth: Trajectory, sd_m: float, rng: np.random.Generator) -> Trajectory:
    """``truth`` with its body moved by a rack wobble of 1σ ``sd_m`` per axis (module doc)."""
    if sd_m == 0.0:
        return truth
    prof = truth.profile
    speed, accel, _ = prof.channel("accel", truth.t_s)
    s = truth.chainage_m
    s0 = float(s.min()) - 2.0 * WOBBLE_STEP_M
    n_knots = int((float(s.max()) - s0) / WOBBLE_STEP_M) + 4
    knots = np.zeros((n_knots, 3))
    knots[:, 0::2] = sd_m / math.sqrt(_SPLINE_VAR) * rng.standard_normal((n_knots, 2))
    w, w1, w2 = _spline(s, knots, s0, WOBBLE_STEP_M)
    wd = w1 * speed[:, None]
    wdd = w2 * (speed * speed)[:, None] + w1 * accel[:, None]
    c = att.dcm_from_quat_array(truth.q)  # C_b^n
    om, om_dot = truth.omega_nb_b, truth.omega_nb_b_dot
    x = np.cross(om, w) + wd
    dv = np.einsum("kij,kj->ki", c, x)
    dvdot = np.einsum("kij,kj->ki", c, np.cross(om, x) + np.cross(om_dot, w) + np.cross(om, wd)
                      + wdd)
    dd = np.einsum("kij,kj->ki", c, w)
    dd -= dd[0]
    d = truth.d_enu + dd
    h = truth.h_m + dd[:, 2]
    rm, rn = earth.radii_array(truth.lat_rad)
    lat = truth.lat_rad + dd[:, 1] / (rm + truth.h_m)
    lon = truth.lon_rad + dd[:, 0] / ((rn + truth.h_m) * np.cos(truth.lat_rad))
    fwd = om[:, 2] * w[:, 0] - om[:, 0] * w[:, 2]
    chainage = s.copy()
    chainage[1:] += np.cumsum(0.5 * (fwd[1:] + fwd[:-1]) * np.diff(truth.t_s))
    ends = []
    for (_, t_end), e in zip(prof.ends, truth.face_ends, strict=True):
        i = min(truth.n - 1, round(t_end * truth.rate_hz))
        ends.append(FaceEnd(e.name, float(chainage[i]),
                            tuple(float(v) for v in d[i]), e.sd_m))
    return dataclasses.replace(
        truth, d_enu=d, h_m=h, lat_rad=lat, lon_rad=lon, v_enu=truth.v_enu + dv,
        vdot_enu=truth.vdot_enu + dvdot, chainage_m=chainage, face_ends=tuple(ends))


def unit_output_change(
    base: tuple[np.ndarray, np.ndarray, np.ndarray], moved: Trajectory, rotations: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(gyro, accel) (U,N,3) to add to the units' ideal outputs of a trajectory whose
    ``inverse.body_outputs`` are ``base`` for them to be those of ``moved`` (the same
    trajectory wobbled). The wobble changes the rates only through the transport and Earth
    rates (≈ 1e-10 rad/s); the lever arms' share of that (< 1e-12 m/s²) is left out."""
    omega, _, f_b = inverse.body_outputs(moved)
    d_om, d_f = omega - base[0], f_b - base[2]
    return (np.einsum("uij,nj->uni", rotations, d_om),
            np.einsum("uij,nj->uni", rotations, d_f))
