"""``shearer-ins profile``: the face profile of a navigated trajectory, pass by pass.

Reads a ``trajectory.csv`` (``navigate``'s columns, docs/AIDING.md §3), splits it into passes
at the reversals of the chainage (a hysteresis of ``--reversal-m``, so a stop or a jitter in the
middle of the face does not split a pass), and measures each pass against the face's reference
line: the horizontal line from the first face end to the second, taken from a recording's
``face_ends`` (``--recording DIR`` or ``--face-ends FILE``) or, without them, from the
trajectory's own stands at the two ends of its first pass. Per pass ``DIR/pass-NN/profile.csv``
on a chainage grid of ``--step`` m from the first end; ``DIR/face.json`` says what was used;
``plan.png``, ``elevation.png`` and the summary ``face.png`` overlay all passes (matplotlib, the
``plot`` extra). Method and limits: docs/AIDING.md §6.

Exit codes: 0 ok; 1 runtime error (matplotlib missing, output not writable); 2 usage error (bad
option, a trajectory or face-end file that breaks its format, a trajectory with no pass).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_py import recording
from firmware_py.cli import make_output_dir
from firmware_py.navigate import TRAJECTORY_COLUMNS

HELP = "the face profile of a trajectory: offset, height, pitch, roll per pass (+ plots)"
PROG = "shearer-ins profile"
PLOT_HINT = "pip install 'shearer-ins[plot]'"

PROFILE_COLUMNS = (
    "chainage_m", "sd_chainage_m", "offset_m", "sd_offset_m", "height_m", "sd_height_m",
    "pitch_deg", "sd_pitch_deg", "roll_deg", "sd_roll_deg", "t_s",
)
# Standing: the odometer's decision, as the filter's; the chainage moves at most this a row.
STAND_STEP_M = 1e-4
GRID_TOL_M = 1e-3


class ProfileError(ValueError):
    """Input that does not support a profile; the message names the file, line and column."""


@dataclass(frozen=True)
class FaceLine:
    """The reference line from end ``a`` to end ``b`` (ENU from the start point, m)."""

    a: np.ndarray
    b: np.ndarray
    names: tuple[str, str]
    source: str

    @property
    def length_m(self) -> float:
        return float(np.hypot(*(self.b[:2] - self.a[:2])))

    @property
    def along(self) -> np.ndarray:
        """Horizontal unit vector (E, N) from a to b."""
        return (self.b[:2] - self.a[:2]) / self.length_m

    @property
    def normal(self) -> np.ndarray:
        """Horizontal unit normal (E, N), to the right looking from a to b."""
        u = self.along
        return np.array([u[1], -u[0]])


@dataclass(frozen=True)
class Pass:
    index: int  # 1-based, as written (pass-01 …)
    rows: tuple[int, int]  # first and last trajectory row, inclusive
    direction: str  # "a→b" or "b→a" along the line
    profile: np.ndarray  # (K, len(PROFILE_COLUMNS)); NaN where not known (sd of the angles)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trajectory", metavar="TRAJECTORY",
                        help="a trajectory.csv (shearer-ins navigate)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output directory (pass-NN/profile.csv, face.json, PNG plots)")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--recording", metavar="DIR",
                     help="take the face ends from this recording's meta.json")
    src.add_argument("--face-ends", metavar="FILE",
                     help="take the face ends from this JSON file (face_ends as in meta.json)")
    parser.add_argument("--step", type=float, default=0.5, metavar="M",
                        help="chainage grid step (default 0.5 m)")
    parser.add_argument("--reversal-m", type=float, default=1.0, metavar="M",
                        help="the chainage must run back this far to end a pass (default 1 m)")
    parser.add_argument("--min-pass", type=float, default=0.5, metavar="FRACTION",
                        help="shortest pass, as a fraction of the face (default 0.5); shorter "
                        "runs are reported and left out")
    parser.add_argument("--no-plot", action="store_true", help="write the CSVs only")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


# --- input ----------------------------------------------------------------------------------


def read_trajectory(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of ``TRAJECTORY_COLUMNS`` by name (extra columns are ignored); every value
    finite, the sd columns ≥ 0, ``t_s`` increasing."""
    path = Path(path)
    try:
        fh = path.open(newline="")
    except OSError as exc:
        raise ProfileError(f"{path}: {exc.strerror or exc}") from None
    with fh:
        reader = csv.reader(fh)
        header = [h.strip().lstrip("\ufeff") for h in next(reader, [])]
        missing = [c for c in TRAJECTORY_COLUMNS if c not in header]
        if missing:
            raise ProfileError(f"{path} line 1: no column {missing[0]!r} "
                               f"(a trajectory.csv has {', '.join(TRAJECTORY_COLUMNS)})")
        cols = [header.index(c) for c in TRAJECTORY_COLUMNS]
        data = []
        for line, row in enumerate(reader, start=2):
            if len(row) != len(header):
                raise ProfileError(f"{path} line {line}: {len(row)} columns, "
                                   f"the header has {len(header)}")
            vals = []
            for name, j in zip(TRAJECTORY_COLUMNS, cols, strict=True):
                tok = row[j].strip()
                try:
                    v = float(tok)
                except ValueError:
                    raise ProfileError(f"{path} line {line}: {name} {tok!r} is not a number"
                                       ) from None
                if not math.isfinite(v):
                    raise ProfileError(f"{path} line {line}: {name} {tok!r} is not finite")
                if name.startswith("sd_") and v < 0:
                    raise ProfileError(f"{path} line {line}: {name} {tok!r} is negative")
                vals.append(v)
            data.append(vals)
    if len(data) < 2:
        raise ProfileError(f"{path}: {len(data)} data rows, a profile needs a pass")
    arr = np.array(data)
    t = arr[:, 0]
    bad = np.flatnonzero(~(np.diff(t) > 0))
    if bad.size:
        i = int(bad[0])
        raise ProfileError(f"{path} line {i + 3}: t_s {float(t[i + 1])!r} does not increase "
                           f"(line {i + 2}: {float(t[i])!r})")
    return {c: arr[:, k] for k, c in enumerate(TRAJECTORY_COLUMNS)}


