"""The aided filter's cost: instructions per 100 Hz cycle for one run (the Pi's case), and the
wall time of the simulator's Monte Carlo.

    python3 benchmarks/bench_aided.py                 # instructions (needs valgrind)
    python3 benchmarks/bench_aided.py --monte-carlo   # + simulate --aiding ... --runs 20, wall

The instruction count runs ``nav.aided.Navigator`` with one run on four fused ADIS16448 units
(the ``shuttle`` legs after a 30 s stand, aiding zupt,nhc,odometer) under callgrind for two
numbers of filter intervals after the same start, and divides the difference by the 100 Hz
cycles between them: the strapdown step of every cycle plus the filter's interval work spread
over its cycles. The service's own work (monitor, fusion, encoding) is not in it;
``bench_instructions.py --aiding`` counts the whole aided loop, cycle by cycle.
"""

from __future__ import annotations

import argparse
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import machine_info

ROOT = Path(__file__).resolve().parent.parent
CHILD = """
import sys
sys.path.insert(0, {root!r})
import numpy as np
from firmware_py.nav import aided as A
from firmware_py.sim import aided as S
n_ep = int(sys.argv[1])
orig = A.Navigator.epoch
count = [0]
def epoch(self, g, a, o=None):
    count[0] += 1
    if count[0] > n_ep:
        raise SystemExit(0)
    return orig(self, g, a, o)
A.Navigator.epoch = epoch
S.run("shuttle", "adis16448", runs=1, kinds=frozenset({{"zupt", "nhc", "odometer"}}),
      static_lead_s=30.0, solutions=("differential",), workers=1)
"""


def _instructions(n_ep: int, script: Path) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "cg.out"
        proc = subprocess.run(
            ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable,
             str(script), str(n_ep)],
            capture_output=True, text=True, check=False,
        )
        m = re.search(r"^summary:\s+(\d+)", out.read_text(), re.MULTILINE) if out.exists() else None
        if proc.returncode != 0 or not m:
            raise SystemExit(f"bench_aided: callgrind failed: {proc.stderr.strip()[-300:]}")
        return int(m.group(1))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--monte-carlo", action="store_true",
                    help="also time simulate --aiding on longwall-pass with 20 runs")
    args = ap.parse_args()
    print(machine_info.describe())
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "child.py"
        script.write_text(CHILD.format(root=str(ROOT)))
        # Filter intervals (2 Hz: 50 cycles each); the second span has the machine moving.
        lo, hi = 60, 120
        per = (_instructions(hi, script) - _instructions(lo, script)) / ((hi - lo) * 50)
    print(f"aided navigation, one run: {per / 1e3:.0f} k instructions per 100 Hz cycle "
          f"(intervals {lo}–{hi}: the end of the stand and the first leg)")
    if args.monte_carlo:
        from firmware_py.sim import aided

        ref = machine_info.reference_ms()
        t0 = time.perf_counter()
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        aided.run("longwall-pass", "adis16448", runs=20)
        wall = time.perf_counter() - t0
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
        # The CPU time of the two solutions' processes: what the wall time is on two free cores.
        print(f"simulate --scenario longwall-pass --errors adis16448 --aiding "
              f"zupt,nhc,odometer,fixes --runs 20: {wall:.0f} s wall, {cpu:.0f} s CPU in the "
              f"solutions' processes (reference loop {ref:.2f} ms)")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
