"""``telemetry-log export SESSION --out DIR``: a recorded session's raw array frames as a
recording in the export format that ``shearer-ins navigate`` reads (docs/SIMULATION.md §5;
docs/HOST.md §6).

The parts' ``capture.bin`` files are decoded in order (the bytes as received, so configuration
events and raw frames keep their order across service restarts). A service run starts at its
``start`` event; its configuration document (``config`` events, ``protocol.join_session_config``)
gives the scale factors, the calibration and everything ``meta.json`` needs. The samples are
rebuilt with the drivers' own product ``count * scale`` (int64 × float64 in numpy: the same
IEEE operation) and corrected with the calibration in the same order of operations as the
service (``firmware_py/calib/apply.py``'s ``correct_sample``), so they are the samples the
service fused, bit for bit (tests/host/test_export.py checks both against the service).

Nothing is papered over: a frame lost on the link (a raw sequence gap), cycles the service did
not read (an overrun: a time step longer than the raw period), a unit missing from a cycle
and a second service run in the session are reported on stderr and in ``gaps.csv``; the rows
that exist are written with their true times, and ``navigate`` refuses a recording with a gap,
naming its time. A unit missing from a cycle is no gap (the service fused the others): its
row is written with the sample marked missing (the time and empty fields), and the monitor's
exclusions and readmissions of units (``unit-fault`` / ``unit-recovered`` events) go to
``exclusions.csv`` with the samples the loop's pose frames say it left out though present
(``rejected``), so that ``navigate`` fuses at each sample the units the service fused.

The files are written by ``protocol.recording``, the one writer of the format (host imports
protocol and nothing else of ours).
"""

from __future__ import annotations

import math
import os
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from host.session import SessionError, list_parts
from protocol import (
    Decoder,
    Event,
    Pose,
    RawArray,
    SessionConfigError,
    join_session_config,
    session_chunk_index,
    units_healthy,
)
from protocol.recording import (
    FORMAT,
    ODOMETER_COLUMNS,
    UNIT_COLUMNS,
    dumps_meta,
    write_csv,
    write_exclusions,
)

GAPS_HEADER = "kind,unit,t_start_s,t_end_s,frames"
# The monitor's events that take a unit out of the fusion and put it back (firmware_py's
# integrity monitor; PROTOCOL.md's event kinds).
EXCLUSION_KINDS = {"unit-fault": "excluded", "unit-recovered": "readmitted"}
READ_BYTES = 1 << 20
_SEQ_MOD = 1 << 32


class ExportError(SessionError):
    """The session cannot be exported (one line; exit 1)."""


class ExportUsageError(ValueError):
    """An option the session cannot honour (one line; exit 2)."""


@dataclass
class Run:
    """One service run of the session: its configuration chunks and raw array frames."""

    number: int
    started: bool  # began with a start event (else: the logger joined mid-run)
    chunks: list[tuple[str | None, str]] = field(default_factory=list)
    seq: array = field(default_factory=lambda: array("q"))
    t_ms: array = field(default_factory=lambda: array("q"))
    present: array = field(default_factory=lambda: array("q"))
    odometer: array = field(default_factory=lambda: array("q"))
    counts: array = field(default_factory=lambda: array("q"))
    n_units: int = 0
    # (t_ms, unit 0-based, "excluded" | "readmitted"), in the order received
    exclusions: list[tuple[int, int, str]] = field(default_factory=list)
    # The loop's pose frames: their time and the units they were fused from (flags)
    pose_t_ms: array = field(default_factory=lambda: array("q"))
    pose_units: array = field(default_factory=lambda: array("q"))

    @property
    def frames(self) -> int:
        return len(self.seq)

    def add(self, m: RawArray) -> None:
        if self.n_units and m.n_units != self.n_units:
            raise ExportError(f"run {self.number}: raw array frame {m.seq} has {m.n_units} units, "
                              f"the run's earlier frames {self.n_units}")
        self.n_units = m.n_units
        self.seq.append(m.seq)
        self.t_ms.append(m.t_ms)
        self.present.append(m.present)
        self.odometer.append(m.odometer_count)
        self.counts.extend(m.counts)


