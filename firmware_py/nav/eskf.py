"""Error-state Kalman filter in feedback on the strapdown (docs/AIDING.md).

The strapdown (``nav.strapdown``) carries the nominal state; this filter carries the covariance
of its errors and, after each update, feeds the estimated errors back into the nominal state, so
the error state is zero between updates (a closed-loop, "feedback" error-state filter).

Error state (``N_STATES`` = 23), each *estimate minus truth*, ENU navigation frame:

====== ========= ===================================================================
index  symbol    meaning
====== ========= ===================================================================
0–2    δr        position error, local E, N, U (m)
3–5    ξ_v       velocity error in the rotated ("invariant") form, ``ξ_v = v̂ − ΔC v`` with
                 ``ΔC = Ĉ_b^n (C_b^n)ᵀ``, E, N, U (m/s); to first order ``ξ_v = δv + [v̂×]ε``
                 with ``δv = v̂ − v`` (``delta_v_cov`` converts for reporting)
6–8    ε         attitude error, ``Ĉ_b^n = exp([ε×]) C_b^n = ΔC C_b^n`` (rad, nav axes; ε_U is
                 the heading error, positive counter-clockwise as heading is)
9–11   δb_g      fused gyro bias error, constant part, body axes (rad/s)
12–14  δm_g      fused gyro bias error, in-run (Gauss–Markov) part, body axes (rad/s)
15–17  δb_a      fused accelerometer bias error, body axes (m/s²)
18     δs        odometer scale-factor error, constant part (fraction)
19     δm_s      odometer slip error, first-order Gauss–Markov part (fraction)
20     ξ         odometer distance residual error (m): the filter's integrated forward
                 distance of the contact point less the odometer's, scale-corrected, since
                 the residual's last re-reference (``nav.aided``)
21–22  ζ         NHC residual errors (m): the filter's integrated lateral (body x) and
                 vertical (body z) displacement of the rack contact point since the
                 residual's last re-reference (``nav.aided``); the rack holds them to its
                 bounded wobble
====== ========= ===================================================================

Why ξ_v: it is the velocity part of the right-invariant error of Barrau & Bonnabel ("The
invariant extended Kalman filter as a stable observer", IEEE TAC 62(4), 2017), equivalently
``Ĉ`` times the body-axes velocity error ``Ĉᵀv̂ − Cᵀv``. Every body-frame velocity measurement
(NHC, odometer) is then exactly linear, ``Ĉᵀv̂ − Cᵀv = Ĉᵀ ξ_v``, and a ZUPT is ``v̂ = ξ_v``
exactly: with ``δv`` they drop the bilinear term ``Ĉᵀ[δv×]ε`` (heading error × along-track
speed error), which the filter reads as heading information (docs/AIDING.md §5).

Error dynamics. In the ``δv`` form (Groves, *Principles of GNSS, Inertial and Multisensor
Integrated Navigation Systems*, 2nd ed. 2013, §14.2.4, local-navigation-frame form, with his
``δψ`` = our ε):

* ``ε̇  = −[ω_in^n×] ε − δω_in^n(δv, δr) − Ĉ (δb_g + δm_g) + Ĉ w_g``
* ``δv̇ = −[f^n×] ε − [(2ω_ie^n + ω_en^n)×] δv + (2g/R) δr_U ê_U − Ĉ δb_a + Ĉ w_a``
* ``δṙ = δv``

and ``ξ_v = δv + [v̂×]ε`` is the linear map ``x_ξ = T x`` with ``T = I`` but for the block
(velocity, attitude) ``[v̂×]``. So ``F_ξ = T F T⁻¹ + Ṫ T⁻¹`` (``Ṫ T⁻¹ = Ṫ``: its one block
``[v̂̇×]``, ``v̂̇ = f^n + g^n − (2ω_ie^n + ω_en^n) × v̂``) and ``Q_ξ = T Q Tᵀ``. The
specific-force term cancels: ``−[f^n×]ε + [f^n×]ε``, leaving ``[g^n×]ε`` (the same as the
``δv`` form at rest, where ``f^n = −g^n``); the gyro bias enters the velocity as
``−[v̂×]Ĉ(δb_g + δm_g)``; and ``δṙ = ξ_v − [v̂×]ε`` (heading error × distance now shows in
the position dynamics). What this first order drops, ``(Ĉδb_g)×δv`` and ``[ε×]ξ_v``, is
nothing while the odometer holds the speed (docs/AIDING.md §5 for when it does not).
The transform is applied to ``F`` in ``transition``: the ``δv``-form model above stays the one
written down.

* gyro bias: a random constant (the turn-on bias, measured at start-up and at every stop) plus
  a first-order Gauss–Markov in-run part, ``ṁ = −m/τ + w``, ``q = 2σ²/τ`` — the split the
  sensor really has; one decaying state would forget the constant part and "observe" heading
  that is not observable; accelerometer bias: a random constant plus a random walk, because
  its horizontal turn-on part is never observed (it hides in the levelled tilt) and must not
  be modelled as decaying; odometer scale: a random constant plus a slow random walk (wear),
  and beside it the slip under cutting load, a first-order Gauss–Markov ``ṁ_s = −m_s/τ_s + w``
  of its own (``q = 2σ_s²/τ_s``);
* ``ξ̇ = δv_fwd + v (δs + δm_s)/(1 + ŝ + m̂_s)``: the residual of the distance the odometer
  reads, with ``δv_fwd`` the contact point's forward-velocity error (the forward row of
  ``aiding.body_velocity``'s Jacobian) and v its speed; the row is the caller's (``odo_row``),
  zero process noise (Groves §16.2.1; Shin 2005 §4.2: the odometer's distance, not its
  differenced speed, so a bounded rack error stays bounded).
* ``ζ̇ = (δv_p,x, δv_p,z)``: the NHC's residuals, the contact point's lateral and vertical
  body-velocity errors (rows 0 and 2 of ``aiding.body_velocity``'s Jacobian, the caller's
  ``nhc_rows``), zero process noise: the
  rack's deviation from its line is a bounded wobble, a position, not white velocity noise
  (whose integral would grow as √t).

Discretised over one filter interval Δt with ``Φ = I + FΔt + (FΔt)²/2`` and ``Q_d = ½(Φ Q Φᵀ +
Q)Δt`` (Groves §3.2.3–3.2.4). Isotropic white noise makes ``Ĉ Q Ĉᵀ = Q``.

Updates use the Joseph form (numerically safe for any gain) and an innovation gate: an update
whose normalised innovation squared exceeds the χ² quantile of probability ``gate_prob`` for
its dimension is rejected (the state and covariance are left as they were) and counted.

Every array function is batched over R independent runs (leading axis R): the service runs
R = 1, the simulator's Monte Carlo all its seeds at once.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from firmware_py.integrity.stats import chi2_isf
from firmware_py.nav import earth
from firmware_py.nav.errors import NavInputError

N_STATES = 23
POS = slice(0, 3)
VEL = slice(3, 6)
ATT = slice(6, 9)
BG = slice(9, 12)
BGM = slice(12, 15)
BA = slice(15, 18)
SCALE = 18
SLIP = 19
ODO = 20
NHC = slice(21, 23)  # lateral (body x), vertical (body z)

_EYE = np.eye(N_STATES)
_NHC_IDX = np.arange(N_STATES)[NHC]
_DIAG = np.arange(N_STATES)

# The odometer's process figures, one default for the simulator, ``navigate`` and the
# service: the scale's wear is slow (0.06 % an hour), the slip is its own state.
ODO_SCALE_RW = 1e-5
ODO_SLIP_SIGMA = 0.005
ODO_SLIP_TAU_S = 60.0


@dataclass(frozen=True)
class FilterParams:
    """Noise and initial-uncertainty figures of the fused array and the odometer (SI units).

    Densities are of the *fused* solution (per unit density/√U for U independent units).
    """

    gyro_noise: float  # rad/s/√Hz (angle random walk)
    accel_noise: float  # m/s²/√Hz (velocity random walk)
    gyro_bias_sigma: float  # rad/s, Gauss–Markov σ of the in-run bias
    gyro_bias_tau_s: float
    accel_bias_rw: float  # m/s²/√s: random constant plus a random walk (see below)
    odo_scale_rw: float = ODO_SCALE_RW  # scale random walk (wear), 1/√s
    gate_prob: float = 1e-4  # probability that a good measurement is rejected
    # The slip under cutting load: a Gauss–Markov process (the simulator's ``default``
    # odometer: 0.5 % wandering over a minute).
    odo_slip_sigma: float = ODO_SLIP_SIGMA  # fraction
    odo_slip_tau_s: float = ODO_SLIP_TAU_S
    # 1σ of the horizontal accelerometer bias the levelling hid in the tilt (m/s²): the
    # heading error's wander turns it (``aided.tilt_turn_noise``).
    level_bias_sd: float = 0.0

    def __post_init__(self) -> None:
        for name in ("gyro_noise", "accel_noise", "gyro_bias_sigma", "accel_bias_rw",
                     "odo_scale_rw", "odo_slip_sigma", "level_bias_sd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise NavInputError(f"filter {name}: {v!r}, must be finite and ≥ 0")
        for name in ("gyro_bias_tau_s", "odo_slip_tau_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise NavInputError(f"filter {name}: {v!r} s, must be > 0")
        if not 0.0 < self.gate_prob < 1.0:
            raise NavInputError(f"filter gate_prob: {self.gate_prob!r}, must be in (0, 1)")


def skew(v: np.ndarray) -> np.ndarray:
    """[v×] for v of shape (..., 3) → (..., 3, 3)."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


