"""``shearer-ins navigate``: the aided solution of a recording, offline.

Reads a recording in the export format (``firmware_py.recording``; docs/SIMULATION.md §5),
fuses the units sample by sample as the service does (``nav.fusion.UnitResiduals.fuse``: the
units the service fused, from the missing samples and ``exclusions.csv``; each unit's residual
estimated over the alignment and re-estimated at every stand the filter decides, on the
service's schedule of one filter stage per cycle), aligns over the first ``--align-s`` seconds
(the machine must stand), runs the aided filter (``nav.aided``) and writes ``trajectory.csv``: ``t_s, heading_deg, pitch_deg,
roll_deg, v_e, v_n, v_u, d_e, d_n, d_u`` then the filter's 1σ ``sd_d_e, sd_d_n, sd_d_u,
sd_v_e, sd_v_n, sd_v_u, sd_heading_deg``, and ``chainage_m`` (the odometer's, scale-corrected),
one row per filter interval. It starts up as the service does (levelling over the first
``--align-s`` seconds' samples, the filter from the next), and options not given come from the
recording's ``meta.json`` ``navigate`` key (the service's own settings, written by
``telemetry-log export``) or else ``DEFAULTS``.
With ``--smooth`` the forward pass is followed by the backward RTS smoother (``nav.smoother``)
and the rows carry the smoothed solution and its smoothed 1σ.
With ``--every-sample`` it writes one row per sample instead, as the service streams its
poses: the samples inside an interval carry the strapdown from the previous interval's
corrected state (and that interval's σ and chainage), the interval's last the corrected state.

Exit codes: 0 ok; 1 runtime error (unreadable files, output not writable); 2 usage error (bad
option, a recording that breaks the format, aiding that the recording cannot support).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import sys
from collections.abc import Callable

import numpy as np

from firmware_py import recording
from firmware_py.cli import make_output_dir
from firmware_py.nav import aided, eskf, fusion, smoother
from firmware_py.nav import attitude as att
from firmware_py.nav.errors import NavError
from firmware_py.sim import aided as sim_aided
from firmware_py.sim import errors as sim_errors

HELP = "navigate a recording offline with the aided filter → trajectory.csv"
PROG = "shearer-ins navigate"

TRAJECTORY_COLUMNS = (
    "t_s", "heading_deg", "pitch_deg", "roll_deg", "v_e", "v_n", "v_u", "d_e", "d_n", "d_u",
    "sd_d_e", "sd_d_n", "sd_d_u", "sd_v_e", "sd_v_n", "sd_v_u", "sd_heading_deg", "chainage_m",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", metavar="DIR", help="a recording (meta.json, unitK.csv, …)")
    parser.add_argument("--out", required=True, metavar="OUT",
                        help="output directory (trajectory.csv is written there)")
    # Defaults: a recording exported from a session (`telemetry-log export`) names the
    # service's own settings in meta.json's "navigate"; else the values in DEFAULTS.
    parser.add_argument("--aiding", default=None, metavar="LIST",
                        help="zupt,nhc,odometer,fixes (any of them) or none "
                        "(default: the exported session's, else all four)")
    parser.add_argument("--errors", default=None, metavar="PRESET",
                        help="the units' error figures the filter assumes "
                        f"({', '.join(sim_errors.PRESETS)}; default: the session's, else "
                        "adis16448)")
    parser.add_argument("--align-s", type=float, default=None, metavar="S",
                        help="stand-still at the start used for levelling (default: the "
                        "session's alignment, else 10 s)")
    parser.add_argument("--nhc-wobble", type=float, default=None, metavar="M",
                        help="1σ of the rack contact point's lateral and vertical deviation "
                        "from the rack's line, the NHC residuals' noise (default: the "
                        f"session's, else {aided.AidingConfig.nhc_wobble_m:g})")
    parser.add_argument("--odometer-sd", type=float, default=None, metavar="M/S",
                        help="sd of the odometer's speed over one filter interval (its health "
                        "tests)")
    parser.add_argument("--odometer-noise", type=float, default=None, metavar="M",
                        help="sd of the odometer reading's position error, the distance "
                        "update's (default: the session's, else 0.002)")
    parser.add_argument("--slip-sd", type=float, default=None, metavar="FRACTION",
                        help="1σ of the odometer's slip while cutting, a Gauss–Markov state "
                        "(default: the session's, else 0.005)")
    parser.add_argument("--slip-tau", type=float, default=None, metavar="S",
                        help="the slip's correlation time (default: the session's, else 60)")
    parser.add_argument("--scale-sd", type=float, default=None, metavar="FRACTION",
                        help="1σ of the odometer's scale factor before the run (default: the "
                        "session's, else 0.01)")
    parser.add_argument("--smooth", action="store_true",
                        help="after the forward filter, a backward RTS smoother over the whole "
                        "recording: the rows carry the smoothed solution and its smoothed 1σ")
    parser.add_argument("--every-sample", action="store_true",
                        help="one row per sample, as the service streams poses (default: one "
                        "per filter interval); not with --smooth")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


DEFAULTS = {"aiding": "zupt,nhc,odometer,fixes", "errors": "adis16448", "align_s": 10.0,
            "nhc_wobble": aided.AidingConfig.nhc_wobble_m, "odometer_sd": 0.01, "scale_sd": 0.01,
            "odometer_noise": aided.AidingConfig.odometer_noise_m,
            "slip_sd": eskf.ODO_SLIP_SIGMA, "slip_tau": eskf.ODO_SLIP_TAU_S}


def _settle(args: argparse.Namespace, meta: dict) -> None:
    """Fill the options not given: from an exported session's ``navigate`` settings (the
    service's), else DEFAULTS."""
    session = meta.get("navigate") if isinstance(meta.get("navigate"), dict) else {}
    if "nhc_sd" in session and args.nhc_wobble is None:
        # A session of the velocity NHC: its sd has no meaning for the position residual.
        raise ValueError("meta.json navigate.nhc_sd: the NHC is a position residual now; "
                         "give --nhc-wobble M (the rack's wobble, docs/SIMULATION.md)")
    for key, default in DEFAULTS.items():
        if getattr(args, key) is None:
            v = session.get(key, default)
            if key == "aiding" and isinstance(v, list):
                v = ",".join(v) or "none"
            setattr(args, key, v)


