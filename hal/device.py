"""What every driver shares: the start-up report and the stepwise start-up runner.

A driver's start-up is a generator (``start_steps()``) that yields how long to wait (seconds)
before it may continue, and returns a ``DeviceInfo``. ``start()`` runs it blocking on the
injected clock; ``hal.array`` advances it once per cycle instead, so a 90 ms reset never blocks
the 100 Hz loop.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass
from typing import Protocol

from hal.clock import Clock
from hal.errors import StuckError
from hal.sample import ImuSample

StartSteps = Generator[float, None, "DeviceInfo"]


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """What a unit answered at start-up.

    ``self_test``: True passed, False failed (only when not raised), None skipped.
    """

    part: str
    product_id: int
    serial: int | None
    lot: tuple[int, int] | None
    self_test: bool | None
    crc_enabled: bool
    output_rate_hz: float  # the chip's own output (update) rate, not the rate it is read at


class Driver(Protocol):
    def start_steps(self) -> StartSteps: ...

    def start(self) -> DeviceInfo: ...

    def read(self) -> ImuSample: ...

    def scale_factors(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(gyro, accel) LSB → SI factors per axis that ``read`` multiplies the counts by."""
        ...


DEFAULT_READ_RATE_HZ = 100.0


def run_blocking(steps: StartSteps, clock: Clock) -> DeviceInfo:
    """Run a start-up generator to the end, sleeping on ``clock`` for each requested wait."""
    while True:
        try:
            wait_s = next(steps)
        except StopIteration as stop:
            info: DeviceInfo = stop.value
            return info
        clock.sleep(wait_s)


class StuckDetector:
    """Raises ``StuckError`` when ``limit`` raw reads in a row come back bit-identical: a live
    sensor's noise never repeats that long, frozen output registers do. ``limit=None``: off.
    ``what`` names the reads in the message ("bursts", "samples")."""

    __slots__ = ("_last", "_same", "limit", "what")

    def __init__(self, limit: int | None, what: str) -> None:
        self.limit = limit
        self.what = what
        self._last = b""
        self._same = 0

    def reset(self) -> None:
        self._last = b""
        self._same = 0

    def check(self, raw: bytes) -> None:
        if raw == self._last:
            self._same += 1
            if self.limit is not None and self._same >= self.limit:
                raise StuckError(f"{self._same + 1} bit-identical {self.what}: outputs frozen")
        else:
            self._same = 0
            self._last = raw
