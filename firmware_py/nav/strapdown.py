"""Quaternion strapdown solution in East-North-Up, one step state-in/state-out (SPEC §4).

Per interval ``T`` the samples are the instantaneous body rate ``ω`` and specific force ``f`` at
the interval's start (kept in the state as ``*_prev``) and end (the arguments). Both are taken
as varying linearly across the interval, which gives, with ``Δθ = T(ω0+ω1)/2``,
``Δv = T(f0+f1)/2``:

* body rotation vector ``φ = Δθ + (T²/12) ω0×ω1`` (coning term of the linear-rate model);
* body velocity increment ``Δv_b = Δv + ½ Δθ×Δv + (T²/12)(ω0×f1 − ω1×f0)`` (rotation and
  sculling terms of the same model);
* navigation-frame rotation ``ζ = ω_in^n T`` with ``ω_in^n = ω_ie^n + ω_en^n`` at the interval
  start;
* attitude ``q_k = q(−ζ) ⊗ q_{k−1} ⊗ q(φ)``, normalised;
* velocity (paper eq. 9–10) ``v_k = v_{k−1} + (I − ½[ζ×]) C_b^n Δv_b + T(g^n − (2ω_ie^n+ω_en^n)×v)``;
* position (paper eq. 12 with the factor T the paper omits): trapezoidal mean velocity into
  latitude, longitude, height and the ENU displacement ``d`` from the start point.

Gravity is ``earth.gravity`` (see ``earth.GRAVITY_MODEL``).

Vertical channel: pure-inertial height is unstable. Normal gravity falls with height by about
``2g/R`` per metre, so a height error feeds a vertical acceleration error of the same sign and
grows as ``cosh(t·sqrt(2g/R)) − 1`` instead of ``t²/2`` (time constant ≈ 570 s): a 1 mm/s²
vertical accelerometer error gives ≈ 200 m after 10 min (180 m by plain double integration),
≈ 1 km after 20 min (720 m) and ≈ 90 km after an hour (6.5 km). The remedy offered here is
``zupt`` (zero-velocity update when the machine is known to stand still; ``[zupt]`` in the
service's configuration). Height is not damped toward a reference: a shearer follows the seam
floor's undulation, which is part of the pose to be measured.

``step`` uses Python floats only (the 100 Hz loop on the Pi). ``integrate`` loops ``step``;
``integrate_many`` is the same physics vectorised over independent runs with numpy.

Raises: ``NavInputError`` for a non-positive ``dt_s``; ``integrate``/``integrate_many`` also for
wrong shapes and non-finite samples (``step`` itself does not inspect its samples: hot path, the
caller validates what the drivers deliver).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from firmware_py.nav import attitude as att
from firmware_py.nav import earth
from firmware_py.nav.errors import NavInputError

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

_A = earth.A_M
_E2 = earth.E2
_W = earth.OMEGA_IE_RPS

# integrate_many(method="auto") integrates run by run below this many runs: the pure-Python step
# costs ≈ 11 µs per run-step in `integrate`, the numpy time loop ≈ 170 µs per time step for any R
# up to ~40 (2-core x86_64).
LOOP_MAX_RUNS = 16

# ``integrate_many``'s stacked quaternion product a ⊗ b = Σ_j a_j·(_QSIGN[j] ⊙ b[_QPERM[j]]).
_QPERM = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_QSIGN = np.array([[1.0, 1.0, 1.0, 1.0], [-1.0, 1.0, -1.0, 1.0], [-1.0, 1.0, 1.0, -1.0],
                   [-1.0, -1.0, 1.0, 1.0]])[:, :, None]
# C_b^n's diagonal signs of q1², q2², q3² per row, and its off-diagonal pairs q_a ± q_b
# (flat indices into the 4×4 products q_i q_j) in the order of ``_advance``'s ne, nn, nu.
_D1 = np.array([1.0, -1.0, -1.0])[:, None]
_D2 = np.array([-1.0, 1.0, -1.0])[:, None]
_D3 = np.array([-1.0, -1.0, 1.0])[:, None]
_OD_A = np.array([6, 6, 7, 7, 11, 11])  # q1q2 q1q2 q1q3 | q1q3 q2q3 q2q3
_OD_B = np.array([3, 3, 2, 2, 1, 1])  # q0q3 q0q3 q0q2 | q0q2 q0q1 q0q1
_OD_S = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0])[:, None]
_QPERM_N, _QSIGN_N = _QPERM[1:], _QSIGN[1:]  # the terms of q(−ζ) after its scalar part
_P1, _P2 = np.array([1, 2, 0]), np.array([2, 0, 1])  # a × b = a[_P1]·b[_P2] − a[_P2]·b[_P1]
_B12 = np.array([1, 0, 0, 2, 2, 1])  # Δv_b components the off-diagonal pairs multiply
_LLH = np.array([1, 0, 2])  # N, E, U increments to latitude, longitude, height


@dataclass(frozen=True, slots=True)
class NavState:
    """Navigation state at ``t_s``.

    ``q``: ``q_b^n`` scalar first; ``v_enu`` m/s; ``lat_rad``, ``lon_rad`` geodetic; ``h_m``
    ellipsoidal height; ``d_enu`` displacement from the start point along the local E, N, U
    (accumulated velocity, m); ``gyro_prev_rps``, ``accel_prev_mps2``: the body-frame sample at
    ``t_s`` (None: the next step treats it as equal to its own sample).
    """

    t_s: float
    q: Quat
    v_enu: Vec3
    lat_rad: float
    lon_rad: float
    h_m: float
    d_enu: Vec3 = (0.0, 0.0, 0.0)
    gyro_prev_rps: Vec3 | None = None
    accel_prev_mps2: Vec3 | None = None


def _vec3(v: Sequence[float] | None, name: str) -> Vec3 | None:
    if v is None:
        return None
    if len(v) != 3:
        raise NavInputError(f"{name}: expected 3 components, got {len(v)}")
    out = (float(v[0]), float(v[1]), float(v[2]))
    if not all(math.isfinite(x) for x in out):
        raise NavInputError(f"{name}: non-finite component in {out}")
    return out


def initial_state(
    lat_deg: float,
    lon_deg: float,
    h_m: float,
    heading_deg: float,
    pitch_deg: float,
    roll_deg: float,
    v_enu: Sequence[float] = (0.0, 0.0, 0.0),
    t_s: float = 0.0,
    gyro_b_rps: Sequence[float] | None = None,
    accel_b_mps2: Sequence[float] | None = None,
) -> NavState:
    """State at the start point, displacement zero; angles per SPEC §2 (degrees)."""
    if not -90.0 < lat_deg < 90.0:
        raise NavInputError(f"lat_deg: {lat_deg}° is outside (-90°, 90°)")
    q = att.quat_from_angles(
        math.radians(heading_deg), math.radians(pitch_deg), math.radians(roll_deg)
    )
    v = _vec3(v_enu, "v_enu (m/s)")
    assert v is not None
    return NavState(
        t_s=float(t_s),
        q=q,
        v_enu=v,
        lat_rad=math.radians(lat_deg),
        lon_rad=math.radians(lon_deg),
        h_m=float(h_m),
        d_enu=(0.0, 0.0, 0.0),
        gyro_prev_rps=_vec3(gyro_b_rps, "gyro_b_rps (rad/s)"),
        accel_prev_mps2=_vec3(accel_b_mps2, "accel_b_mps2 (m/s²)"),
    )


def step(
    state: NavState, gyro_b_rps: Sequence[float], accel_b_mps2: Sequence[float], dt_s: float
) -> NavState:
    """Advance ``state`` by ``dt_s`` with the body samples at the interval's end (module doc)."""
    if not dt_s > 0.0:
        raise NavInputError(f"dt_s: {dt_s} s, must be > 0")
    # float(): numpy scalars would make every later operation several times slower.
    w1 = (float(gyro_b_rps[0]), float(gyro_b_rps[1]), float(gyro_b_rps[2]))
    f1 = (float(accel_b_mps2[0]), float(accel_b_mps2[1]), float(accel_b_mps2[2]))
    wp = state.gyro_prev_rps
    fp = state.accel_prev_mps2
    q, v, lat, lon, hgt, d = _advance(
        state.q, state.v_enu, state.lat_rad, state.lon_rad, state.h_m, state.d_enu,
        w1 if wp is None else wp, f1 if fp is None else fp, w1, f1, dt_s,
    )  # fmt: skip
    return NavState(state.t_s + dt_s, q, v, lat, lon, hgt, d, w1, f1)


