"""Aided navigation: the strapdown corrected by the filter with what the shearer's motion gives.

One ``Navigator`` carries R independent runs (R = 1 for a recording or the service, R = seeds
for the simulator's Monte Carlo). Each filter interval (``filter_rate_hz``, default 10 Hz) it

1. integrates the interval's fused samples, bias-corrected, with ``strapdown.integrate_many``
   (the same physics as the service's ``strapdown.step``);
2. propagates the error covariance (``eskf.transition``/``propagate``);
3. decides stand-still: **no odometer counts** over ``still_window_s`` **and** the inertial test
   (``aiding.standstill_statistic``) below its χ² threshold. The inertial test alone cannot tell
   a constant-speed cruise from rest, so without odometer data there is no ZUPT; and the
   odometer must be admitted and consistent with the filter's speed this interval
   (``_odometer_health``: a failing odometer is excluded and readmitted after a probation);
4. applies the measurements that exist now, each its own gated Joseph update: standing →
   ZUPT + ZARU (and a face-end fix when the corrected chainage is within ``fix_window_m`` of a
   configured end); moving → the NHC's residuals (``nhc_x``, the filter's lateral and
   vertical displacement of the rack contact point, ``eskf`` states ζ, measured to be zero
   within the rack's wobble) and the odometer's distance (the residual ``odo_x`` between
   the filter's forward distance of the contact point and the odometer's, ``eskf`` state ξ);
5. feeds the estimated errors back into the nominal state and zeroes the error state,
   re-expressing the accelerometer bias error for the corrected attitude (``bias_reset_rotation``)
   and turning the velocity error that is left with the nominal velocity
   (``velocity_reset_rotation``).

The error state, its units and sign convention are those of ``nav.eskf``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from firmware_py.integrity.stats import chi2_isf
from firmware_py.nav import aiding, align, earth, eskf, strapdown
from firmware_py.nav import attitude as att
from firmware_py.nav.errors import NavInputError
from firmware_py.recording import FaceEnd  # the survey datum, shared with the format

if TYPE_CHECKING:
    from firmware_py.nav.smoother import Recorder

_SPEED_BASE = 40  # intervals of the drive speed the scale's Jacobians are taken at (at most)
_FIX_GATE_PROB = 1e-12
_FIX_SD_FLOOR_M = 1e-3
_REF_MAX = 50  # intervals in the stand's running reference: it follows a slow drift

# Bits of ``EpochResult.acted`` (and of the pose frame's aiding field).
ACT_ZUPT = 1
ACT_NHC = 2
ACT_ODOMETER = 4
ACT_FIX = 8

# ``Navigator.odometer_reason``: why the odometer was last excluded (0: never). The names are
# the wire's (``protocol.ODOMETER_FAULT_REASONS``).
ODOMETER_REASONS = ("", "no-counts", "counts-standing", "jump", "slip")
_NO_COUNTS, _COUNTS_STANDING, _JUMP, _SLIP = 1, 2, 3, 4


@dataclass(frozen=True)
class AidingConfig:
    """Which aiding is on and its figures (SI units)."""

    kinds: frozenset[str] = frozenset()
    filter_rate_hz: float = 2.0
    zupt_sd_mps: float = 0.002
    # The rack contact point's lateral and vertical deviation from the rack's line (m, 1σ):
    # the NHC residuals' noise. A real conveyor's (guide clearance, pan joints) by default.
    nhc_wobble_m: float = 0.01
    odometer_sd_mps: float = 0.01
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # odometer contact point, body
    nhc_lever_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the point with no sideways motion
    still_window_s: float = 1.0
    still_false_alarm: float = 1e-3
    # Per-sample floors of the inertial test's noise: a standing shearer still hums and shakes.
    still_gyro_rps: float = 0.002
    still_accel_mps2: float = 0.02
    face_ends: tuple[FaceEnd, ...] = ()
    web_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fix_window_m: float = 20.0
    fix_after_s: float = 2.0
    # The reading's position error (rack pitch and backlash, m, 1σ): the distance update's.
    odometer_noise_m: float = 0.002
    # Odometer health (``Navigator._odometer_health``): exclusion after this long of gated
    # speed innovations, at once for one beyond the jump quantile, or for a windowed mean
    # innovation or a slip estimate beyond the slip quantile; readmission after a clean
    # probation.
    odometer_fault_s: float = 1.0
    odometer_jump_prob: float = 1e-9
    odometer_slip_window_s: float = 20.0
    # 1e-9, not the 1e-6 white innovations would allow: the rack's error is correlated over
    # centimetres of travel and the linearisation is not exact (at 1e-6 one healthy one-unit
    # MPU-6050 pass of 20 was excluded, statistic 26.1 against 23.9).
    odometer_slip_prob: float = 1e-9
    odometer_probation_s: float = 10.0
    # The odometer's resolution: an interval without counts says only |speed| < one count per
    # interval (variance (count/interval)²/3), far less noisy than a counted speed.
    odometer_count_m: float = 0.001

    def __post_init__(self) -> None:
        unknown = set(self.kinds) - set(aiding.AIDING_KINDS)
        if unknown:
            raise NavInputError(
                f"aiding: unknown kind {min(unknown)!r} "
                f"(choose from {', '.join(aiding.AIDING_KINDS)} or none)"
            )
        for name in ("filter_rate_hz", "zupt_sd_mps", "nhc_wobble_m", "odometer_sd_mps",
                     "still_window_s", "fix_window_m", "still_gyro_rps", "still_accel_mps2",
                     "odometer_fault_s", "odometer_slip_window_s", "odometer_probation_s",
                     "odometer_count_m", "odometer_noise_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise NavInputError(f"aiding {name}: {v!r}, must be > 0")
        for name in ("odometer_jump_prob", "odometer_slip_prob"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise NavInputError(f"aiding {name}: {v!r}, must be in (0, 1)")
        if "fixes" in self.kinds and not self.face_ends:
            raise NavInputError("aiding fixes: no face ends configured")


def parse_kinds(text: str) -> frozenset[str]:
    """``"zupt,nhc,odometer,fixes"`` or ``"none"`` → the set of kinds (NavInputError if bad)."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    if items == ["none"]:
        return frozenset()
    if not items:
        raise NavInputError("aiding: empty list (give e.g. zupt,nhc,odometer,fixes or none)")
    bad = [t for t in items if t not in aiding.AIDING_KINDS]
    if bad:
        raise NavInputError(
            f"aiding: unknown kind {bad[0]!r} (choose from {', '.join(aiding.AIDING_KINDS)} "
            "or none)"
        )
    return frozenset(items)


@dataclass(frozen=True)
class EpochResult:
    t_s: float
    standing: np.ndarray  # (R,) bool
    acted: np.ndarray  # (R,) int, ACT_* bits


@dataclass
class Counts:
    """Per run: measurements applied and rejected by the gate, by kind."""

    applied: dict[str, np.ndarray]
    gated: dict[str, np.ndarray]


