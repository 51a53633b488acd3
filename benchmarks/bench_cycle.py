"""Per-call cost of each stage of the 100 Hz cycle after the read, in isolation.

Stages: the integrity monitor (``ArrayMonitor.update``, every unit healthy, baseline learned,
health as the HAL reports it), fusion (``Fusion.fuse``, as the loop calls it), the
strapdown step, encoding a pose frame (``encode(Pose(...))``, the loop's),
and the loop's own bookkeeping (``LoopStats.record`` and the loop's ``record_marks``). Inputs
are the simulator's four-unit outputs of a moving scenario (``undulation``, ``adis16448``
preset), as ``ImuSample``s; no HAL, no clock.

Prints medians (and best) of several repeats, the machine and its load average.

Usage: python3 benchmarks/bench_cycle.py [--repeats R] [--number N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from machine_info import describe

from firmware_py.integrity.monitor import ArrayMonitor
from firmware_py.nav import fusion as fusion_mod
from firmware_py.nav import strapdown
from firmware_py.service.timing import LoopStats
from firmware_py.sim import errors as sim_errors
from firmware_py.sim import inverse, scenarios
from hal.array import Health
from hal.sample import ImuSample
from protocol import ALIGNED, Pose, encode

RATE_HZ = 100.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--number", type=int, default=2000)
    args = ap.parse_args()
    print(f"machine: {describe()}")

    truth = scenarios.build("undulation", rate_hz=RATE_HZ, static_lead_s=6.0)
    rots, arms = fusion_mod.paper_layout()
    rot = np.asarray(rots, dtype=float)
    arm = np.asarray(arms, dtype=float)
    ideal_g, ideal_a = inverse.unit_outputs(truth, rot, arm)
    g, a = sim_errors.apply(ideal_g, ideal_a, "adis16448", np.random.default_rng(1), RATE_HZ)
    n = g.shape[1]
    gl = [[tuple(r) for r in g[k].tolist()] for k in range(4)]
    al = [[tuple(r) for r in a[k].tolist()] for k in range(4)]
    samples = [[ImuSample(i, gl[k][i], al[k][i], 25.0) for k in range(4)] for i in range(n)]
    health = [Health.OK] * 4

    mon = ArrayMonitor.for_chip("adis16448", rot, arm, rate_hz=RATE_HZ)
    for i in range(600):  # past the baseline learning
        mon.update(i / RATE_HZ, samples[i], health)
    fu = fusion_mod.Fusion(rots, arms, rate_hz=RATE_HZ)
    state = strapdown.initial_state(34.0, 117.0, 0.0, 0.0, 0.0, 0.0)
    stats = LoopStats(10_000_000)
    ctr = {"i": 600}
    pending: dict = {}

    def monitor() -> None:
        i = ctr["i"] % n
        ctr["i"] += 1
        mon.update(i / RATE_HZ, samples[i], health)

    def fuse() -> None:
        i = ctr["i"] % n
        ctr["i"] += 1
        s = samples[i]
        pending["fused"] = fu.fuse([u.gyro_rps for u in s], [u.accel_mps2 for u in s])

    fuse()

    def nav() -> None:
        w, f = pending["fused"]
        pending["state"] = strapdown.step(state, w, f, 0.01)

    nav()

    def enc() -> None:
        st = pending["state"]
        encode(Pose(ctr["i"] & 0xFFFFFFFF, 1234, st.q, st.v_enu, st.d_enu, ALIGNED | 0xF0))

    costs = (10_000, 30_000, 15_000, 12_000, 8_000, 3_000)

    def record() -> None:
        ctr["i"] += 1
        t = ctr["i"] * 10_000_000
        stats.record(t, t, costs, 0)

    def record_marks() -> None:
        ctr["i"] += 1
        t = ctr["i"] * 10_000_000
        stats.record_marks(t, t, 0, 10_000, 40_000, 55_000, 67_000, 75_000, 78_000, 0)

    print(f"{'stage':28s} {'median us':>9s} {'best us':>8s}")
    for name, fn in (("monitor (all healthy)", monitor), ("Fusion.fuse", fuse), ("strapdown step", nav),
                     ("encode(Pose(...))", enc),
                     ("LoopStats.record", record), ("LoopStats.record_marks", record_marks)):
        reps = [t / args.number * 1e6
                for t in timeit.repeat(fn, number=args.number, repeat=args.repeats)]
        print(f"{name:28s} {statistics.median(reps):9.2f} {min(reps):8.2f}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