def _advance(
    q: Sequence[float],
    v: Sequence[float],
    lat: float,
    lon: float,
    hgt: float,
    d: Sequence[float],
    w0: Sequence[float],
    f0: Sequence[float],
    w1: Sequence[float],
    f1: Sequence[float],
    T: float,
) -> tuple[Quat, Vec3, float, float, float, Vec3]:
    """The step's arithmetic on plain values → (q, v_enu, lat, lon, h, d_enu)."""
    w0x, w0y, w0z = w0
    f0x, f0y, f0z = f0
    w1x, w1y, w1z = w1
    f1x, f1y, f1z = f1

    # Body increments of the linear-sample model (coning, rotation, sculling).
    h = 0.5 * T
    tx, ty, tz = h * (w0x + w1x), h * (w0y + w1y), h * (w0z + w1z)  # Δθ
    ux, uy, uz = h * (f0x + f1x), h * (f0y + f1y), h * (f0z + f1z)  # Δv
    k12 = T * T / 12.0
    px = tx + k12 * (w0y * w1z - w0z * w1y)
    py = ty + k12 * (w0z * w1x - w0x * w1z)
    pz = tz + k12 * (w0x * w1y - w0y * w1x)
    bx = (
        ux
        + 0.5 * (ty * uz - tz * uy)
        + k12 * ((w0y * f1z - w0z * f1y) - (w1y * f0z - w1z * f0y))
    )
    by = (
        uy
        + 0.5 * (tz * ux - tx * uz)
        + k12 * ((w0z * f1x - w0x * f1z) - (w1z * f0x - w1x * f0z))
    )
    bz = (
        uz
        + 0.5 * (tx * uy - ty * ux)
        + k12 * ((w0x * f1y - w0y * f1x) - (w1x * f0y - w1y * f0x))
    )

    # Earth model at the interval start (SPEC §4).
    ve, vn, vu = v
    sl = math.sin(lat)
    cl = math.cos(lat)
    w2 = 1.0 - _E2 * sl * sl
    r_n = _A / math.sqrt(w2)
    r_m = r_n * (1.0 - _E2) / w2
    rmh = r_m + hgt
    rnh = r_n + hgt
    ie_n, ie_u = _W * cl, _W * sl
    en_e, en_n, en_u = -vn / rmh, ve / rnh, ve * sl / (cl * rnh)
    zx, zy, zz = en_e * T, (ie_n + en_n) * T, (ie_u + en_u) * T  # ζ = ω_in^n T

    # Specific-force velocity increment in n: (I − ½[ζ×]) C_b^n Δv_b.
    q0, q1, q2, q3 = q
    q00, q11, q22, q33 = q0 * q0, q1 * q1, q2 * q2, q3 * q3
    q01, q02, q03 = q0 * q1, q0 * q2, q0 * q3
    q12, q13, q23 = q1 * q2, q1 * q3, q2 * q3
    ne = (q00 + q11 - q22 - q33) * bx + 2.0 * ((q12 - q03) * by + (q13 + q02) * bz)
    nn = (q00 - q11 + q22 - q33) * by + 2.0 * ((q12 + q03) * bx + (q23 - q01) * bz)
    nu = (q00 - q11 - q22 + q33) * bz + 2.0 * ((q13 - q02) * bx + (q23 + q01) * by)
    se = ne - 0.5 * (zy * nu - zz * nn)
    sn = nn - 0.5 * (zz * ne - zx * nu)
    su = nu - 0.5 * (zx * nn - zy * ne)

    # Coriolis and gravity (paper eq. 9): −(2ω_ie + ω_en)×v + g^n, g^n = (0, 0, −g).
    cx, cy, cz = en_e, 2.0 * ie_n + en_n, 2.0 * ie_u + en_u
    g = earth.gravity(lat, hgt)
    ve1 = ve + se - T * (cy * vu - cz * vn)
    vn1 = vn + sn - T * (cz * ve - cx * vu)
    vu1 = vu + su - T * (cx * vn - cy * ve + g)

    # Attitude: q(−ζ) ⊗ q ⊗ q(φ) (SPEC §4), normalised.
    s0, s1, s2, s3 = att.quat_mul(att.quat_from_rotvec((-zx, -zy, -zz)),
                                  att.quat_mul(q, att.quat_from_rotvec((px, py, pz))))
    inv = 1.0 / math.sqrt(s0 * s0 + s1 * s1 + s2 * s2 + s3 * s3)

    # Position: trapezoidal mean velocity, with T (paper eq. 12 and its erratum).
    me, mn, mu = h * (ve + ve1), h * (vn + vn1), h * (vu + vu1)
    de, dn, du = d
    return (
        (s0 * inv, s1 * inv, s2 * inv, s3 * inv),
        (ve1, vn1, vu1),
        lat + mn / rmh,
        lon + me / (rnh * cl),
        hgt + mu,
        (de + me, dn + mn, du + mu),
    )


