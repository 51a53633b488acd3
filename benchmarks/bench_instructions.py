"""Instructions per cycle of the whole bench pipeline, counted by valgrind's callgrind: a
figure that does not follow this shared machine's speed (cycles/s here drift by up to 2x over
minutes), so a change can be judged from a few counts.

The bench process (``shearer-ins bench`` on virtual time: the fakes, the service loop, the
writer thread) runs twice under callgrind, for a short and a longer stretch of the same
scenario; the difference in instructions over the difference in cycles is what one more cycle
costs: start-up, alignment and the simulator (built for the whole scenario either way) cancel
out. ``telemetry-log`` runs in its own process and is not counted. About 3 % of the figure is
the end-of-run evaluation of the extra poses (parsing ``pose.csv``), not the loop. String
hashing is seeded (``PYTHONHASHSEED=0``). Counts of one tree still differ by up to about 8 %
(the hand-overs between the loop and the writer thread follow the threads' scheduling: a
likely part of it); hence the median of ``--counts`` pairs. Each pair takes about a minute.

Usage: python3 benchmarks/bench_instructions.py [--against DIR] [--counts N] [--short S]
       [--long S]
"""

from __future__ import annotations

import argparse
import re
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

from machine_info import checkout, describe, run_bench

ROOT = Path(__file__).resolve().parents[1]
NAME = "bench_instructions"


def counted_run(tree: Path, duration_s: float, out_dir: Path) -> tuple[int, int]:
    """(instructions, loop cycles) of one bench run under callgrind."""
    result, stderr = run_bench(
        tree, duration_s, NAME, env={"PYTHONHASHSEED": "0"},
        wrapper=["valgrind", "--tool=callgrind", f"--callgrind-out-file={out_dir / 'cg.out'}"])
    m = re.search(r"Collected : (\d+)", stderr)
    if m is None:
        raise SystemExit(f"{NAME}: callgrind printed no instruction count")
    try:
        cycles = int(result["cycles"])
    except (KeyError, TypeError, ValueError):
        raise SystemExit(f"{NAME}: the bench in {tree} printed no 'cycles'") from None
    return int(m.group(1)), cycles


def per_cycle(tree: Path, short_s: float, long_s: float, out_dir: Path) -> float:
    ir_s, cyc_s = counted_run(tree, short_s, out_dir)
    ir_l, cyc_l = counted_run(tree, long_s, out_dir)
    if cyc_l <= cyc_s:
        raise SystemExit(f"{NAME}: {long_s:g} s ran no more cycles than {short_s:g} s "
                         f"({cyc_l} and {cyc_s}): is the scenario shorter than --long?")
    return (ir_l - ir_s) / (cyc_l - cyc_s)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--against", type=Path, metavar="DIR", help="another checkout to count too")
    p.add_argument("--counts", type=int, default=3, metavar="N", help="pairs of runs per tree")
    p.add_argument("--short", type=float, default=4.0, metavar="S")
    p.add_argument("--long", type=float, default=9.0, metavar="S")
    a = p.parse_args(argv)
    if shutil.which("valgrind") is None:
        print(f"{NAME}: valgrind not found (Debian: apt install valgrind)", file=sys.stderr)
        return 2
    if not a.long > a.short > 0:
        print(f"{NAME}: need --long > --short > 0", file=sys.stderr)
        return 2
    if a.counts < 1:
        print(f"{NAME}: --counts must be at least 1", file=sys.stderr)
        return 2
    trees = {"this": ROOT}
    if a.against:
        trees["against"] = checkout(a.against, NAME)
    print(f"machine: {describe()}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, tree in trees.items():
            counts = []
            for _ in range(a.counts):
                counts.append(per_cycle(tree, a.short, a.long, Path(tmp)) / 1e3)
                print(f"  {name:8s} {counts[-1]:.1f} k", flush=True)
            print(f"{name}: median {statistics.median(counts):.1f} k instructions per cycle "
                  f"over {len(counts)} counts (min {min(counts):.1f}, max {max(counts):.1f})",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
