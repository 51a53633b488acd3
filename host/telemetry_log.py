"""telemetry-log: record shearer-ins telemetry from a serial port, replay a capture, summarise.

telemetry-log --port /dev/ttyUSB0 [--baud 230400] [--out DIR] [--append] [--rotate 1h|30m|shift]
              [--shifts HH:MM,...] [--rotate-size SIZE] [--parquet] [--min-free SIZE]
              [--retain-days N] [--duration S] [--quiet]
telemetry-log replay capture.bin --out DIR [--rotate-size SIZE] [--parquet]
telemetry-log summary DIR
telemetry-log export SESSION --out DIR [--run N]

A session folder is a series of parts (docs/HOST.md); the clock and the port are injectable
(``main(argv, clock=..., opener=...)``) so that a day of recording runs in minutes on virtual time.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from host.attitude import heading_pitch_roll_deg
from host.clock import Clock, SystemClock
from host.rotation import DEFAULT_SHIFTS, Schedule, ScheduleError, parse_shifts, parse_size
from host.session import (
    SessionError,
    SessionWriter,
    WriterOptions,
    format_summary,
    list_parts,
    summarize,
)
from host.stdout import reader_gone
from protocol import DEFAULT_BAUD, DecoderStats, PoseV2

log = logging.getLogger(__name__)

PROG = "telemetry-log"
__version__ = "0.1.0"

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

EPILOG = """\
exit codes:
  0    ok (a recording stopped by Ctrl-C, SIGTERM or --duration; a replay, even of a damaged
       capture; a summary; an export, even with gaps: they are in its gaps.csv)
  1    runtime error: port missing, busy or not a serial port; output folder not writable,
       already holding a session (without --append) or recorded by another logger; disk full
       while recording (everything flushed is kept); capture or session folder unreadable;
       export: no raw array frames, a run without its configuration, --out holding a recording
  2    usage error (also --parquet without the parquet extra, pyarrow; export --run too large)
  130  interrupted during start-up, before recording began