def zupt(state: NavState) -> NavState:
    """Zero-velocity update: the machine is known to stand still, so set the velocity to zero.

    Stops the velocity-error integration (and with it the unstable vertical channel's growth);
    it does not undo position error already accumulated.
    """
    return dataclasses.replace(state, v_enu=(0.0, 0.0, 0.0))


# ---------------------------------------------------------------------------------------------
# Whole-record integration.


@dataclass(frozen=True, slots=True)
class NavHistory:
    """States at t_s[0] … t_s[K]; leading shape S = (K+1,) or (R, K+1) for ``integrate_many``.

    ``t_s`` (K+1,), ``q`` S+(4,), ``v_enu`` S+(3,), ``lat_rad``/``lon_rad``/``h_m`` S,
    ``d_enu`` S+(3,).
    """

    t_s: np.ndarray
    q: np.ndarray
    v_enu: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    h_m: np.ndarray
    d_enu: np.ndarray

    def angles_rad(self) -> np.ndarray:
        """Heading in [0, 2π), pitch, roll (rad), shape S+(3,)."""
        q = self.q
        return att.angles_from_quat_array(q.reshape(-1, 4)).reshape(q.shape[:-1] + (3,))


def history_of(runs: Sequence[Sequence[NavState]]) -> NavHistory:
    """The ``integrate_many`` history (R, K+1, …) of R runs' states, each run's K+1 states
    (a loop that steps sample by sample keeps its own; ``t_s`` is the first run's)."""
    return NavHistory(
        t_s=np.array([s.t_s for s in runs[0]]),
        q=np.array([[s.q for s in r] for r in runs]),
        v_enu=np.array([[s.v_enu for s in r] for r in runs]),
        lat_rad=np.array([[s.lat_rad for s in r] for r in runs]),
        lon_rad=np.array([[s.lon_rad for s in r] for r in runs]),
        h_m=np.array([[s.h_m for s in r] for r in runs]),
        d_enu=np.array([[s.d_enu for s in r] for r in runs]),
    )