def read_runs(session_dir: Path) -> list[Run]:
    """The session's service runs, from its parts' capture.bin in order. Raises ExportError."""
    parts = list_parts(session_dir)
    if not parts:
        raise ExportError(f"{session_dir} is not a session folder (no parts, no pose.csv)")
    dec = Decoder()
    runs: list[Run] = []
    cur: Run | None = None
    for p in parts:
        cap = p.path / "capture.bin"
        if not cap.exists():
            continue
        try:
            with open(cap, "rb") as f:
                while data := f.read(READ_BYTES):
                    for m in dec.feed(data):
                        if isinstance(m, Event):
                            if m.kind == "start":
                                cur = Run(len(runs) + 1, True)
                                runs.append(cur)
                            elif m.kind == "config" and session_chunk_index(m.code) is not None:
                                if cur is None:
                                    cur = Run(len(runs) + 1, False)
                                    runs.append(cur)
                                cur.chunks.append((m.code, m.text))
                            elif (m.kind in EXCLUSION_KINDS and m.unit is not None
                                  and cur is not None):
                                cur.exclusions.append((m.t_ms, m.unit, EXCLUSION_KINDS[m.kind]))
                        elif isinstance(m, Pose):
                            if cur is not None:
                                cur.pose_t_ms.append(m.t_ms)
                                cur.pose_units.append(units_healthy(m.flags))
                        elif isinstance(m, RawArray):
                            if cur is None or (cur.frames and (m.seq - cur.seq[-1]) % _SEQ_MOD
                                               >= _SEQ_MOD // 2):
                                # A restart whose start event was lost, or a logger that
                                # joined mid-run: frames without a configuration.
                                cur = Run(len(runs) + 1, False)
                                runs.append(cur)
                            cur.add(m)
        except OSError as exc:
            raise ExportError(f"cannot read {cap}: {exc.strerror or exc}") from None
    return runs


@dataclass(frozen=True)
class Gap:
    kind: str  # lost (link), skipped (the service read no sample), unit (one unit's sample missing), restart
    unit: int | None  # 1-based, for "unit"
    t_start_s: float  # last time before the gap (restart: the run's first frame)
    t_end_s: float  # first time after it
    frames: int  # raw frames (rows) missing


def find_gaps(run: Run, period_ms: float) -> tuple[list[Gap], np.ndarray]:
    """The run's gaps and the (units, frames) mask of the samples present."""
    seq = np.frombuffer(run.seq, dtype=np.int64)
    t = np.frombuffer(run.t_ms, dtype=np.int64) / 1000.0
    present = np.frombuffer(run.present, dtype=np.int64)
    gaps: list[Gap] = []
    dseq = np.diff(seq) % _SEQ_MOD
    dt_ms = np.mod(np.diff(np.frombuffer(run.t_ms, dtype=np.int64)), _SEQ_MOD)
    for i in np.flatnonzero((dseq != 1) | (dt_ms > 1.5 * period_ms)):
        lost = int(dseq[i]) - 1
        if lost > 0:
            gaps.append(Gap("lost", None, float(t[i]), float(t[i + 1]), lost))
        else:
            skipped = max(1, round(dt_ms[i] / period_ms) - 1)
            gaps.append(Gap("skipped", None, float(t[i]), float(t[i + 1]), skipped))
    for k in range(run.n_units):
        miss = (present >> k & 1) == 0
        if not miss.any():
            continue
        edges = np.flatnonzero(np.diff(np.concatenate([[0], miss.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            gaps.append(Gap("unit", k + 1, float(t[a - 1]) if a else math.nan,
                            float(t[b]) if b < len(t) else math.nan, int(b - a)))
    gaps.sort(key=lambda g: (g.t_start_s if math.isfinite(g.t_start_s) else -math.inf, g.kind))
    return gaps, np.stack([(present >> k & 1) != 0 for k in range(run.n_units)])


def exclusion_rows(run: Run, present: np.ndarray) -> list[tuple[int, int, str]]:
    """exclusions.csv's rows, (t_ms, unit 0-based, event), in time order: the monitor's
    exclusions and readmissions, and each sample the service did not fuse though present and
    its unit admitted (``rejected``: it failed the monitor's own checks before the exclusion,
    or the monitor excluded it for that cycle alone). Those come from the loop's pose frames,
    whose flags name the units fused in the cycle (four at most); a frame without its pose frame
    (the alignment's, or one lost on the link) is taken as the events say."""
    rows = sorted(run.exclusions, key=lambda r: r[0])
    n_units = run.n_units
    if n_units > 4 or not run.pose_t_ms:
        return rows
    t = np.frombuffer(run.t_ms, dtype=np.int64)
    admitted = np.ones_like(present)
    out = [False] * n_units
    since = [0] * n_units
    for t_ms, k, what in rows:
        if not 0 <= k < n_units:
            continue
        i = int(np.searchsorted(t, t_ms, side="left"))
        if out[k]:
            admitted[k, since[k]:i] = False
        out[k], since[k] = what == "excluded", i
    for k in range(n_units):
        if out[k]:
            admitted[k, since[k]:] = False
    pt = np.frombuffer(run.pose_t_ms, dtype=np.int64)
    pu = np.frombuffer(run.pose_units, dtype=np.int64)
    order = np.argsort(pt, kind="stable")
    pt, pu = pt[order], pu[order]
    j = np.clip(np.searchsorted(pt, t), 0, len(pt) - 1)
    has_pose = pt[j] == t
    fused = np.stack([(pu[j] >> k & 1) != 0 for k in range(n_units)])
    rejected = present & admitted & ~fused & has_pose
    for k, i in zip(*np.nonzero(rejected), strict=True):
        rows.append((int(t[i]), int(k), "rejected"))
    rows.sort(key=lambda r: r[0])
    return rows


def samples(run: Run, units: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """(U, N, 3) gyro rad/s and accel m/s² of every frame, as the service had them: counts
    times the driver's per-axis factors, then the unit's calibration correction if any."""
    n_units = run.n_units
    c = np.frombuffer(run.counts, dtype=np.int64).reshape(-1, n_units, 6).transpose(1, 0, 2)
    gyro = np.empty(c.shape[:2] + (3,))
    accel = np.empty_like(gyro)
    for k, u in enumerate(units):
        if u.get("gyro_scale") is None or u.get("accel_scale") is None:
            raise ExportError(f"unit {k + 1} ({u.get('name')}): no scale factors in the "
                              "configuration (its bus never opened)")
        g = c[k, :, :3] * np.asarray(u["gyro_scale"], dtype=np.float64)
        a = c[k, :, 3:] * np.asarray(u["accel_scale"], dtype=np.float64)
        cal = u.get("calibration")
        if cal is not None:
            g = _correct(g, cal["gyro_bias"], cal["gyro_matrix"])
            a = _correct(a, cal["accel_bias"], cal["accel_matrix"])
        gyro[k], accel[k] = g, a
    return gyro, accel


def _correct(x: np.ndarray, bias: list[float], m: list[list[float]]) -> np.ndarray:
    """M·(x − b), in correct_sample's order: each difference, then m0·x + m1·y + m2·z summed
    left to right (float64, no fused multiply-add: the same bits)."""
    d = x - np.asarray(bias, dtype=np.float64)
    out = np.empty_like(d)
    for i in range(3):
        out[:, i] = m[i][0] * d[:, 0] + m[i][1] * d[:, 1] + m[i][2] * d[:, 2]
    return out


def meta_json(doc: dict[str, Any], rate_hz: float, run: Run, session: Path, odometer: bool
              ) -> dict[str, Any]:
    """meta.json of the export format from the configuration document."""
    pos, al, ai = doc["position"], doc["alignment"], doc["aiding"]
    meta: dict[str, Any] = {
        "format": FORMAT,
        "rate_hz": rate_hz,
        "lat_deg": pos["lat_deg"], "lon_deg": pos["lon_deg"], "h_m": pos["h_m"],
        "heading_deg": al["heading_deg"], "heading_sd_deg": ai["heading_sd_deg"],
        "units": [{"rotation": u["rotation"], "lever_arm_m": u["lever_arm_m"]}
                  for u in doc["units"]],
        "face_ends": [{"name": e["name"], "chainage_m": e["chainage_m"], "enu_m": e["enu_m"],
                       "sd_m": e["sd_m"]} for e in ai["face_ends"]],
        "web_enu_m": ai["web_enu_m"],
    }  # fmt: skip
    if odometer:
        meta["odometer_lever_arm_m"] = doc["odometer"]["lever_arm_m"]
    # What navigate takes as its defaults, so that it starts up as the service did.
    meta["navigate"] = {"align_s": al["static_s"], "aiding": ai["kinds"], "errors": ai["errors"],
                        "odometer_sd": ai["odometer_sd_mps"],
                        "scale_sd": ai["scale_sd"]}  # fmt: skip
    # The NHC's noise: the rack's wobble (m); a session of the velocity NHC had an sd (m/s),
    # kept as it was so that navigate says it needs a wobble.
    if "nhc_wobble_m" in ai:
        meta["navigate"]["nhc_wobble"] = ai["nhc_wobble_m"]
    elif "nhc_sd_mps" in ai:
        meta["navigate"]["nhc_sd"] = ai["nhc_sd_mps"]
    # A session of before the odometer's distance update has none of these: navigate's own.
    for key, name in (("odometer_noise", "odometer_noise_m"), ("slip_sd", "slip_sd"),
                      ("slip_tau", "slip_tau_s")):
        if name in ai:
            meta["navigate"][key] = ai[name]
    meta["exported_from"] = {"session": str(session), "run": run.number, "frames": run.frames}
    meta["session"] = doc
    return meta


def export(session_dir: Path, out: Path, run_number: int = 1,
           say: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """Write run ``run_number`` (1-based) of the session as a recording in ``out``; returns
    what was written. Gaps and restarts go to ``say`` and ``out/gaps.csv``."""
    runs = [r for r in read_runs(session_dir) if r.frames]
    if not runs:
        raise ExportError(f"{session_dir}: no raw array frames (is [logging] raw_rate_hz on?)")
    if not 1 <= run_number <= len(runs):
        raise ExportUsageError(f"--run {run_number}: the session has {len(runs)} service run"
                               f"{'s' if len(runs) > 1 else ''} with raw array frames")
    run = runs[run_number - 1]
    if not run.chunks:
        why = "its start was not recorded" if not run.started else "none was received"
        raise ExportError(f"run {run.number}: no configuration document ({why}): the scale "
                          "factors are unknown, nothing can be rebuilt")
    try:
        doc = join_session_config(run.chunks)
    except SessionConfigError as exc:
        raise ExportError(f"run {run.number}: {exc}") from None
    units = doc["units"]
    if len(units) != run.n_units:
        raise ExportError(f"run {run.number}: the configuration lists {len(units)} units, the "
                          f"raw array frames carry {run.n_units}")
    rate = float(doc["rate_hz"]) / int(doc["raw_decimation"])
    period_ms = 1000.0 / rate
    gaps, present = find_gaps(run, period_ms)
    t0 = run.t_ms[0] / 1000.0
    for r in runs:
        if r is not run:
            gaps.append(Gap("restart", None, r.t_ms[0] / 1000.0, r.t_ms[-1] / 1000.0, r.frames))
    n_gaps = sum(g.kind != "unit" for g in gaps)  # a unit's missing samples are marked, no gap
    if (out / "meta.json").exists():
        raise ExportError(f"{out} already holds a recording (meta.json); choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        t = np.frombuffer(run.t_ms, dtype=np.int64) / 1000.0
        gyro, accel = samples(run, units)
        for k in range(run.n_units):
            write_csv(out / f"unit{k + 1}.csv", UNIT_COLUMNS,
                       np.column_stack((t, gyro[k], accel[k])), present[k])
        odo = bool(doc["odometer"].get("in_raw_frames"))
        if odo:
            dist = np.frombuffer(run.odometer, dtype=np.int64) * float(
                doc["odometer"]["m_per_count"])
            write_csv(out / "odometer.csv", ODOMETER_COLUMNS, np.column_stack((t, dist)))
        excl = exclusion_rows(run, present)
        if excl:
            write_exclusions(out / "exclusions.csv",
                             ((t_ms / 1000.0, unit, what) for t_ms, unit, what in excl))
        meta = meta_json(doc, rate, run, session_dir, odo)
        meta["gaps"] = n_gaps
        tmp = out / ".meta.json.tmp"
        tmp.write_text(dumps_meta(meta))
        with (out / "gaps.csv").open("w", newline="") as fh:
            fh.write(GAPS_HEADER + "\n")
            for g in gaps:
                fh.write(f"{g.kind},{'' if g.unit is None else g.unit},{g.t_start_s:.3f},"
                         f"{g.t_end_s:.3f},{g.frames}\n")
        os.replace(tmp, out / "meta.json")  # last: a recording with meta.json is complete
    except OSError as exc:
        raise ExportError(f"writing {out}: {exc.strerror or exc}") from None
    rejected = sum(r[2] == "rejected" for r in excl)
    if rejected:
        say(f"{rejected} unit sample(s) present but not fused by the service (they failed the "
            "monitor's checks): rejected in exclusions.csv")
    for g in gaps[:20]:
        say(_describe(g))
    if len(gaps) > 20:
        say(f"… and {len(gaps) - 20} more gaps: {out / 'gaps.csv'} lists them all")
    return {"run": run.number, "runs": len(runs), "rows": run.frames, "frames": run.frames,
            "missing": int((~present).sum()), "exclusions": len(run.exclusions),
            "rejected": rejected,
            "gaps": n_gaps, "rate_hz": rate, "t_start_s": t0, "odometer": odo}


def _describe(g: Gap) -> str:
    if g.kind == "lost":
        return (f"gap: {g.frames} raw frame(s) lost on the link between t {g.t_start_s:.3f} s "
                f"and {g.t_end_s:.3f} s")
    if g.kind == "skipped":
        return (f"gap: the service read no sample for {g.frames} cycle(s) between t "
                f"{g.t_start_s:.3f} s and {g.t_end_s:.3f} s (overrun)")
    if g.kind == "unit":
        return (f"unit {g.unit} had no sample in {g.frames} frame(s) from t "
                f"{g.t_start_s:.3f} s (marked missing in unit{g.unit}.csv; the service fused "
                "the others)")
    return (f"restart: another service run from t {g.t_start_s:.3f} s to {g.t_end_s:.3f} s "
            f"({g.frames} frames) is not in this export (--run selects it)")
