"""The aided filter against a failing odometer, offline (``sim.aided`` with the faults the
bench's emulated encoder applies): per fault and seed, when it was excluded and readmitted,
how the along-face 1σ grew while it was out, and the largest |along-face error| / σ then;
then the consistency figure, the RMS over seeds of error / σ at fixed times into the outage
(``--at``) and at its end (a max over time of a random process is not expected to be ≤ 1).

    python3 benchmarks/bench_odometer_faults.py                     # straight, 5 seeds
    python3 benchmarks/bench_odometer_faults.py --scenario longwall-pass --seeds 2 \
        --fault stuck:400:430 --fault slip:800:1000:0.05 --fault dead:3000

Faults: ``KIND:START[:END[:VALUE]]`` (s from the scenario's start; VALUE the slip's fraction
or the jump's metres). "readmitted" counts from the fault's end (from its start without one). Prints the machine and the wall time (not a test: figures for
docs/RESULTS.md).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import machine_info
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from firmware_py.sim import aided

DEFAULT = ("stuck:80:110", "dead:100", "jump:100::0.3", "slip:80:150:0.05")


def parse(text: str) -> tuple:
    kind, start, end, value = (text.split(":") + [""] * 3)[:4]
    return (kind, float(start), float(end) if end else None, float(value) if value else None)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="straight")
    ap.add_argument("--errors", default="adis16448")
    ap.add_argument("--aiding", default="zupt,nhc,odometer")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--lead-s", type=float, default=30.0)
    ap.add_argument("--fault", action="append", default=[])
    ap.add_argument("--at", default="10,30,60,130",
                    help="s into the outage for the RMS table (comma-separated)")
    args = ap.parse_args()
    print(machine_info.describe())
    kinds = frozenset(args.aiding.split(","))
    for spec in args.fault or DEFAULT:
        fault = parse(spec)
        t0 = time.perf_counter()
        res = aided.run(args.scenario, args.errors, runs=args.seeds, kinds=kinds,
                        static_lead_s=args.lead_s, solutions=("differential",), workers=1,
                        odometer_faults=(fault,))
        wall = time.perf_counter() - t0
        t = res.t_s
        ok = res.odometer_ok["differential"]
        err, sd = res.err["differential"][..., 9], res.sigma["differential"][..., 9]
        print(f"\n{spec} on {args.scenario} / {args.errors} / {args.aiding}, "
              f"{args.seeds} seeds, {wall:.0f} s wall")
        print(f"{'seed':>4} {'excluded s':>10} {'readmitted s':>12} {'σ at excl. m':>12} "
              f"{'max σ out m':>11} {'max |err|/σ out':>15} {'max |err|/σ run':>15}")
        for k in range(args.seeds):
            off = np.flatnonzero(~ok[k])
            ratio = np.abs(err[k]) / sd[k]
            if not off.size:
                print(f"{k:>4} {'never':>10} {'':>12} {'':>12} {'':>11} {'':>15} "
                      f"{ratio.max():>15.2f}")
                continue
            i0 = off[0]
            back = np.flatnonzero(ok[k, i0:])
            i1 = i0 + back[0] if back.size else len(t) - 1
            sel = slice(i0, i1 + 1)
            print(f"{k:>4} {t[i0] - fault[1]:>+10.1f} "
                  f"{(t[i1] - (fault[2] or fault[1])) if back.size else float('nan'):>+12.1f} "
                  f"{sd[k, max(i0 - 1, 0)]:>12.3f} {sd[k, sel].max():>11.3f} "
                  f"{ratio[sel].max():>15.2f} {ratio.max():>15.2f}")
        _rms_table(res, fault, [float(x) for x in args.at.split(",")])


# (name, column of sim.aided's err/sigma)
_RMS_COLUMNS = (("along", 9), ("across", 10), ("height", 8), ("heading", 0), ("pitch", 1),
                ("roll", 2))


def _rms_table(res: aided.AidedResult, fault: tuple, at: list[float]) -> None:
    """RMS over seeds of error / σ at ``at`` s after the (median) exclusion and at the
    outage's end (the fault's end, else the run's)."""
    t = res.t_s
    ok = res.odometer_ok["differential"]
    out = [np.flatnonzero(~ok[k]) for k in range(len(ok))]
    t_out = [t[o[0]] for o in out if o.size]
    if not t_out:
        return
    t0 = float(np.median(t_out))
    end = fault[2] if fault[2] is not None else float(t[-1])
    z = res.err["differential"] / res.sigma["differential"]
    print(f"RMS over seeds of error/σ, s after the exclusion at {t0:.1f} s")
    print(f"{'s':>6} " + " ".join(f"{n:>8}" for n, _ in _RMS_COLUMNS))
    for tt in [x for x in at if t0 + x < end] + [end - t0]:
        j = int(np.argmin(np.abs(t - (t0 + tt))))
        r = np.sqrt(np.mean(z[:, j] ** 2, axis=0))
        print(f"{t[j] - t0:>6.1f} " + " ".join(f"{r[i]:>8.2f}" for _, i in _RMS_COLUMNS))


if __name__ == "__main__":
    main()
