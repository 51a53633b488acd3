"""Aided navigation on simulated data: Monte Carlo over seeds, one unit and four side by side.

For each seed: the scenario's ideal unit outputs get the preset's errors, the odometer model
its errors, the survey its heading error; the fused (four-unit) and the unit-1-alone solutions
are aligned over the first ``align_s`` of the stand and navigated with the aiding asked for,
all runs and both solutions in one ``nav.aided.Navigator`` batch. Errors against the reference
and the filter's own 1σ are kept at every filter interval.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import os
from dataclasses import dataclass

import numpy as np

from firmware_py.nav import aided, eskf, fusion, smoother
from firmware_py.nav import attitude as att
from firmware_py.sim import SimError, inverse, rack, scenarios
from firmware_py.sim import errors as sim_errors
from firmware_py.sim import odometer as sim_odometer
from hal.fakes.encoder import faulted_distance

SOLUTIONS = ("original", "differential")
# The bench calibration (``calibrated``): 12 positions of 30 s (issue 15's session), its own
# random stream per seed beside the run's.
CAL_POSITION_S = 30.0
_CAL_STREAM = 15
# The simulated machine stands exactly still; the ZUPT's sd only covers what the
# linearisation leaves.
ZUPT_SD_MPS = 0.001
# The NHC's wobble in the filter when the simulated rack has none (ideal): a variance > 0.
WOBBLE_FLOOR_M = 1e-4
# The rack wobble's own random stream per seed (``sim.rack``), beside the run's: the sensor
# and odometer errors of a seed do not depend on it.
_WOBBLE_STREAM = 16


class AidedSimError(SimError, ValueError):
    """Bad input to the aided simulation."""


def filter_params(
    model: sim_errors.ErrorPreset, units: int, rate_hz: float, gate_prob: float = 1e-4
) -> eskf.FilterParams:
    """The filter's noise figures for ``units`` fused units of an error preset.

    Independent per-unit errors average: densities and σ fall by √units. Quantisation adds
    ``lsb/√(12·rate)`` of white density. The accelerometer's in-run instability enters as the
    random walk that a Gauss–Markov process of that σ and τ starts with, ``σ√(2/τ)``.
    """
    def white(s: sim_errors.SensorModel) -> float:
        q = (s.lsb or 0.0) / math.sqrt(12.0 * rate_hz)
        return math.sqrt(s.noise_density**2 + q**2) / math.sqrt(units)

    g, a = model.gyro, model.accel
    # A perfect preset still needs a filter that is not stiff: far below any MEMS part.
    return eskf.FilterParams(
        gyro_noise=max(white(g), 1e-6),  # rad/s/√Hz, 0.2 °/h/√Hz
        accel_noise=max(white(a), 1e-5),  # m/s²/√Hz, 1 µg/√Hz
        gyro_bias_sigma=g.instability_sigma / math.sqrt(units),
        gyro_bias_tau_s=g.instability_tau_s,
        accel_bias_rw=a.instability_sigma * math.sqrt(2.0 / a.instability_tau_s)
        / math.sqrt(units),
        gate_prob=gate_prob,
        level_bias_sd=turn_on_accel_sd(model, units),
    )


def turn_on_accel_sd(model: sim_errors.ErrorPreset, units: int) -> float:
    """1σ of the fused horizontal accelerometer bias that levelling absorbs (m/s²)."""
    b = np.asarray(model.accel.bias_sigma, dtype=float)
    inst = model.accel.instability_sigma
    return float(math.sqrt(np.mean(b**2) + inst**2) / math.sqrt(units))


@dataclass(frozen=True)
class AidedResult:
    """``t_s`` (E,) filter-interval times; per solution: ``err`` (R,E,11) heading, pitch, roll
    (deg), velocity E N U (m/s), displacement E N U (m), along-face and cross-track (m, the
    horizontal displacement error along and across the face's direction); ``sigma`` the
    filter's 1σ of the same; ``odometer_err`` (R,E) the scale-corrected odometer distance
    minus the true one (m); ``counts`` the measurements applied/gated per kind; ``scale`` (R,)
    the final odometer-scale estimate (the truth is the model's ``scale_error``);
    ``odometer_ok`` (R,E) whether the odometer was admitted to aiding after each interval.
    With ``smooth``: ``err_smooth``/``sigma_smooth`` the same for the RTS-smoothed solution
    (``nav.smoother``); ``mid_face`` the filter intervals at which the machine passes the
    middle of the face."""

    scenario: str
    preset: str
    aiding: frozenset[str]
    seed: int
    runs: int
    t_s: np.ndarray
    err: dict[str, np.ndarray]
    sigma: dict[str, np.ndarray]
    odometer_err: dict[str, np.ndarray]
    counts: dict[str, aided.Counts]
    scale: dict[str, np.ndarray]
    odometer_ok: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    err_smooth: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    sigma_smooth: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    mid_face: tuple[int, ...] = ()


@dataclass(frozen=True)
class _Job:
    scenario: str
    preset: str
    solution: str
    runs: int
    seed: int
    kinds: frozenset[str]
    odometer: sim_odometer.OdometerModel
    heading_sd_deg: float
    align_s: float
    fix_sd_m: float
    rate_hz: float
    static_lead_s: float
    odo_scale_sd: float | None
    layout: tuple | None
    true_layout: tuple | None
    odometer_faults: tuple = ()
    calibrated: bool = False
    smooth: bool = False
    odo_scale_rw: float | None = None
    nhc_wobble_m: float | None = None


def run(
    scenario: str,
    preset: str,
    *,
    runs: int = 1,
    seed: int = 0,
    kinds: frozenset[str] = frozenset({"zupt", "nhc", "odometer", "fixes"}),
    odometer: str | sim_odometer.OdometerModel = "default",
    heading_sd_deg: float = 0.1,
    align_s: float = 10.0,
    fix_sd_m: float = 0.05,
    rate_hz: float = 100.0,
    static_lead_s: float = 0.0,
    odo_scale_sd: float | None = None,
    solutions: tuple[str, ...] = SOLUTIONS,
    layout: tuple | None = None,
    true_layout: tuple | None = None,
    workers: int | None = None,
    odometer_faults: tuple = (),
    calibrated: bool = False,
    smooth: bool = False,
    odo_scale_rw: float | None = None,
    nhc_wobble_m: float | None = None,
) -> AidedResult:
    """Monte Carlo of the aided solution(s). Raises ``AidedSimError`` and the scenario's,
    preset's and filter's own errors for bad input.

    Each seed draws the sensor errors, the odometer's, the rack's wobble (the odometer
    model's ``wobble_sd``, ``sim.rack``: the truth each seed's data and errors are of), the
    survey's heading error and the face ends' survey errors. ``odometer_faults``: ``(kind, start_s, end_s, value)`` applied to
    every run's odometer as the bench's emulated encoder applies them
    (``hal.fakes.encoder.faulted_distance``). The solutions run in parallel processes (``workers``, default
    one per solution up to the CPU count); each batches all its runs in one navigator.
    ``calibrated``: the units were calibrated on the bench first (a simulated 12-position
    session of the same units: their true mountings and constant errors, a record of its
    own) and the calibration is applied to their samples before fusion, as the service
    applies its ``[calibration] file``.
    ``smooth``: also the backward RTS smoother's solution (``nav.smoother.smooth``).
    ``odo_scale_rw``: the filter's odometer-scale random walk (1/√s) instead of the one
    default (``eskf.ODO_SCALE_RW``). ``nhc_wobble_m``: the filter's rack wobble (the NHC
    residuals' 1σ, m) instead of the truth's (the odometer model's ``wobble_sd``).
    """
    if runs < 1:
        raise AidedSimError(f"runs must be ≥ 1, got {runs}")
    bad = [s for s in solutions if s not in SOLUTIONS]
    if bad or not solutions:
        raise AidedSimError(f"solutions: {bad or solutions!r}, expected some of {SOLUTIONS}")
    sim_errors.get_preset(preset)  # fail here, not in a worker
    odo_model = sim_odometer.get(odometer) if isinstance(odometer, str) else odometer
    jobs = [
        _Job(scenario, preset, name, runs, seed, frozenset(kinds), odo_model, heading_sd_deg,
             align_s, fix_sd_m, rate_hz, static_lead_s, odo_scale_sd, layout,
             true_layout, tuple(odometer_faults), calibrated, smooth, odo_scale_rw,
             nhc_wobble_m)
        for name in solutions
    ]
    n_workers = min(len(jobs), workers or os.cpu_count() or 1)
    if n_workers > 1:
        with concurrent.futures.ProcessPoolExecutor(n_workers) as pool:
            parts = list(pool.map(_solve, jobs))
    else:
        parts = [_solve(j) for j in jobs]
    t_ep = parts[0][0]
    return AidedResult(
        scenario, preset, frozenset(kinds), seed, runs, t_ep,
        {j.solution: p[1] for j, p in zip(jobs, parts, strict=True)},
        {j.solution: p[2] for j, p in zip(jobs, parts, strict=True)},
        {j.solution: p[3] for j, p in zip(jobs, parts, strict=True)},
        {j.solution: p[4] for j, p in zip(jobs, parts, strict=True)},
        {j.solution: p[5] for j, p in zip(jobs, parts, strict=True)},
        {j.solution: p[6] for j, p in zip(jobs, parts, strict=True)},
        {j.solution: p[7][0] for j, p in zip(jobs, parts, strict=True) if p[7]},
        {j.solution: p[7][1] for j, p in zip(jobs, parts, strict=True) if p[7]},
        parts[0][8],
    )


def _solve(job: _Job) -> tuple:
    """One solution for all runs → (t_ep, err, sigma, odometer_err, counts, scale, odo_ok,
    (smoothed err, sigma) or (), mid-face intervals)."""
    rate_hz = job.rate_hz
    model = sim_errors.get_preset(job.preset)
    odo_model = job.odometer
    truth = scenarios.build(job.scenario, rate_hz=rate_hz, static_lead_s=job.static_lead_s)
    i0 = round(job.align_s * rate_hz)
    if i0 < 2 or i0 >= truth.n - 1:
        raise AidedSimError(f"align_s {job.align_s} s does not fit the scenario")
    if np.any(np.abs(truth.v_enu[: i0 + 1]) > 0.0):
        raise AidedSimError(f"{job.scenario}: the machine moves within the first {job.align_s} s")
    rots, arms = fusion.paper_layout() if job.layout is None else job.layout
    rot = np.asarray(rots, dtype=float)
    arm = np.asarray(arms, dtype=float)
    t_rot, t_arm = (rot, arm) if job.true_layout is None else (
        np.asarray(job.true_layout[0], dtype=float), np.asarray(job.true_layout[1], dtype=float))
    ideal_g, ideal_a = inverse.unit_outputs(truth, t_rot, t_arm)
    base = inverse.body_outputs(truth) if odo_model.wobble_sd > 0.0 else None
    n_units = len(rot) if job.solution == "differential" else 1
    sel = None if job.solution == "differential" else [0]

    c = round(rate_hz / aided.AidingConfig.filter_rate_hz)
    n_ep = (truth.n - 1 - i0) // c
    stop = i0 + n_ep * c
    epoch_s = c / rate_hz
    # The drive's speed over an interval: the difference of two readings, each with its noise
    # and its count's rounding.
    odo_sd = math.sqrt(2.0 * odo_model.noise_sd**2 + odo_model.m_per_count**2 / 6.0) / epoch_s
    scale_sd = job.odo_scale_sd
    if scale_sd is None:
        scale_sd = max(abs(odo_model.scale_error), 1e-3)
    # The slip while cutting is the filter's Gauss–Markov slip state, with the model's σ and τ;
    # the scale's wear its one default random walk (``eskf.ODO_SCALE_RW``).
    p = dataclasses.replace(
        filter_params(model, n_units, rate_hz),
        odo_slip_sigma=odo_model.slip_sd, odo_slip_tau_s=odo_model.slip_tau_s,
        **({} if job.odo_scale_rw is None else {"odo_scale_rw": job.odo_scale_rw}))
    kinds = job.kinds
    cfg = aided.AidingConfig(
        kinds=kinds,
        nhc_wobble_m=max(odo_model.wobble_sd if job.nhc_wobble_m is None else job.nhc_wobble_m,
                         WOBBLE_FLOOR_M),
        zupt_sd_mps=ZUPT_SD_MPS,
        odometer_sd_mps=max(odo_sd, 1e-4),
        odometer_noise_m=max(odo_model.noise_sd, 1e-4),
        lever_arm_m=tuple(float(x) for x in odo_model.lever_arm_m),
        odometer_count_m=odo_model.m_per_count,
        face_ends=_face_ends(truth, job.fix_sd_m) if "fixes" in kinds else (),
        web_enu_m=tuple(float(x) for x in truth.web_enu_m),
    )

    wbs, fbs, odo_runs, surveyed, starts = [], [], [], [], []
    heading0 = float(truth.angles_deg()[0, 0])
    idx = np.arange(i0 + c, stop + 1, c)
    # Each run's truth where the wobble moves it: position and velocity at the interval ends,
    # the contact point's true forward distance.
    d_true = np.empty((job.runs, n_ep, 3))
    v_true = np.empty((job.runs, n_ep, 3))
    odo_true = np.empty((job.runs, n_ep))
    for k in range(job.runs):
        rng = np.random.default_rng(job.seed + k)
        tk = rack.wobbled(truth, odo_model.wobble_sd,
                          np.random.default_rng([_WOBBLE_STREAM, job.seed + k]))
        gk, ak = ideal_g, ideal_a
        if base is not None:
            dg, da = rack.unit_output_change(base, tk, t_rot)
            gk, ak = ideal_g + dg, ideal_a + da
        g, a, g_units, a_units = sim_errors.apply_detailed(gk, ak, model, rng, rate_hz)
        del gk, ak
        if job.calibrated:
            g, a = _calibrated(g, a, job.preset, (g_units, a_units), t_rot, rot, job.seed + k)
        d_true[k], v_true[k] = tk.d_enu[idx], tk.v_enu[idx]
        true_odo = sim_odometer.true_distance(tk, odo_model.lever_arm_m)
        odo_true[k] = true_odo[idx] - true_odo[i0]
        ends_true = np.array([e.enu_m for e in tk.face_ends], dtype=float).reshape(-1, 3)
        reads = sim_odometer.measure(tk, odo_model, rng)
        if job.odometer_faults:
            reads = np.asarray(faulted_distance(truth.t_s.tolist(), reads.tolist(),
                                                job.odometer_faults))
        odo_runs.append(reads)
        heading = heading0 + job.heading_sd_deg * rng.standard_normal()
        surveyed.append(ends_true + job.fix_sd_m * rng.standard_normal(ends_true.shape))
        wb, fb = fusion.fuse_array(g, a, rot.tolist(), arm.tolist(), rate_hz, units=sel)
        wbs.append(wb)
        fbs.append(fb)
        starts.append(aided.align_start(
            wb[: i0 + 1], fb[: i0 + 1], rate_hz, float(truth.t_s[i0]),
            math.degrees(truth.lat_rad[0]), math.degrees(truth.lon_rad[0]), float(truth.h_m[0]),
            heading, job.heading_sd_deg, p, turn_on_accel_sd(model, n_units), scale_sd,
        ))
    odo = np.stack(odo_runs)  # (R, N)
    wb = np.stack(wbs)
    fb = np.stack(fbs)
    del wbs, fbs
    nav = aided.Navigator(
        [s.state for s in starts], np.stack([s.cov for s in starts]), p, cfg, rate_hz,
        np.stack([s.gyro_bias for s in starts]), np.stack([s.accel_bias for s in starts]),
        odometer_m=odo[:, i0],
        face_ends_enu_m=np.stack(surveyed) if "fixes" in kinds else None,
    )
    if job.smooth:
        nav.recorder = smoother.Recorder(nav)
    runs = job.runs
    q = np.empty((runs, n_ep, 4))
    v = np.empty((runs, n_ep, 3))
    d = np.empty((runs, n_ep, 3))
    cov_d = np.empty((runs, n_ep, 2, 2))
    sig = np.empty((runs, n_ep, 9))
    ch = np.empty((runs, n_ep))
    odo_ok = np.empty((runs, n_ep), dtype=bool)
    for e in range(n_ep):
        lo = i0 + 1 + e * c
        nav.epoch(wb[:, lo:lo + c], fb[:, lo:lo + c], odo[:, lo + c - 1])
        q[:, e], v[:, e], d[:, e] = nav.q, nav.v, nav.d
        sig[:, e] = nav.sigma()[:, :9]
        cov_d[:, e] = nav.cov[:, 0:2, 0:2]
        ch[:, e] = nav.chainage_m
        odo_ok[:, e] = nav.odometer_ok
    err, sigma = _errors(truth, idx, d_true, v_true, q, v, d, sig, cov_d)
    smoothed: tuple = ()
    if job.smooth:
        sm = smoother.smooth(nav.recorder)
        nav.recorder = None
        smoothed = _errors(truth, idx, d_true, v_true, sm.state["q"], sm.state["v"],
                           sm.state["d"], sm.sigma[..., :9], sm.cov_pos[..., 0:2, 0:2])
    odo_err = ch - odo_true
    return (truth.t_s[idx], err, sigma, odo_err, nav.counts, nav.scale.copy(), odo_ok,
            smoothed, _mid_face(truth, idx))


def _calibrated(
    g: np.ndarray, a: np.ndarray, preset: str, units: tuple, true_rot: np.ndarray,
    rot: np.ndarray, seed: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The units' samples (U, N, 3) corrected by a bench calibration of the same units."""
    from firmware_py.calib import apply, calfile, calibrate, guide, staticsim

    ups = np.array([f[1] for f in guide.FACES])
    sess = staticsim.multiposition(preset, ups, CAL_POSITION_S, rot, true_rot,
                                   seed=[_CAL_STREAM, seed], constants=units)
    cal = calibrate.calibrate(sess.positions, rot, sess.lat_deg)
    names = [f"unit{k + 1}" for k in range(len(rot))]
    doc = calfile.document(cal, names, [preset] * len(rot), [None] * len(rot), "simulated")
    corr = calfile.parse(doc, "simulated bench calibration").units
    out_g, out_a = np.empty_like(g), np.empty_like(a)
    for k, c in enumerate(corr):
        gk, ak = apply.correct(g[k].T, a[k].T, c)
        out_g[k] = np.stack(gk, axis=-1)
        out_a[k] = np.stack(ak, axis=-1)
    return out_g, out_a


def _mid_face(truth: scenarios.Trajectory, idx: np.ndarray) -> tuple[int, ...]:
    """The filter intervals (indices into ``idx``) at which the machine passes the middle of
    the face (half-way between its first two ends, along the face), moving."""
    if len(truth.face_ends) < 2:
        return ()
    u = _face_direction(truth)
    a, b = (np.asarray(truth.face_ends[i].enu_m, dtype=float) for i in (0, 1))
    mid = 0.5 * (a[:2] + b[:2]) @ u[:2]
    s = truth.d_enu[idx][:, :2] @ u[:2] - mid
    return tuple(int(i) + 1 for i in np.flatnonzero(np.sign(s[:-1]) != np.sign(s[1:])))


def _face_ends(truth: scenarios.Trajectory, sd_m: float) -> tuple[aided.FaceEnd, ...]:
    return tuple(dataclasses.replace(e, sd_m=sd_m) for e in truth.face_ends)


def _face_direction(truth: scenarios.Trajectory) -> np.ndarray:
    """Unit horizontal vector along the face: from the first face end to the second, else
    the machine's forward axis at the start."""
    if len(truth.face_ends) >= 2:
        u = np.subtract(truth.face_ends[1].enu_m, truth.face_ends[0].enu_m)
        u[2] = 0.0
    else:
        h = truth.angles_rad[0, 0]
        u = np.array([-math.sin(h), math.cos(h), 0.0])
    return u / np.linalg.norm(u)


def _errors(
    truth: scenarios.Trajectory, idx: np.ndarray, d_true: np.ndarray, v_true: np.ndarray,
    q: np.ndarray, v: np.ndarray, d: np.ndarray, sig: np.ndarray, cov_d: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Errors and σ at the intervals ``idx``; ``d_true``, ``v_true`` (R,E,3) each run's true
    position and velocity there (the wobble moves them), the attitude is ``truth``'s."""
    ang = att.angles_from_quat_array(q.reshape(-1, 4)).reshape(q.shape[:-1] + (3,))
    ref = truth.angles_rad[idx]
    dang = np.degrees(att.angle_diff_rad(ang, ref[None]))
    dd = d - d_true
    u = _face_direction(truth)
    w = np.array([u[1], -u[0]])  # across the face, to the right
    along = dd[..., 0] * u[0] + dd[..., 1] * u[1]
    across = dd[..., 0] * w[0] + dd[..., 1] * w[1]
    err = np.concatenate(
        (dang, v - v_true, dd, along[..., None], across[..., None]), -1
    )
    # Heading σ is ε_U; pitch and roll σ from ε_E, ε_N rotated by the heading (small angles).
    s_att = np.degrees(sig[..., 6:9])
    hd = ref[None, :, 0]
    sp = np.hypot(np.cos(hd) * s_att[..., 0], np.sin(hd) * s_att[..., 1])
    sr = np.hypot(np.sin(hd) * s_att[..., 0], np.cos(hd) * s_att[..., 1])
    uu = u[:2]
    s_along = np.sqrt(np.einsum("i,reij,j->re", uu, cov_d, uu))
    s_across = np.sqrt(np.einsum("i,reij,j->re", w, cov_d, w))
    sigma = np.concatenate(
        (s_att[..., 2:3], sp[..., None], sr[..., None], sig[..., 3:6], sig[..., 0:3],
         s_along[..., None], s_across[..., None]), -1
    )
    return err, sigma


_COLUMNS = (("heading_deg", 0), ("pitch_deg", 1), ("roll_deg", 2), ("disp_e", 6),
            ("disp_n", 7), ("disp_u", 8), ("along_face", 9), ("cross_track", 10))


def summary(res: AidedResult) -> dict[str, object]:
    """The ``simulate --aiding --json`` object: per solution, the final errors of every seed,
    the filter's own 1σ beside them, their RMS over seeds and the normalised errors' RMS."""
    out: dict[str, object] = {
        "scenario": res.scenario, "errors": res.preset, "aiding": sorted(res.aiding),
        "runs": res.runs, "seed": res.seed, "duration_s": float(res.t_s[-1]),
    }
    sols: dict[str, object] = {}
    for name, err in res.err.items():
        e, s = err[:, -1], res.sigma[name][:, -1]
        sol: dict[str, object] = {}
        for key, i in _COLUMNS:
            sol[key] = {
                "final": e[:, i].tolist(),
                "sigma": s[:, i].tolist(),
                "rms": float(np.sqrt(np.mean(e[:, i] ** 2))),
                "sigma_rms": float(np.sqrt(np.mean(s[:, i] ** 2))),
                "normalised_rms": float(np.sqrt(np.mean((e[:, i] / s[:, i]) ** 2))),
            }
        horiz = np.hypot(err[..., 6], err[..., 7])  # (R, E)
        sol["horizontal"] = {
            "final_rms": float(np.sqrt(np.mean(horiz[:, -1] ** 2))),
            "max_rms_along_pass": float(np.sqrt(np.mean(horiz**2, axis=0)).max()),
        }
        horiz_mid = np.sqrt(np.mean(err[..., 9] ** 2 + err[..., 10] ** 2, axis=0))
        sol["horizontal"]["at_max"] = {
            "t_s": float(res.t_s[int(np.argmax(horiz_mid))]),
        }
        ch = res.odometer_err[name][:, -1]
        sol["odometer_distance"] = {"final": ch.tolist(), "rms": float(np.sqrt(np.mean(ch**2)))}
        sol["odometer_scale"] = res.scale[name].tolist()
        sol["applied"] = {k: v.tolist() for k, v in res.counts[name].applied.items()}
        sol["gated"] = {k: v.tolist() for k, v in res.counts[name].gated.items()}
        if name in res.err_smooth:
            sol["smoothed"] = _smooth_summary(res, name)
        sols[name] = sol
    out["solutions"] = sols
    return out


def _smooth_summary(res: AidedResult, name: str) -> dict[str, object]:
    """The smoothed solution against the live one over the whole pass: per quantity the RMS
    over runs and intervals of each's error, the largest RMS over runs along the pass, the
    smoothed σ's RMS and the normalised error's RMS, and both at the middle of the face."""
    live, err, sd = res.err[name], res.err_smooth[name], res.sigma_smooth[name]
    out: dict[str, object] = {}
    mid = list(res.mid_face)
    for key, i in _COLUMNS:
        out[key] = {
            "rms_along_pass": float(np.sqrt(np.mean(err[..., i] ** 2))),
            "max_rms_along_pass": float(np.sqrt(np.mean(err[..., i] ** 2, axis=0)).max()),
            "live_rms_along_pass": float(np.sqrt(np.mean(live[..., i] ** 2))),
            "sigma_rms": float(np.sqrt(np.mean(sd[..., i] ** 2))),
            "normalised_rms": float(np.sqrt(np.mean((err[..., i] / sd[..., i]) ** 2))),
            "mid_face": [
                {"t_s": float(res.t_s[k]),
                 "live_rms": float(np.sqrt(np.mean(live[:, k, i] ** 2))),
                 "rms": float(np.sqrt(np.mean(err[:, k, i] ** 2)))}
                for k in mid
            ],
        }
    return out


def format_smoothed(obj: dict) -> str:
    """The smoothed block of ``summary`` (``simulate --smooth``), one table per solution."""
    lines = []
    for n in [n for n in SOLUTIONS if n in obj["solutions"]]:
        sm = obj["solutions"][n].get("smoothed")
        if not sm:
            continue
        lines.append(
            f"{n}, smoothed (RTS) against live, whole pass: RMS over runs and intervals "
            "(live, smoothed) | smoothed: largest RMS along the pass, 1σ RMS, RMS of error/σ | "
            "at mid-face (t s): live → smoothed RMS")
        for key, _ in _COLUMNS:
            c = sm[key]
            mid = "  ".join(f"{m['t_s']:.0f}: {m['live_rms']:.3f} → {m['rms']:.3f}"
                            for m in c["mid_face"])
            lines.append(
                f"{key:15}{c['live_rms_along_pass']:>9.3f}{c['rms_along_pass']:>9.3f} |"
                f"{c['max_rms_along_pass']:>9.3f}{c['sigma_rms']:>9.3f}"
                f"{c['normalised_rms']:>7.2f} | {mid}".rstrip()
            )
    return "\n".join(lines)


def format_summary(obj: dict) -> str:
    """A table of ``summary``: RMS over seeds of the final error, of the reported σ, and of
    their ratio, one unit alone beside four fused."""
    sols = obj["solutions"]
    names = [n for n in SOLUTIONS if n in sols]
    aid = ",".join(obj["aiding"]) or "none"
    lines = [
        (f"{obj['scenario']} / {obj['errors']} / aiding {aid}: {obj['runs']} run(s) from "
         f"seed {obj['seed']}, {obj['duration_s']:.0f} s"),
        "final error, RMS over runs | the filter's 1σ, RMS | RMS of error/σ",
        f"{'':15}" + "".join(f"{n:>30}" for n in names),
    ]
    for key, _ in _COLUMNS:
        row = f"{key:15}"
        for n in names:
            c = sols[n][key]
            row += f"{c['rms']:>11.3f} {c['sigma_rms']:>9.3f} {c['normalised_rms']:>8.2f}"
        lines.append(row)
    row = f"{'horizontal':15}"
    for n in names:
        h = sols[n]["horizontal"]
        row += f"{h['final_rms']:>11.3f} {'max':>9} {h['max_rms_along_pass']:>8.2f}"
    lines.append(row)
    row = f"{'odometer m':15}"
    for n in names:
        row += f"{sols[n]['odometer_distance']['rms']:>11.3f}{'':19}"
    lines.append(row.rstrip())
    lines.append("angles in degrees, displacements in metres; max: largest RMS along the pass")
    smoothed = format_smoothed(obj)
    if smoothed:
        lines.append(smoothed)
    return "\n".join(lines)