An unplugged adapter is not an error: the logger reports it, keeps its files, retries with
backoff and continues into the same part when the port returns. Parts end at the --rotate
boundaries (local time) or at --rotate-size, always between two frames, flushed and fsynced
before the next opens. Below --min-free the derived files pause and capture.bin goes on.
"""

RETRY_FIRST_S = 0.1
RETRY_MAX_S = 1.0
STATUS_PERIOD_S = 0.5
STATUS_PERIOD_PIPE_S = 10.0
READ_TIMEOUT_S = 0.05


class CliError(Exception):
    """A user-facing failure: printed as one line, exit 1."""


# --- arguments ---------------------------------------------------------------------------------


def _positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not x > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return x


def _baud(text: str) -> int:
    try:
        b = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer baud rate: {text!r}") from None
    if b <= 0:
        raise argparse.ArgumentTypeError(f"baud must be > 0, got {text}")
    return b


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line (--help has the usage)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (--help lists the options)\n")


def _bare(exc: ScheduleError) -> str:
    return str(exc).split(": ", 1)[-1]  # argparse names the option itself


def _size(what: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            return parse_size(text, what)
        except ScheduleError as exc:
            raise argparse.ArgumentTypeError(_bare(exc)) from None

    return parse


def _rotate(text: str) -> str:
    try:
        Schedule.parse(text)
    except ScheduleError as exc:
        raise argparse.ArgumentTypeError(_bare(exc)) from None
    return text


def _shifts(text: str) -> str:
    try:
        parse_shifts(text)
    except ScheduleError as exc:
        raise argparse.ArgumentTypeError(_bare(exc)) from None
    return text


def _days(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of days: {text!r}") from None
    if not x >= 0 or x == float("inf"):
        raise argparse.ArgumentTypeError(f"must be >= 0 days (0 = keep everything), got {text}")
    return x


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=PROG,
        description="Record shearer-ins telemetry frames from a serial port into a session "
        "folder (pose.csv, status.jsonl, events.jsonl, capture.bin), replay a capture, or "
        "summarise a session.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    p.add_argument("--debug", action="store_true", help="debug logs and tracebacks")
    p.add_argument("--port", help="serial device to record from, e.g. /dev/ttyUSB0")
    p.add_argument("--baud", type=_baud, default=DEFAULT_BAUD,
                   help=f"baud rate, 8N1 (default {DEFAULT_BAUD}, as the service)")
    p.add_argument("--out", type=Path, help="session folder (default ./telemetry-YYYYmmddTHHMMSSZ)")
    p.add_argument("--append", action="store_true",
                   help="add parts to a session folder that already holds some (the service)")
    p.add_argument("--rotate", type=_rotate, default="1h", metavar="1h|30m|shift|none",
                   help="end a part at every period from local midnight, or at every shift "
                   "change (--shifts); default 1h")  # fmt: skip
    p.add_argument("--shifts", type=_shifts, default=DEFAULT_SHIFTS, metavar="HH:MM,...",
                   help=f"local start times of the shifts for --rotate shift (default "
                   f"{DEFAULT_SHIFTS})")  # fmt: skip
    p.add_argument("--rotate-size", type=_size("--rotate-size"), default=1 << 30, metavar="SIZE",
                   help="also end a part once its files hold SIZE bytes (default 1G; 0 = off)")
    p.add_argument("--parquet", action="store_true",
                   help="also write each closed part as Parquet (needs the parquet extra)")
    p.add_argument("--min-free", type=_size("--min-free"), default=1 << 30, metavar="SIZE",
                   help="below SIZE free on the disk, pause the derived files and keep only "
                   "capture.bin (default 1G; 0 = off)")  # fmt: skip
    p.add_argument("--retain-days", type=_days, default=0.0, metavar="N",
                   help="delete closed parts older than N days (default 0: keep everything)")
    p.add_argument("--duration", type=_positive_float, help="stop after S seconds")
    p.add_argument("--quiet", action="store_true", help="no live status line on stderr")
    sub = p.add_subparsers(dest="command", metavar="{replay,summary,export}")
    r = sub.add_parser("replay", help="decode a capture.bin offline into a session folder")
    r.add_argument("capture", type=Path, help="capture file (exact bytes from the link)")
    r.add_argument("--out", type=Path, required=True, help="session folder to write")
    r.add_argument("--rotate-size", type=_size("--rotate-size"), default=1 << 30, metavar="SIZE",
                   help="end a part once its files hold SIZE bytes (default 1G; 0 = off)")
    r.add_argument("--parquet", action="store_true", help="also write the parts as Parquet")
    s = sub.add_parser("summary", help="print a session folder's statistics")
    s.add_argument("session", type=Path, help="session folder")
    e = sub.add_parser("export", help="write a session's raw array frames as a recording that "
                       "shearer-ins navigate reads (meta.json, unitK.csv, odometer.csv, gaps.csv)")
    e.add_argument("session", type=Path, help="session folder")
    e.add_argument("--out", type=Path, required=True, help="recording folder to write")
    e.add_argument("--run", type=int, default=1, metavar="N",
                   help="which service run of the session (1, 2, … after restarts; default 1)")
    return p


# --- record ------------------------------------------------------------------------------------


class _Stop:
    """Set by SIGINT/SIGTERM once recording runs: the loop ends at its next read timeout."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def open_port(port: str, baud: int) -> Any:
    """Open ``port`` exclusively (pyserial's flock). Raises CliError with a one-line reason."""
    import serial  # only the code that opens a real device imports pyserial

    if not os.path.exists(port):
        raise CliError(f"port {port} does not exist (adapter unplugged or wrong --port?)")
    try:
        return serial.Serial(port, baudrate=baud, timeout=READ_TIMEOUT_S, exclusive=True)
    except serial.SerialException as exc:
        text = str(exc)
        if "exclusively lock" in text:
            raise CliError(f"port {port} is in use by another program") from None
        raise CliError(f"cannot open port {port}: {text}") from None
    except (OSError, ValueError) as exc:
        raise CliError(f"cannot open port {port}: {exc}") from None