@functools.lru_cache(maxsize=64)
def gate_threshold(gate_prob: float, dof: int) -> float:
    """The χ² quantile an innovation's NIS must not exceed (probability ``gate_prob`` above)."""
    return chi2_isf(gate_prob, dof)


def transition(
    c_bn: np.ndarray,
    f_n: np.ndarray,
    v_enu: np.ndarray,
    lat_rad: np.ndarray,
    h_m: np.ndarray,
    dt_s: float,
    p: FilterParams,
    odo_row: np.ndarray | None = None,
    odo_rebase: np.ndarray | None = None,
    odo_rebase_var: float = 0.0,
    nhc_rows: np.ndarray | None = None,
    nhc_rebase: np.ndarray | None = None,
    nhc_rebase_var: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(Φ, Q_d), each (R, N, N), for one interval of ``dt_s`` from the nominal state.

    ``c_bn`` (R,3,3) ``Ĉ_b^n``; ``f_n`` (R,3) specific force in nav axes; ``v_enu`` (R,3);
    ``lat_rad``, ``h_m`` (R,). ``odo_row`` (R,N): the row of F of the odometer residual ξ
    (module doc; None: ξ constant). ``odo_rebase`` (R,) bool: the residual restarts this
    interval (its reference is the interval's start): ξ forgets its value, ``Φ_ξξ = 0``, and
    starts with the reading's noise, ``odo_rebase_var``. ``nhc_rows`` (R,2,N), ``nhc_rebase``
    (R,) and ``nhc_rebase_var`` the same for the NHC residuals ζ (the wobble's variance).
    """
    r = c_bn.shape[0]
    sl, cl = np.sin(lat_rad), np.cos(lat_rad)
    rm, rn = earth.radii_array(lat_rad)
    rmh, rnh = rm + h_m, rn + h_m
    w = earth.OMEGA_IE_RPS
    w_ie = earth.earth_rate_n_array(lat_rad)
    w_en = earth.transport_rate_n_array(v_enu, lat_rad, h_m)
    g = earth.gravity_array(lat_rad, h_m)

    f = np.zeros((r, N_STATES, N_STATES))
    f[:, POS, VEL] = np.eye(3)
    coriolis = skew(2.0 * w_ie + w_en)
    f[:, VEL, VEL] = -coriolis
    f[:, VEL, ATT] = -skew(f_n)
    f[:, VEL, BA] = -c_bn
    f[:, 5, 2] = 2.0 * g / (np.sqrt(rm * rn) + h_m)  # gravity gradient 2g/R
    f[:, ATT, ATT] = -skew(w_ie + w_en)
    # −δω_en from δv, −δω_ie from δL = δr_N / (R_M + h)
    f[:, 6, 4] = 1.0 / rmh
    f[:, 7, 3] = -1.0 / rnh
    f[:, 8, 3] = -sl / (cl * rnh)
    f[:, 7, 1] = w * sl / rmh
    f[:, 8, 1] = -w * cl / rmh
    f[:, ATT, BG] = -c_bn
    f[:, ATT, BGM] = -c_bn
    f[:, BGM, BGM] = -np.eye(3) / p.gyro_bias_tau_s
    f[:, SLIP, SLIP] = -1.0 / p.odo_slip_tau_s
    q = np.zeros(N_STATES)
    q[VEL] = p.accel_noise**2
    q[ATT] = p.gyro_noise**2
    q[BGM] = 2.0 * p.gyro_bias_sigma**2 / p.gyro_bias_tau_s
    q[BA] = p.accel_bias_rw**2
    q[SCALE] = p.odo_scale_rw**2
    q[SLIP] = 2.0 * p.odo_slip_sigma**2 / p.odo_slip_tau_s
    qm = np.zeros((r, N_STATES, N_STATES))
    qm[:, _DIAG, _DIAG] = q

    # To the ξ_v form (module doc): F_ξ = T F T⁻¹ + Ṫ, Q_ξ = T Q Tᵀ, T = I + [v̂×] at (v, ε);
    # Ṫ's block [v̂̇×], v̂̇ = fⁿ + gⁿ − (2ω_ie + ω_en) × v̂, gⁿ = (0, 0, −g).
    vx = skew(v_enu)
    f[:, VEL, :] += vx @ f[:, ATT, :]
    f[:, :, ATT] -= f[:, :, VEL] @ vx
    v_dot = f_n - np.einsum("rij,rj->ri", coriolis, v_enu)
    v_dot[:, 2] -= g
    f[:, VEL, ATT] += skew(v_dot)
    # The gyro's white noise is isotropic, q_g I: T Q Tᵀ adds [v̂×] q_g [v̂×]ᵀ and its cross terms.
    vq = vx * p.gyro_noise**2
    qm[:, VEL, VEL] -= vq @ vx
    qm[:, VEL, ATT] = vq
    qm[:, ATT, VEL] = -vq

    # The odometer residual's row is written in the ξ_v form already (aiding.body_velocity's
    # forward row): after the transform, which must not act on it.
    if odo_row is not None:
        f[:, ODO, :] = odo_row
    if nhc_rows is not None:
        f[:, NHC, :] = nhc_rows

    fdt = f * dt_s
    phi = _EYE + fdt + 0.5 * (fdt @ fdt)
    qd = 0.5 * (phi @ qm @ phi.transpose(0, 2, 1) + qm) * dt_s
    if odo_rebase is not None and odo_rebase.any():
        # ξ_new = (its increment over the interval) + the new reference's noise; nothing else
        # depends on ξ, so zeroing Φ_ξξ is the whole of it.
        phi[odo_rebase, ODO, ODO] = 0.0
        qd[odo_rebase, ODO, ODO] += odo_rebase_var
    if nhc_rebase is not None and nhc_rebase.any():
        # As ξ's: the residuals restart from the interval's start, with the wobble there.
        for i in _NHC_IDX:
            phi[nhc_rebase, i, i] = 0.0
            qd[nhc_rebase, i, i] += nhc_rebase_var
    return phi, qd


def delta_v_cov(cov: np.ndarray, v_enu: np.ndarray) -> np.ndarray:
    """The covariance ``cov`` (R,n,n) of the ξ_v form with its velocity block turned into that
    of ``δv = v̂ − v`` (what a reported velocity σ means): ``T⁻¹ P T⁻ᵀ``, ``δv = ξ_v − [v̂×]ε``.
    ``v_enu`` (R,3) the nominal velocity."""
    t_inv = np.broadcast_to(np.eye(cov.shape[-1]), cov.shape).copy()
    t_inv[:, VEL, ATT] = -skew(v_enu)
    return t_inv @ cov @ t_inv.transpose(0, 2, 1)


def propagate(cov: np.ndarray, phi: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """P ← Φ P Φᵀ + Q_d, symmetrised; all (R, N, N)."""
    out = phi @ cov @ phi.transpose(0, 2, 1) + qd
    return 0.5 * (out + out.transpose(0, 2, 1))


@dataclass(frozen=True)
class Update:
    """Outcome of one batched update: ``dx`` (R,N) to feed back, the new covariance, the
    normalised innovation squared (R,), which runs applied it and which the gate rejected."""

    dx: np.ndarray
    cov: np.ndarray
    nis: np.ndarray
    applied: np.ndarray
    gated: np.ndarray


def update(
    cov: np.ndarray,
    z: np.ndarray,
    h: np.ndarray,
    var: np.ndarray,
    active: np.ndarray,
    gate_prob: float,
) -> Update:
    """Joseph-form update with a χ² innovation gate, batched over runs.

    ``z`` (R,m) innovations (measured prediction minus measurement, so that ``z = H δx + n``),
    ``h`` (R,m,N), ``var`` (R,m) or (m,) measurement variances (independent components),
    ``active`` (R,) bool: runs where this measurement exists this interval.
    """
    rr, m = z.shape
    var = np.broadcast_to(np.asarray(var, dtype=float), (rr, m))
    ph = cov @ h.transpose(0, 2, 1)  # (R,N,m)
    s = h @ ph + var[:, :, None] * np.eye(m)
    s_inv = np.linalg.inv(s)
    nis = np.einsum("ri,rij,rj->r", z, s_inv, z)
    gate = gate_threshold(gate_prob, m)
    ok = active & (nis <= gate)
    gated = active & ~ok
    k = ph @ s_inv  # (R,N,m)
    dx = np.einsum("rij,rj->ri", k, z)
    ikh = _EYE - k @ h
    new = ikh @ cov @ ikh.transpose(0, 2, 1) + (k * var[:, None, :]) @ k.transpose(0, 2, 1)
    new = 0.5 * (new + new.transpose(0, 2, 1))
    sel = ok[:, None, None]
    return Update(
        dx=np.where(ok[:, None], dx, 0.0),
        cov=np.where(sel, new, cov),
        nis=np.where(active, nis, np.nan),
        applied=ok,
        gated=gated,
    )


def sigma(cov: np.ndarray) -> np.ndarray:
    """1σ of every state, (R,N) (velocity: ξ_v's; ``delta_v_cov`` first for δv's)."""
    return np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0))