def _check_series(a: np.ndarray, name: str, ndim: int) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != ndim or arr.shape[-1] != 3:
        shape = "(K, 3)" if ndim == 2 else "(R, K, 3)"
        raise NavInputError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NavInputError(f"{name}: non-finite sample")
    return arr


def integrate(
    state0: NavState, gyro_b_rps: np.ndarray, accel_b_mps2: np.ndarray, dt_s: float
) -> NavHistory:
    """Loop ``step`` over K samples (gyro rad/s, accel m/s², each (K, 3)) → K+1 states."""
    g = _check_series(gyro_b_rps, "gyro_b_rps", 2)
    a = _check_series(accel_b_mps2, "accel_b_mps2", 2)
    if g.shape != a.shape:
        raise NavInputError(f"gyro {g.shape} and accel {a.shape} differ in shape")
    if not dt_s > 0.0:
        raise NavInputError(f"dt_s: {dt_s} s, must be > 0")
    k = len(g)
    s = state0
    gl = [tuple(x) for x in g.tolist()]
    al = [tuple(x) for x in a.tolist()]
    w0 = s.gyro_prev_rps if s.gyro_prev_rps is not None else (gl[0] if k else (0.0, 0.0, 0.0))
    f0 = s.accel_prev_mps2 if s.accel_prev_mps2 is not None else (al[0] if k else (0.0, 0.0, 0.0))
    q, v, lat, lon, hgt, d = s.q, s.v_enu, s.lat_rad, s.lon_rad, s.h_m, s.d_enu
    qs, vs, ds, ps = [q], [v], [d], [(lat, lon, hgt)]
    adv = _advance
    for i in range(k):
        w1, f1 = gl[i], al[i]
        q, v, lat, lon, hgt, d = adv(q, v, lat, lon, hgt, d, w0, f0, w1, f1, dt_s)
        w0, f0 = w1, f1
        qs.append(q)
        vs.append(v)
        ds.append(d)
        ps.append((lat, lon, hgt))
    p = np.array(ps)
    return NavHistory(
        t_s=state0.t_s + dt_s * np.arange(k + 1),
        q=np.array(qs),
        v_enu=np.array(vs),
        lat_rad=p[:, 0],
        lon_rad=p[:, 1],
        h_m=p[:, 2],
        d_enu=np.array(ds),
    )


