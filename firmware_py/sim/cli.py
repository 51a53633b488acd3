"""``shearer-ins simulate``: original against differential solution on a simulated shearer motion.

Exit codes: 0 ok; 1 runtime error (e.g. matplotlib missing for ``--plot``, export directory not
writable); 2 usage error (unknown scenario or preset, bad counts).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
from pathlib import Path

from firmware_py.cli import make_output_dir
from firmware_py.nav import aided as aided_nav
from firmware_py.nav import fusion
from firmware_py.sim import SimError, evaluate, odometer, scenarios
from firmware_py.sim import aided as sim_aided
from firmware_py.sim import errors as sim_errors
from firmware_py.sim import export as sim_export

HELP = "simulate a shearer motion and compare the single-unit and differential solutions"
PROG = "shearer-ins simulate"
PLOT_HINT = "pip install 'shearer-ins[plot]'"

log = logging.getLogger(__name__)

_LABELS = {
    "heading_deg": "heading (deg)",
    "pitch_deg": "pitch (deg)",
    "roll_deg": "roll (deg)",
    "vel_e": "velocity E (m/s)",
    "vel_n": "velocity N (m/s)",
    "vel_u": "velocity U (m/s)",
    "disp_e": "displacement E (m)",
    "disp_n": "displacement N (m)",
    "disp_u": "displacement U (m)",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", metavar="NAME",
                        help="motion scenario, required (see --list)")
    parser.add_argument("--errors", metavar="PRESET",
                        help="sensor error preset, required (see --list)")
    parser.add_argument("--seed", type=int, default=0, help="first random seed (default 0)")
    parser.add_argument(
        "--runs", type=int, default=1, help="Monte Carlo runs, seeds seed..seed+M-1 (default 1)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--export",
        metavar="DIR",
        help="write the first run as a recording (meta.json, unit1..4.csv, odometer.csv) "
        "and truth.csv; see docs/SIMULATION.md",
    )
    parser.add_argument(
        "--odometer",
        default="default",
        metavar="MODEL",
        help=f"odometer model for --export: {', '.join(odometer.PRESETS)} (default: default)",
    )
    parser.add_argument(
        "--heading-sd",
        type=float,
        default=sim_export.HEADING_SD_DEG,
        metavar="DEG",
        help="1σ of the surveyed initial heading in --export (default 0.1)",
    )
    parser.add_argument(
        "--face-end-sd",
        type=float,
        default=sim_export.FACE_END_SD_M,
        metavar="M",
        help="1σ per axis of the surveyed face ends in --export (default 0.05)",
    )
    parser.add_argument(
        "--misalign",
        action="append",
        default=[],
        metavar="K:DEG[:AXIS]",
        help="generate unit K's data (1..4) turned DEG degrees about body AXIS (x, y or z, "
        "default z) while the solution keeps the nominal mounting; repeatable",
    )
    parser.add_argument("--plot", metavar="FILE.png", help="plot the first run's error curves")
    parser.add_argument(
        "--calibrate",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="stand still this long first: remove each unit's gyro bias, level pitch and roll",
    )
    parser.add_argument(
        "--calibrated",
        action="store_true",
        help="with --aiding: calibrate the units on the bench first (a simulated 12-position "
        "calibration of the same units, docs/CALIBRATION.md) and apply it to their samples "
        "before fusion, as the service applies its [calibration] file",
    )
    parser.add_argument(
        "--passes",
        type=int,
        metavar="N",
        help="number of passes of longwall-shift (default 6)",
    )
    parser.add_argument(
        "--aiding",
        metavar="LIST",
        help="run the aided filter: zupt,nhc,odometer,fixes (any of them) or none; one unit "
        "and four side by side, with the filter's own 1σ (docs/AIDING.md)",
    )
    parser.add_argument(
        "--smooth",
        action="store_true",
        help="with --aiding: also the backward RTS smoother's solution over the whole run, "
        "its errors and σ beside the live ones (docs/AIDING.md §7)",
    )
    parser.add_argument(
        "--scale-rw",
        type=float,
        metavar="PER_SQRT_S",
        help="with --aiding: the filter's odometer-scale random walk (wear), 1/√s (default "
        "1e-5, the filter's; the slip while cutting is a state of its own)",
    )
    parser.add_argument(
        "--wobble",
        type=float,
        metavar="M",
        help="with --aiding: the rack's wobble, 1σ per axis of the contact point's lateral and "
        "vertical deviation from the rack's line, in the simulated truth and the filter's NHC "
        "(default: the --odometer model's, 0.003 for default, 0 for ideal)",
    )
    parser.add_argument("--list", action="store_true", help="list scenarios and error presets")
    # --scenario and --errors are required unless --list, which argparse cannot say: rewrite
    # its own usage line (so it follows the options) to say it.
    usage = " ".join(parser.format_usage().split()).removeprefix("usage: ")
    parser.usage = (usage.replace("[--scenario NAME] [--errors PRESET]",
                                  "(--scenario NAME --errors PRESET | --list)")
                    .replace(" [--list]", "").replace("%", "%%"))


def _usage(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 2


def parse_misalign(spec: str, n_units: int) -> tuple[int, float, str]:
    """``K:DEG[:AXIS]`` → (0-based unit index, degrees, axis); ``ValueError`` says what is wrong."""
    parts = spec.split(":")
    if len(parts) not in (2, 3):
        raise ValueError(f"--misalign {spec!r}: expected K:DEG[:AXIS], e.g. 3:0.5:z")
    try:
        k = int(parts[0])
    except ValueError:
        raise ValueError(f"--misalign {spec!r}: unit {parts[0]!r} is not a number") from None
    if not 1 <= k <= n_units:
        raise ValueError(f"--misalign {spec!r}: unit {k} outside 1..{n_units}")
    try:
        deg = float(parts[1])
    except ValueError:
        raise ValueError(f"--misalign {spec!r}: angle {parts[1]!r} is not a number") from None
    if not math.isfinite(deg):
        raise ValueError(f"--misalign {spec!r}: angle must be finite")
    axis = parts[2] if len(parts) == 3 else "z"
    if axis not in ("x", "y", "z"):
        raise ValueError(f"--misalign {spec!r}: axis {axis!r}, expected x, y or z")
    return k - 1, deg, axis


def _list() -> int:
    print("scenarios:")
    for name, desc in scenarios.list_scenarios().items():
        print(f"  {name:<15} {desc}")
    print("error presets:")
    for name, desc in sim_errors.list_presets().items():
        print(f"  {name:<15} {desc}")
    return 0


def _fmt(x: float) -> str:
    return f"{x:+11.4f}" if x == 0.0 or abs(x) >= 1e-3 else f"{x:+11.2e}"


def format_table(result: dict) -> str:
    """The human-readable error table of a ``simulate --json`` object."""
    lines = [
        f"scenario {result['scenario']}: {result['duration_s']:.2f} s, "
        f"{result['distance_m']:.3f} m; errors {result['errors']}; "
        f"{result['runs']} run(s) from seed {result['seed']}"
        + (f"; static calibration {result['calibrate_s']:g} s" if "calibrate_s" in result else ""),
        f"{'':<20}{'original':^36}{'differential':^36}".rstrip(),
        (f"{'quantity':<20}" + f"{'final':>11} {'final rms':>11} {'max|err|':>11} " * 2).rstrip(),
    ]
    sol = result["solutions"]
    for key in evaluate.KEYS:
        row = f"{_LABELS[key]:<20}"
        for s in evaluate.SOLUTIONS:
            e = sol[s]
            row += f"{_fmt(e['final'][key])} {_fmt(e['final_rms'][key])} {_fmt(e['max_abs'][key])} "
        lines.append(row.rstrip())
    lines.append("final: mean over runs of the signed final error; max|err|: mean of the largest")
    return "\n".join(lines)


def _check_matplotlib() -> None:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise SimError(f"--plot needs matplotlib: {PLOT_HINT}") from None


def plot(mc: evaluate.MonteCarlo, path: str | Path) -> None:
    """Error curves of the first run, like the paper's Fig. 3–4 (needs matplotlib)."""
    _check_matplotlib()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = mc.truth.t_s[mc.start_index :]
    keys = ("heading_deg", "pitch_deg", "roll_deg", "disp_e", "disp_n", "disp_u")
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    for ax, key in zip(axes.flat, keys, strict=True):
        for sol, style in (("original", "-"), ("differential", "--")):
            ax.plot(t, mc.series[sol][0][key], style, label=sol)
        ax.set_title(_LABELS[key].replace(" (", " error ("))
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend()
    fig.suptitle(f"{mc.scenario}, errors {mc.preset}, seed {mc.seed}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    if args.list:
        return _list()
    if not args.scenario or not args.errors:
        return _usage("--scenario and --errors are required (or --list)")
    if args.scenario not in scenarios.list_scenarios():
        return _usage(
            f"unknown scenario {args.scenario!r} "
            f"(choose from: {', '.join(scenarios.list_scenarios())})"
        )
    if args.errors not in sim_errors.PRESETS:
        return _usage(
            f"unknown error preset {args.errors!r} (choose from: {', '.join(sim_errors.PRESETS)})"
        )
    if args.runs < 1:
        return _usage(f"--runs must be at least 1, got {args.runs}")
    if args.seed < 0:
        return _usage(f"--seed must be ≥ 0, got {args.seed}")
    if not (args.calibrate >= 0.0 and math.isfinite(args.calibrate)):
        return _usage(f"--calibrate must be ≥ 0 seconds, got {args.calibrate}")
    if args.passes is not None and args.scenario != "longwall-shift":
        return _usage(f"--passes applies to longwall-shift only, not {args.scenario!r}")
    if args.passes is not None and args.passes < 1:
        return _usage(f"--passes must be at least 1, got {args.passes}")
    if args.odometer not in odometer.PRESETS:
        return _usage(
            f"unknown --odometer {args.odometer!r} (choose from: {', '.join(odometer.PRESETS)})"
        )
    if not (args.heading_sd >= 0.0 and math.isfinite(args.heading_sd)):
        return _usage(f"--heading-sd must be ≥ 0 degrees, got {args.heading_sd}")
    if not (args.face_end_sd >= 0.0 and math.isfinite(args.face_end_sd)):
        return _usage(f"--face-end-sd must be ≥ 0 m, got {args.face_end_sd}")
    layout = fusion.paper_layout()
    true_layout = None
    for spec in args.misalign:
        try:
            k, deg, axis = parse_misalign(spec, len(layout[0]))
        except ValueError as exc:
            return _usage(str(exc))
        true_layout = evaluate.misaligned(true_layout or layout, k, deg, axis)
    if args.aiding is not None:
        return _run_aided(args, true_layout)
    if args.calibrated:
        return _usage("--calibrated applies to --aiding only (use --calibrate SECONDS here)")
    for opt, given in (("--smooth", args.smooth), ("--scale-rw", args.scale_rw is not None),
                       ("--wobble", args.wobble is not None)):
        if given:
            return _usage(f"{opt} needs --aiding")
    if args.plot:
        try:
            _check_matplotlib()
        except SimError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return 1
    # Before the work: a bad directory should not cost a simulation.
    if args.export and make_output_dir(PROG, "--export", args.export) is None:
        return 1
    mc = evaluate.monte_carlo(
        args.scenario,
        args.errors,
        args.seed,
        args.runs,
        calibrate_s=args.calibrate,
        true_layout=true_layout,
        passes=args.passes,
    )
    result = mc.to_json()
    if args.export:
        try:
            sim_export.export(
                mc,
                args.export,
                odometer.get(args.odometer),
                heading_sd_deg=args.heading_sd,
                face_end_sd_m=args.face_end_sd,
            )
        except OSError as exc:
            print(f"{PROG}: error: --export {args.export}: {exc.strerror or exc}", file=sys.stderr)
            return 1
    if args.plot:
        plot(mc, args.plot)
    if args.json:
        print(json.dumps(result))
    else:
        print(format_table(result))
    return 0


def _run_aided(args: argparse.Namespace, true_layout: tuple | None) -> int:
    """``simulate --aiding``: the Monte Carlo of the aided filter (firmware_py.sim.aided)."""
    try:
        kinds = aided_nav.parse_kinds(args.aiding)
    except ValueError as exc:
        return _usage(f"--aiding: {exc}")
    for opt in ("export", "plot", "passes"):
        if getattr(args, opt):
            return _usage(f"--{opt} does not combine with --aiding")
    if args.calibrate:
        return _usage("--calibrate does not combine with --aiding (the filter aligns itself)")
    if args.scale_rw is not None and not (math.isfinite(args.scale_rw) and args.scale_rw >= 0):
        return _usage(f"--scale-rw must be ≥ 0, got {args.scale_rw}")
    odo_model = odometer.get(args.odometer)
    if args.wobble is not None:
        if not (math.isfinite(args.wobble) and 0.0 <= args.wobble <= 1.0):
            return _usage(f"--wobble must be within 0..1 m, got {args.wobble}")
        odo_model = dataclasses.replace(odo_model, wobble_sd=args.wobble)
    try:
        res = sim_aided.run(
            args.scenario, args.errors, runs=args.runs, seed=args.seed, kinds=kinds,
            odometer=odo_model, heading_sd_deg=args.heading_sd, fix_sd_m=args.face_end_sd,
            true_layout=true_layout, calibrated=args.calibrated,
            smooth=args.smooth, odo_scale_rw=args.scale_rw,
        )
    except sim_aided.AidedSimError as exc:
        return _usage(str(exc))
    obj = sim_aided.summary(res)
    if args.misalign:
        obj["misalign"] = list(args.misalign)
    if args.calibrated:
        obj["calibrated"] = True
    obj["wobble_m"] = odo_model.wobble_sd
    print(json.dumps(obj) if args.json else sim_aided.format_summary(obj))
    return 0
