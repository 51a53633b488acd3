"""Cycles per second of the whole bench pipeline (``shearer-ins bench`` on virtual time: four
register-level fakes, integrity monitor, fusion, strapdown, encoding, the writer thread, a pty,
``telemetry-log`` decoding on the other side), as medians of repeated runs.

This machine's speed drifts by up to ~2x over minutes, so a change is judged by interleaving:
``--against DIR`` runs another checkout (e.g. ``git archive main | tar -x -C DIR``) alternately
with this one, and the load average is printed before and after. Each run is paired with the
machine's speed at that moment (``machine_info.reference_ms``, a fixed pure-Python loop).

Usage: python3 benchmarks/bench_pipeline.py [--runs N] [--duration S] [--against DIR]
"""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path

from machine_info import checkout, describe, reference_ms, run_bench

ROOT = Path(__file__).resolve().parents[1]


def one_run(tree: Path, duration_s: float) -> dict:
    return run_bench(tree, duration_s, "bench_pipeline")[0]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--against", type=Path, metavar="DIR", help="another checkout to interleave")
    a = p.parse_args(argv)
    trees = {"this": ROOT}
    if a.against:
        trees["against"] = checkout(a.against, "bench_pipeline")
    print(f"machine: {describe()}")
    runs: dict[str, list[dict]] = {k: [] for k in trees}
    for _ in range(a.runs):
        for name, tree in trees.items():
            ref = reference_ms()
            r = one_run(tree, a.duration)
            r["reference_ms"] = ref
            runs[name].append(r)
            print(f"  {name:8s} {r['cycles_per_s']:7.0f} cycles/s (reference {ref:.2f} ms)",
                  flush=True)
    for name, rs in runs.items():
        cps = [r["cycles_per_s"] for r in rs]
        stages = {k: statistics.median(r["timing"]["stage_us_p50"][k] for r in rs)
                  for k in rs[0]["timing"]["stage_us_p50"]}
        print(f"{name}: median {statistics.median(cps):.0f} cycles/s over {len(cps)} runs "
              f"(min {min(cps):.0f}, max {max(cps):.0f}; reference median "
              f"{statistics.median(r['reference_ms'] for r in rs):.2f} ms); stage p50 µs: "
              + ", ".join(f"{k} {v:.1f}" for k, v in stages.items()))
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