NOMINAL_KEYS = ("d", "lat", "lon", "h", "v", "q", "bg", "mg", "ba", "scale", "slip", "odo_x",
                "nhc_x")


def feed_back(nom: dict[str, np.ndarray], dx: np.ndarray) -> dict[str, np.ndarray]:
    """The nominal state ``nom`` (``NOMINAL_KEYS`` → arrays with leading axes L) corrected by
    the estimated errors ``dx`` (L + (N,), estimate minus truth): the filter's feedback."""
    lead = dx.shape[:-1]
    rm, rn = earth.radii_array(nom["lat"].reshape(-1))
    rm, rn = rm.reshape(lead), rn.reshape(lead)
    out = {"d": nom["d"] - dx[..., eskf.POS]}
    out["lat"] = nom["lat"] - dx[..., 1] / (rm + nom["h"])
    out["lon"] = nom["lon"] - dx[..., 0] / ((rn + nom["h"]) * np.cos(out["lat"]))
    out["h"] = nom["h"] - dx[..., 2]
    # Ĉ = ΔC C, ΔC = exp([ε×])  →  C = exp(−[ε×]) Ĉ: rotate the estimate by −ε in nav axes;
    # ξ_v = v̂ − ΔC v  →  v = exp(−[ε×]) (v̂ − ξ_v), the exact inverse of the definition.
    rot = att.quat_from_rotvec_array(-dx[..., eskf.ATT].reshape(-1, 3))
    out["v"] = att.rotate_array(rot, (nom["v"] - dx[..., eskf.VEL]).reshape(-1, 3)).reshape(
        lead + (3,))
    out["q"] = att.quat_normalize_array(
        att.quat_mul_array(rot, nom["q"].reshape(-1, 4))).reshape(lead + (4,))
    out["bg"] = nom["bg"] - dx[..., eskf.BG]
    out["mg"] = nom["mg"] - dx[..., eskf.BGM]
    out["ba"] = nom["ba"] - dx[..., eskf.BA]
    out["scale"] = nom["scale"] - dx[..., eskf.SCALE]
    out["slip"] = nom["slip"] - dx[..., eskf.SLIP]
    out["odo_x"] = nom["odo_x"] - dx[..., eskf.ODO]
    out["nhc_x"] = nom["nhc_x"] - dx[..., eskf.NHC]
    return out


def bias_reset_rotation(c_bn: np.ndarray, d_eps: np.ndarray) -> np.ndarray:
    """(R,3,3) ``exp([(Ĉᵀ dε)×])``: the feedback's bias reset. After the feedback rotates the
    attitude ``c_bn`` by ``−d_eps`` (R,3), the accelerometer bias error is re-expressed so that
    its nav-axes effect ``Ĉ δb_a`` is what it was, ``δb_a ← exp([(Ĉᵀ dε)×]) δb_a``
    (``rotate_error`` on the ``eskf.BA`` block applies it to the covariance).

    Why: without a rotation of the body the levelled tilt and the horizontal bias are one
    unobservable direction, ``[gⁿ×]ε = Ĉδb_a``. Exactly, a feedback changes the nav-axes
    specific-force error by what it corrects alone (``Ĉ'(f̃ − b̂') − Ĉ(f̃ − b̂)``, no unknown
    in it). The linear model's ``−Ĉ'δb_a`` instead gains ``[dε×]Ĉδb_a``, the correction
    times the unknown bias (the truth cancels it with the ``½[ε×]²gⁿ`` the first order
    drops): its vertical row is then read by the vertical NHC as bias and so as tilt
    information that does not exist (the EKF inconsistency of linearising at moving
    estimates; Huang, Mourikis & Roumeliotis, IJRR 29(5), 2010). Re-expressed, the direction
    stays unobservable. The two forms differ by ``[dε×]δb_a``, second order.
    """
    return att.dcm_from_quat_array(att.quat_from_rotvec_array(
        np.einsum("rji,rj->ri", c_bn, d_eps)))


def tilt_turn_noise(turn: np.ndarray, c_bn: np.ndarray, level_bias_sd: float) -> np.ndarray:
    """(R,3,3) the accelerometer bias error's variance added over an interval in which the
    attitude error's change (the wander θ = ε_k+1 − ε_k of the propagation) has the variance
    ``turn[:, 0]`` about the vertical and ``turn[:, 1]`` in tilt (E + N), rad², ``c_bn``
    (R,3,3) the attitude.

    Why: the levelling hides the horizontal bias b_h (1σ ``level_bias_sd``) in the tilt,
    ``[gⁿ×]ε = Ĉδb_a``. A wander θ of the attitude error turns the estimate's axes, and
    ``Ĉδb_a`` with them; in truth the tilt's effect ``(exp([ε×]) − I)gⁿ`` turns with it and
    the pair stays matched, while the first-order model adds θ to ε and the two part by
    ``θ × Ĉδb_a``, a product of two errors the linearisation drops: a heading wander moves
    it within the horizontal, a tilt wander into the vertical. The filter then reads a
    relation that has not changed as one that has: tilt and bias information that does not
    exist (one MPU-6050 unit on ``longwall-pass``: the horizontal bias σ fell from 20 mg to
    1.7 mg in 750 s, roll error/σ 3.6; docs/AIDING.md §5 "Tilt"). The feedback's share of
    the turn is ``bias_reset_rotation``'s; this is the propagation's, its variance: the wander's
    times b_h's (``tests/nav/test_tilt_turn.py`` checks it against exact rotations)."""
    up = c_bn[:, 2, :]  # the nav vertical in body axes
    vert = up[:, :, None] * up[:, None, :]
    return level_bias_sd**2 * (turn[:, 0, None, None] * (np.eye(3) - vert)
                               + turn[:, 1, None, None] * vert)


def velocity_reset_rotation(d_eps: np.ndarray) -> np.ndarray:
    """(R,3,3) ``exp(−[dε×])``: how the feedback of an attitude correction ``d_eps`` (R,3)
    turns the velocity error that is left.

    Exactly: with ``Ĉ' = exp(−[dε×])Ĉ`` and ``v̂' = exp(−[dε×])(v̂ − dξ_v)`` (``feed_back``),
    ``ξ_v' = v̂' − Ĉ'Cᵀv = exp(−[dε×])(ξ_v − dξ_v)``: the error the update did not know is
    rotated with the nominal. Nothing while the velocity's σ is a few mm/s in every axis;
    with the odometer excluded ξ_v's forward σ grows to metres per second while the NHC
    holds the other two to mm/s, and each tilt or heading correction turns σ_fwd·|dε| of the
    forward uncertainty into them. Without the rotation the filter believed the NHC's axes
    known, the NHC read them as forward-velocity information, and a 130 s outage ended 3.4σ
    off along the face (RMS over 100 seeds; docs/AIDING.md §5). The attitude's own reset,
    ``ε' ≈ (I − ½[dε×])(ε − dε)``, is left out: it turns a σ of milliradians by ``|dε|``.
    """
    return att.dcm_from_quat_array(att.quat_from_rotvec_array(-d_eps))