def integrate_many(
    state0: NavState | Sequence[NavState],
    gyro_b_rps: np.ndarray,
    accel_b_mps2: np.ndarray,
    dt_s: float,
    method: str = "auto",
) -> NavHistory:
    """``integrate`` for R independent runs at once: samples (R, K, 3) → histories (R, K+1, …).

    ``state0`` is one state shared by every run or a sequence of R states.
    ``method="numpy"``: the body-frame increments are formed for the whole record at once and the
    loop over time carries the Earth model, velocity, attitude and position for all runs together
    (the formulas of ``step``, term for term). Its cost is per time step, nearly independent of R
    (numpy's per-call overhead dominates), so it pays from about 20 runs on.
    ``method="loop"``: ``integrate`` run by run. ``"auto"`` picks ``loop`` below
    ``LOOP_MAX_RUNS`` runs (see ``benchmarks/bench_nav.py``).
    """
    if method not in ("auto", "numpy", "loop"):
        raise NavInputError(f"method: {method!r}, expected 'auto', 'numpy' or 'loop'")
    g = _check_series(gyro_b_rps, "gyro_b_rps", 3)
    a = _check_series(accel_b_mps2, "accel_b_mps2", 3)
    if g.shape != a.shape:
        raise NavInputError(f"gyro {g.shape} and accel {a.shape} differ in shape")
    if not dt_s > 0.0:
        raise NavInputError(f"dt_s: {dt_s} s, must be > 0")
    r, k, _ = g.shape
    states = [state0] * r if isinstance(state0, NavState) else list(state0)
    if len(states) != r:
        raise NavInputError(f"state0: {len(states)} states for {r} runs")
    t_start = {s.t_s for s in states}
    if len(t_start) != 1:
        raise NavInputError("state0: the runs must start at the same t_s")
    if method == "loop" or (method == "auto" and r < LOOP_MAX_RUNS):
        hs = [integrate(states[i], g[i], a[i], dt_s) for i in range(r)]
        return NavHistory(
            t_s=hs[0].t_s if hs else states[0].t_s + dt_s * np.arange(k + 1),
            q=np.stack([h.q for h in hs]),
            v_enu=np.stack([h.v_enu for h in hs]),
            lat_rad=np.stack([h.lat_rad for h in hs]),
            lon_rad=np.stack([h.lon_rad for h in hs]),
            h_m=np.stack([h.h_m for h in hs]),
            d_enu=np.stack([h.d_enu for h in hs]),
        )
    T = float(dt_s)

    # Previous samples: from the state, else equal to the first sample.
    g0 = np.array([s.gyro_prev_rps if s.gyro_prev_rps is not None else g[i, 0]
                   for i, s in enumerate(states)])
    a0 = np.array([s.accel_prev_mps2 if s.accel_prev_mps2 is not None else a[i, 0]
                   for i, s in enumerate(states)])
    gp = np.concatenate((g0[:, None], g[:, :-1]), axis=1)
    ap = np.concatenate((a0[:, None], a[:, :-1]), axis=1)
    dth = 0.5 * T * (gp + g)
    dv = 0.5 * T * (ap + a)
    k12 = T * T / 12.0
    phi = dth + k12 * np.cross(gp, g)
    dvb = dv + 0.5 * np.cross(dth, dv) + k12 * (np.cross(gp, a) - np.cross(g, ap))
    qb = att.quat_from_rotvec_array(phi)  # (R, K, 4)
    # The loop below does (R,)-wide arithmetic, term for term the formulas of ``_advance``.
    # Its cost is numpy's per-call overhead, so components that take the same operation are
    # stacked ((3, R), (4, R)), results go into buffers whose row views are made once, and
    # every operation keeps ``_advance``'s order of evaluation (x − y as x + (−y), exact; x +
    # (−0.0) is x): the results are bit for bit those of the same loop over components.
    # ``q ⊗ b`` for the body increment b is Σ_j q_j·(the signed permutation j of b), the
    # permutations formed here for every sample: (K, 4, 4, R).
    qperm = np.ascontiguousarray(qb.transpose(1, 2, 0)[:, _QPERM] * _QSIGN[None])
    bd = np.ascontiguousarray(dvb.transpose(1, 2, 0))  # (K, 3, R): Δv_b x, y, z
    b12 = np.ascontiguousarray(bd[:, _B12])  # (K, 6, R): the DCM off-diagonals' factors

    out_q = np.empty((k + 1, 4, r))
    out_v = np.empty((k + 1, 3, r))
    out_p = np.empty((k + 1, 3, r))  # lat, lon, h
    out_d = np.empty((k + 1, 3, r))
    q = np.array([s.q for s in states], dtype=float).T.copy()  # (4, R)
    qcol = q[:, None]
    qrow = q[None]
    nvv = np.empty((2, 3, r))  # C_b^n Δv_b (then its ζ correction) | the velocity
    nv, v = nvv
    v[...] = np.array([s.v_enu for s in states], dtype=float).T
    ve, vn = v[0], v[1]
    pos = np.array([[s.lat_rad for s in states], [s.lon_rad for s in states],
                    [s.h_m for s in states]], dtype=float)
    lat, hgt = pos[0], pos[2]
    d = np.array([s.d_enu for s in states], dtype=float).T.copy()
    out_q[0], out_v[0], out_p[0], out_d[0] = q, v, pos, d
    hT = 0.5 * T
    TT = T * T
    one_e2 = 1.0 - _E2
    ge, ks = earth.GAMMA_E_MPS2, earth.K_SOMIGLIANA
    gc1, gc2, gc3 = 2.0 / _A, 1.0 + earth.F + earth.M_GRAV, 2.0 * earth.F
    gc4 = 3.0 / _A**2
    zc = np.empty((2, 3, r))  # ζ/T = ω_in^n | 2ω_ie^n + ω_en^n
    z, c = zc
    z0, z1, z2 = z
    ie = np.full((3, r), -0.0)  # ω_ie^n: 0, Ω cos L, Ω sin L
    ie1, ie2 = ie[1], ie[2]
    zsq = np.empty((3, r))
    zs0, zs1, zs2 = zsq
    pqb = np.empty((4, 4, r))  # q_i q_j
    pq = pqb.reshape(16, r)
    pq0, pq5, pq10, pq15 = pq[0], pq[5], pq[10], pq[15]
    y = np.empty((6, r))
    y_a, y_b = y[:3], y[3:]
    tq = np.empty((4, 4, r))
    tq0, tq1, tq2, tq3 = tq
    rq = np.empty((4, r))
    tn = np.empty((3, 4, r))
    tn0, tn1, tn2 = tn
    sq2 = np.empty((4, r))
    sq20, sq21, sq22, sq23 = sq2
    den = np.ones((3, r))  # lat, lon, h increments' divisors: R_M + h, (R_N + h) cos L, 1
    den0, den1 = den[0], den[1]
    for i in range(k):
        sl = np.sin(lat)
        cl = np.cos(lat)
        s2 = sl * sl
        w2 = 1.0 - _E2 * s2
        sw = np.sqrt(w2)
        r_n = _A / sw
        rmh = r_n * one_e2 / w2 + hgt
        rnh = r_n + hgt
        np.multiply(_W, cl, out=ie1)
        np.multiply(_W, sl, out=ie2)
        en_n = ve / rnh
        np.divide(-vn, rmh, out=z0)
        np.add(ie1, en_n, out=z1)
        np.add(ie2, en_n * sl / cl, out=z2)
        np.add(z, ie, out=c)
        grav = ge * (1.0 + ks * s2) / sw * (1.0 - gc1 * (gc2 - gc3 * s2) * hgt + gc4 * hgt * hgt)

        # C_b^n Δv_b: diagonal ((q0² ± q1²) ± q2²) ± q3², off-diagonals q_i q_j ± q_k q_l.
        np.multiply(qcol, qrow, out=pqb)
        od = pq.take(_OD_A, 0)
        od += _OD_S * pq.take(_OD_B, 0)
        np.multiply(od, b12[i], out=y)
        np.multiply(((pq0 + _D1 * pq5) + _D2 * pq10) + _D3 * pq15, bd[i], out=nv)
        nv += 2.0 * (y_a + y_b)
        # ζ × (C Δv) and the Coriolis term (2ω_ie + ω_en) × v, both at once.
        cc = zc.take(_P1, 1) * nvv.take(_P2, 1) - zc.take(_P2, 1) * nvv.take(_P1, 1)
        cr, cv = cc
        cv[2] += grav
        v1 = (v + (nv - hT * cr)) - T * cv

        # q(−ζ) ⊗ (q ⊗ q(φ)), normalised.
        np.multiply(qcol, qperm[i], out=tq)
        np.add(tq0, tq1, out=rq)
        rq += tq2
        rq += tq3
        np.multiply(z, z, out=zsq)
        ang2 = (zs0 + zs1) + zs2
        ang2 *= TT
        if ang2.max() < 1e-6:
            # |ζ| < 1e-3 rad (always, for a ground vehicle): series exact to double precision.
            n0 = 1.0 - ang2 * (0.125 - ang2 / 384.0)
            sn_ = -T * (0.5 - ang2 * (1.0 / 48.0 - ang2 / 3840.0))
        else:
            ang = np.sqrt(ang2)
            n0 = np.cos(0.5 * ang)
            sn_ = -T * np.sin(0.5 * ang) / np.where(ang > 0, ang, 1.0)
        rp = rq.take(_QPERM_N, 0)
        rp *= _QSIGN_N
        np.multiply((sn_ * z)[:, None], rp, out=tn)
        sq = n0 * rq
        sq += tn0
        sq += tn1
        sq += tn2
        np.multiply(sq, sq, out=sq2)
        np.multiply(sq, 1.0 / np.sqrt(((sq20 + sq21) + sq22) + sq23), out=q)

        m = hT * (v + v1)
        den0[...] = rmh
        np.multiply(rnh, cl, out=den1)
        pos += m.take(_LLH, 0) / den
        d += m
        v[...] = v1
        out_q[i + 1] = q
        out_v[i + 1] = v
        out_p[i + 1] = pos
        out_d[i + 1] = d
    return NavHistory(
        t_s=states[0].t_s + T * np.arange(k + 1),
        q=np.ascontiguousarray(out_q.transpose(2, 0, 1)),
        v_enu=np.ascontiguousarray(out_v.transpose(2, 0, 1)),
        lat_rad=np.ascontiguousarray(out_p[:, 0].T),
        lon_rad=np.ascontiguousarray(out_p[:, 1].T),
        h_m=np.ascontiguousarray(out_p[:, 2].T),
        d_enu=np.ascontiguousarray(out_d.transpose(2, 0, 1)),
    )
