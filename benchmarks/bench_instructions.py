"""Instructions per cycle of the whole bench pipeline, counted by valgrind's callgrind: the
same figure on a fast machine and a slow one, so a change can be judged without the noise of
this shared machine's speed (cycles/s here drift by up to 2x over minutes).

The bench process (``shearer-ins bench`` on virtual time: the fakes, the service loop, the
writer thread) runs twice under callgrind, for a short and a longer stretch of the same
scenario; the difference in instructions over the difference in cycles is what one more cycle
costs: start-up, alignment and the simulator cancel out. ``telemetry-log`` runs in its own
process and is not counted. About 3 % of the figure is the end-of-run evaluation of the
extra poses (parsing ``pose.csv``), not the loop. String hashing is seeded (``PYTHONHASHSEED=0``)
so that two counts of one tree agree to about 1 %. Each run takes about 30 s.

Usage: python3 benchmarks/bench_instructions.py [--against DIR] [--short S] [--long S]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from machine_info import describe

ROOT = Path(__file__).resolve().parents[1]


def counted_run(tree: Path, duration_s: float, out_dir: Path) -> tuple[int, int]:
    """(instructions, loop cycles) of one bench run under callgrind."""
    proc = subprocess.run(
        ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out_dir / 'cg.out'}",
         sys.executable, "-m", "firmware_py.cli", "bench", "--quiet", "--json",
         "--duration", str(duration_s)],
        cwd=tree, env={**os.environ, "PYTHONPATH": str(tree), "PYTHONHASHSEED": "0"},
        capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"bench under callgrind failed in {tree}: "
                         f"{proc.stderr.strip().splitlines()[-1:]}")
    m = re.search(r"Collected : (\d+)", proc.stderr)
    if m is None:
        raise SystemExit("callgrind printed no instruction count")
    return int(m.group(1)), int(json.loads(proc.stdout)["cycles"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--against", type=Path, metavar="DIR", help="another checkout to count too")
    p.add_argument("--short", type=float, default=4.0, metavar="S")
    p.add_argument("--long", type=float, default=9.0, metavar="S")
    a = p.parse_args(argv)
    if shutil.which("valgrind") is None:
        print("bench_instructions: valgrind not found (Debian: apt install valgrind)",
              file=sys.stderr)
        return 2
    if not a.long > a.short > 0:
        print("bench_instructions: need --long > --short > 0", file=sys.stderr)
        return 2
    trees = {"this": ROOT}
    if a.against:
        trees["against"] = a.against.resolve()
    print(f"machine: {describe()}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, tree in trees.items():
            ir_s, cyc_s = counted_run(tree, a.short, Path(tmp))
            ir_l, cyc_l = counted_run(tree, a.long, Path(tmp))
            per = (ir_l - ir_s) / (cyc_l - cyc_s)
            print(f"{name}: {per / 1e3:.1f} k instructions per cycle "
                  f"({cyc_l - cyc_s} cycles between the two runs)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
