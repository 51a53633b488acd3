"""The heading and across-face 1σ a longwall pass without face-end fixes can keep, from the
gyro figures alone (``firmware_py/sim/bounds.py``: the model; a consistent navigator reports at
least these without fixes; tests/sim/test_sim_bounds.py holds the navigator to it).

    python3 benchmarks/heading_limit.py                       # longwall-pass, both presets
    python3 benchmarks/heading_limit.py --scenario longwall-shift --heading-sd 0.1
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from firmware_py.sim.bounds import heading_bound


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="longwall-pass")
    ap.add_argument("--preset", action="append", help="error preset (repeatable); default "
                    "adis16448 and mpu6050")
    ap.add_argument("--heading-sd", type=float, default=0.1, help="survey heading 1σ, ° (0.1)")
    args = ap.parse_args(argv)
    print(f"{args.scenario}, survey heading {args.heading_sd}° 1σ, no face-end fixes: "
          "1σ at the end (largest along the run)")
    print("| preset | units | heading ° | across-face m |")
    print("|---|---|---|---|")
    for preset in args.preset or ["adis16448", "mpu6050"]:
        for units in (4, 1):
            f = heading_bound(preset, units, args.scenario, args.heading_sd)
            print(f"| {preset} | {units} | {f['heading_deg']:.2f} ({f['max_heading_deg']:.2f}) "
                  f"| {f['across_m']:.2f} ({f['max_across_m']:.2f}) |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
