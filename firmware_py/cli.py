"""``shearer-ins``: one entry point, a subcommand per job.

Each subcommand lives in its own module exposing ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``.
Exit codes: 0 ok, 1 runtime error, 2 usage or configuration error, 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from pathlib import Path

from firmware_py import __version__
from host.stdout import reader_gone

COMMANDS: dict[str, str] = {
    "bench": "firmware_py.bench",
    "simulate": "firmware_py.sim.cli",
    "run": "firmware_py.service.cli",
    "probe": "firmware_py.probe",
    "navigate": "firmware_py.navigate",
    "profile": "firmware_py.profile",
    "characterise": "firmware_py.calib.characterise_cli",
    "calibrate": "firmware_py.calib.calibrate_cli",
}


EPILOG = """\
exit codes:
  0    done (a service stopped by SIGTERM or SIGINT; output cut short by `| head`)
  1    runtime error (one line on stderr)
  2    usage or configuration error (one line naming the option or key)
  130  interrupted
"""


class Parser(argparse.ArgumentParser):
    """Usage errors in one line (the usage itself is what --help is for)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (--help lists the options)\n")


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, object]]:
    parser = Parser(
        prog="shearer-ins",
        description="Differential four-IMU strapdown navigation for a longwall shearer.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logs")
    # The same flag after the subcommand; SUPPRESS keeps the subcommand from resetting it.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show tracebacks and debug logs")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules: dict[str, object] = {}
    for name, modname in COMMANDS.items():
        mod = importlib.import_module(modname)
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP, parents=[common],
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        modules[name] = mod
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    parser, modules = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.debug else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not args.command:
        parser.print_help()
        return 2
    try:
        rc = int(modules[args.command].run(args))
        sys.stdout.flush()  # here, where a closed pipe can still be told apart
        return rc
    except BrokenPipeError:
        if not reader_gone():
            raise
        # `| head`: the reader has what it wanted. End quietly, as other Unix tools do.
        return 0
    except KeyboardInterrupt:
        print("shearer-ins: interrupted", file=sys.stderr)
        return 130
    except (OSError, ValueError, RuntimeError) as exc:  # the layers' errors: one line
        if args.debug:
            raise
        print(f"shearer-ins: error: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:
        if args.debug:
            raise
        print(f"shearer-ins: error: internal: {type(exc).__name__}: {exc} "
              "(--debug shows where)", file=sys.stderr)
        return 1



def make_output_dir(prog: str, option: str, path: str | Path) -> Path | None:
    """``path`` created (parents too) for a command's output; None, with the one-line error
    naming the option on stderr, when it cannot be (the command then exits 1)."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"{prog}: error: {option} {out}: {exc.strerror or exc}", file=sys.stderr)
        return None
    return out


if __name__ == "__main__":
    sys.exit(main())
