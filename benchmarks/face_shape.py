"""How well a shift's passes recover the face's shape, one pass alone against their average.

    python3 benchmarks/face_shape.py --work DIR                  # exports longwall-shift first
    python3 benchmarks/face_shape.py --work DIR --recording REC  # an existing export

Runs ``shearer-ins navigate REC --smooth`` (and, with ``--live``, without ``--smooth``), then
the face profile of the trajectory and of the simulator's truth at the same instants
(``firmware_py.profile``, the same line from the recording's surveyed ends, the same chainage
grid), and prints per pass the RMS along the face of the error of the *shape*: the profile's
offset from the line and its height, each minus its mean over the pass (the pass's own advance
and level are not shape). The average of the passes' shapes at each chainage is scored the same
way: for independent errors it gains √passes.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _truth_trajectory(rec: Path, t_s: np.ndarray) -> dict[str, np.ndarray]:
    from firmware_py.navigate import TRAJECTORY_COLUMNS

    with (rec / "truth.csv").open() as fh:
        rows = list(csv.reader(fh))
    head = rows[0]
    data = np.array(rows[1:], dtype=float)
    idx = np.searchsorted(data[:, 0], t_s - 1e-6)
    traj = {c: np.zeros(len(idx)) for c in TRAJECTORY_COLUMNS}
    for c in ("t_s", "heading_deg", "pitch_deg", "roll_deg", "v_e", "v_n", "v_u", "d_e", "d_n",
              "d_u", "chainage_m"):
        traj[c] = data[idx, head.index(c)]
    return traj


def _shape_errors(nav: Path, rec: Path, step: float) -> list[tuple[float, float]]:
    from firmware_py import profile

    line, _ = profile.read_face_ends(rec / "meta.json")
    traj = profile.read_trajectory(nav / "trajectory.csv")
    truth = _truth_trajectory(rec, traj["t_s"])
    _, passes, _ = profile.find_passes(traj, line, step, 1.0, 0.5)
    _, tpasses, _ = profile.find_passes(truth, line, step, 1.0, 0.5)
    if len(passes) != len(tpasses):
        raise SystemExit(f"face_shape: {len(passes)} passes navigated, {len(tpasses)} true")
    lo = max(max(p.profile[0, 0], q.profile[0, 0]) for p, q in zip(passes, tpasses, strict=True))
    hi = min(min(p.profile[-1, 0], q.profile[-1, 0]) for p, q in zip(passes, tpasses, strict=True))
    grid = np.arange(np.ceil(lo / step) * step, hi + 1e-9, step)
    errs = []  # per pass, (offset, height) shape errors on the common grid
    for p, q in zip(passes, tpasses, strict=True):
        e = []
        for col in (2, 4):  # offset_m, height_m
            d = (np.interp(grid, p.profile[:, 0], p.profile[:, col])
                 - np.interp(grid, q.profile[:, 0], q.profile[:, col]))
            e.append(d - d.mean())
        errs.append(np.stack(e))
    errs_a = np.stack(errs)  # (passes, 2, K)
    rms = [tuple(np.sqrt(np.mean(x**2, axis=-1))) for x in errs_a]
    mean = errs_a.mean(axis=0)
    rms.append(tuple(np.sqrt(np.mean(mean**2, axis=-1))))
    print(f"  common chainage {grid[0]:.1f}–{grid[-1]:.1f} m, {len(grid)} points")
    return rms


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", required=True, metavar="DIR", help="where the files go")
    ap.add_argument("--recording", metavar="REC", help="a longwall-shift export")
    ap.add_argument("--live", action="store_true", help="also the forward-only solution")
    ap.add_argument("--step", type=float, default=0.5, help="chainage grid, m")
    args = ap.parse_args()
    work = Path(args.work)
    rec = Path(args.recording) if args.recording else work / "rec"
    cli = [sys.executable, "-m", "firmware_py.cli"]
    if not args.recording:
        subprocess.run([*cli, "simulate", "--scenario", "longwall-shift", "--errors",
                        "adis16448", "--export", str(rec)], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL)
    sols = [("smoothed", ["--smooth"])] + ([("live", [])] if args.live else [])
    for name, extra in sols:
        nav = work / f"nav-{name}"
        if not (nav / "trajectory.csv").is_file():
            subprocess.run([*cli, "navigate", str(rec), "--out", str(nav), "--quiet", *extra],
                           cwd=ROOT, check=True)
        print(f"{name}: shape error RMS along the face (offset m, height m)")
        rms = _shape_errors(nav, rec, args.step)
        for k, (o, h) in enumerate(rms[:-1], start=1):
            print(f"  pass {k}: {o:.3f} {h:.3f}")
        one = np.sqrt(np.mean(np.square(rms[:-1]), axis=0))
        o, h = rms[-1]
        print(f"  one pass (RMS over passes): {one[0]:.3f} {one[1]:.3f}; the average of "
              f"{len(rms) - 1}: {o:.3f} {h:.3f} (gain {one[0] / o:.2f}, {one[1] / h:.2f}; "
              f"√{len(rms) - 1} = {np.sqrt(len(rms) - 1):.2f})")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