class LiveStatus:
    """One status line on stderr, rewritten in place on a terminal; on a pipe or journal a plain
    line every STATUS_PERIOD_PIPE_S instead."""

    def __init__(self, stream: TextIO, baud: int, enabled: bool, clock: Clock | None = None):
        self.stream = stream
        self.clock = clock or SystemClock()
        self.bytes_per_s = baud / 10.0  # 8N1: start + 8 data + stop bits
        self.enabled = enabled
        try:
            self.tty = stream.isatty()
        except (AttributeError, ValueError):
            self.tty = False
        self.period_s = STATUS_PERIOD_S if self.tty else STATUS_PERIOD_PIPE_S
        self._t = self.clock.monotonic()
        self._frames = 0
        self._bytes = 0
        self._width = 0

    def update(self, st: DecoderStats, writer: SessionWriter, note: str = "") -> None:
        now = self.clock.monotonic()
        dt = now - self._t
        if not self.enabled or dt < self.period_s or dt <= 0:
            return
        fps = (st.frames - self._frames) / dt
        util = (st.bytes - self._bytes) / dt / self.bytes_per_s
        self._t, self._frames, self._bytes = now, st.frames, st.bytes
        line = (
            f"{fps:6.1f} frames/s  lost {st.lost_total}  CRC errors {st.crc_errors}  "
            f"link {100 * util:5.1f} %"
        )
        p = writer.latest_pose
        if p is not None:
            e, n, u = p.d_enu
            line += f"  heading {heading_pitch_roll_deg(p.q)[0]:7.2f}°  d E {e:.2f} N {n:.2f} U {u:.2f} m"
            if isinstance(p, PoseV2):
                line += f"  1σ h {p.sd_h_m:.3g} m ψ {p.sd_heading_deg:.3g}°"
        if writer.part is not None:
            line += f"  part {writer.part.number}"
        if writer.paused:
            note = ", ".join(x for x in (note, "disk low: capture.bin only") if x)
        if note:
            line += f"  [{note}]"
        if self.tty:
            self.stream.write("\r" + line.ljust(self._width))
            self._width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def end(self) -> None:
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0


def _session_info(
    mode: str, source: str, baud: int | None, started: str, st: DecoderStats, **extra: Any
) -> dict[str, Any]:
    return {
        "mode": mode,
        "source": source,
        "baud": baud,
        "started_utc": started,
        "ended_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "decoder": st.as_dict(),
        **extra,
    }


def _utc_now(clock: Clock) -> str:
    return datetime.fromtimestamp(clock.time(), UTC).isoformat(timespec="seconds")


def _check_parquet(wanted: bool) -> None:
    if not wanted:
        return
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise UsageError("--parquet needs pyarrow: pip install 'shearer-ins[parquet]'") from None


def _say(text: str) -> None:
    print(f"{PROG}: {text}", file=sys.stderr, flush=True)


def writer_options(args: argparse.Namespace, mode: str) -> WriterOptions:
    if mode == "replay":  # no host times: parts end by size only
        return WriterOptions(max_part_bytes=args.rotate_size, parquet=args.parquet, mode=mode)
    return WriterOptions(
        schedule=Schedule.parse(args.rotate, args.shifts),
        max_part_bytes=args.rotate_size,
        append=args.append,
        parquet=args.parquet,
        min_free_bytes=args.min_free,
        retain_days=args.retain_days,
        mode=mode,
    )