def rotate_error(cov: np.ndarray, block: slice, rot: np.ndarray) -> np.ndarray:
    """``G P Gᵀ`` with G the identity but for the 3×3 block ``block`` of the error state,
    ``rot`` (R,3,3): only that block's rows and columns change."""
    out = cov.copy()
    out[:, block, :] = rot @ out[:, block, :]
    out[:, :, block] = out[:, :, block] @ rot.transpose(0, 2, 1)
    return out


class Navigator:
    """R runs of the aided strapdown (module doc). Feed it one filter interval at a time."""

    def __init__(
        self,
        states: Sequence[strapdown.NavState],
        cov: np.ndarray,
        params: eskf.FilterParams,
        config: AidingConfig,
        rate_hz: float,
        gyro_bias: np.ndarray,
        accel_bias: np.ndarray,
        odometer_m: np.ndarray | None = None,
        face_ends_enu_m: np.ndarray | None = None,
    ) -> None:
        """``face_ends_enu_m`` (R, ends, 3): each run's surveyed face-end positions, where they
        differ from ``config.face_ends`` (a Monte Carlo draws the survey's error per run)."""
        self.r = len(states)
        self.params = params
        self.config = config
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        n = self.rate_hz / config.filter_rate_hz
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise NavInputError(
                f"aiding filter_rate_hz: {config.filter_rate_hz} Hz must divide the sample "
                f"rate {self.rate_hz} Hz"
            )
        self.samples_per_epoch = round(n)
        self.epoch_s = self.samples_per_epoch * self.dt
        if config.kinds & {"zupt", "odometer", "fixes"} and odometer_m is None:
            raise NavInputError(
                "aiding: zupt, odometer and fixes need odometer data (stand-still comes from "
                "the odometer; the inertial test alone fires during a constant-speed cruise)"
            )
        self.cov = np.array(cov, dtype=float)
        self.bg = np.array(gyro_bias, dtype=float).reshape(self.r, 3)  # constant part
        self.mg = np.zeros((self.r, 3))  # in-run (Gauss–Markov) part
        self.ba = np.array(accel_bias, dtype=float).reshape(self.r, 3)
        self.scale = np.zeros(self.r)  # the odometer's scale, constant part
        self.slip = np.zeros(self.r)  # its slip (Gauss–Markov) part
        # The odometer residual (m, eskf state ξ), re-referenced (``_odo_rebase``) at the next
        # interval's start whenever a moving interval did not apply it.
        self.odo_x = np.zeros(self.r)
        self._odo_rebase = np.ones(self.r, dtype=bool)
        self._odo_var = config.odometer_noise_m**2 + config.odometer_count_m**2 / 12.0
        # The NHC residuals (m, eskf states ζ: lateral, vertical), re-referenced by the same
        # rule as the odometer's.
        self.nhc_x = np.zeros((self.r, 2))
        self._nhc_rebase = np.ones(self.r, dtype=bool)
        self._nhc_var = config.nhc_wobble_m**2
        self._states = list(states)
        # The previous raw sample, so that a new bias also corrects the interval's start.
        self._g_prev = np.array([s.gyro_prev_rps for s in states], dtype=float) + self.bg
        self._a_prev = np.array([s.accel_prev_mps2 for s in states], dtype=float) + self.ba
        self.t_s = float(states[0].t_s)
        self._odo_last = None if odometer_m is None else np.array(odometer_m, dtype=float)
        self.chainage_m = np.zeros(self.r)
        self._still_epochs = np.zeros(self.r, dtype=int)
        self._stand_epochs = np.zeros(self.r, dtype=int)
        self._fixed = np.zeros(self.r, dtype=bool)
        self._last_end = np.full(self.r, -1)
        self.passes = np.zeros(self.r, dtype=int)
        # The latest face-end fix per run: the end's index and the innovation (predicted −
        # surveyed position, E N U, m), for the service's ``face-end-fix`` event.
        self.fix_end = np.full(self.r, -1)
        self.fix_innovation_m = np.zeros((self.r, 3))
        # The speed the odometer's scale Jacobians are taken at: the drive's over the
        # ``_SPEED_BASE`` intervals before this one, or since the last stand if that is
        # shorter (no lag at a start). A speed whose error is correlated with this interval's
        # innovation makes the gain times the innovation non-zero on average, and walks the
        # scale off: what corrects the velocity is the odometer, so any speed from the recent
        # readings or the filter has an error correlated with the velocity's; a long baseline
        # makes the speed's error small (the measured walks: AIDING.md §2).
        self._v_lin = np.zeros(self.r)
        self._moving_n = np.zeros(self.r, dtype=int)  # intervals since the last stand
        self._odo_hist = (None if odometer_m is None else
                          np.repeat(np.asarray(odometer_m, dtype=float)[:, None],
                                    _SPEED_BASE + 1, axis=1))
        ends = np.array([e.enu_m for e in config.face_ends], dtype=float).reshape(-1, 3)
        self._ends_enu = (
            np.broadcast_to(ends, (self.r,) + ends.shape).copy()
            if face_ends_enu_m is None
            else np.asarray(face_ends_enu_m, dtype=float).reshape(self.r, len(ends), 3)
        )
        self._window_epochs = max(1, round(config.still_window_s / self.epoch_s))
        self._fix_after = max(1, round(config.fix_after_s / self.epoch_s))
        c = self.samples_per_epoch
        self._still_threshold = chi2_isf(config.still_false_alarm, 6 * c) / c
        self._ref_threshold = chi2_isf(config.still_false_alarm, 6)
        self._f_ref = np.zeros((self.r, 3))
        self._w_ref = np.zeros((self.r, 3))
        self._ref_n = np.zeros(self.r, dtype=int)
        self._gyro_sd = max(params.gyro_noise * math.sqrt(self.rate_hz), config.still_gyro_rps)
        self._accel_sd = max(
            params.accel_noise * math.sqrt(self.rate_hz), config.still_accel_mps2
        )
        kinds = ("zupt", "nhc", "odometer", "fixes")
        self.counts = Counts(
            {k: np.zeros(self.r, dtype=int) for k in kinds},
            {k: np.zeros(self.r, dtype=int) for k in kinds},
        )
        self._odometer_health_init()
        # ``nav.smoother.Recorder`` when a smoother is to run after the pass; None: no cost.
        self.recorder: Recorder | None = None
        self.history: strapdown.NavHistory | None = None  # the last interval's integration
        self._arrays_from_states()

    # -- nominal state as arrays ---------------------------------------------------------
    def _arrays_from_states(self) -> None:
        s = self._states
        self.q = np.array([x.q for x in s], dtype=float)
        self.v = np.array([x.v_enu for x in s], dtype=float)
        self.lat = np.array([x.lat_rad for x in s], dtype=float)
        self.lon = np.array([x.lon_rad for x in s], dtype=float)
        self.h = np.array([x.h_m for x in s], dtype=float)
        self.d = np.array([x.d_enu for x in s], dtype=float)

    @property
    def states(self) -> list[strapdown.NavState]:
        return list(self._states)

    def sigma(self) -> np.ndarray:
        """1σ of every error state, (R, N); the velocity's of δv = v̂ − v (what a reported
        velocity σ means), not of the filter's ξ_v (``eskf.delta_v_cov``)."""
        return eskf.sigma(eskf.delta_v_cov(self.cov, self.v))

    # -- one filter interval -------------------------------------------------------------
    def epoch(
        self, gyro_b: np.ndarray, accel_b: np.ndarray, odometer_m: np.ndarray | None = None
    ) -> EpochResult:
        """Advance every run by one filter interval.

        ``gyro_b``/``accel_b``: (R, C, 3) fused body samples (rad/s, m/s²) at the C sample
        instants of the interval, before bias correction; ``odometer_m`` (R,): the cumulative
        odometer distance at the interval's end.
        """
        stages = self.epoch_stages(gyro_b, accel_b, odometer_m)
        while True:
            try:
                next(stages)
            except StopIteration as done:
                return done.value

    def epoch_stages(
        self,
        gyro_b: np.ndarray,
        accel_b: np.ndarray,
        odometer_m: np.ndarray | None = None,
        history: strapdown.NavHistory | None = None,
    ) -> Generator[None, None, EpochResult]:
        """``epoch`` in stages: a generator that does one stage of the interval's work per
        ``next`` (the integration, the propagation, the stand-still decision, each kind of
        measurement) and returns the ``EpochResult`` (``StopIteration.value``). ``StageRunner``
        spreads an interval's work over the loop's cycles this way; the arithmetic is
        ``epoch``'s. The arrays must stay unchanged until it returns, and the navigator's
        state is complete only then.

        ``history``: the interval's integration, (R, C+1, …) from ``states`` with the
        samples less this navigator's biases (the in-run part decayed over the interval, as
        below), when the caller has stepped them already (the service's loop); else it is
        integrated here.
        """
        cfg = self.config
        r, c = self.r, self.samples_per_epoch
        if gyro_b.shape != (r, c, 3) or accel_b.shape != (r, c, 3):
            raise NavInputError(
                f"epoch: samples must be ({r}, {c}, 3), got {gyro_b.shape} and {accel_b.shape}"
            )
        self.mg *= math.exp(-self.epoch_s / self.params.gyro_bias_tau_s)  # its expectation
        self.slip *= math.exp(-self.epoch_s / self.params.odo_slip_tau_s)
        g = gyro_b - (self.bg + self.mg)[:, None, :]
        a = accel_b - self.ba[:, None, :]
        hist = history if history is not None else strapdown.integrate_many(
            self._states, g, a, self.dt)
        if hist.q.shape != (r, c + 1, 4):
            raise NavInputError(f"epoch: history must be ({r}, {c + 1}, …), got {hist.q.shape}")
        self.history = hist  # before this interval's updates
        self.q = hist.q[:, -1].copy()
        self.v = hist.v_enu[:, -1].copy()
        self.lat = hist.lat_rad[:, -1].copy()
        self.lon = hist.lon_rad[:, -1].copy()
        self.h = hist.h_m[:, -1].copy()
        self.d = hist.d_enu[:, -1].copy()
        self.t_s = float(hist.t_s[-1])
        self._g_prev = gyro_b[:, -1].copy()
        self._a_prev = accel_b[:, -1].copy()
        yield

        w_raw = gyro_b.mean(axis=1)
        c_bn, w_mean, omega_nb0 = self._body_rates(w_raw)
        f_mean = a.mean(axis=1)
        f_n = np.einsum("rij,rj->ri", c_bn, f_mean)
        lever = np.asarray(cfg.lever_arm_m, dtype=float)
        odo_row = rebase = h_fwd = nhc_rows = nhc_rebase = None
        nhc_lever = np.asarray(cfg.nhc_lever_m, dtype=float)
        if "nhc" in cfg.kinds:
            # The residuals' rows of F: the contact point's lateral and vertical velocity
            # errors.
            nhc_rows = aiding.body_velocity(self.v, c_bn, omega_nb0, nhc_lever)[1][:, ::2]
            nhc_rebase = self._nhc_rebase
        if self._odo_last is not None:
            # The forward row of the contact point's velocity Jacobian: the residual's F row
            # and the health test's speed innovation (no update comes between the two).
            h_fwd = aiding.body_velocity(self.v, c_bn, omega_nb0, lever)[1][:, 1]
            if "odometer" in cfg.kinds:
                odo_row = aiding.odometer_residual_rate(h_fwd, self.scale + self.slip,
                                                        self._v_lin)
                rebase = self._odo_rebase
        phi, qd = eskf.transition(c_bn, f_n, self.v, self.lat, self.h, self.epoch_s, self.params,
                                  odo_row, rebase, self._odo_var,
                                  nhc_rows, nhc_rebase, self._nhc_var)
        prior = eskf.propagate(self.cov, phi, qd)
        # The heading's and the tilt's wander over the interval: the variance of ε's change.
        d_att = phi[:, eskf.ATT, :].copy()
        d_att[:, :, eskf.ATT] -= np.eye(3)
        wander = d_att @ self.cov @ d_att.transpose(0, 2, 1) + qd[:, eskf.ATT, eskf.ATT]
        turn = np.stack((wander[:, 2, 2], wander[:, 0, 0] + wander[:, 1, 1]), -1)
        prior[:, eskf.BA, eskf.BA] += tilt_turn_noise(turn, c_bn, self.params.level_bias_sd)
        self.cov = prior
        if self.recorder is not None:
            self.recorder.prior(c_bn, f_n, self.v, self.lat, self.h, odo_row, rebase, turn,
                                nhc_rows, nhc_rebase)
        yield

        # The body velocity at every sample of the interval, once for both contact points.
        c_all = att.dcm_from_quat_array(hist.q.reshape(-1, 4)).reshape(r, c + 1, 3, 3)
        v_body = np.einsum("rkji,rkj->rki", c_all, hist.v_enu)
        # The odometer's contact point: forward speed, its trapezoid mean and its end.
        v_fwd = v_body[:, :, 1] + np.cross(omega_nb0, lever)[:, None, 1]
        v_fwd_mean = _trapezoid_mean(v_fwd)
        v_fwd_end = v_fwd[:, -1]
        if "nhc" in cfg.kinds:
            # The residuals' nominal: the contact point's lateral and vertical displacement.
            v_side = v_body[:, :, ::2] + np.cross(omega_nb0, nhc_lever)[:, None, ::2]
            self.nhc_x = (np.where(self._nhc_rebase[:, None], 0.0, self.nhc_x)
                          + _trapezoid_mean(v_side) * self.epoch_s)

        # Stand-still: the odometer and the inertial test together, and only from an
        # odometer that is admitted and consistent with the filter this interval.
        acted = np.zeros(r, dtype=int)
        odo_trusted = np.zeros(r, dtype=bool)
        if odometer_m is not None and self._odo_last is not None:
            odo = np.asarray(odometer_m, dtype=float)
            step = odo - self._odo_last
            self._odo_last = odo
            # The residual's nominal: the filter's forward distance less the odometer's.
            self.odo_x = np.where(self._odo_rebase, 0.0, self.odo_x) + (
                v_fwd_mean * self.epoch_s - step / (1.0 + self.scale + self.slip))
            self._still_epochs = np.where(step == 0.0, self._still_epochs + 1, 0)
            still = self._inertially_still(g, a, f_mean, w_mean)
            assert h_fwd is not None  # computed above whenever _odo_last is
            odo_trusted = self._odometer_health(step, v_fwd_mean, h_fwd,
                                                still & (self._ref_n > 0))
            standing = (self._still_epochs >= self._window_epochs) & still & odo_trusted
        else:
            step = None
            standing = np.zeros(r, dtype=bool)
        # The stand's reference specific force and rate: a running mean over its intervals.
        n = np.minimum(self._ref_n, _REF_MAX)[:, None]
        self._f_ref = np.where(standing[:, None], (n * self._f_ref + f_mean) / (n + 1), f_mean)
        self._w_ref = np.where(standing[:, None], (n * self._w_ref + w_mean) / (n + 1), w_mean)
        self._ref_n = np.where(standing, self._ref_n + 1, 0)
        self._stand_epochs = np.where(standing, self._stand_epochs + 1, 0)
        self._fixed &= standing

        # Each measurement is predicted from the nominal state as the previous ones left it.
        moving = ~standing if "zupt" in cfg.kinds else np.ones(r, dtype=bool)
        yield
        if "zupt" in cfg.kinds and standing.any():
            c_bn, w_b, _ = self._body_rates(w_raw)
            zv = aiding.zero_velocity(self.v, cfg.zupt_sd_mps)
            zr = aiding.zero_rate(w_b, c_bn, self.lat, self.params.gyro_noise**2 / self.epoch_s)
            z = np.concatenate((zv.z, zr.z), 1)
            hm = np.concatenate((zv.h, zr.h), 1)
            var = np.concatenate((zv.var, zr.var))
            acted |= ACT_ZUPT * self._apply("zupt", z, hm, var, standing)
            yield
        if "nhc" in cfg.kinds:
            applied = np.zeros(r, dtype=bool)
            if moving.any():
                m = aiding.nhc_residual(self.nhc_x, cfg.nhc_wobble_m)
                applied = self._apply("nhc", m.z, m.h, m.var, moving)
                acted |= ACT_NHC * applied
            # As the odometer's: a moving interval that did not apply the residuals (gated)
            # re-references them; a stand neither applies nor re-references (the wobble is a
            # function of travel: it would be the same deviation measured again).
            self._nhc_rebase = moving & ~applied
            if moving.any():
                yield
        if "odometer" in cfg.kinds and step is not None:
            applied = np.zeros(r, dtype=bool)
            if moving.any():
                m = aiding.odometer_distance(self.odo_x, cfg.odometer_noise_m,
                                             cfg.odometer_count_m)
                # An interval without counts is a stand (the ZUPT's) or a fault, never a
                # distance.
                applied = self._apply("odometer", m.z, m.h, m.var,
                                      moving & odo_trusted & (step != 0.0))
                acted |= ACT_ODOMETER * applied
            # A moving interval that did not apply the residual (no counts, gated, the
            # odometer excluded) leaves it meaningless: it restarts next interval.
            self._odo_rebase = moving & ~applied
            yield
        if step is not None:
            step = self._odometer_step(step, odo_trusted, w_raw, v_fwd_mean, v_fwd_end)
            # The drive's speed over the last intervals, for the next interval's Jacobians.
            self._odo_hist = np.roll(self._odo_hist, 1, axis=1)
            self._odo_hist[:, 0] = self._odo_hist[:, 1] + step
            self._moving_n = np.where(standing, 0, self._moving_n + 1)
            b = np.clip(self._moving_n, 1, _SPEED_BASE)
            then = np.take_along_axis(self._odo_hist, b[:, None], axis=1)[:, 0]
            self._v_lin = (self._odo_hist[:, 0] - then) / (b * self.epoch_s)
            self.chainage_m = self.chainage_m + step / (1.0 + self.scale + self.slip)
        if "fixes" in cfg.kinds:
            acted |= ACT_FIX * self._face_end_fix(standing)

        self._states = self._make_states()
        if self.recorder is not None:
            self.recorder.posterior(self)
        return EpochResult(self.t_s, standing, acted)

    def _body_rates(self, w_raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Ĉ_b^n, bias-corrected ω_ib^b, ω_nb^b ≈ ω_ib^b − Ĉᵀω_ie^n) from the current state."""
        c_bn = att.dcm_from_quat_array(self.q)
        w_b = w_raw - self.bg - self.mg
        w_ie = earth.earth_rate_n_array(self.lat)
        return c_bn, w_b, w_b - np.einsum("rji,rj->ri", c_bn, w_ie)

    def _inertially_still(
        self, g: np.ndarray, a: np.ndarray, f_mean: np.ndarray, w_mean: np.ndarray
    ) -> np.ndarray:
        """The inertial half of the stand-still test, (R,) bool.

        Within a stand, the interval's mean specific force and rate must equal the stand's
        own reference (its running mean) within the noise: ``C(|f̄ − f_ref|²/σ_f² + |ω̄ −
        ω_ref|²/σ_ω²)/(1 + 1/n)`` against χ²(6). This sees the machine start to move within
        an interval or two, long before the first odometer count at a slow start (a forward
        acceleration of a few mg is a change of the specific force; a ZUPT applied through it
        would turn the acceleration into tilt). Without a reference yet (the stand is new),
        the within-interval test ``aiding.standstill_statistic``.
        """
        c = self.samples_per_epoch
        n = np.maximum(np.minimum(self._ref_n, _REF_MAX), 1)
        t_ref = c * (
            np.sum((f_mean - self._f_ref) ** 2, -1) / self._accel_sd**2
            + np.sum((w_mean - self._w_ref) ** 2, -1) / self._gyro_sd**2
        ) / (1.0 + 1.0 / n)
        t_in = aiding.standstill_statistic(g, a, self._gyro_sd, self._accel_sd)
        return np.where(self._ref_n > 0, t_ref < self._ref_threshold, t_in < self._still_threshold)

    # -- odometer health ----------------------------------------------------------------
    def _odometer_health_init(self) -> None:
        cfg, r = self.config, self.r
        self.odometer_ok = np.ones(r, dtype=bool)  # admitted to aiding
        self.odometer_changed = np.zeros(r, dtype=bool)  # excluded or readmitted this interval
        self.odometer_reason = np.zeros(r, dtype=int)  # ODOMETER_REASONS index of the last fault
        self.odometer_nis = np.full(r, np.nan)  # this interval's speed NIS, applied or not
        self.odometer_exclusions = np.zeros(r, dtype=int)
        self._gate1 = eskf.gate_threshold(self.params.gate_prob, 1)
        self._jump_threshold = chi2_isf(cfg.odometer_jump_prob, 1)
        self._slip_threshold = chi2_isf(cfg.odometer_slip_prob, 1)
        self._fault_epochs = max(1, round(cfg.odometer_fault_s / self.epoch_s))
        self._probation_epochs = max(1, round(cfg.odometer_probation_s / self.epoch_s))
        w = max(2, round(cfg.odometer_slip_window_s / self.epoch_s))
        self._nu = np.zeros((r, w))  # the latest normalised innovations of an admitted odometer
        self._nu_n = np.zeros(r, dtype=int)
        self.odometer_slip_stat = np.zeros(r)  # this interval's windowed-mean statistic
        self._s_hist = np.zeros((r, w))  # the scale estimate and its variance, same window
        self._s_var_hist = np.zeros((r, w))
        self._bad_n = np.zeros(r, dtype=int)  # consecutive gated innovations
        self._bad_reason = np.zeros(r, dtype=int)  # what the first of them looked like
        self._clean_n = np.zeros(r, dtype=int)  # probation: clean intervals with counts
        self._scale_var0 = self.cov[:, eskf.SCALE, eskf.SCALE].copy()
        self._slip_var0 = self.cov[:, eskf.SLIP, eskf.SLIP].copy()

    def _odometer_health(
        self, step: np.ndarray, v_fwd_mean: np.ndarray, h_fwd: np.ndarray, held: np.ndarray
    ) -> np.ndarray:
        """Test the odometer's speed against the filter's prediction, before any update, and
        exclude or readmit it; returns (R,) whether this interval's reading may be used
        (admitted and not failing now). ``h_fwd`` (R,N): the forward row of the contact
        point's velocity Jacobian (``aiding.body_velocity``) in this interval's state;
        ``held``: the machine stands by the inertial test against an established stand's
        reference.

        The statistic is the speed innovation's NIS ``ν² = z²/(H P Hᵀ + R)`` (χ²(1) for a
        good odometer); for an interval without counts R is the resolution's,
        ``(odometer_count_m / interval)² / 3``. An admitted odometer is excluded when (a)
        ``odometer_fault_s`` of consecutive intervals fail the update's own gate (probability
        ``gate_prob`` each): no counts while the filter's speed is far from zero (stuck or
        dead: this also keeps such an interval from counting as a stand, so no ZUPT), counts
        while the machine stands, or a sustained bias; (b) one NIS beyond the χ²(1) quantile
        of ``odometer_jump_prob`` with counts (a jump); (c) a slip far beyond the slip
        state's prior, either statistic beyond the χ²(1) quantile of ``odometer_slip_prob``:
        the mean of the last ``odometer_slip_window_s`` (fewer at first) of the distance
        residual's normalised innovations ``(Σν)²/W`` (white for a good odometer: each is
        taken before any of its interval's updates); the scale estimate's change over the
        window against what
        its random walk and the two estimates' variances allow, ``Δŝ² / (q_s W + σ²_now +
        σ²_then)`` (conservative: the two estimates are positively correlated). An excluded
        odometer is still tested, never applied: ``odometer_probation_s`` of clean intervals
        with counts (a stand says nothing of a stuck encoder) readmit it, with its scale's
        and slip's variances restored to the start's (a slip may have pulled the estimates)
        and its residual re-referenced. (No mean test there: unapplied innovations share the
        state's error and are not white.)
        """
        cfg = self.config
        m = aiding.odometer_speed(v_fwd_mean, h_fwd, step / self.epoch_s,
                                  self.scale + self.slip, cfg.odometer_sd_mps, self._v_lin)
        h = m.h[:, 0]
        counts = step != 0.0
        var = np.where(counts, m.var[0], (cfg.odometer_count_m / self.epoch_s) ** 2 / 3.0)
        nu = m.z[:, 0] / np.sqrt(np.einsum("ri,rij,rj->r", h, self.cov, h) + var)
        nis = nu**2
        self.odometer_nis = nis
        bad = nis > self._gate1
        ok = self.odometer_ok

        first = bad & (self._bad_n == 0)
        kind = np.where(~counts, _NO_COUNTS, np.where(held, _COUNTS_STANDING, _SLIP))
        # No counts at all in a failing run says stuck or dead, whatever its first interval.
        self._bad_reason = np.where(first | (bad & (kind == _NO_COUNTS)), kind, self._bad_reason)
        self._bad_n = np.where(bad, self._bad_n + 1, 0)

        # The slip window: the admitted odometer's distance innovations while it counts.
        add = ok & counts
        w = self._nu.shape[1]
        slip = np.zeros(self.r, dtype=bool)
        if "odometer" in cfg.kinds:
            nu_d = self.odo_x / np.sqrt(self.cov[:, eskf.ODO, eskf.ODO] + self._odo_var)
            self._nu = np.where(add[:, None], np.roll(self._nu, 1, axis=1), self._nu)
            self._nu[add, 0] = nu_d[add]
            self._nu_n = np.where(add, self._nu_n + 1, self._nu_n)
            n_w = np.minimum(self._nu_n, w)
            self.odometer_slip_stat = np.where(
                n_w > 0, self._nu.sum(1) ** 2 / np.maximum(n_w, 1), 0.0)
            slip = add & (self.odometer_slip_stat > self._slip_threshold)
            s_var = self.cov[:, eskf.SCALE, eskf.SCALE]
            ds2 = (self.scale - self._s_hist[:, -1]) ** 2
            allow = self.params.odo_scale_rw**2 * w * self.epoch_s + s_var + self._s_var_hist[:, -1]
            slip |= add & (self._nu_n >= w) & (ds2 > self._slip_threshold * allow)
            bad |= add & (nu_d**2 > self._gate1)
            self._s_hist = np.where(add[:, None], np.roll(self._s_hist, 1, axis=1), self._s_hist)
            self._s_var_hist = np.where(add[:, None], np.roll(self._s_var_hist, 1, axis=1),
                                        self._s_var_hist)
            self._s_hist[add, 0] = self.scale[add]
            self._s_var_hist[add, 0] = s_var[add]
        # Beyond the jump quantile: a jump if the drive read more than the filter predicts,
        # else a count that stopped within the interval (the onset of stuck or dead).
        far = counts & (nis > self._jump_threshold)
        jump = far & (np.abs(step / self.epoch_s) > np.abs(v_fwd_mean))
        self._bad_reason = np.where(far & ~jump, _NO_COUNTS, self._bad_reason)

        out = ok & ((self._bad_n >= self._fault_epochs) | far | slip)
        reason = np.where(jump, _JUMP, np.where((self._bad_n >= self._fault_epochs) | far,
                                                self._bad_reason, _SLIP))
        # Probation of the excluded: clean intervals with counts, reset by a failing one.
        test = ~ok & counts & ~bad
        self._clean_n = np.where(~ok & bad, 0, self._clean_n + test)
        back = ~ok & (self._clean_n >= self._probation_epochs)
        self._clean_n = np.where(out | back, 0, self._clean_n)

        self.odometer_reason = np.where(out, reason, self.odometer_reason)
        self.odometer_exclusions = self.odometer_exclusions + out
        self.odometer_changed = out | back
        self.odometer_ok = (ok & ~out) | back
        if back.any():
            self._nu_n = np.where(back, 0, self._nu_n)
            self._nu = np.where(back[:, None], 0.0, self._nu)
            self._bad_n = np.where(back, 0, self._bad_n)
            for i, v0 in ((eskf.SCALE, self._scale_var0), (eskf.SLIP, self._slip_var0)):
                self.cov[:, i, i] += np.where(back, np.maximum(v0 - self.cov[:, i, i], 0.0), 0.0)
        return self.odometer_ok & ~bad

    def _odometer_step(
        self, step: np.ndarray, trusted: np.ndarray, w_raw: np.ndarray, v_fwd_mean: np.ndarray,
        v_fwd_end: np.ndarray,
    ) -> np.ndarray:
        """The interval's distance for the chainage and the scale's speed: the odometer's
        where it is trusted, else the filter's forward speed integrated (in odometer units,
        × (1 + ŝ)), shifted by what this interval's updates did to its end."""
        if trusted.all():
            return step
        c_bn, _, omega_nb = self._body_rates(w_raw)
        v_p, _ = aiding.body_velocity(self.v, c_bn, omega_nb,
                                      np.asarray(self.config.lever_arm_m, dtype=float))
        v_mean = v_fwd_mean + (v_p[:, 1] - v_fwd_end)
        return np.where(trusted, step, v_mean * self.epoch_s * (1.0 + self.scale + self.slip))

    def _face_end_fix(self, standing: np.ndarray) -> np.ndarray:
        cfg = self.config
        ready = standing & (self._stand_epochs >= self._fix_after) & ~self._fixed
        if not ready.any():
            return np.zeros(self.r, dtype=bool)
        chain = np.array([e.chainage_m for e in cfg.face_ends])
        dist = np.abs(self.chainage_m[:, None] - chain[None, :])
        end = np.argmin(dist, axis=1)
        near = ready & (dist[np.arange(self.r), end] <= cfg.fix_window_m)
        if not near.any():
            return near
        # A pass ends at each arrival at the other end (the start stands at an end: chainage
        # 0). The configured ends are those of the first pass, and each later pass snakes one
        # web over: the arrival that ends pass p (``passes`` = p + 1) is p webs on.
        self.passes = self.passes + (near & (self._last_end >= 0) & (end != self._last_end))
        self._last_end = np.where(near, end, self._last_end)
        base = self._ends_enu[np.arange(self.r), end]
        webs = np.maximum(self.passes - 1, 0)
        fix = base + webs[:, None] * np.asarray(cfg.web_enu_m, dtype=float)
        # A survey sd of 0 means exact; the update still needs a positive variance.
        sd = np.maximum([cfg.face_ends[e].sd_m for e in end], _FIX_SD_FLOOR_M)
        m = aiding.position_fix(self.d, fix, sd)
        z = m.z.copy()  # the update below may feed back into the state m.z came from
        done = self._apply("fixes", m.z, m.h, m.var, near)
        self.fix_end = np.where(done, end, self.fix_end)
        self.fix_innovation_m = np.where(done[:, None], z, self.fix_innovation_m)
        self._fixed |= near
        # The end's chainage is surveyed too: the odometer's count restarts from it, so its
        # scale error cannot carry the next end out of the window.
        self.chainage_m = np.where(done, chain[end], self.chainage_m)
        return done

    def _apply(
        self, kind: str, z: np.ndarray, h: np.ndarray, var: np.ndarray, active: np.ndarray
    ) -> np.ndarray:
        # A face-end fix is surveyed truth, recognised from the chainage window; its gate only
        # guards against a wrong end, so it is far looser than the motion constraints'.
        prob = _FIX_GATE_PROB if kind == "fixes" else self.params.gate_prob
        u = eskf.update(self.cov, z, h, var, active, prob)
        self.cov = u.cov
        self.counts.applied[kind] += u.applied
        self.counts.gated[kind] += u.gated
        if u.applied.any():
            self._feedback(u.dx)
        return u.applied

    def _feedback(self, dx: np.ndarray) -> None:
        """Correct the nominal state by the estimated errors (estimate minus truth)."""
        rot = bias_reset_rotation(att.dcm_from_quat_array(self.q), dx[:, eskf.ATT])
        v_rot = velocity_reset_rotation(dx[:, eskf.ATT])
        if self.recorder is not None:
            self.recorder.feedback(dx, rot, v_rot)
        self.cov = rotate_error(rotate_error(self.cov, eskf.BA, rot), eskf.VEL, v_rot)
        for k, x in feed_back({k: getattr(self, k) for k in NOMINAL_KEYS}, dx).items():
            setattr(self, k, x)

    def _make_states(self) -> list[strapdown.NavState]:
        gp = self._g_prev - (self.bg + self.mg)
        ap = self._a_prev - self.ba
        return [
            strapdown.NavState(
                t_s=self.t_s,
                q=tuple(self.q[i].tolist()),
                v_enu=tuple(self.v[i].tolist()),
                lat_rad=float(self.lat[i]),
                lon_rad=float(self.lon[i]),
                h_m=float(self.h[i]),
                d_enu=tuple(self.d[i].tolist()),
                gyro_prev_rps=tuple(gp[i].tolist()),
                accel_prev_mps2=tuple(ap[i].tolist()),
            )
            for i in range(self.r)
        ]


