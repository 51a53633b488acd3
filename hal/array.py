"""The IMU array: units from configuration, started together, read together, per-unit health.

``ImuArray(specs, factory, clock)`` opens each unit's bus through ``factory`` (``.spi(bus,
cs, max_speed_hz=, mode=)`` / ``.i2c(bus)``: ``hal.linux.LinuxBusFactory`` or
``hal.fakes.FakeBusFactory``). A failure to open is that unit ABSENT, never the array's.

Samples stay in each unit's own axes; ``rotations[k]`` is ``R_k`` (body → unit axes) and fusion
applies ``R_kᵀ`` (docs/ARCHITECTURE.md).

Recovery without blocking the loop. A unit whose reads fail ``restart_after_errors`` times in a
row (or that never started) gets a restart every ``retry_interval_s``. The restart is the
driver's own start-up generator (``start_steps()``), advanced at most one step per ``read()``
call: the step that writes the reset returns at once with "wait 90 ms", and a later ``read()``
continues once the clock shows the wait elapsed. Each step costs a few register frames, so the
other units' 10 ms cycle is never held up by a reset.
"""

from __future__ import annotations

import enum
import inspect
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from hal.adis16448 import Adis16448
from hal.bus import I2cBus, MuxChannel, SpiBus
from hal.clock import Clock
from hal.device import DEFAULT_READ_RATE_HZ, DeviceInfo, Driver, StartSteps
from hal.errors import ConfigError, CrcError, DeviceNotFoundError, HalError
from hal.mpu import Mpu6050, MpuSpi
from hal.sample import ImuSample, SampleFlag

log = logging.getLogger(__name__)

CHIPS = ("adis16448", "mpu6050", "mpu6500", "mpu9250")
IDENTITY: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
SPI_SPEED_HZ = 1_000_000  # ADIS burst limit and MPU register limit
_BUS_RE = re.compile(r"^(?:spi(\d+)\.(\d+)|i2c-(\d+))$")


def rotation_error(r: Sequence[Sequence[float]], tol: float) -> str | None:
    """Why ``r`` (rows of a 3x3 matrix) is not a proper rotation within ``tol``, or None: every
    element of R·Rᵀ − I and det(R) − 1 within ``tol``. The one check of a mounting rotation
    (configuration, ``UnitSpec`` and fusion each ask it, with their own tolerance)."""
    if len(r) != 3 or any(len(row) != 3 for row in r):
        return "must be 3x3"
    worst = 0.0
    for i in range(3):
        for j in range(3):
            dot = sum(r[i][k] * r[j][k] for k in range(3))
            worst = max(worst, abs(dot - (1.0 if i == j else 0.0)))
    if not worst <= tol:
        return f"not orthonormal (R·Rᵀ differs from I by {worst:.3g}, tolerance {tol:g})"
    det = (r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
           - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
           + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]))
    if not abs(det - 1.0) <= tol:
        return f"determinant {det:.4g}, a proper rotation needs +1 (a mirror image cannot be a mounting)"
    return None


def parse_bus(bus: str) -> tuple[str, int, int | None]:
    """``"spi0.1"`` → ("spi", 0, 1); ``"i2c-1"`` → ("i2c", 1, None)."""
    m = _BUS_RE.match(bus)
    if not m:
        raise ConfigError(f"bus {bus!r}: expected 'spiB.C' (e.g. spi0.1) or 'i2c-N' (e.g. i2c-1)")
    if m.group(1) is not None:
        return "spi", int(m.group(1)), int(m.group(2))
    return "i2c", int(m.group(3)), None


