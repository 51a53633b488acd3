"""A recorded session folder: writing it part by part as frames arrive, reading it back as a
stream (docs/HOST.md).

A session folder holds parts, ``date=YYYY-MM-DD/part=NNNNNN/`` (the host's local date when the
part opened; numbers run on across logger restarts). Each part is a complete recording of its
stretch of time: ``capture.bin`` (the exact bytes received, starting and ending at a frame
boundary, so a part replays alone), ``pose.csv``, ``status.jsonl``, ``events.jsonl``, ``raw.csv`` and
``raw_array.csv`` (only if such raw frames arrived), ``part.json`` (``"state": "open"`` while written, ``"closed"`` once
flushed and fsynced, ``"recovered"`` when a later start found it open) and, with ``--parquet``,
``pose.parquet``, ``status.parquet``, ``events.parquet`` (and ``raw.parquet``). ``session.json``
at the top holds the last run's link counters.
"""

from __future__ import annotations

import fcntl
import itertools
import json
import logging
import math
import os
import queue
import re
import shutil
import threading
import uuid
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import numpy as np

from host.clock import Clock, SystemClock
from host.columns import csv_columns, csv_row_writer
from host.rotation import Schedule
from protocol import (
    AIDED_FIX,
    AIDED_NHC,
    AIDED_ODOMETER,
    AIDED_ZUPT,
    ALIGNED,
    DEGRADED,
    FILTER_EPOCH,
    OVERRUN,
    TYPE_POSE,
    TYPE_RAW,
    TYPE_RAW_ARRAY,
    ZUPT,
    Decoder,
    Event,
    Message,
    Pose,
    PoseV2,
    Raw,
    RawArray,
    Status,
)

log = logging.getLogger(__name__)

POSE_COLUMNS = tuple(c.name for c in csv_columns(TYPE_POSE))
RAW_COLUMNS = tuple(c.name for c in csv_columns(TYPE_RAW))
# One row writer per pose version: a part whose sender was upgraded mid-part holds both.
_POSE_ROWS = {Pose: csv_row_writer(TYPE_POSE, Pose), PoseV2: csv_row_writer(TYPE_POSE, PoseV2)}
_RAW_ROW = csv_row_writer(TYPE_RAW)
RAW_ARRAY_COLUMNS = tuple(c.name for c in csv_columns(TYPE_RAW_ARRAY))
_RAW_ARRAY_ROW = csv_row_writer(TYPE_RAW_ARRAY)
_INT_COLUMNS = ("seq", "flags", "unit", "version", "present", "odometer_count")
# Columns an earlier logger's file lacks (its header is a leading part of ours), read as these.
_MISSING = {"version": 1.0}
SD_COLUMNS = ("sd_h_m", "sd_u_m", "sd_heading_deg")
AIDING_BITS = (("zupt", AIDED_ZUPT), ("nhc", AIDED_NHC), ("odometer", AIDED_ODOMETER),
               ("fixes", AIDED_FIX))  # fmt: skip

PART_JSON = "part.json"
LOCK_FILE = ".lock"
DATA_FILES = ("capture.bin", "pose.csv", "status.jsonl", "events.jsonl", "raw.csv",
              "raw_array.csv")
_PART_RE = re.compile(r"part=(\d+)$")
_DATE_RE = re.compile(r"date=(\d{4}-\d{2}-\d{2})$")
CHUNK_ROWS = 16384  # pose rows per chunk when reading: ~15 MB at its peak, and fastest
GUARD_PERIOD_S = 5.0  # free space is looked at this often (and at every new part)


class SessionError(Exception):
    """A session folder cannot be written or read (one-line message naming the file)."""


class OutputError(SessionError, OSError):
    """Writing the session failed (folder not writable, disk full); what was flushed is kept."""


def _host_time(t: float | None) -> str:
    return "nan" if t is None else f"{t:.6f}"


def _jsonable(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, tuple | list):
        return [_jsonable(e) for e in x]
    return x