def _trapezoid_mean(x: np.ndarray) -> np.ndarray:
    """The trapezoid mean over axis 1 of an interval's samples, both ends included."""
    return 0.5 * (x[:, 0] + x[:, -1] + 2.0 * x[:, 1:-1].sum(1)) / (x.shape[1] - 1)


class StageRunner:
    """The filter's schedule over a stream of fused samples, one ``push`` a cycle; the
    service's loop and ``navigate`` (offline) both run it. The sample that fills an interval's
    buffer starts its ``Navigator.epoch_stages`` with the first stage, each later push runs one
    more (a whole interval's work in one 10 ms cycle would overrun a Pi 3B), so an interval
    completes a few cycles into the next, whose samples so far are ``gyro``/``accel``
    ``[0, :n]``; a buffer that fills with stages pending finishes them first. ``done`` gets the
    ``EpochResult`` after the last stage; ``history`` gives the interval's integration as it
    starts when the caller steps the samples itself (the service), else the navigator does."""

    def __init__(self, nav: Navigator, done: Callable[[EpochResult], None],
                 history: Callable[[], strapdown.NavHistory] | None = None) -> None:
        self.nav, self.done, self.history = nav, done, history
        self.c = nav.samples_per_epoch
        self.gyro = np.zeros((1, self.c, 3))
        self.accel = np.zeros((1, self.c, 3))
        self.n = 0
        self.stages: Generator[None, None, EpochResult] | None = None  # the pending interval's

    def push(self, gyro_b: Sequence[float], accel_b: Sequence[float],
             odometer_m: float | None = None) -> None:
        """One cycle's fused sample (body rad/s, m/s²); ``odometer_m``, the cumulative
        distance now, ends the interval the sample fills."""
        n = self.n
        self.gyro[0, n] = gyro_b
        self.accel[0, n] = accel_b
        self.n = n + 1
        if self.stages is not None:
            self.step()
        if self.n == self.c:
            self.finish()
            self.n = 0
            # The stages read the interval's samples while the buffer fills again.
            self.stages = self.nav.epoch_stages(
                self.gyro.copy(), self.accel.copy(),
                None if odometer_m is None else np.array([odometer_m]),
                None if self.history is None else self.history())
            self.step()

    def step(self) -> None:  # with stages pending
        try:
            next(self.stages)
        except StopIteration as stop:
            self.stages = None
            self.done(stop.value)

    def finish(self) -> None:
        while self.stages is not None:
            self.step()