def record(
    args: argparse.Namespace,
    clock: Clock | None = None,
    opener: Callable[[str, int], Any] | None = None,
) -> int:
    import serial

    clock = clock or SystemClock()
    opener = opener or open_port
    _check_parquet(args.parquet)
    saved = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    # Start-up: SIGTERM behaves like Ctrl-C (exit 130) until recording begins.
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        try:
            ser = opener(args.port, args.baud)
            out = args.out or Path(f"telemetry-{datetime.now(UTC):%Y%m%dT%H%M%SZ}")
            try:
                writer = SessionWriter(out, writer_options(args, "record"), clock=clock,
                                       notify=_say)  # fmt: skip
            except SessionError:
                ser.close()
                raise
        except KeyboardInterrupt:
            print(f"{PROG}: interrupted during start-up", file=sys.stderr)
            return EXIT_INTERRUPTED
        stop = _Stop()
        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGTERM, stop)
        return _record_loop(args, clock, opener, ser, writer, out, stop, serial)
    finally:
        signal.signal(signal.SIGINT, saved[0])
        signal.signal(signal.SIGTERM, saved[1])


def _record_loop(
    args: argparse.Namespace,
    clock: Clock,
    opener: Callable[[str, int], Any],
    ser: Any,
    writer: SessionWriter,
    out: Path,
    stop: _Stop,
    serial: Any,
) -> int:
    started = _utc_now(clock)
    decoder = writer.decoder
    status = LiveStatus(sys.stderr, args.baud, enabled=not args.quiet, clock=clock)
    if not args.quiet:
        print(f"{PROG}: recording {args.port} at {args.baud} baud into {out}, parts "
              f"{writer.opt.schedule.describe()} (Ctrl-C stops)", file=sys.stderr)  # fmt: skip
    t_end = clock.monotonic() + args.duration if args.duration else None
    link_losses = 0
    retry_s = RETRY_FIRST_S
    next_retry = 0.0
    lost_at = 0.0
    failure: SessionError | None = None
    try:
        while not stop.requested and (t_end is None or clock.monotonic() < t_end):
            writer.tick()
            if ser is None:
                now = clock.monotonic()
                if now < next_retry:
                    clock.sleep(min(0.05, next_retry - now))
                    status.update(decoder.stats, writer, "port lost, retrying")
                    continue
                try:
                    ser = opener(args.port, args.baud)
                except CliError as exc:
                    log.debug("reopen failed: %s", exc)
                    retry_s = min(2 * retry_s, RETRY_MAX_S)
                    next_retry = clock.monotonic() + retry_s
                    continue
                away = clock.monotonic() - lost_at
                status.end()
                print(f"{PROG}: port {args.port} back after {away:.1f} s", file=sys.stderr)
                writer.host_event("link-restored", f"{args.port} back after {away:.1f} s",
                                  clock.time())  # fmt: skip
                writer.flush()
                retry_s = RETRY_FIRST_S
            try:
                data = ser.read(max(1, min(ser.in_waiting, 1 << 16)))
            except (serial.SerialException, OSError) as exc:
                link_losses += 1
                lost_at = clock.monotonic()
                try:
                    ser.close()
                except (serial.SerialException, OSError):
                    pass
                ser = None
                writer.resync()  # the frame in flight is gone
                status.end()
                print(f"{PROG}: port {args.port} lost ({exc}); retrying", file=sys.stderr)
                writer.host_event("link-lost", str(exc), clock.time())
                writer.flush()
                next_retry = clock.monotonic() + retry_s
                continue
            if data:
                writer.ingest(data, clock.time())
                writer.flush()
            status.update(decoder.stats, writer)
    except SessionError as exc:
        failure = exc
    finally:
        if ser is not None:
            ser.close()
        status.end()
        info = _session_info(
            "record", args.port, args.baud, started, decoder.stats, link_losses=link_losses
        )
        try:
            if failure is None:
                writer.flush()
                writer.write_session_json(info)
        except SessionError as exc:
            failure = exc
        try:
            writer.close(None if failure is not None else "stop")
        except SessionError as exc:
            failure = failure or exc
    if failure is not None:
        raise CliError(str(failure))
    print(_run_report(out, decoder.stats, link_losses))
    return EXIT_OK


