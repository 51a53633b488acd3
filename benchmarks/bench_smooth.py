"""``shearer-ins navigate --smooth`` of a whole longwall pass: wall time per step and peak memory.

    python3 benchmarks/bench_smooth.py                 # exports longwall-pass first (≈ 1 min)
    python3 benchmarks/bench_smooth.py --recording DIR # an existing recording
    python3 benchmarks/bench_smooth.py --repeat 3      # the median of three runs

Runs the command as a child process (so its peak resident memory is its own: ``ru_maxrss`` of the
child's ``os.wait4`` resource usage, the figure ``resource.getrusage`` gives a process) and times its steps from the moments its
progress lines arrive: reading the recording and fusing the units (up to the first line of the
forward filter), the forward filter, the smoother, the rest (writing trajectory.csv). The
reference loop of ``machine_info`` before and after says how fast the machine was.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import machine_info

ROOT = Path(__file__).resolve().parent.parent


def _once(rec: Path, out: Path) -> dict[str, float]:
    cmd = [sys.executable, "-m", "firmware_py.cli", "navigate", str(rec), "--out", str(out),
           "--smooth"]
    t0 = time.perf_counter()
    marks: dict[str, float] = {}
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    for line in proc.stderr:
        now = time.perf_counter() - t0
        if "forward filter:" in line:
            marks.setdefault("first_forward", now)
            marks["forward_done"] = now
        elif "smoother:" in line:
            marks["smoother_done"] = now
        elif "error" in line:
            print(line.rstrip(), file=sys.stderr)
    # wait4: this child's own peak memory, not the export's before it.
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"bench_smooth: navigate exited {proc.returncode}")
    # The forward filter's first tenth is counted with it: scale it up from the other nine.
    ff = marks["forward_done"] - marks["first_forward"]
    forward = ff * 10 / 9
    return {
        "wall_s": wall,
        "read_fuse_s": marks["first_forward"] - forward / 10,
        "forward_s": forward,
        "smoother_s": marks["smoother_done"] - marks["forward_done"],
        "write_s": wall - marks["smoother_done"],
        "peak_rss_mb": usage.ru_maxrss / 1024.0,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recording", metavar="DIR", help="navigate this recording instead")
    ap.add_argument("--repeat", type=int, default=1, help="runs; the median is printed")
    ap.add_argument("--json", action="store_true", help="one JSON object")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(args.recording) if args.recording else Path(tmp) / "rec"
        if not args.recording:
            subprocess.run([sys.executable, "-m", "firmware_py.cli", "simulate", "--scenario",
                            "longwall-pass", "--errors", "adis16448", "--export", str(rec)],
                           cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        meta = json.loads((rec / "meta.json").read_text())
        duration = float(meta.get("duration_s", 0.0))
        ref0 = machine_info.reference_ms()
        runs = [_once(rec, Path(tmp) / f"nav{i}") for i in range(args.repeat)]
        ref1 = machine_info.reference_ms()
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    peak_mb = max(r["peak_rss_mb"] for r in runs)
    res = {"machine": machine_info.describe(), "recording_s": duration, **med,
           "peak_rss_mb": peak_mb, "reference_ms": [ref0, ref1], "runs": args.repeat}
    if args.json:
        print(json.dumps(res))
        return 0
    print(res["machine"])
    print(f"navigate --smooth of a {duration / 60:.0f}-minute recording "
          f"(median of {args.repeat}): {med['wall_s']:.1f} s wall — read and fuse "
          f"{med['read_fuse_s']:.1f} s, forward filter {med['forward_s']:.1f} s, smoother "
          f"{med['smoother_s']:.1f} s, write {med['write_s']:.1f} s; peak RSS {peak_mb:.0f} MB; "
          f"reference loop {ref0:.2f} / {ref1:.2f} ms before / after")
    print(f"per 40 minutes of recording: {med['wall_s'] * 2400 / duration:.1f} s")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