def _utc(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def _open_file(path: Path, mode: str) -> IO[Any]:
    """Every session file is opened here (one place for tests to put a failing device under)."""
    return open(path, mode, newline="") if "b" not in mode else open(path, mode)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_name("." + path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(json.dumps(obj, indent=1) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _counter_delta(now: dict[str, Any], then: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in now.items():
        if isinstance(v, dict):
            out[k] = {n: c - then.get(k, {}).get(n, 0) for n, c in v.items()
                      if c - then.get(k, {}).get(n, 0)}  # fmt: skip
        else:
            out[k] = v - then.get(k, 0)
    return out


# --- writing ---------------------------------------------------------------------------------


class PartWriter:
    """The files of one part. ``flush()`` hands all rows so far to the OS (a killed logger loses
    at most the frame in flight); ``close()`` flushes, fsyncs and writes ``part.json``."""

    def __init__(self, path: Path, number: int, date: str, opened_s: float, meta: dict[str, Any]):
        self.path = path
        self.number = number
        try:
            path.mkdir(parents=True, exist_ok=False)
        except OSError as exc:
            raise OutputError(f"cannot create part folder {path}: {exc.strerror or exc}") from None
        self.meta = {"part": number, "date": date, "state": "open", **meta,
                     "opened_s": opened_s, "opened_utc": _utc(opened_s)}  # fmt: skip
        self._files: dict[str, IO[Any]] = {}
        self.bytes = 0
        self.frames: dict[str, int] = {}
        self.seq: dict[str, list[int]] = {}
        self.host_time: list[float] = []
        self.paused_frames = 0
        self.capture_file = self._open("capture.bin", "wb")
        self.pose = self._open("pose.csv", "w")
        self.status = self._open("status.jsonl", "w")
        self.events = self._open("events.jsonl", "w")
        self.raw: IO[str] | None = None
        self.raw_array: IO[str] | None = None
        self._write(self.pose, "pose.csv", ",".join(POSE_COLUMNS) + "\n")
        self.flush()
        try:
            _write_json_atomic(path / PART_JSON, self.meta)
        except OSError as exc:
            raise OutputError(f"writing {path / PART_JSON}: {exc.strerror or exc}") from None

    def _open(self, name: str, mode: str) -> IO[Any]:
        try:
            f = _open_file(self.path / name, mode)
        except OSError as exc:
            self.abandon()
            raise OutputError(f"cannot write {self.path / name}: {exc.strerror or exc}") from None
        self._files[name] = f
        return f

    def _write(self, f: IO[Any], name: str, data: Any) -> None:
        try:
            f.write(data)
        except OSError as exc:
            raise OutputError(f"writing {self.path / name}: {exc.strerror or exc}") from None
        self.bytes += len(data)

    def capture(self, data: bytes) -> None:
        self._write(self.capture_file, "capture.bin", data)

    def _count(self, msg: Message, host_time_s: float | None) -> None:
        name = msg.NAME
        self.frames[name] = self.frames.get(name, 0) + 1
        s = self.seq.get(name)
        if s is None:
            self.seq[name] = [msg.seq, msg.seq]
        else:
            s[1] = msg.seq
        if host_time_s is not None:
            if not self.host_time:
                self.host_time = [host_time_s, host_time_s]
            self.host_time[1] = host_time_s

    def write(self, msg: Message, host_time_s: float | None, derived: bool = True) -> None:
        self._count(msg, host_time_s)
        tm = type(msg)
        if tm is Event:
            rec = {"host_time_s": host_time_s, "source": "device", **asdict(msg)}
            self._write(self.events, "events.jsonl", json.dumps(rec) + "\n")
        elif not derived:
            self.paused_frames += 1
        elif tm is Pose or tm is PoseV2:
            self._write(self.pose, "pose.csv", _POSE_ROWS[tm](msg, _host_time(host_time_s)))
        elif tm is Status:
            rec = {"host_time_s": host_time_s, **asdict(msg)}
            self._write(self.status, "status.jsonl", json.dumps(_jsonable(rec)) + "\n")
        elif tm is Raw:
            if self.raw is None:
                self.raw = self._open("raw.csv", "w")
                self._write(self.raw, "raw.csv", ",".join(RAW_COLUMNS) + "\n")
            self._write(self.raw, "raw.csv", _RAW_ROW(msg, _host_time(host_time_s)))
        elif tm is RawArray:
            if self.raw_array is None:
                self.raw_array = self._open("raw_array.csv", "w")
                self._write(self.raw_array, "raw_array.csv", ",".join(RAW_ARRAY_COLUMNS) + "\n")
            self._write(self.raw_array, "raw_array.csv",
                        _RAW_ARRAY_ROW(msg, _host_time(host_time_s)))

    def host_event(self, kind: str, text: str, host_time_s: float) -> None:
        """A record from the logger itself (link, disk, retention), beside the device's events."""
        rec = {"host_time_s": host_time_s, "source": "host", "kind": kind, "text": text}
        self._write(self.events, "events.jsonl", json.dumps(rec) + "\n")

    def flush(self) -> None:
        for name, f in self._files.items():
            try:
                f.flush()
            except OSError as exc:
                raise OutputError(f"writing {self.path / name}: {exc.strerror or exc}") from None

    def close(self, reason: str, closed_s: float, extra: dict[str, Any]) -> None:
        """Flush and fsync every file, then mark the part closed (part.json, fsynced)."""
        self.flush()
        for name, f in self._files.items():
            try:
                os.fsync(f.fileno())
            except OSError as exc:
                raise OutputError(f"syncing {self.path / name}: {exc.strerror or exc}") from None
        self.abandon()
        self.meta.update(
            state="closed", reason=reason, closed_s=closed_s, closed_utc=_utc(closed_s),
            frames=self.frames, seq=self.seq,
            host_time_s=self.host_time or None, derived_paused_frames=self.paused_frames,
            bytes={n: (self.path / n).stat().st_size for n in DATA_FILES
                   if (self.path / n).exists()},
            **extra,
        )  # fmt: skip
        try:
            _write_json_atomic(self.path / PART_JSON, self.meta)
            _fsync_dir(self.path)
        except OSError as exc:
            raise OutputError(f"writing {self.path / PART_JSON}: {exc.strerror or exc}") from None

    def abandon(self) -> None:
        """Close the files without marking the part closed (after a write failed)."""
        for name, f in self._files.items():
            try:
                f.close()
            except OSError as exc:
                log.debug("closing %s: %s", self.path / name, exc)  # already reported by flush
        self._files = {}


class _Converter:
    """Writes the Parquet files of closed parts on a thread of its own, so that the read loop
    never waits for it (a closed part's files no longer change)."""

    def __init__(self) -> None:
        from host import parquet  # raises ImportError without the extra

        self._convert = parquet.convert_part
        self._q: queue.Queue[tuple[Path, bool] | None] = queue.Queue()
        self.failures: queue.Queue[str] = queue.Queue()
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="parquet", daemon=True)
        self._thread.start()

    def submit(self, part: Path, backlog: bool = False) -> None:
        """``backlog``: a part from before this run (skipped at stop, done at the next start)."""
        self._q.put((part, backlog))

    def _run(self) -> None:
        while (item := self._q.get()) is not None:
            part, backlog = item
            if backlog and self._stopping:
                continue
            try:
                self._convert(part)
            except Exception as exc:  # noqa: BLE001 - reported as an event, the CSV is kept
                self.failures.put(f"{part}: {type(exc).__name__}: {exc}")

    def close(self) -> None:
        """Finish the parts this run closed; leave the backlog to the next start."""
        self._stopping = True
        self._q.put(None)
        self._thread.join()


@dataclass
class WriterOptions:
    schedule: Schedule = field(default_factory=Schedule)
    max_part_bytes: int = 0  # 0 = no size limit
    append: bool = False  # add parts to a folder that already holds some
    parquet: bool = False
    min_free_bytes: int = 0  # free-space floor of the low-disk guard, 0 = off
    retain_days: float = 0.0  # delete closed parts older than this, 0 = keep everything
    mode: str = "record"


class SessionWriter:
    """Writes a session folder part by part. ``ingest(data, host_time)`` takes bytes as read:
    they go to the open part's ``capture.bin``, their frames to its derived files; a part due
    to end (schedule, size) ends at the next frame delimiter, so no frame is split. Raises
    OutputError (one line, naming the file). ``notify`` receives one-line messages for stderr."""

    def __init__(
        self,
        out: Path,
        options: WriterOptions | None = None,
        *,
        clock: Clock | None = None,
        notify: Callable[[str], None] | None = None,
        free_bytes: Callable[[Path], int] | None = None,
    ) -> None:
        self.out = Path(out)
        self.opt = options or WriterOptions()
        self.clock = clock or SystemClock()
        self.notify = notify or (lambda text: None)
        self._free_bytes = free_bytes or (lambda p: shutil.disk_usage(p).free)
        self.decoder = Decoder()
        self.run_id = uuid.uuid4().hex[:12]
        self.latest_pose: Pose | None = None
        self.parts_written: list[int] = []
        self.part: PartWriter | None = None
        self._lock_fd = -1
        self._converter: _Converter | None = None
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create output folder {out}: {exc.strerror or exc}") from None
        self._refuse_existing()  # before the lock: a refused folder is left as it was
        self._lock()
        try:
            existing = list_parts(self.out)
            self._refuse_existing()
            if self.opt.parquet:
                self._converter = _Converter()
            self._next_number = max((p.number for p in existing), default=0) + 1
            self.paused = False
            self._next_guard = -math.inf
            self._due: str | None = None
            self._at_frame_start = True
            self._recover(existing)
            self._open_part()
        except BaseException:
            self.close(None)
            raise

    # --- folder-level ------------------------------------------------------------------------

    def _refuse_existing(self) -> None:
        if (self.out / "pose.csv").exists():
            raise OutputError(f"{self.out} already holds a session (pose.csv); choose another --out")
        n = len(list_parts(self.out))
        if n and not self.opt.append:
            raise OutputError(
                f"{self.out} already holds a session ({n} parts); choose another --out, or "
                "--append to add parts to it"
            )

    def _lock(self) -> None:
        try:
            fd = os.open(self.out / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OutputError(f"cannot write {self.out / LOCK_FILE}: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise OutputError(f"{self.out} is being written by another telemetry-log") from None
        self._lock_fd = fd

    def _recover(self, existing: list[PartInfo]) -> None:
        """Parts left open by a killed logger are marked ``recovered`` (their files untouched);
        closed parts without Parquet get it now."""
        for p in existing:
            if p.state == "open":
                meta = dict(p.meta)
                meta.update(state="recovered", reason="found open at the next start",
                            recovered_by=self.run_id,
                            bytes={n: (p.path / n).stat().st_size for n in DATA_FILES
                                   if (p.path / n).exists()})  # fmt: skip
                try:
                    _write_json_atomic(p.path / PART_JSON, meta)
                except OSError as exc:
                    raise OutputError(f"writing {p.path / PART_JSON}: {exc.strerror}") from None
                self.notify(f"part {p.path.relative_to(self.out)} was left open (logger killed?): "
                            "marked recovered, its files kept as they are")  # fmt: skip
            if self._converter is not None and p.state in ("open", "closed", "recovered") \
                    and not (p.path / "pose.parquet").exists():  # fmt: skip
                self._converter.submit(p.path, backlog=True)

    def _open_part(self) -> None:
        now = self.clock.time()
        date = self.opt.schedule.local(now).date().isoformat()
        n = self._next_number
        self._next_number += 1
        path = self.out / f"date={date}" / f"part={n:06d}"
        self.part = PartWriter(path, n, date, now, {"run": self.run_id, "mode": self.opt.mode})
        self.parts_written.append(n)
        self._ends_at = self.opt.schedule.next_boundary(now)
        self._stats0 = self.decoder.stats.as_dict()
        self._at_frame_start = True
        self._due = None
        if self.paused:
            self.part.host_event("disk-low", "derived files still paused (capture.bin kept)", now)
        self._next_guard = -math.inf  # look at the disk at every new part
        self._apply_retention(now)

    def _close_part(self, reason: str) -> None:
        part, self.part = self.part, None
        if part is None:
            return
        part.close(reason, self.clock.time(),
                   {"decoder": _counter_delta(self.decoder.stats.as_dict(), self._stats0)})
        if self._converter is not None:
            if self.paused:
                self.notify(f"{part.path}: no Parquet while the disk is low (made at a later start)")
            else:
                self._converter.submit(part.path)

    def rotate(self, reason: str) -> None:
        """End the open part (complete, fsynced) and open the next."""
        self._close_part(reason)
        self._open_part()

    def _apply_retention(self, now: float) -> None:
        if not self.opt.retain_days:
            return
        limit = now - self.opt.retain_days * 86400.0
        removed = []
        for p in list_parts(self.out):
            closed = p.meta.get("closed_s")
            if (self.part is not None and p.path == self.part.path) or p.state not in (
                "closed", "recovered") or not isinstance(closed, int | float) or closed >= limit:
                continue  # fmt: skip
            shutil.rmtree(p.path, ignore_errors=True)
            removed.append(p.name)
            try:
                p.path.parent.rmdir()  # the date folder, once empty
            except OSError:
                pass
        if removed:
            text = (f"removed {len(removed)} parts older than {self.opt.retain_days:g} days: "
                    + ", ".join(removed))  # fmt: skip
            self.host_event("retention", text, now)
            self.notify(text)

    def _check_disk(self) -> None:
        floor = self.opt.min_free_bytes
        if not floor or self.part is None:
            return
        mono = self.clock.monotonic()
        if mono < self._next_guard:
            return
        self._next_guard = mono + GUARD_PERIOD_S
        try:
            free = self._free_bytes(self.out)
        except OSError as exc:
            log.debug("free space of %s: %s", self.out, exc)
            return
        resume_at = floor + max(floor // 10, 16 << 20)  # hysteresis: no flapping at the floor
        mb = 1 << 20
        if not self.paused and free < floor:
            self.paused = True
            text = (f"free space {free / mb:.0f} MB below the floor {floor / mb:.0f} MB: pose, "
                    "status, raw and Parquet files paused, capture.bin kept (replay it later)")
        elif self.paused and free >= resume_at:
            self.paused = False
            text = f"free space {free / mb:.0f} MB: derived files resumed"
        else:
            return
        self.host_event("disk-low" if self.paused else "disk-ok", text, self.clock.time())
        self.part.flush()
        self.notify(text)

    # --- bytes in --------------------------------------------------------------------------

    def _take(self, data: bytes, host_time_s: float | None) -> None:
        part = self.part
        assert part is not None
        part.capture(data)
        derived = not self.paused
        for msg in self.decoder.feed(data):
            part.write(msg, host_time_s, derived)
            if isinstance(msg, Pose):
                self.latest_pose = msg
        self._at_frame_start = data.endswith(b"\0")

    def _rotation_due(self) -> str | None:
        if self.clock.time() >= self._ends_at:
            return "time"
        if self.opt.max_part_bytes and self.part is not None \
                and self.part.bytes >= self.opt.max_part_bytes:  # fmt: skip
            return "size"
        return None

    def ingest(self, data: bytes, host_time_s: float | None) -> None:
        if not data:
            return
        due = self._due or self._rotation_due()
        if due is not None:
            if not self._at_frame_start:
                i = data.find(b"\0")
                if i < 0:  # still inside a frame: it stays in this part
                    self._due = due
                    self._take(data, host_time_s)
                    return
                self._take(data[: i + 1], host_time_s)
                data = data[i + 1 :]
            self.rotate(due)
        if data:
            self._take(data, host_time_s)

    def tick(self) -> None:
        """Between reads: the disk guard, failed conversions, and a due part end that needs no
        more bytes (an idle link still gets its hourly parts)."""
        self._check_disk()
        if self._converter is not None:
            while not self._converter.failures.empty():
                text = f"Parquet not written for {self._converter.failures.get()}"
                self.host_event("parquet-failed", text, self.clock.time())
                self.notify(text)
        if self.part is not None and self._at_frame_start:
            due = self._due or self._rotation_due()
            if due is not None:
                self.rotate(due)

    def resync(self) -> None:
        """The link was lost: drop the decoder's partial frame. Nothing will complete it, so
        the part may end here (an unplugged link still gets its parts on the hour)."""
        self.decoder.resync()
        self._at_frame_start = True

    def host_event(self, kind: str, text: str, host_time_s: float) -> None:
        if self.part is not None:
            self.part.host_event(kind, text, host_time_s)

    def flush(self) -> None:
        if self.part is not None:
            self.part.flush()

    def write_session_json(self, info: dict[str, Any]) -> None:
        path = self.out / "session.json"
        try:
            _write_json_atomic(path, {**info, "run": self.run_id, "parts": self.parts_written})
        except OSError as exc:
            raise OutputError(f"writing {path}: {exc.strerror or exc}") from None

    def close(self, reason: str | None = "stop") -> None:
        """Close the open part (``reason`` None: after a failure, leave it marked open for the
        next start to recover), wait for the Parquet files, release the folder."""
        try:
            if self.part is not None:
                if reason is None:
                    self.part.abandon()
                    self.part = None
                else:
                    self._close_part(reason)
        finally:
            if self._converter is not None:
                self._converter.close()
                self._converter = None
            if self._lock_fd >= 0:
                os.close(self._lock_fd)
                self._lock_fd = -1


# --- reading ---------------------------------------------------------------------------------


@dataclass
class PartInfo:
    path: Path
    number: int
    date: str
    meta: dict[str, Any]

    @property
    def state(self) -> str:
        return str(self.meta.get("state", "open"))

    @property
    def name(self) -> str:
        return f"{self.path.parent.name}/{self.path.name}" if self.number else self.path.name


def list_parts(session_dir: str | os.PathLike[str]) -> list[PartInfo]:
    """The parts of a session folder in order. A folder written by an earlier logger (files at
    the top, no parts) is one part numbered 0, state ``legacy``."""
    d = Path(session_dir)
    out = []
    for date_dir in d.glob("date=*"):
        dm = _DATE_RE.search(date_dir.name)
        if not dm or not date_dir.is_dir():
            continue
        for p in date_dir.glob("part=*"):
            m = _PART_RE.search(p.name)
            if not m or not p.is_dir():
                continue
            meta: dict[str, Any] = {}
            try:
                meta = json.loads((p / PART_JSON).read_text())
            except (OSError, json.JSONDecodeError) as exc:
                log.debug("%s: %s", p / PART_JSON, exc)  # killed before part.json: open
            out.append(PartInfo(p, int(m.group(1)), dm.group(1), meta))
    out.sort(key=lambda p: p.number)
    if not out and (d / "pose.csv").exists():
        out.append(PartInfo(d, 0, "", {"state": "legacy"}))
    return out


def capture_bytes(session_dir: str | os.PathLike[str]) -> int | None:
    """Bytes in all the parts' capture.bin files (None while there is no part yet)."""
    parts = list_parts(session_dir)
    if not parts:
        return None
    return sum((p.path / "capture.bin").stat().st_size for p in parts
               if (p.path / "capture.bin").exists())  # fmt: skip


def _complete_lines(f: IO[str], n: int) -> tuple[list[str], bool]:
    """Up to ``n`` lines; a last line without its newline (a killed logger's) is dropped.
    Returns (lines, more may follow)."""
    lines = list(itertools.islice(f, n))
    more = len(lines) == n
    if lines and not lines[-1].endswith("\n"):
        lines.pop()
        more = False
    return lines, more


def iter_csv_chunks(
    path: Path, columns: tuple[str, ...], rows: int = CHUNK_ROWS
) -> Iterator[dict[str, np.ndarray]]:
    """Columns of a pose.csv / raw.csv by name, ``rows`` rows at a time (float64, the integer
    columns int64). A file of an earlier logger, whose header is a leading part of ``columns``
    (pose v1 only, no sd or version columns), reads with the missing columns NaN and
    ``version`` 1. Raises SessionError."""
    try:
        with open(path) as f:
            header = tuple(f.readline().strip().split(","))
            if header != columns[: len(header)] or len(header) < 2:
                raise SessionError(f"{path}: header is not a telemetry-log {path.name} header")
            missing = columns[len(header) :]
            lineno = 2
            while True:
                lines, more = _complete_lines(f, rows)
                if lines:
                    try:
                        data = np.loadtxt(lines, delimiter=",", ndmin=2)
                    except ValueError as exc:
                        raise SessionError(f"{path} near line {lineno}: {exc}") from None
                    if data.shape[1] != len(header):
                        raise SessionError(f"{path} near line {lineno}: {data.shape[1]} "
                                           f"columns, the header has {len(header)}")  # fmt: skip
                    chunk = {name: data[:, i] for i, name in enumerate(header)}
                    for name in missing:
                        chunk[name] = np.full(len(data), _MISSING.get(name, np.nan))
                    for k in _INT_COLUMNS:
                        if k in chunk:
                            chunk[k] = chunk[k].astype(np.int64)
                    yield chunk
                    lineno += len(lines)
                if not more:
                    return
    except OSError as exc:
        raise SessionError(f"cannot read {path}: {exc.strerror or exc}") from None


def iter_pose(
    session_dir: str | os.PathLike[str], rows: int = CHUNK_ROWS
) -> Iterator[tuple[PartInfo, dict[str, np.ndarray]]]:
    """(part, chunk of pose columns) over the whole session in order, in bounded memory."""
    for p in list_parts(session_dir):
        if (p.path / "pose.csv").exists():
            for chunk in iter_csv_chunks(p.path / "pose.csv", POSE_COLUMNS, rows):
                yield p, chunk


def load_pose(session_dir: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """All pose rows of a session at once, columns by name (POSE_COLUMNS; memory grows with
    the session: long sessions use ``iter_pose``). ``host_time_s`` is NaN for a replayed
    session. Raises SessionError."""
    d = Path(session_dir)
    parts = list_parts(d)
    if not parts:
        raise SessionError(f"{d} is not a session folder (no parts, no pose.csv)")
    chunks = [c for _, c in iter_pose(d)]
    if not chunks:
        return {k: np.zeros(0, np.int64 if k in _INT_COLUMNS else float) for k in POSE_COLUMNS}
    return {k: np.concatenate([c[k] for c in chunks]) for k in POSE_COLUMNS}


def iter_jsonl(path: Path) -> Iterator[dict[str, Any]]:
    """The records of one JSONL file; a half-written last line of a killed logger is skipped."""
    if not path.exists():
        return
    with open(path) as f:
        for lineno, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                yield json.loads(line)
            except json.JSONDecodeError:
                if line.endswith("\n"):  # anything but a cut-off last line is worth a word
                    log.warning("%s line %d: not JSON, skipped", path, lineno)


def iter_records(session_dir: str | os.PathLike[str], name: str) -> Iterator[dict[str, Any]]:
    """The records of every part's ``name`` (``status.jsonl``, ``events.jsonl``) in order."""
    for p in list_parts(session_dir):
        yield from iter_jsonl(p.path / name)


def load_events(session_dir: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The records of the session's events (device events and the host's own records, told
    apart by ``"source"``)."""
    return list(iter_records(session_dir, "events.jsonl"))


# --- summary ---------------------------------------------------------------------------------

_SEQ_MOD = 1 << 32
_SEQ_HALF = 1 << 31


@dataclass
class Segment:
    """One run of the pose sequence (a sender restart, i.e. a backward jump, starts the next)."""

    first_seq: int
    first_t_s: float
    frames: int = 0
    last_seq: int = 0
    last_t_s: float = 0.0
    lost: int = 0
    duplicates: int = 0
    path_length_m: float = 0.0
    max_speed_mps: float = -math.inf
    aligned: int = 0
    degraded: int = 0
    overrun: int = 0
    zupt: int = 0
    last_hpr_deg: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    last_d_enu_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)

    @property
    def duration_s(self) -> float:
        return (self.last_t_s - self.first_t_s) % (_SEQ_MOD / 1000.0)  # t_ms wraps too

    def as_dict(self) -> dict[str, Any]:
        d = self.duration_s
        return {
            "first_seq": self.first_seq, "last_seq": self.last_seq, "frames": self.frames,
            "duration_s": d, "rate_hz": (self.frames - 1) / d if d > 0 else math.nan,
            "lost": self.lost, "duplicates": self.duplicates,
            "path_length_m": self.path_length_m, "max_speed_mps": self.max_speed_mps,
        }  # fmt: skip


class PoseStats:
    """Pose statistics fed chunk by chunk (memory independent of the session's length)."""

    def __init__(self) -> None:
        self.segments: list[Segment] = []
        self._prev: tuple[int, np.ndarray] | None = None  # last seq, last d_enu
        # The filter's figures, from pose v2 rows only (a v1 row has none).
        self.v2_frames = 0
        self.last_sd = (math.nan, math.nan, math.nan)
        self.max_sd = [math.nan, math.nan, math.nan]
        self.filter_intervals = 0
        self.acted = {name: 0 for name, _bit in AIDING_BITS}

    def _add_filter(self, c: dict[str, np.ndarray]) -> None:
        v2 = c["version"] >= 2
        n = int(v2.sum())
        if not n:
            return
        self.v2_frames += n
        for j, k in enumerate(SD_COLUMNS):
            x = c[k][v2]
            if not np.all(np.isnan(x)):
                m = float(np.nanmax(x))
                self.max_sd[j] = m if math.isnan(self.max_sd[j]) else max(self.max_sd[j], m)
        self.last_sd = tuple(float(c[k][v2][-1]) for k in SD_COLUMNS)  # type: ignore[assignment]
        f = c["flags"][v2]
        self.filter_intervals += int(np.sum((f & FILTER_EPOCH) != 0))
        for name, bit in AIDING_BITS:
            self.acted[name] += int(np.sum((f & bit) != 0))

    def add(self, c: dict[str, np.ndarray]) -> None:
        n = len(c["seq"])
        if not n:
            return
        self._add_filter(c)
        seq = c["seq"]
        d = np.column_stack([c["d_e_m"], c["d_n_m"], c["d_u_m"]])
        if self._prev is None:
            dseq = np.concatenate([[_SEQ_HALF], np.diff(seq) % _SEQ_MOD])
            step = np.concatenate([[0.0], np.sqrt(np.sum(np.diff(d, axis=0) ** 2, axis=1))])
        else:
            dseq = np.diff(np.concatenate([[self._prev[0]], seq])) % _SEQ_MOD
            dd = np.diff(np.vstack([self._prev[1], d]), axis=0)
            step = np.sqrt(np.sum(dd**2, axis=1))
        new = dseq >= _SEQ_HALF  # a backward jump (or the very first row)
        step[new] = 0.0
        lost = np.where(~new & (dseq > 1), dseq - 1, 0)
        speed = np.sqrt(c["v_e_mps"] ** 2 + c["v_n_mps"] ** 2 + c["v_u_mps"] ** 2)
        flags = c["flags"]
        t = c["t_s"]
        # Pieces of this chunk: each starts a segment, except a first piece continuing the last.
        cuts = sorted({0, n, *np.flatnonzero(new).tolist()})
        for a, b in itertools.pairwise(cuts):
            if new[a]:
                self.segments.append(Segment(int(seq[a]), float(t[a])))
            s = self.segments[-1]
            s.frames += b - a
            s.last_seq, s.last_t_s = int(seq[b - 1]), float(t[b - 1])
            s.lost += int(lost[a:b].sum())
            s.duplicates += int(np.sum(~new[a:b] & (dseq[a:b] == 0)))
            s.path_length_m += float(step[a:b].sum())
            if np.any(np.isfinite(speed[a:b])):
                s.max_speed_mps = max(s.max_speed_mps, float(np.nanmax(speed[a:b])))
            f = flags[a:b]
            s.aligned += int(np.sum((f & ALIGNED) != 0))
            s.degraded += int(np.sum((f & DEGRADED) != 0))
            s.overrun += int(np.sum((f & OVERRUN) != 0))
            s.zupt += int(np.sum((f & ZUPT) != 0))
            s.last_hpr_deg = (float(c["heading_deg"][b - 1]), float(c["pitch_deg"][b - 1]),
                              float(c["roll_deg"][b - 1]))  # fmt: skip
            s.last_d_enu_m = tuple(float(x) for x in d[b - 1])  # type: ignore[assignment]
        self._prev = (int(seq[-1]), d[-1])

    def totals(self) -> dict[str, Any]:
        segs = self.segments
        n = sum(s.frames for s in segs)
        out: dict[str, Any] = {"pose_frames": n, "segments": len(segs)}
        if not n:
            return out
        dur = sum(s.duration_s for s in segs)
        intervals = sum(s.frames - 1 for s in segs)
        last = segs[-1]
        out.update(
            duration_s=dur,
            rate_hz=intervals / dur if dur > 0 else math.nan,
            pose_lost=sum(s.lost for s in segs),
            duplicates=sum(s.duplicates for s in segs),
            seq_resets=len(segs) - 1,
            aligned_fraction=sum(s.aligned for s in segs) / n,
            degraded_frames=sum(s.degraded for s in segs),
            overrun_frames=sum(s.overrun for s in segs),
            zupt_frames=sum(s.zupt for s in segs),
            path_length_m=sum(s.path_length_m for s in segs),
            max_speed_mps=max(s.max_speed_mps for s in segs),
            final_heading_deg=last.last_hpr_deg[0],
            final_pitch_deg=last.last_hpr_deg[1],
            final_roll_deg=last.last_hpr_deg[2],
            final_d_enu_m=list(last.last_d_enu_m),
            segment_list=[s.as_dict() for s in segs],
            pose_v2_frames=self.v2_frames,
        )
        if self.v2_frames:
            k = self.filter_intervals
            out.update(
                final_sd=list(self.last_sd),  # horizontal m, height m, heading deg
                max_sd=list(self.max_sd),
                filter_intervals=k,
                aiding_fraction={n: (a / k if k else math.nan) for n, a in self.acted.items()},
            )
        return out


def _add_counters(total: dict[str, Any], part: dict[str, Any]) -> None:
    for k, v in part.items():
        if isinstance(v, dict):
            sub = total.setdefault(k, {})
            for n, c in v.items():
                sub[n] = sub.get(n, 0) + c
        elif isinstance(v, int):
            total[k] = total.get(k, 0) + v


def summarize(session_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Statistics of a session folder, for the whole and per part, read part by part (what
    ``telemetry-log summary`` prints)."""
    d = Path(session_dir)
    parts = list_parts(d)
    if not parts:
        raise SessionError(f"{d} is not a session folder (no parts, no pose.csv)")
    whole = PoseStats()
    s: dict[str, Any] = {"folder": str(d)}
    status_frames = 0
    last_status: dict[str, Any] | None = None
    jit_max: float | None = None
    kinds: dict[str, int] = {}
    link: dict[str, Any] = {}
    part_rows = []
    capture = 0
    for p in parts:
        ps = PoseStats()
        if (p.path / "pose.csv").exists():
            for chunk in iter_csv_chunks(p.path / "pose.csv", POSE_COLUMNS):
                whole.add(chunk)
                ps.add(chunk)
        n_status = 0
        for r in iter_jsonl(p.path / "status.jsonl"):
            n_status += 1
            last_status = r
            j = r.get("jitter_ms_max")
            if isinstance(j, float):
                jit_max = j if jit_max is None else max(jit_max, j)
        status_frames += n_status
        for e in iter_jsonl(p.path / "events.jsonl"):
            key = e.get("kind", "?") if e.get("source") != "host" else f"host:{e.get('kind')}"
            kinds[key] = kinds.get(key, 0) + 1
        if isinstance(p.meta.get("decoder"), dict):
            _add_counters(link, p.meta["decoder"])
        cap = p.path / "capture.bin"
        nbytes = cap.stat().st_size if cap.exists() else 0
        capture += nbytes
        t = ps.totals()
        part_rows.append({
            "name": p.name, "state": p.state, "reason": p.meta.get("reason"),
            "opened_utc": p.meta.get("opened_utc"), "closed_utc": p.meta.get("closed_utc"),
            "pose_frames": t["pose_frames"], "segments": t["segments"],
            "pose_lost": t.get("pose_lost", 0), "duration_s": t.get("duration_s", 0.0),
            "status_frames": n_status, "capture_bytes": nbytes,
            "paused_frames": p.meta.get("derived_paused_frames", 0),
            "parquet": (p.path / "pose.parquet").exists(),
        })  # fmt: skip
    s.update(whole.totals())
    s["parts"] = part_rows
    s["status_frames"] = status_frames
    if last_status is not None:
        s["last_status"] = {
            k: last_status.get(k)
            for k in ("lat_deg", "lon_deg", "h_m", "unit_health", "overruns", "frames_dropped",
                      "gyro_bias_rps", "accel_bias_mps2", "odometer_scale", "gated")
        }  # fmt: skip
        s["max_jitter_ms"] = jit_max
    s["events"] = kinds
    if not link and (d / "session.json").exists():  # a folder from an earlier logger
        try:
            link = json.loads((d / "session.json").read_text()).get("decoder") or {}
        except (OSError, json.JSONDecodeError) as exc:
            log.warning("%s unreadable: %s", d / "session.json", exc)
    s["link"] = link or None
    s["capture_bytes"] = capture
    return s


def format_summary(s: dict[str, Any]) -> str:
    lines = [f"session {s['folder']}"]
    parts = s.get("parts", [])
    states: dict[str, int] = {}
    for p in parts:
        states[p["state"]] = states.get(p["state"], 0) + 1
    lines.append(f"  parts           {len(parts)} ("
                 + ", ".join(f"{n} {k}" for k, n in sorted(states.items())) + ")")  # fmt: skip
    lines.append(f"  pose frames     {s['pose_frames']}")
    if s["pose_frames"]:
        e, nn, u = s["final_d_enu_m"]
        lines += [
            (f"  segments        {s['segments']} (a new one at each restart of the sender's "
            "sequence)"),
            f"  duration        {s['duration_s']:.3f} s at {s['rate_hz']:.2f} Hz"
            + (" (sums over the segments)" if s["segments"] > 1 else ""),
            (f"  pose lost       {s['pose_lost']} (sequence resets {s['seq_resets']}, "
            f"duplicates {s['duplicates']})"),
            (
                f"  aligned         {100 * s['aligned_fraction']:.1f} % of frames; degraded "
                f"{s['degraded_frames']}, overrun {s['overrun_frames']}, ZUPT {s['zupt_frames']}"
            ),
            (
                f"  final attitude  heading {s['final_heading_deg']:.3f}°  pitch "
                f"{s['final_pitch_deg']:.3f}°  roll {s['final_roll_deg']:.3f}°"
            ),
            f"  final position  E {e:.3f} m  N {nn:.3f} m  U {u:.3f} m",
            f"  path length     {s['path_length_m']:.3f} m, max speed {s['max_speed_mps']:.3f} m/s",
        ]
        if s.get("pose_v2_frames"):
            fs, ms = s["final_sd"], s["max_sd"]
            lines.append(
                f"  filter 1σ       at the end: horizontal {fs[0]:.3g} m, height {fs[1]:.3g} m, "
                f"heading {fs[2]:.3g}°; max {ms[0]:.3g} m, {ms[1]:.3g} m, {ms[2]:.3g}° "
                f"(pose v2 frames {s['pose_v2_frames']} of {s['pose_frames']})"
            )
            fr = s["aiding_fraction"]
            lines.append(
                "  aiding acted    "
                + ", ".join(f"{k} {100 * v:.1f} %" for k, v in fr.items())
                + f" of {s['filter_intervals']} filter intervals"
            )
    lines.append(f"  status frames   {s['status_frames']}")
    if s.get("last_status"):
        ls = s["last_status"]
        lines.append(
            f"  last status     lat {ls['lat_deg']} lon {ls['lon_deg']} h {ls['h_m']} m, "
            f"unit health {ls['unit_health']}, overruns {ls['overruns']}, "
            f"frames dropped {ls['frames_dropped']}, max jitter {s['max_jitter_ms']} ms"
        )
        if ls.get("gyro_bias_rps") is not None:

            def num(x: Any) -> str:
                return f"{x:.3g}" if isinstance(x, float) else str(x)

            g = ", ".join(num(x) for x in ls["gyro_bias_rps"])
            a = ", ".join(num(x) for x in ls["accel_bias_mps2"] or ())
            lines.append(
                f"  filter          gyro bias ({g}) rad/s, accel bias ({a}) m/s², odometer "
                f"scale {num(ls['odometer_scale'])}, gated zupt/nhc/odometer/fixes "
                + "/".join(str(x) for x in ls["gated"] or ())
            )
    ev = ", ".join(f"{k} {v}" for k, v in sorted(s["events"].items())) or "none"
    lines.append(f"  events          {ev}")
    link = s.get("link")
    if link:
        lines.append(
            f"  link            {link.get('bytes', 0)} bytes, {link.get('frames', 0)} frames, "
            f"CRC errors {link.get('crc_errors', 0)}, COBS errors {link.get('cobs_errors', 0)}, "
            f"oversize {link.get('oversize', 0)}, unknown type {link.get('unknown_type', 0)}, "
            f"newer version {link.get('newer_version', 0)}, malformed {link.get('malformed', 0)}"
        )
    lines.append(f"  capture.bin     {s['capture_bytes']} bytes in {len(parts)} parts")
    if s["pose_frames"] and s["segments"] > 1:
        lines.append("  segment  first seq   last seq     frames   duration s   rate Hz    lost"
                     "   path m")  # fmt: skip
        for i, g in enumerate(s["segment_list"], 1):
            lines.append(
                f"  {i:7d} {g['first_seq']:10d} {g['last_seq']:10d} {g['frames']:10d} "
                f"{g['duration_s']:12.3f} {g['rate_hz']:9.2f} {g['lost']:7d} "
                f"{g['path_length_m']:8.3f}"
            )
    if len(parts) > 1 or (parts and parts[0]["state"] != "legacy"):
        lines.append("  part                          state      opened (UTC)          "
                     "pose frames  lost  segs  status  capture B  parquet")  # fmt: skip
        for p in parts:
            note = f"  paused {p['paused_frames']}" if p["paused_frames"] else ""
            lines.append(
                f"  {p['name']:<29} {p['state']:<10} {p['opened_utc'] or '-':<21} "
                f"{p['pose_frames']:11d} {p['pose_lost']:5d} {p['segments']:5d} "
                f"{p['status_frames']:7d} {p['capture_bytes']:10d}  "
                f"{'yes' if p['parquet'] else 'no'}{note}"
            )
    return "\n".join(lines)