def _run_report(out: Path, st: DecoderStats, link_losses: int | None = None) -> str:
    text = format_summary(summarize(out))
    extra = f"\n  skipped         CRC {st.crc_errors}, COBS {st.cobs_errors}, oversize " \
        f"{st.oversize}, unknown type {st.unknown_type}, newer version {st.newer_version}, " \
        f"malformed {st.malformed}; lost by sequence {st.lost_total}"  # fmt: skip
    if link_losses is not None:
        extra += f"; link lost {link_losses} times"
    return text + extra


# --- replay / summary --------------------------------------------------------------------------


def replay(args: argparse.Namespace) -> int:
    cap: Path = args.capture
    out: Path = args.out
    _check_parquet(args.parquet)
    try:
        f = open(cap, "rb")  # noqa: SIM115
    except OSError as exc:
        raise CliError(f"cannot read capture {cap}: {exc.strerror or exc}") from None
    with f:
        writer = SessionWriter(out, writer_options(args, "replay"), notify=_say)
        started = datetime.now(UTC).isoformat(timespec="seconds")
        decoder = writer.decoder
        ok = False
        try:
            while chunk := f.read(1 << 20):
                writer.ingest(chunk, None)
                writer.tick()
            tail = decoder.buffered
            writer.flush()
            writer.write_session_json(
                _session_info("replay", str(cap), None, started, decoder.stats, tail_bytes=tail)
            )
            ok = True
        finally:
            writer.close("end of capture" if ok else None)
    st = decoder.stats
    print(_run_report(out, st))
    if tail:
        print(f"  unfinished      {tail} bytes after the last delimiter (a frame cut off)")
    return EXIT_OK


def summary(args: argparse.Namespace) -> int:
    d: Path = args.session
    if not list_parts(d):
        raise CliError(f"{d} is not a session folder (no parts, no pose.csv)")
    print(format_summary(summarize(d)))
    return EXIT_OK


class UsageError(Exception):
    """Printed as one line, exit 2."""


def export(args: argparse.Namespace) -> int:
    from host.export import ExportUsageError, export

    try:
        r = export(args.session, args.out, args.run, say=_say)
    except ExportUsageError as exc:
        raise UsageError(str(exc)) from None
    marked = (f" ({r['missing']} unit samples marked missing)" if r["missing"] else "")
    excl = (f", {r['exclusions']} exclusion events" if r["exclusions"] else "")
    _say(f"run {r['run']} of {r['runs']}: {r['rows']} rows{marked} of {r['frames']} raw array "
         f"frames at {r['rate_hz']:g} Hz{excl}, {r['gaps']} gaps → {args.out}")
    return EXIT_OK


def main(
    argv: list[str] | None = None,
    *,
    clock: Clock | None = None,
    opener: Callable[[str, int], Any] | None = None,
) -> int:
    """The command. ``clock`` and ``opener`` (port name, baud -> an object with pyserial's
    read/in_waiting/close) replace the system clock and the serial port, for simulations."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.debug else logging.WARNING,
        format=f"{PROG}: %(levelname)s %(name)s: %(message)s",
    )
    if args.command is None and not args.port:
        print(f"{PROG}: error: --port is required to record (or use replay / summary)",
              file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    try:
        if args.command == "replay":
            rc = replay(args)
        elif args.command == "summary":
            rc = summary(args)
        elif args.command == "export":
            rc = export(args)
        else:
            rc = record(args, clock, opener)
        sys.stdout.flush()  # here, where a closed pipe can still be told apart
        return rc
    except BrokenPipeError:
        if not reader_gone():
            raise
        # `| head`: the reader has what it wanted (the session is written). End quietly.
        return EXIT_OK
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (CliError, SessionError) as exc:
        if args.debug:
            raise
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except Exception as exc:  # a bug: still one line unless --debug
        if args.debug:
            raise
        print(f"{PROG}: error: internal: {type(exc).__name__}: {exc} (--debug shows where)",
              file=sys.stderr)  # fmt: skip
        return EXIT_ERROR



if __name__ == "__main__":
    sys.exit(main())