def read_face_ends(path: str | Path) -> tuple[FaceLine, np.ndarray]:
    """The reference line of the first two ``face_ends`` of a meta.json-like file, and its
    ``web_enu_m``."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text())
    except OSError as exc:
        raise ProfileError(f"{path}: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise ProfileError(f"{path} line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except UnicodeDecodeError:
        raise ProfileError(f"{path}: not UTF-8 text") from None
    if not isinstance(meta, dict):
        raise ProfileError(f"{path}: must hold one JSON object with face_ends")
    try:
        ends, web = recording.face_geometry(meta)
    except recording.RecordingError as exc:
        raise ProfileError(f"{path}: {str(exc).removeprefix('meta.json: ')}") from None
    if len(ends) != 2:
        raise ProfileError(f"{path}: face_ends has {len(ends)} ends, a face line needs two "
                           "(without --recording/--face-ends the trajectory's stands are used)")
    a, b = (np.asarray(e.enu_m, dtype=float) for e in ends)
    if not np.hypot(*(b[:2] - a[:2])) > 1.0:
        raise ProfileError(f"{path}: face_ends {ends[0].name!r} and {ends[1].name!r} are less "
                           "than 1 m apart horizontally")
    return FaceLine(a, b, (ends[0].name, ends[1].name), f"face_ends of {path}"), web


# --- passes ---------------------------------------------------------------------------------


def turning_points(chainage: np.ndarray, reversal_m: float) -> list[int]:
    """Row indices of the start, each reversal (the first row at the extreme) and the end.

    A reversal is an extreme the chainage then runs back from by ``reversal_m`` or more."""
    c = chainage
    tps = [0]
    hi = lo = 0
    direction = 0
    for i in range(1, len(c)):
        x = c[i]
        if direction >= 0 and x > c[hi]:
            hi = i
        if direction <= 0 and x < c[lo]:
            lo = i
        if direction == 0:
            if c[hi] - c[lo] >= reversal_m:  # a smaller first move the other way is jitter
                direction = 1 if hi > lo else -1
        elif direction > 0 and c[hi] - x >= reversal_m:
            tps.append(hi)
            direction, lo = -1, i
        elif direction < 0 and x - c[lo] >= reversal_m:
            tps.append(lo)
            direction, hi = 1, i
    if tps[-1] != len(c) - 1:
        tps.append(len(c) - 1)
    return tps


def stand(chainage: np.ndarray, k: int) -> tuple[int, int]:
    """First and last row of the stand that row ``k`` is part of: the contiguous rows over which
    the chainage moves by at most ``STAND_STEP_M`` a row (``(k, k)`` if it moves)."""
    still = np.abs(np.diff(chainage)) <= STAND_STEP_M  # still[r]: rows r and r + 1 stand
    lo = hi = k
    while lo > 0 and still[lo - 1]:
        lo -= 1
    while hi < len(chainage) - 1 and still[hi]:
        hi += 1
    return lo, hi


def resample(traj: dict[str, np.ndarray], line: FaceLine, i0: int, i1: int,
             step_m: float) -> np.ndarray:
    """Rows ``i0..i1`` measured against ``line``, linearly interpolated in chainage onto the
    multiples of ``step_m`` they cover.

    The 1σ: offset and chainage from sd_d_e, sd_d_n projected on the line's normal and
    direction (the trajectory has no E–N covariance: taken as independent), height sd_d_u;
    pitch and roll σ are not in a trajectory.csv (NaN)."""
    sl = slice(i0, i1 + 1)
    rel = np.column_stack((traj["d_e"][sl], traj["d_n"][sl])) - line.a[:2]
    u, n = line.along, line.normal
    s = rel @ u
    var_e, var_n = traj["sd_d_e"][sl] ** 2, traj["sd_d_n"][sl] ** 2
    cols = {
        "sd_chainage_m": np.sqrt(u[0] ** 2 * var_e + u[1] ** 2 * var_n),
        "offset_m": rel @ n,
        "sd_offset_m": np.sqrt(n[0] ** 2 * var_e + n[1] ** 2 * var_n),
        "height_m": traj["d_u"][sl] - line.a[2],
        "sd_height_m": traj["sd_d_u"][sl],
        "pitch_deg": traj["pitch_deg"][sl],
        "roll_deg": traj["roll_deg"][sl],
        "t_s": traj["t_s"][sl],
    }
    order = np.argsort(s, kind="stable")
    s = s[order]
    # A grid point within GRID_TOL_M of the pass's end takes the end's value.
    grid = np.arange(math.ceil((s[0] - GRID_TOL_M) / step_m),
                     math.floor((s[-1] + GRID_TOL_M) / step_m) + 1) * step_m
    out = np.full((len(grid), len(PROFILE_COLUMNS)), np.nan)
    out[:, 0] = grid
    for k, name in enumerate(PROFILE_COLUMNS[1:], start=1):
        if name in cols:
            out[:, k] = np.interp(grid, s, cols[name][order])
    return out


def find_passes(traj: dict[str, np.ndarray], line: FaceLine | None, step_m: float,
                reversal_m: float, min_pass: float,
                ) -> tuple[FaceLine, list[Pass], list[tuple[int, int, float]]]:
    """Split into passes, measure each against ``line`` (or the first pass's stands) →
    (line, passes, skipped runs as (first row, last row, chainage span))."""
    c = traj["chainage_m"]
    tps = turning_points(c, reversal_m)
    runs = [(tps[k], tps[k + 1]) for k in range(len(tps) - 1)]
    spans = [abs(float(c[j] - c[i])) for i, j in runs]
    face_m = line.length_m if line is not None else max(spans)
    keep = [r for r, sp in zip(runs, spans, strict=True) if sp >= min_pass * face_m and sp > 0]
    skipped = [(i, j, sp) for (i, j), sp in zip(runs, spans, strict=True)
               if not (sp >= min_pass * face_m and sp > 0)]
    if not keep:
        raise ProfileError(f"no pass: the longest run of the chainage is {max(spans):.3g} m, "
                           f"less than --min-pass {min_pass:g} of the face ({face_m:.4g} m)")
    if line is None:
        d = np.column_stack((traj["d_e"], traj["d_n"], traj["d_u"]))
        i, j = keep[0]
        (a0, a1), (b0, b1) = stand(c, i), stand(c, j)
        a, b = d[a0:a1 + 1].mean(axis=0), d[b0:b1 + 1].mean(axis=0)
        if not np.hypot(*(b[:2] - a[:2])) > 1.0:
            raise ProfileError("the stands at the ends of the first pass are less than 1 m "
                               "apart: give the face ends (--recording or --face-ends)")
        line = FaceLine(a, b, ("start", "far end"),
                        "the trajectory's stands at the ends of its first pass")
    passes = []
    for k, (i, j) in enumerate(keep, start=1):
        # From the last row of the stand it starts from to the first of the one it ends in:
        # the solution while moving (a fix at a stand moves the estimate, not the machine).
        i, j = stand(c, i)[1], stand(c, j)[0]
        prof = resample(traj, line, i, j, step_m)
        d_s = (np.array([traj["d_e"][j], traj["d_n"][j]])
               - np.array([traj["d_e"][i], traj["d_n"][i]])) @ line.along
        passes.append(Pass(k, (i, j), "a→b" if d_s >= 0 else "b→a", prof))
    return line, passes, skipped


def advances(passes: list[Pass]) -> list[tuple[float, float] | None]:
    """Per pass, the median offset change from the pass before over their common chainage
    (the face's advance) and the median of √(σ₁² + σ₂²) there (as if the passes' errors were
    independent; a common error cancels in the difference); None for the first."""
    out: list[tuple[float, float] | None] = [None]
    for prev, cur in itertools.pairwise(passes):
        common, ia, ib = np.intersect1d(np.round(prev.profile[:, 0], 9),
                                        np.round(cur.profile[:, 0], 9), return_indices=True)
        if not common.size:
            out.append(None)
            continue
        diff = cur.profile[ib, 2] - prev.profile[ia, 2]
        sd = np.hypot(cur.profile[ib, 3], prev.profile[ia, 3])
        out.append((float(np.median(diff)), float(np.median(sd))))
    return out


# --- output ---------------------------------------------------------------------------------


def write_profile(path: Path, prof: np.ndarray) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(PROFILE_COLUMNS)
        for row in prof:
            w.writerow(["" if math.isnan(x) else f"{x:.10g}" for x in row])


def _check_matplotlib() -> None:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise RuntimeError(f"plots need matplotlib: {PLOT_HINT} (or --no-plot)") from None


def _label(p: Pass, line: FaceLine, traj: dict[str, np.ndarray]) -> str:
    a, b = line.names if p.direction == "a→b" else line.names[::-1]
    t = traj["t_s"]
    return f"pass {p.index}: {a}→{b}, {t[p.rows[0]]:.0f}–{t[p.rows[1]]:.0f} s"


def plot(out: Path, line: FaceLine, passes: list[Pass], traj: dict[str, np.ndarray],
         adv: list[tuple[float, float] | None]) -> list[Path]:
    """plan.png, elevation.png and the summary face.png (needs matplotlib)."""
    _check_matplotlib()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, max(len(passes), 2)))
    panels = {
        "plan": (2, 3, "offset from the line (m, + right)"),
        "elevation": (4, 5, f"height above {line.names[0]} (m)"),
    }

    def draw(ax, key: str) -> None:
        k, ks, ylabel = panels[key]
        for p, col in zip(passes, colours, strict=False):
            x, y, sd = p.profile[:, 0], p.profile[:, k], p.profile[:, ks]
            ax.fill_between(x, y - sd, y + sd, color=col, alpha=0.25, linewidth=0)
            ax.plot(x, y, color=col, linewidth=1.2, label=_label(p, line, traj))
        if key == "plan":
            ax.axhline(0.0, color="k", linewidth=0.6)
            ax.plot([0.0, line.length_m], [0.0, 0.0], "k^", markersize=7)
            for x, name, ha in ((0.0, line.names[0], "left"),
                                (line.length_m, line.names[1], "right")):
                ax.annotate(name, (x, 0.0), textcoords="offset points", xytext=(0, -14),
                            ha=ha, fontsize=8)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)

    adv_txt = ", ".join(f"{a[0]:+.3f} ± {a[1]:.2g}" for a in adv if a is not None)
    title = (f"face {line.names[0]}→{line.names[1]}, {line.length_m:.1f} m, "
             f"{len(passes)} pass{'es' if len(passes) > 1 else ''}, bands ±1σ"
             + (f"; advance per pass (m): {adv_txt}" if adv_txt else "")
             + f"\nreference line from {line.source}")
    written = []
    for key in panels:
        fig, ax = plt.subplots(figsize=(12, 4.5))
        draw(ax, key)
        ax.set_xlabel(f"chainage from {line.names[0]} along the face line (m)")
        ax.legend(fontsize=8, loc="best")
        ax.set_title(title, fontsize=9)
        fig.tight_layout()
        fig.savefig(out / f"{key}.png", dpi=110)
        plt.close(fig)
        written.append(out / f"{key}.png")
    fig, axes = plt.subplots(3, 1, figsize=(12, 10), sharex=True)
    draw(axes[0], "plan")
    axes[0].set_title("plan view", fontsize=10, loc="left")
    draw(axes[1], "elevation")
    axes[1].set_title("elevation (floor along the face)", fontsize=10, loc="left")
    for p, col in zip(passes, colours, strict=False):
        axes[2].plot(p.profile[:, 0], p.profile[:, 6], color=col, linewidth=1.2)
        axes[2].plot(p.profile[:, 0], p.profile[:, 8], color=col, linewidth=1.0, linestyle="--")
    axes[2].set_ylabel("pitch — / roll - - (deg)")
    axes[2].set_title("machine attitude (σ not in trajectory.csv)", fontsize=10, loc="left")
    axes[2].grid(True, alpha=0.3)
    axes[2].set_xlabel(f"chainage from {line.names[0]} along the face line (m)")
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "face.png", dpi=110)
    plt.close(fig)
    written.append(out / "face.png")
    return written


# --- the command ----------------------------------------------------------------------------


def _usage(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    for opt, v in (("--step", args.step), ("--reversal-m", args.reversal_m)):
        if not (math.isfinite(v) and v > 0):
            return _usage(f"{opt} must be > 0 m, got {v}")
    if not (math.isfinite(args.min_pass) and 0 < args.min_pass <= 1):
        return _usage(f"--min-pass must be a fraction in (0, 1], got {args.min_pass}")
    say = (lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr))
    if not args.no_plot:
        try:
            _check_matplotlib()
        except RuntimeError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return 1
    try:
        line, web = None, None
        if args.recording is not None:
            meta = Path(args.recording) / "meta.json"
            if not meta.is_file():
                return _usage(f"--recording {args.recording}: no meta.json")
            line, web = read_face_ends(meta)
        elif args.face_ends is not None:
            line, web = read_face_ends(args.face_ends)
        traj = read_trajectory(args.trajectory)
        line, passes, skipped = find_passes(traj, line, args.step, args.reversal_m,
                                            args.min_pass)
    except ProfileError as exc:
        return _usage(str(exc))
    out = make_output_dir(PROG, "--out", args.out)
    if out is None:
        return 1
    say(f"{PROG}: reference line {line.names[0]}→{line.names[1]} ({line.length_m:.2f} m) "
        f"from {line.source}")
    t = traj["t_s"]
    for i, j, span in skipped:
        say(f"{PROG}: rows {i + 2}–{j + 2} (t {t[i]:.0f}–{t[j]:.0f} s): a run of {span:.3g} m, "
            f"shorter than --min-pass: not a pass")
    adv = advances(passes)
    for p, a in zip(passes, adv, strict=True):
        d = out / f"pass-{p.index:02d}"
        d.mkdir(exist_ok=True)
        write_profile(d / "profile.csv", p.profile)
        ch = p.profile[:, 0]
        say(f"{PROG}: {_label(p, line, traj)}, chainage {ch[0]:.1f}–{ch[-1]:.1f} m, "
            f"{len(ch)} points"
            + ("" if a is None else f", advance {a[0]:+.3f} m (σ ≈ {a[1]:.2g} m)")
            + f" → {d / 'profile.csv'}")
    web_normal = None if web is None else float(np.asarray(web)[:2] @ line.normal)
    summary = {
        "trajectory": str(args.trajectory),
        "reference_line": {
            "source": line.source,
            "names": list(line.names),
            "a_enu_m": line.a.tolist(),
            "b_enu_m": line.b.tolist(),
            "length_m": line.length_m,
        },
        "web_across_m": web_normal,
        "step_m": args.step,
        "columns": list(PROFILE_COLUMNS),
        "sd_pitch_roll": "not in trajectory.csv: left empty",
        "passes": [
            {
                "pass": p.index,
                "file": f"pass-{p.index:02d}/profile.csv",
                "direction": (f"{line.names[0]}→{line.names[1]}" if p.direction == "a→b"
                              else f"{line.names[1]}→{line.names[0]}"),
                "t_s": [float(t[p.rows[0]]), float(t[p.rows[1]])],
                "chainage_m": [float(p.profile[0, 0]), float(p.profile[-1, 0])],
                "advance_m": None if a is None else a[0],
                "advance_sd_m": None if a is None else a[1],
            }
            for p, a in zip(passes, adv, strict=True)
        ],
        "not_passes": [{"t_s": [float(t[i]), float(t[j])], "chainage_span_m": sp}
                       for i, j, sp in skipped],
    }
    (out / "face.json").write_text(json.dumps(summary, indent=2, ensure_ascii=False) + "\n")
    if not args.no_plot:
        written = plot(out, line, passes, traj, adv)
        say(f"{PROG}: plots → {', '.join(str(w) for w in written)}")
    return 0