@dataclass(frozen=True)
class UnitSpec:
    """One configured unit. ``rotation``: R_k, body axes → unit axes, rows of a proper rotation."""

    name: str
    chip: str
    bus: str
    address: int | None = None
    mux_channel: int | None = None
    mux_address: int = 0x70
    rotation: tuple[tuple[float, float, float], ...] = IDENTITY
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    self_test: bool = True

    def __post_init__(self) -> None:
        where = f"unit {self.name}"
        if self.chip not in CHIPS:
            raise ConfigError(f"{where}: chip {self.chip!r} not one of {', '.join(CHIPS)}")
        kind, _, _ = parse_bus(self.bus)
        if self.chip == "adis16448" and kind != "spi":
            raise ConfigError(f"{where}: bus {self.bus!r}: the ADIS16448 is SPI-only")
        if self.chip == "mpu6050" and kind != "i2c":
            raise ConfigError(f"{where}: bus {self.bus!r}: the MPU-6050 is I2C-only")
        if kind == "spi" and (self.address is not None or self.mux_channel is not None):
            raise ConfigError(f"{where}: address/mux_channel apply to I2C units only")
        if kind == "i2c" and self.address is not None and self.address not in (0x68, 0x69):
            raise ConfigError(f"{where}: address 0x{self.address:02X}: an MPU is 0x68 or 0x69")
        if self.mux_channel is not None and not 0 <= self.mux_channel <= 7:
            raise ConfigError(f"{where}: mux_channel {self.mux_channel} outside 0..7")
        why = rotation_error(self.rotation, 1e-6)
        if why:
            raise ConfigError(f"{where}: rotation {why}")
        if len(self.lever_arm_m) != 3 or not all(math.isfinite(x) for x in self.lever_arm_m):
            raise ConfigError(f"{where}: lever_arm_m must be three finite numbers")

    @property
    def i2c_address(self) -> int:
        return 0x68 if self.address is None else self.address

    @property
    def where(self) -> str:
        if self.mux_channel is not None:
            return f"{self.bus} mux 0x{self.mux_address:02X} ch {self.mux_channel}"
        if parse_bus(self.bus)[0] == "i2c":
            return f"{self.bus} 0x{self.i2c_address:02X}"
        return self.bus


def _params(cls: type) -> set[str]:
    return set(inspect.signature(cls).parameters)


class BusFactory(Protocol):
    def spi(self, bus: int, cs: int, *, max_speed_hz: int, mode: int) -> SpiBus: ...

    def i2c(self, bus: int) -> I2cBus: ...


class Health(enum.Enum):
    OK = "ok"
    ERROR = "error"
    ABSENT = "absent"


@dataclass
class UnitCounters:
    reads: int = 0
    errors: int = 0
    crc_errors: int = 0
    consecutive_errors: int = 0
    restarts: int = 0  # start attempts after the first
    flagged: int = 0  # samples delivered with SATURATED or DIAG_ERROR set


@dataclass(frozen=True)
class UnitStart:
    spec: UnitSpec
    ok: bool
    info: DeviceInfo | None = None
    error: str | None = None


@dataclass
class _Unit:
    spec: UnitSpec
    driver: Driver | None = None
    health: Health = Health.ABSENT
    counters: UnitCounters = field(default_factory=UnitCounters)
    info: DeviceInfo | None = None
    last_error: str | None = None
    steps: StartSteps | None = None
    step_due_ns: int = 0
    retry_due_ns: int = 0
    running: bool = False  # started; read() reads it
    last_begin_ns: int | None = None


