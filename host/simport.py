"""A simulated serial link for the logger: a sender of 100 Hz pose and 1 Hz status frames on a
virtual clock, behind pyserial's read/in_waiting/close. ``telemetry_log.main(argv,
clock=link.clock, opener=link.open)`` then records a day in minutes through the logger's own
record path (benchmarks/bench_logger.py, tests/host/test_rotation.py)."""

from __future__ import annotations

import math
import random

from host.clock import VirtualClock
from protocol import Pose, Status, encode, make_flags

_FLAGS = make_flags(aligned=True, units_healthy=0xF)


class SimulatedLink:
    """Sends ``duration_s`` of frames, ``chunk_s`` at a time (the clock advances by ``chunk_s``
    when the next chunk is made), then idles like a quiet port. ``restart_at_s``: the sender
    restarts (sequence and t_ms from 0) at those times. ``split``: reads return random lengths,
    so frames straddle reads. ``sent_seqs`` keeps every pose sequence number sent (only with
    ``keep_seqs``; a day is 8.64 M of them)."""

    def __init__(
        self,
        t0: float,
        duration_s: float,
        *,
        rate_hz: float = 100.0,
        status_hz: float = 1.0,
        chunk_s: float = 0.5,
        restart_at_s: tuple[float, ...] = (),
        split: bool = False,
        seed: int = 0,
        keep_seqs: bool = False,
    ) -> None:
        self.clock = VirtualClock(t0)
        self.duration_s = duration_s
        self.rate_hz = rate_hz
        self.status_hz = status_hz
        self.chunk_s = chunk_s
        self.restarts = sorted(restart_at_s)
        self.rng = random.Random(seed) if split else None
        self.keep_seqs = keep_seqs
        self.sent_seqs: list[int] = []
        self.pose_sent = 0
        self.bytes_sent = 0
        self._buf = b""
        self._k = 0  # pose frames made since the sender's last start
        self._t_sent = 0.0  # virtual seconds of frames made
        self._status_seq = 0
        self._t_start = 0.0
        self.opened = 0

    def open(self, port: str, baud: int) -> SimulatedLink:
        self.opened += 1
        return self

    @property
    def done(self) -> bool:
        return self._t_sent >= self.duration_s and not self._buf

    def _make_chunk(self) -> bytes:
        # The sender's time follows the clock (idle reads move it too), a chunk at a time.
        t1 = min(max(self._t_sent, self.clock.elapsed) + self.chunk_s, self.duration_s)
        if self.restarts and self.restarts[0] <= t1:
            t1 = self.restarts.pop(0)
            restart = True
        else:
            restart = False
        out = []
        dt = 1.0 / self.rate_hz
        while self._t_start + self._k * dt < t1 - 1e-9:
            k = self._k
            t_ms = round(k * 1000 * dt)
            # A slow pass along the face: 0.05 m/s north with a small undulation up.
            a = 0.3 * math.sin(0.01 * k * dt)
            out.append(encode(Pose(
                k, t_ms, (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0), (0.0, 0.05, 0.0),
                (0.0, 0.05 * k * dt, 0.2 * math.sin(0.001 * k * dt)), _FLAGS)))  # fmt: skip
            self.pose_sent += 1
            if self.keep_seqs:
                self.sent_seqs.append(k)
            if self.status_hz and k % round(self.rate_hz / self.status_hz) == 0:
                out.append(encode(Status(
                    self._status_seq, t_ms, 34.217, 117.142, -500.0,
                    self.clock.time(), (0, 0, 0, 0), (0.0,) * 3, (0.0,) * 3, 10.0, 0.05, 0.2,
                    0, 0)))  # fmt: skip
                self._status_seq += 1
            self._k += 1
        self.clock.advance(t1 - self.clock.elapsed)
        self._t_sent = t1
        if restart:
            self._k = 0
            self._status_seq = 0
            # the restarted sender's t = 0 is now: shift so that its frames follow on
            self._t_start = t1
        return b"".join(out)

    @property
    def in_waiting(self) -> int:
        if not self._buf and self._t_sent < self.duration_s:
            self._buf = self._make_chunk()
        if self.rng is not None and self._buf:
            return self.rng.randrange(1, len(self._buf) + 1)
        return len(self._buf)

    def read(self, n: int) -> bytes:
        if not self._buf:
            self.clock.advance(0.05)  # a read timeout on a quiet port
            return b""
        data, self._buf = self._buf[:n], self._buf[n:]
        self.bytes_sent += len(data)
        return data

    def close(self) -> None:
        pass