def _usage(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    try:
        rec = recording.read(args.directory)
    except recording.RecordingError as exc:
        return _usage(str(exc))
    try:
        _settle(args, rec.extra)
    except ValueError as exc:
        return _usage(str(exc))
    try:
        kinds = aided.parse_kinds(args.aiding)
    except NavError as exc:
        return _usage(f"--aiding: {exc}")
    if args.errors not in sim_errors.PRESETS:
        return _usage(f"--errors: unknown preset {args.errors!r} "
                      f"(choose from: {', '.join(sim_errors.PRESETS)})")
    for opt, v in (("--align-s", args.align_s), ("--nhc-wobble", args.nhc_wobble),
                   ("--odometer-sd", args.odometer_sd), ("--scale-sd", args.scale_sd),
                   ("--odometer-noise", args.odometer_noise), ("--slip-tau", args.slip_tau)):
        if not (math.isfinite(v) and v > 0):
            return _usage(f"{opt} must be > 0, got {v}")
    if not (math.isfinite(args.slip_sd) and args.slip_sd >= 0):
        return _usage(f"--slip-sd must be ≥ 0, got {args.slip_sd}")
    if args.every_sample and args.smooth:
        return _usage("--every-sample applies to the forward solution only, not with --smooth")
    say = (lambda msg: None) if args.quiet else (lambda msg: print(f"{PROG}: {msg}",
                                                                     file=sys.stderr))
    out = make_output_dir(PROG, "--out", args.out)
    if out is None:
        return 1
    try:
        traj = navigate(rec, kinds, args.errors, args.align_s, args.nhc_wobble, args.odometer_sd,
                        args.scale_sd, smooth=args.smooth, every_sample=args.every_sample,
                        odometer_noise=args.odometer_noise, slip_sd=args.slip_sd,
                        slip_tau=args.slip_tau,
                        say=say)
    except (NavError, ValueError) as exc:
        return _usage(str(exc))
    path = out / "trajectory.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRAJECTORY_COLUMNS)
        for row in traj:
            w.writerow([f"{x:.10g}" for x in row])
    say(f"{len(traj)} rows{' (smoothed)' if args.smooth else ''} → {path}")
    return 0


def navigate(
    rec: recording.Recording,
    kinds: frozenset[str],
    preset: str,
    align_s: float,
    nhc_wobble: float,
    odometer_sd: float,
    scale_sd: float,
    *,
    smooth: bool = False,
    every_sample: bool = False,
    say: Callable[[str], None] = lambda msg: None,
    odometer_noise: float = aided.AidingConfig.odometer_noise_m,
    slip_sd: float = eskf.ODO_SLIP_SIGMA,
    slip_tau: float = eskf.ODO_SLIP_TAU_S,
) -> np.ndarray:
    """The aided solution of a recording → (E, 18) rows of ``TRAJECTORY_COLUMNS``, one per
    filter interval; ``smooth``: the smoothed solution and 1σ (``nav.smoother``). ``say``
    gets a progress line now and then."""
    rate = rec.rate_hz
    n = len(rec.t_s)
    # The service's start-up: levelling over the first i0 samples, the filter from the next.
    i0 = round(align_s * rate)
    if i0 < 2 or i0 >= n - 1:
        raise ValueError(f"--align-s {align_s} s does not fit a recording of {n / rate:.1f} s")
    odo = None
    if rec.odometer_m is not None:
        # The reading last made at or before each sample instant (the drive's counter).
        idx = np.searchsorted(rec.odometer_t_s, rec.t_s, side="right") - 1
        odo = np.where(idx >= 0, rec.odometer_m[np.maximum(idx, 0)], rec.odometer_m[0])
        if np.any(odo[:i0] != odo[0]):
            raise ValueError(f"the odometer counts within the first {align_s} s: the machine "
                             "must stand for the alignment (shorten --align-s)")
    elif kinds & {"zupt", "odometer", "fixes"}:
        raise ValueError("--aiding: zupt, odometer and fixes need odometer.csv in the recording")
    # The filter's noise figures are for the units that started (the service's count): those
    # with a sample in the alignment.
    units = (rec.n_units if rec.present is None
             else max(1, int(rec.present[:, :i0].any(axis=1).sum())))
    # The service's fusion, cycle by cycle: the units it fused (present, not excluded), each
    # unit's held residual removed, re-estimated at the alignment and at every stand.
    cycles = _Cycles(rec)
    wb = np.empty((i0, 3))
    fb = np.empty((i0, 3))
    for i in range(i0):
        wb[i], fb[i] = cycles.fuse(True)
    cycles.end_alignment(say)
    model = sim_errors.get_preset(preset)
    params = dataclasses.replace(sim_aided.filter_params(model, units, rate),
                                 odo_slip_sigma=slip_sd, odo_slip_tau_s=slip_tau)
    start = aided.align_start(
        wb[:i0], fb[:i0], rate, float(rec.t_s[i0 - 1]), rec.lat_deg, rec.lon_deg,
        rec.h_m, rec.heading_deg, rec.heading_sd_deg, params,
        sim_aided.turn_on_accel_sd(model, units), scale_sd,
    )
    count_m = aided.AidingConfig.odometer_count_m
    if rec.odometer_m is not None:
        # The recording's resolution: its smallest step between distinct readings.
        steps = np.diff(np.unique(rec.odometer_m))
        if steps.size:
            count_m = float(steps.min())
    cfg = aided.AidingConfig(
        kinds=kinds, nhc_wobble_m=nhc_wobble, odometer_sd_mps=odometer_sd,
        odometer_noise_m=odometer_noise, lever_arm_m=tuple(float(x) for x in rec.odometer_lever_arm_m),
        odometer_count_m=count_m,
        face_ends=rec.face_ends if "fixes" in kinds else (),
        web_enu_m=tuple(float(x) for x in rec.web_enu_m),
    )
    nav = aided.Navigator([start.state], start.cov[None], params, cfg, rate,
                          start.gyro_bias[None], start.accel_bias[None],
                          odometer_m=None if odo is None else odo[i0 - 1:i0])
    if smooth:
        nav.recorder = smoother.Recorder(nav)
    c = nav.samples_per_epoch
    n_ep = (n - i0) // c
    per = c if every_sample else 1  # rows per interval
    rows = np.empty((n_ep * per, len(TRAJECTORY_COLUMNS)))
    tenths = {max(1, round(n_ep * j / 10)): 10 * j for j in range(1, 11)}
    sd_prev, chain_prev = nav.sigma()[0], nav.chainage_m[0]  # what an interval's samples carry
    done = 0  # intervals completed
    # Stands only with the odometer's stand-still decision, as the service.
    stands = bool(kinds) and odo is not None

    def completed(res: aided.EpochResult) -> None:
        """An interval's filter work done: the residuals' interval closes (the service's
        ``_residuals_interval``), its rows are written."""
        nonlocal sd_prev, chain_prev, done
        if stands:
            cycles.end_interval(bool(res.standing[0]))
        e = done
        done += 1
        s, chain = sd_prev, chain_prev
        if every_sample:
            h = nav.history
            ang = np.degrees(att.angles_from_quat_array(h.q[0, 1:c]))
            block = rows[e * c:e * c + c - 1]
            block[:, 0] = h.t_s[1:c]
            block[:, 1:4] = ang
            block[:, 4:7] = h.v_enu[0, 1:c]
            block[:, 7:10] = h.d_enu[0, 1:c]
            block[:, 10:17] = (*s[0:3], *s[3:6], math.degrees(s[8]))
            block[:, 17] = chain
        ang = np.degrees(att.angles_from_quat_array(nav.q))[0]
        s, chain = sd_prev, chain_prev = nav.sigma()[0], nav.chainage_m[0]
        rows[e * per + per - 1] = (nav.t_s, *ang, *nav.v[0], *nav.d[0], *s[0:3], *s[3:6],
                                   math.degrees(s[8]), chain)
        if e + 1 in tenths:
            say(f"forward filter: {tenths[e + 1]:3d} % ({nav.t_s:.0f} s)")

    # The service's schedule (``aided.StageRunner``, one filter stage per cycle): an interval
    # completes a few cycles into the next, whose samples up to then join its stand (or not).
    runner = aided.StageRunner(nav, completed)
    for i in range(i0, i0 + n_ep * c):
        runner.push(*cycles.fuse(stands), None if odo is None else odo[i])
    runner.finish()
    if smooth and n_ep:
        sm = smoother.smooth(nav.recorder,
                             lambda k, total: say(f"smoother: {round(100 * k / total):3d} %"))
        st = sm.state
        ang = np.degrees(att.angles_from_quat_array(st["q"][0]))
        sg = sm.sigma[0]
        rows[:, 1:4] = ang
        rows[:, 4:7] = st["v"][0]
        rows[:, 7:10] = st["d"][0]
        rows[:, 10:13] = sg[:, 0:3]
        rows[:, 13:16] = sg[:, 3:6]
        rows[:, 16] = np.degrees(sg[:, 8])
    return rows


class _Cycles:
    """The recording's rows fused one by one as the service fuses its cycles
    (``nav.fusion.UnitResiduals.fuse``): the units the service fused (``fused_mask``)."""

    BLOCK = 4096  # rows turned into Python floats at a time

    def __init__(self, rec: recording.Recording) -> None:
        self.rec = rec
        self.mask = rec.fused_mask()
        fus = fusion.Fusion(rec.rotations.tolist(), rec.lever_arms_m.tolist(),
                            rate_hz=rec.rate_hz)
        self.residuals = fusion.UnitResiduals.at_rate(fus, rec.rate_hz)
        self.i = 0
        self._lo = 0
        self._g: list = []
        self._a: list = []
        self._m: list = []

    def fuse(self, stand: bool) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The next row fused: (body rate, specific force); ``stand``: into the residuals'
        current interval."""
        i = self.i
        j = i - self._lo
        if j >= len(self._m):
            self._lo, j = i, 0
            sl = slice(i, i + self.BLOCK)
            self._g = self.rec.gyro_rps[:, sl].transpose(1, 0, 2).tolist()
            self._a = self.rec.accel_mps2[:, sl].transpose(1, 0, 2).tolist()
            self._m = self.mask[:, sl].T.tolist()
        m = self._m[j]
        if not any(m):
            raise NavError(f"unit1.csv line {i + 2}: t_s {float(self.rec.t_s[i])!r}: no unit "
                           "present and admitted; the service held its solution there, which "
                           "navigate does not reproduce")
        g = [tuple(x) if ok else None for x, ok in zip(self._g[j], m)]
        a = [tuple(x) if ok else None for x, ok in zip(self._a[j], m)]
        self.i = i + 1
        return self.residuals.fuse(g, a, stand=stand)

    def end_alignment(self, say: Callable[[str], None]) -> None:
        """The alignment is the first stand (``Service._end_alignment_stand``)."""
        if not self.residuals.end_alignment():
            say("alignment: too few cycles with every unit for the per-unit residuals")

    def end_interval(self, standing: bool) -> None:
        self.residuals.end_interval(standing)