# ---------------------------------------------------------------------------------------------
# Start-up and whole-record runs.


@dataclass(frozen=True)
class Start:
    """What the start-up alignment gives one run: its state, biases and error covariance."""

    state: strapdown.NavState
    gyro_bias: np.ndarray  # (3,) rad/s, body
    accel_bias: np.ndarray  # (3,) m/s², body
    cov: np.ndarray  # (N, N)


def align_start(
    gyro_b: np.ndarray,
    accel_b: np.ndarray,
    rate_hz: float,
    t_s: float,
    lat_deg: float,
    lon_deg: float,
    h_m: float,
    heading_deg: float,
    heading_sd_deg: float,
    params: eskf.FilterParams,
    accel_bias_sd: float,
    odo_scale_sd: float,
) -> Start:
    """Static alignment over the stand-still samples given ((K,3) each, fused, body axes).

    Pitch and roll are levelled, the heading comes from the survey, the gyro bias is the mean
    rate against the Earth rate, the accelerometer bias along the measured vertical is removed.
    The covariance says how well each is known: the averages' noise over the window, the
    survey's heading sd, and the horizontal accelerometer bias (1σ ``accel_bias_sd``, body
    axes), which levelling cannot see: it turns into a tilt error ``ε_E = −(Ĉ δb_a)_N / g``,
    ``ε_N = (Ĉ δb_a)_E / g`` (the horizontal specific-force error is then zero), so the
    covariance carries that correlation exactly. ``t_s`` is the time of the last sample.
    """
    k = len(gyro_b)
    if k < 2:
        raise NavInputError("align: needs at least two stand-still samples")
    f_mean = accel_b.mean(axis=0)
    pitch, roll = align.level(f_mean)
    lat = math.radians(lat_deg)
    q = att.quat_from_angles(math.radians(heading_deg), pitch, roll)
    bg = np.asarray(align.gyro_bias_at_rest(gyro_b.mean(axis=0), lat, q))
    ba = np.asarray(align.accel_bias_at_rest(f_mean, lat, h_m))
    state = strapdown.NavState(
        t_s=float(t_s), q=q, v_enu=(0.0, 0.0, 0.0), lat_rad=lat, lon_rad=math.radians(lon_deg),
        h_m=float(h_m), d_enu=(0.0, 0.0, 0.0),
        gyro_prev_rps=tuple((gyro_b[-1] - bg).tolist()),
        accel_prev_mps2=tuple((accel_b[-1] - ba).tolist()),
    )
    window_s = k / rate_hz
    c_bn = np.asarray(att.dcm_from_quat(q))
    g = earth.gravity(lat, h_m)
    up_b = c_bn.T @ np.array([0.0, 0.0, 1.0])
    p_ba = accel_bias_sd**2 * (np.eye(3) - np.outer(up_b, up_b)) + (
        params.accel_noise**2 / window_s
    ) * np.outer(up_b, up_b)
    m = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]) @ c_bn / g
    cov = np.zeros((eskf.N_STATES, eskf.N_STATES))
    cov[eskf.POS, eskf.POS] = np.eye(3) * 1e-6
    # Standing, v = 0: the velocity error ξ_v = δv + [v̂×]ε is δv (nav.eskf), no correlation.
    cov[eskf.VEL, eskf.VEL] = np.eye(3) * 1e-8
    cov[eskf.BA, eskf.BA] = p_ba
    cov[eskf.ATT, eskf.BA] = m @ p_ba
    cov[eskf.BA, eskf.ATT] = (m @ p_ba).T
    tilt_noise = params.accel_noise**2 / window_s / g**2
    cov[eskf.ATT, eskf.ATT] = m @ p_ba @ m.T + np.diag([tilt_noise, tilt_noise, 0.0])
    cov[8, 8] = math.radians(heading_sd_deg) ** 2
    # The gyro bias was measured against the Earth rate seen through the estimated attitude,
    # so it carries that attitude's error: δb_g = −Ĉᵀ[ω_ie×] ε (+ the average's noise), the
    # relation a ZARU expresses; without it the filter would "find" heading by gyrocompassing.
    w_ie = np.asarray(earth.earth_rate_n(lat))
    b = -c_bn.T @ eskf.skew(w_ie)
    p_att = cov[eskf.ATT, eskf.ATT].copy()
    # The average took the in-run part's value m(t0) into the constant part: δb = +m(t0),
    # δm = −m(t0), perfectly anti-correlated.
    s_m = params.gyro_bias_sigma**2 * np.eye(3)
    cov[eskf.BGM, eskf.BGM] = s_m
    cov[eskf.BG, eskf.BGM] = -s_m
    cov[eskf.BGM, eskf.BG] = -s_m
    cov[eskf.BG, eskf.BG] = (
        b @ p_att @ b.T + np.eye(3) * params.gyro_noise**2 / window_s + s_m
    )
    cov[eskf.BG, eskf.ATT] = b @ p_att
    cov[eskf.ATT, eskf.BG] = (b @ p_att).T
    cov[eskf.BG, eskf.BA] = b @ cov[eskf.ATT, eskf.BA]
    cov[eskf.BA, eskf.BG] = cov[eskf.BG, eskf.BA].T
    cov[eskf.SCALE, eskf.SCALE] = odo_scale_sd**2
    cov[eskf.SLIP, eskf.SLIP] = params.odo_slip_sigma**2
    # ξ and ζ (the odometer's and the NHC's residuals) start with the first interval
    # (``Navigator._odo_rebase``, ``_nhc_rebase``).
    return Start(state, bg, ba, cov)