class ImuArray:
    """Reads every unit each cycle; one unit's failure never stops the others."""

    def __init__(
        self,
        specs: Sequence[UnitSpec],
        factory: BusFactory,
        clock: Clock,
        *,
        read_rate_hz: float = DEFAULT_READ_RATE_HZ,
        retry_interval_s: float = 1.0,
        restart_after_errors: int = 3,
        driver_kw: dict[str, Any] | None = None,
    ) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ConfigError(f"unit names not unique: {names}")
        self.factory = factory
        self.clock = clock
        # The rate read() is called at; each chip runs faster and filters for it.
        self.read_rate_hz = float(read_rate_hz)
        self.retry_interval_ns = round(retry_interval_s * 1e9)
        self.restart_after_errors = restart_after_errors
        self.driver_kw = dict(driver_kw or {})
        known = set().union(*(_params(c) for c in (Adis16448, Mpu6050, MpuSpi)))
        clash = sorted(set(self.driver_kw) & {"read_rate_hz"})
        if clash:
            raise ConfigError(f"driver_kw: {clash[0]} is the array's own argument, not a driver's")
        unknown = sorted(set(self.driver_kw) - known - {"clock", "spi", "bus"})
        if unknown:
            raise ConfigError(f"driver_kw: no driver takes {', '.join(unknown)}")
        self._units = [_Unit(s) for s in specs]
        self.names = names
        self.rotations = [s.rotation for s in specs]
        self.lever_arms_m = [s.lever_arm_m for s in specs]
        self.specs = list(specs)

    # --- views ---------------------------------------------------------------------------------
    @property
    def health(self) -> list[Health]:
        return [u.health for u in self._units]

    @property
    def counters(self) -> list[UnitCounters]:
        return [UnitCounters(**vars(u.counters)) for u in self._units]

    @property
    def last_errors(self) -> list[str | None]:
        return [u.last_error for u in self._units]

    @property
    def infos(self) -> list[DeviceInfo | None]:
        return [u.info for u in self._units]

    def scale_factors(self) -> list[tuple[tuple[float, ...], tuple[float, ...]] | None]:
        """Per unit, its driver's (gyro, accel) LSB → SI factors per axis (``counts`` of its
        samples times these are the samples), or None for a unit whose bus never opened."""
        return [None if u.driver is None else u.driver.scale_factors() for u in self._units]

    # --- opening -------------------------------------------------------------------------------
    def _label(self, unit: _Unit) -> str:
        return f"unit {unit.spec.name} ({unit.spec.where})"

    def _open(self, unit: _Unit) -> Driver:
        spec = unit.spec
        kind, bus, cs = parse_bus(spec.bus)
        cls = Adis16448 if spec.chip == "adis16448" else MpuSpi if kind == "spi" else Mpu6050
        kw = {k: v for k, v in self.driver_kw.items() if k in _params(cls)}
        if kind == "spi":
            assert cs is not None
            # ADIS16448: mode 3 only (so SPI0 only); MPU-6500/9250: mode 0 or 3, and SPI1 on
            # the Pi has no mode 3, so use 0 there and everywhere.
            mode = 3 if spec.chip == "adis16448" else 0
            spi = self.factory.spi(bus, cs, max_speed_hz=SPI_SPEED_HZ, mode=mode)
            if spec.chip == "adis16448":
                return Adis16448(
                    spi,
                    clock=self.clock,
                    read_rate_hz=self.read_rate_hz,
                    self_test=spec.self_test,
                    **kw,
                )
            return MpuSpi(
                spi, clock=self.clock, read_rate_hz=self.read_rate_hz,
                expected_part=spec.chip, **kw,
            )
        i2c: I2cBus = self.factory.i2c(bus)
        if spec.mux_channel is not None:
            i2c = MuxChannel(i2c, spec.mux_address, spec.mux_channel)
        return Mpu6050(
            i2c, spec.i2c_address, clock=self.clock, read_rate_hz=self.read_rate_hz,
            expected_part=spec.chip, **kw,
        )

    def _fail(self, unit: _Unit, exc: BaseException, now: int, *, absent: bool) -> str:
        msg = f"{self._label(unit)}: {exc}"
        unit.last_error = msg
        unit.steps = None
        unit.running = False
        unit.health = Health.ABSENT if absent else Health.ERROR
        unit.retry_due_ns = now + self.retry_interval_ns
        return msg

    def _begin(self, unit: _Unit, now: int) -> bool:
        """Open (if needed) and start the restart generator; False if that already failed."""
        if unit.last_begin_ns is not None:
            unit.counters.restarts += 1
        unit.running = False
        unit.last_begin_ns = now
        try:
            if unit.driver is None:
                unit.driver = self._open(unit)
            unit.steps = unit.driver.start_steps()
        except Exception as exc:  # noqa: BLE001 — one unit's failure is never the array's
            unit.driver = None
            was = unit.health
            self._fail(unit, exc, now, absent=True)
            if was is not Health.ABSENT:
                log.warning("%s", unit.last_error)
            return False
        unit.step_due_ns = now
        return True

    def _step(self, unit: _Unit, now: int) -> bool | None:
        """Advance the unit's start-up one step: True done, False failed, None still going."""
        assert unit.steps is not None
        try:
            wait_s = next(unit.steps)
        except StopIteration as stop:
            unit.steps = None
            unit.info = stop.value
            unit.health = Health.OK
            unit.running = True
            unit.last_error = None
            unit.counters.consecutive_errors = 0
            log.info("%s started: %s", self._label(unit), unit.info.part)
            return True
        except Exception as exc:  # noqa: BLE001 — one unit's failure is never the array's
            previous = unit.last_error
            self._fail(unit, exc, now, absent=isinstance(exc, DeviceNotFoundError))
            if not isinstance(exc, HalError):
                unit.driver = None  # not a bus error we know: reopen next time
            if unit.last_error != previous:  # the same failure every retry: say it once
                log.warning("%s", unit.last_error)
            return False
        # From the clock after the step: its frames (stalls) may have moved time on.
        unit.step_due_ns = self.clock.monotonic_ns() + round(wait_s * 1e9)
        return None

    # --- public --------------------------------------------------------------------------------
    def start(self) -> list[UnitStart]:
        """Start every unit, their waits overlapped (~one start-up time in all); never raises
        for one unit's failure."""
        now = self.clock.monotonic_ns()
        running = [u for u in self._units if self._begin(u, now)]
        while running:
            now = self.clock.monotonic_ns()
            for u in list(running):
                while u.steps is not None and u.step_due_ns <= now:
                    if self._step(u, now) is not None:
                        break
                if u.steps is None:
                    running.remove(u)
            if running:
                wake = min(u.step_due_ns for u in running)
                self.clock.sleep(max(0, wake - self.clock.monotonic_ns()) / 1e9)
        return [
            UnitStart(u.spec, u.health is Health.OK, u.info, u.last_error) for u in self._units
        ]

    def read(self) -> list[ImuSample | None]:
        """One sample per unit (None: nothing from that unit this cycle); advances restarts."""
        out: list[ImuSample | None] = []
        append = out.append
        ok = Health.OK
        for u in self._units:
            if u.running:
                c = u.counters
                try:
                    sample = u.driver.read()  # type: ignore[union-attr]  # running: opened
                except Exception as exc:  # noqa: BLE001 — never stop the other units
                    c.errors += 1
                    c.consecutive_errors += 1
                    if isinstance(exc, CrcError):
                        c.crc_errors += 2  # the burst and its retry
                    if u.health is Health.OK:  # log transitions only: no flood at 100 Hz
                        log.warning("%s: %s", self._label(u), exc)
                    u.health = Health.ERROR
                    u.last_error = f"{self._label(u)}: {exc}"
                    if c.consecutive_errors >= self.restart_after_errors:
                        u.running = False
                        # Restart at once the first time, then at most once per interval.
                        now = self.clock.monotonic_ns()
                        last = u.last_begin_ns
                        u.retry_due_ns = (
                            now if last is None else max(now, last + self.retry_interval_ns)
                        )
                    append(None)
                    continue
                c.reads += 1
                c.consecutive_errors = 0
                u.health = ok
                flags = sample.flags
                if flags:
                    if flags & SampleFlag.CRC_RETRIED:
                        c.crc_errors += 1
                    if flags & (SampleFlag.SATURATED | SampleFlag.DIAG_ERROR):
                        c.flagged += 1
                append(sample)
                continue
            append(None)
            now = self.clock.monotonic_ns()
            if u.steps is None:
                if now >= u.retry_due_ns and self._begin(u, now):
                    self._step(u, now)
            elif now >= u.step_due_ns:
                self._step(u, now)
        return out

