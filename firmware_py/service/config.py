"""Service configuration: TOML in, frozen dataclasses out, validated once at load.

Every key is documented in ``systemd/config.example.toml``. Any problem raises
:class:`ConfigError` with one line naming the file, the key path and what is wrong, e.g.
``config.toml: units[2].chip: 'adis1644' is not one of adis16448, mpu6050, mpu6500, mpu9250``.
Unknown keys are rejected by name (a typo must not silently fall back to a default).
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_py.nav import aided as nav_aided
from firmware_py.nav import eskf as nav_eskf
from firmware_py.nav.aiding import AIDING_KINDS
from firmware_py.service.errors import ConfigError
from protocol import DEFAULT_BAUD

__all__ = ["Config", "ConfigError", "load_config", "load_config_text"]

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

CHIPS = ("adis16448", "mpu6050", "mpu6500", "mpu9250")
I2C_CHIPS = ("mpu6050", "mpu6500", "mpu9250")
LOG_LEVELS = ("debug", "info", "warning", "error")
GC_MODES = ("manual", "auto")
UART_POLICIES = ("drop", "block")
ODOMETER_SOURCES = ("encoder", "none")
RUNNING_LEVELS = ("high", "low")
# Aiding kinds that need odometer data: stand-still is the odometer's decision (AIDING.md §2).
NEEDS_ODOMETER = ("zupt", "odometer", "fixes")
GPIO_MAX = 27  # the 40-pin header's BCM GPIO0..27

# Pins never free for the encoder: the HAT ID EEPROM and the telemetry UART (HARDWARE.md).
_FIXED_PINS = {0: "ID_SD (HAT EEPROM)", 1: "ID_SC (HAT EEPROM)", 14: "UART TXD (telemetry)",
               15: "UART RXD (telemetry)"}
# Pins a configured bus takes (docs/HARDWARE.md's wiring; SPI0 chip selects 2/3 by overlay).
_BUS_PINS: dict[str, dict[int, str]] = {
    "spi0": {7: "SPI0 CE1", 8: "SPI0 CE0", 9: "SPI0 MISO", 10: "SPI0 MOSI", 11: "SPI0 SCLK"},
    "spi0.2": {5: "SPI0 CS2"},
    "spi0.3": {6: "SPI0 CS3"},
    "spi1": {16: "SPI1 CE2", 17: "SPI1 CE1", 18: "SPI1 CE0", 19: "SPI1 MISO", 20: "SPI1 MOSI",
             21: "SPI1 SCLK"},
    "i2c-1": {2: "I2C1 SDA", 3: "I2C1 SCL"},
    "i2c-3": {23: "i2c-gpio SDA", 24: "i2c-gpio SCL"},
}

_NAV = nav_aided.AidingConfig()  # the filter's defaults are the configuration's
_FACE_END_SD_M = next(f.default for f in dataclasses.fields(nav_aided.FaceEnd)
                      if f.name == "sd_m")
HEADING_SD_DEG = 0.1  # 1σ of the surveyed start heading (the simulator's --heading-sd default)
# The filter's figures by default: the ADIS16448 preset (the product's unit, HARDWARE.md) and a
# 1 % odometer scale σ (``shearer-ins navigate``'s defaults).
DEFAULT_ERRORS = "adis16448"
DEFAULT_SCALE_SD = 0.01

# A configured mounting matrix must be a proper rotation: every element of R·Rᵀ − I and
# det(R) − 1 within this tolerance. Loose enough for a calibrated matrix written with four
# decimals, tight enough to catch a sign or transposition mistake (those are off by ≥ 1).
ROTATION_TOL = 1e-3
MAX_UNITS = 4  # protocol: the pose flags carry a 4-bit unit mask

_SPI_RE = re.compile(r"^spi(\d+)\.(\d+)$")
_I2C_RE = re.compile(r"^i2c-(\d+)$")

IDENTITY: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = 100.0


@dataclass(frozen=True)
class PositionConfig:
    lat_deg: float
    lon_deg: float
    h_m: float


@dataclass(frozen=True)
class AlignmentConfig:
    static_s: float = 10.0
    heading_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    gyro_bias_calibration: bool = False
    accel_bias_calibration: bool = False


@dataclass(frozen=True)
class UartConfig:
    port: str = "/dev/serial0"
    baud: int = DEFAULT_BAUD
    queue_frames: int = 64
    policy: str = "drop"


@dataclass(frozen=True)
class ArrayConfig:
    min_units: int = 3


@dataclass(frozen=True)
class UnitConfig:
    name: str
    chip: str
    bus: str
    address: int | None = None
    mux_channel: int | None = None
    mux_address: int = 0x70
    rotation: Mat3 = IDENTITY
    lever_arm_m: Vec3 = (0.0, 0.0, 0.0)
    self_test: bool = True


@dataclass(frozen=True)
class IntegrityConfig:
    enabled: bool = True
    # None = the monitor's own default for that parameter.
    false_alarm_per_hour: float | None = None
    persistence_cycles: int | None = None
    probation_s: float | None = None
    gyro_noise_dps: float | None = None
    accel_noise_mg: float | None = None

    def overrides(self) -> dict[str, float | int]:
        """The parameters given in the file, by name, for the monitor's constructor."""
        names = ("false_alarm_per_hour", "persistence_cycles", "probation_s",
                 "gyro_noise_dps", "accel_noise_mg")
        return {n: getattr(self, n) for n in names if getattr(self, n) is not None}


@dataclass(frozen=True)
class LoggingConfig:
    level: str = "info"
    raw_rate_hz: float = 0.0


@dataclass(frozen=True)
class ZuptConfig:
    enabled: bool = False
    window_s: float = 1.0
    gyro_dps: float = 0.5
    accel_mg: float = 20.0


@dataclass(frozen=True)
class OdometerConfig:
    source: str = "none"
    pin_a: int | None = None  # BCM GPIO numbers
    pin_b: int | None = None
    running_pin: int | None = None
    running_active: str = "high"
    m_per_count: float | None = None  # per full quadrature cycle (one RotaryEncoder step)
    direction: int = 1
    lever_arm_m: Vec3 = (0.0, 0.0, 0.0)  # rack contact point, body axes


@dataclass(frozen=True)
class FaceEndConfig:
    name: str
    chainage_m: float
    enu_m: Vec3
    sd_m: float = _FACE_END_SD_M


@dataclass(frozen=True)
class AidingSettings:
    """``[aiding]``: the filter's figures (``nav.aided.AidingConfig`` names) and start heading σ."""

    kinds: tuple[str, ...] = ()
    filter_rate_hz: float = _NAV.filter_rate_hz
    # The rack contact point's lateral and vertical wobble about the rack's line (m, 1σ):
    # the NHC residuals' noise.
    nhc_wobble_m: float = _NAV.nhc_wobble_m
    odometer_sd_mps: float = _NAV.odometer_sd_mps
    still_window_s: float = _NAV.still_window_s
    heading_sd_deg: float = HEADING_SD_DEG
    face_ends: tuple[FaceEndConfig, ...] = ()
    fix_window_m: float = _NAV.fix_window_m
    web_enu_m: Vec3 = _NAV.web_enu_m
    # The filter's noise figures: the units' error preset (``sim.errors.PRESETS``), and the
    # odometer scale factor's 1σ before the run (as ``shearer-ins navigate``'s options).
    errors: str = DEFAULT_ERRORS
    scale_sd: float = DEFAULT_SCALE_SD
    # The odometer's reading error (rack pitch and backlash, m) and its slip under cutting
    # load (a Gauss–Markov process: 1σ fraction and correlation time, s): the filter's.
    odometer_noise_m: float = _NAV.odometer_noise_m
    slip_sd: float = nav_eskf.ODO_SLIP_SIGMA
    slip_tau_s: float = nav_eskf.ODO_SLIP_TAU_S


@dataclass(frozen=True)
class RealtimeConfig:
    gc: str = "manual"
    sched_fifo_priority: int = 0
    mlockall: bool = False


@dataclass(frozen=True)
class CalibrationConfig:
    file: str | None = None  # as resolved (relative paths against the configuration's directory)
    data: Any = field(default=None, compare=False, repr=False)  # calib.calfile.CalibrationFile


@dataclass(frozen=True)
class Config:
    position: PositionConfig
    units: tuple[UnitConfig, ...]
    loop: LoopConfig = field(default_factory=LoopConfig)
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)
    uart: UartConfig = field(default_factory=UartConfig)
    array: ArrayConfig = field(default_factory=ArrayConfig)
    integrity: IntegrityConfig = field(default_factory=IntegrityConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    zupt: ZuptConfig = field(default_factory=ZuptConfig)
    odometer: OdometerConfig = field(default_factory=OdometerConfig)
    aiding: AidingSettings = field(default_factory=AidingSettings)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    source: str = "<config>"

    def unit_specs(self) -> list[Any]:
        """The units as ``hal.array.UnitSpec`` (imported here: config loads without hal)."""
        from hal.array import UnitSpec

        return [
            UnitSpec(
                name=u.name,
                chip=u.chip,
                bus=u.bus,
                address=u.address,
                mux_channel=u.mux_channel,
                mux_address=u.mux_address,
                rotation=u.rotation,
                lever_arm_m=u.lever_arm_m,
                self_test=u.self_test,
            )
            for u in self.units
        ]

    def to_aiding_config(self) -> nav_aided.AidingConfig:
        """``[aiding]`` with the odometer's lever arm as the filter's ``AidingConfig`` (the
        start heading's σ is not in it: it goes to ``nav.aided.align_start``)."""
        a = self.aiding
        return nav_aided.AidingConfig(
            kinds=frozenset(a.kinds),
            filter_rate_hz=a.filter_rate_hz,
            nhc_wobble_m=a.nhc_wobble_m,
            odometer_sd_mps=a.odometer_sd_mps,
            odometer_noise_m=a.odometer_noise_m,
            lever_arm_m=self.odometer.lever_arm_m,
            odometer_count_m=self.odometer.m_per_count or _NAV.odometer_count_m,
            still_window_s=a.still_window_s,
            face_ends=tuple(nav_aided.FaceEnd(e.name, e.chainage_m, e.enu_m, e.sd_m)
                            for e in a.face_ends),
            web_enu_m=a.web_enu_m,
            fix_window_m=a.fix_window_m,
        )

    def open_odometer(self, pin_factory: Any = None, clock: Any = None) -> Any:
        """The configured ``hal.odometer`` source, or None for ``source = "none"``.
        ``pin_factory``: a gpiozero factory object (None: lgpio's, on the Pi)."""
        o = self.odometer
        if o.source == "none":
            return None
        from hal.odometer import open_encoder  # here: config loads without hal

        assert o.pin_a is not None and o.pin_b is not None and o.m_per_count is not None
        return open_encoder(o.pin_a, o.pin_b, o.m_per_count, o.direction, o.running_pin,
                            o.running_active == "high", pin_factory=pin_factory, clock=clock)

    def summary(self) -> str:
        """One line for the start-up ``config`` event and the log."""
        units = ", ".join(f"{u.name}={u.chip}@{u.bus}" for u in self.units)
        return (
            f"rate {self.loop.rate_hz:g} Hz; units {units}; min_units {self.array.min_units}; "
            f"start {self.position.lat_deg:.6f},{self.position.lon_deg:.6f},"
            f"{self.position.h_m:g} m; heading {self.alignment.heading_deg:g} deg; "
            f"static {self.alignment.static_s:g} s; uart {self.uart.port}@{self.uart.baud}; "
            f"integrity {'on' if self.integrity.enabled else 'off'}; "
            f"zupt {'on' if self.zupt.enabled else 'off'}; "
            f"odometer {self._odometer_summary()}; "
            f"aiding {','.join(self.aiding.kinds) or 'none'}; "
            + (self.calibration.data.summary() if self.calibration.data is not None
               else "no calibration")
        )


    def session_document(self, scale_factors: Sequence[Any], raw_every: int,
                         odometer_read: bool) -> dict[str, Any]:
        """The session's configuration document (docs/PROTOCOL.md §4.3.1), sent once at
        start-up in ``config`` events: what the host needs to rebuild the raw array frames'
        samples bit for bit (each unit's scale factors and calibration correction, the
        odometer's metres per count) and to navigate them as the service does (rates, start
        point and heading, mounting, alignment, aiding). ``scale_factors``: per unit the
        driver's (gyro, accel) per-axis LSB → SI factors, or None (its bus never opened).
        ``odometer_read``: the service reads an odometer (its count is in the raw frames).
        Floats go as JSON numbers, which round-trip float64 exactly."""
        cal = self.calibration.data
        by = cal.by_name() if cal is not None else {}
        units = []
        for u, sf in zip(self.units, scale_factors, strict=True):
            c = by.get(u.name)
            units.append({
                "name": u.name, "chip": u.chip, "bus": u.bus,
                "rotation": [list(r) for r in u.rotation], "lever_arm_m": list(u.lever_arm_m),
                "gyro_scale": None if sf is None else [float(x) for x in sf[0]],
                "accel_scale": None if sf is None else [float(x) for x in sf[1]],
                "calibration": None if c is None else {
                    "gyro_bias": list(c.gyro_bias), "gyro_matrix": [list(r) for r in c.gyro_matrix],
                    "accel_bias": list(c.accel_bias),
                    "accel_matrix": [list(r) for r in c.accel_matrix]},
            })  # fmt: skip
        al, a, o = self.alignment, self.aiding, self.odometer
        return {
            "rate_hz": self.loop.rate_hz,
            "raw_decimation": raw_every,
            "position": {"lat_deg": self.position.lat_deg, "lon_deg": self.position.lon_deg,
                         "h_m": self.position.h_m},
            "alignment": {"static_s": al.static_s, "heading_deg": al.heading_deg,
                          "pitch_deg": al.pitch_deg, "roll_deg": al.roll_deg,
                          "gyro_bias_calibration": al.gyro_bias_calibration,
                          "accel_bias_calibration": al.accel_bias_calibration},
            "units": units,
            "min_units": self.array.min_units,
            "integrity": self.integrity.enabled,
            "calibration_file": self.calibration.file,
            "odometer": {"source": o.source, "m_per_count": o.m_per_count,
                         "direction": o.direction, "lever_arm_m": list(o.lever_arm_m),
                         "in_raw_frames": odometer_read},
            "aiding": {
                "kinds": list(a.kinds), "filter_rate_hz": a.filter_rate_hz,
                "nhc_wobble_m": a.nhc_wobble_m, "odometer_sd_mps": a.odometer_sd_mps,
                "still_window_s": a.still_window_s, "heading_sd_deg": a.heading_sd_deg,
                "fix_window_m": a.fix_window_m, "web_enu_m": list(a.web_enu_m),
                "errors": a.errors, "scale_sd": a.scale_sd,
                "odometer_noise_m": a.odometer_noise_m, "slip_sd": a.slip_sd,
                "slip_tau_s": a.slip_tau_s,
                "face_ends": [{"name": e.name, "chainage_m": e.chainage_m,
                               "enu_m": list(e.enu_m), "sd_m": e.sd_m} for e in a.face_ends],
            },
        }

    def _odometer_summary(self) -> str:
        o = self.odometer
        if o.source == "none":
            return "none"
        run = f", running GPIO{o.running_pin}" if o.running_pin is not None else ""
        return f"encoder GPIO{o.pin_a}/{o.pin_b} {o.m_per_count:g} m/count{run}"


# --- the validating reader ------------------------------------------------------------------


class _Table:
    """One TOML table being read: typed getters that name the key path, then ``done``."""

    def __init__(self, data: Any, path: str, source: str) -> None:
        self.source = source
        self.path = path
        if not isinstance(data, dict):
            self.fail(path or "<top>", f"expected a table, got {_tname(data)}")
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, key: str, problem: str) -> None:
        raise ConfigError(f"{self.source}: {key}: {problem}")

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, required: bool) -> Any:
        self.used.add(name)
        if name not in self.data:
            if required:
                self.fail(self.key(name), "missing (required)")
            return None
        return self.data[name]

    def number(self, name: str, default: float | None = None, *, required: bool = False,
               lo: float | None = None, hi: float | None = None, lo_open: bool = False,
               optional: bool = False) -> Any:
        v = self.raw(name, required)
        if v is None:
            return None if optional else default
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(self.key(name), f"expected a number, got {_tname(v)} {v!r}")
        v = float(v)
        if not math.isfinite(v):
            self.fail(self.key(name), f"{v!r} is not finite")
        self._range(name, v, lo, hi, lo_open)
        return v

    def integer(self, name: str, default: int | None = None, *, required: bool = False,
                lo: int | None = None, hi: int | None = None, optional: bool = False) -> Any:
        v = self.raw(name, required)
        if v is None:
            return None if optional else default
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(self.key(name), f"expected an integer, got {_tname(v)} {v!r}")
        self._range(name, v, lo, hi, False)
        return v

    def boolean(self, name: str, default: bool) -> bool:
        v = self.raw(name, False)
        if v is None:
            return default
        if not isinstance(v, bool):
            self.fail(self.key(name), f"expected true or false, got {_tname(v)} {v!r}")
        return v

    def string(self, name: str, default: str | None = None, *, required: bool = False,
               choices: tuple[str, ...] | None = None) -> Any:
        v = self.raw(name, required)
        if v is None:
            return default
        if not isinstance(v, str):
            self.fail(self.key(name), f"expected a string, got {_tname(v)} {v!r}")
        if choices is not None and v not in choices:
            self.fail(self.key(name), f"{v!r} is not one of {', '.join(choices)}")
        return v

    def table(self, name: str) -> _Table:
        v = self.raw(name, False)
        return _Table({} if v is None else v, self.key(name), self.source)

    def done(self) -> None:
        unknown = [k for k in self.data if k not in self.used]
        if unknown:
            self.fail(self.key(unknown[0]), "unknown key")

    def _range(self, name: str, v: float, lo: float | None, hi: float | None,
               lo_open: bool) -> None:
        if lo is not None and (v < lo or (lo_open and v == lo)):
            rel = ">" if lo_open else "≥"
            self.fail(self.key(name), f"{_fmt(v)} out of range (must be {rel} {_fmt(lo)})")
        if hi is not None and v > hi:
            self.fail(self.key(name), f"{_fmt(v)} out of range (must be ≤ {_fmt(hi)})")


def _fmt(v: float) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _tname(v: Any) -> str:
    return {bool: "boolean", int: "integer", float: "number", str: "string",
            list: "array", dict: "table"}.get(type(v), type(v).__name__)


def _vec3(t: _Table, name: str, default: Vec3) -> Vec3:
    v = t.raw(name, False)
    if v is None:
        return default
    key = t.key(name)
    if not isinstance(v, list) or len(v) != 3:
        t.fail(key, f"expected an array of 3 numbers, got {v!r}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            t.fail(f"{key}[{i}]", f"expected a finite number, got {x!r}")
        out.append(float(x))
    return (out[0], out[1], out[2])


def _rotation(t: _Table, name: str) -> Mat3:
    from hal.array import rotation_error  # here: config loads without hal
    v = t.raw(name, False)
    if v is None:
        return IDENTITY
    key = t.key(name)
    if not isinstance(v, list) or len(v) != 3:
        t.fail(key, "expected 3 rows of 3 numbers (a 3x3 matrix)")
    rows: list[Vec3] = []
    for i, row in enumerate(v):
        if not isinstance(row, list) or len(row) != 3:
            t.fail(f"{key}[{i}]", f"expected a row of 3 numbers, got {row!r}")
        vals = []
        for j, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                t.fail(f"{key}[{i}][{j}]", f"expected a finite number, got {x!r}")
            vals.append(float(x))
        rows.append((vals[0], vals[1], vals[2]))
    r = (rows[0], rows[1], rows[2])
    why = rotation_error(r, ROTATION_TOL)
    if why:
        t.fail(key, why)
    return r if rotation_error(r, 0.0) is None else _nearest_rotation(r)


def _nearest_rotation(r: Mat3) -> Mat3:
    """The proper rotation closest to ``r`` (polar decomposition, U·Vᵀ of the SVD).

    A matrix written with a few decimals is within ROTATION_TOL of a rotation but not exactly
    one; fusion and the HAL want it exact, so the configured value is projected once here.
    """
    import numpy as np

    u, _, vt = np.linalg.svd(np.asarray(r, dtype=float))
    m = u @ vt
    return tuple(tuple(float(x) for x in row) for row in m)  # type: ignore[return-value]


def _unit(data: Any, index: int, source: str) -> UnitConfig:
    t = _Table(data, f"units[{index}]", source)
    name = t.string("name", required=True)
    if not name.strip():
        t.fail(t.key("name"), "must not be empty")
    chip = t.string("chip", required=True, choices=CHIPS)
    bus = t.string("bus", required=True)
    spi = _SPI_RE.match(bus)
    i2c = _I2C_RE.match(bus)
    if not spi and not i2c:
        t.fail(t.key("bus"), f"{bus!r} is not a bus: use 'spiB.C' (e.g. spi0.0) or 'i2c-N'")
    if chip == "adis16448" and not spi:
        t.fail(t.key("bus"), f"{bus!r}: an adis16448 talks SPI only (use e.g. 'spi0.0')")
    if chip == "mpu6050" and not i2c:
        t.fail(t.key("bus"), f"{bus!r}: an mpu6050 talks I2C only (use e.g. 'i2c-1')")
    if spi and int(spi.group(1)) != 0 and chip == "adis16448":
        # HARDWARE.md §3: the Pi's SPI1 has no mode 3.
        t.fail(t.key("bus"), f"{bus!r}: an adis16448 needs SPI mode 3, only SPI0 has it")
    if i2c:
        address = t.integer("address", 0x68, lo=0x68, hi=0x69)  # MPU: AD0 low / high
        mux_channel = t.integer("mux_channel", optional=True, lo=0, hi=7)
        mux_address = t.integer("mux_address", 0x70, lo=0x70, hi=0x77)
    else:
        for k in ("address", "mux_channel", "mux_address"):
            if t.has(k):
                t.fail(t.key(k), f"only for I2C units (bus {bus!r} is SPI; the chip select "
                                 f"is the bus suffix)")
        address, mux_channel, mux_address = None, None, 0x70
    rotation = _rotation(t, "rotation")
    lever = _vec3(t, "lever_arm_m", (0.0, 0.0, 0.0))
    if max(abs(x) for x in lever) > 10.0:
        t.fail(t.key("lever_arm_m"), f"{list(lever)} out of range (|component| ≤ 10 m)")
    # Only the ADIS16448's self-test is implemented: the MPU's self-test registers and its
    # factory-trim formula are not in HARDWARE.md, and a fake could only echo the driver's own
    # formula. An MPU unit asking for one is refused rather than started without it.
    self_test = t.boolean("self_test", chip == "adis16448")
    if self_test and chip != "adis16448":
        t.fail(t.key("self_test"), f"the {chip} self-test is not implemented (only the "
                                   "adis16448's is); remove the key or set it false")
    t.done()
    return UnitConfig(name, chip, bus, address, mux_channel, mux_address, rotation, lever,
                      self_test)


def _reserved_pins(units: tuple[UnitConfig, ...]) -> dict[int, str]:
    """GPIO → what holds it, for the fixed functions and the configured units' buses."""
    pins = dict(_FIXED_PINS)
    for u in units:
        spi = _SPI_RE.match(u.bus)
        keys = [f"spi{spi.group(1)}", u.bus] if spi else [u.bus]
        for key in keys:
            for gpio, what in _BUS_PINS.get(key, {}).items():
                pins.setdefault(gpio, f"{what}, used by unit {u.name} ({u.bus})")
    return pins


_ODOMETER_KEYS = {f.name for f in dataclasses.fields(OdometerConfig)} - {"source"}


def _odometer(t: _Table, units: tuple[UnitConfig, ...]) -> OdometerConfig:
    source = t.string("source", "none", choices=ODOMETER_SOURCES)
    if source == "none":
        for k in t.data:
            if k in _ODOMETER_KEYS:
                t.fail(t.key(k), 'only with source = "encoder"')
        t.done()
        return OdometerConfig()
    reserved = _reserved_pins(units)
    pins: dict[int, str] = {}
    got: dict[str, int | None] = {}
    for name in ("pin_a", "pin_b", "running_pin"):
        gpio = t.integer(name, required=name != "running_pin", optional=True, lo=0, hi=GPIO_MAX)
        got[name] = gpio
        if gpio is None:
            continue
        if gpio in reserved:
            t.fail(t.key(name), f"GPIO{gpio} is {reserved[gpio]}")
        if gpio in pins:
            t.fail(t.key(name), f"GPIO{gpio} is already odometer.{pins[gpio]}")
        pins[gpio] = name
    running_active = t.string("running_active", "high", choices=RUNNING_LEVELS)
    if got["running_pin"] is None and t.has("running_active"):
        t.fail(t.key("running_active"), "only with running_pin")
    m_per_count = t.number("m_per_count", required=True, lo=0.0, lo_open=True, hi=1.0)
    direction = t.integer("direction", 1, lo=-1, hi=1)
    if direction == 0:
        t.fail(t.key("direction"), "must be 1 or -1 (-1: the encoder counts down going forward)")
    lever = _vec3(t, "lever_arm_m", (0.0, 0.0, 0.0))
    if max(abs(x) for x in lever) > 10.0:
        t.fail(t.key("lever_arm_m"), f"{list(lever)} out of range (|component| ≤ 10 m)")
    t.done()
    return OdometerConfig(source, got["pin_a"], got["pin_b"], got["running_pin"],
                          running_active, m_per_count, direction, lever)


def _kinds(t: _Table) -> tuple[str, ...]:
    v = t.raw("kinds", False)
    if v is None:
        return ()
    key = t.key("kinds")
    if not isinstance(v, list):
        t.fail(key, f"expected an array of strings (e.g. [\"zupt\", \"nhc\"]), got "
                    f"{_tname(v)} {v!r}")
    for i, k in enumerate(v):
        if not isinstance(k, str):
            t.fail(f"{key}[{i}]", f"expected a string, got {_tname(k)} {k!r}")
        if k not in AIDING_KINDS:
            t.fail(f"{key}[{i}]", f"{k!r} is not one of {', '.join(AIDING_KINDS)}")
        if k in v[:i]:
            t.fail(f"{key}[{i}]", f"{k!r} listed twice")
    return tuple(v)


def _face_end(data: Any, key: str, source: str) -> FaceEndConfig:
    t = _Table(data, key, source)
    name = t.string("name", required=True)
    if not name.strip():
        t.fail(t.key("name"), "must not be empty")
    chainage = t.number("chainage_m", required=True, lo=-100_000.0, hi=100_000.0)
    if not t.has("enu_m"):
        t.fail(t.key("enu_m"), "missing (required)")
    enu = _vec3(t, "enu_m", (0.0, 0.0, 0.0))
    sd = t.number("sd_m", _FACE_END_SD_M, lo=0.0, lo_open=True, hi=100.0)
    t.done()
    return FaceEndConfig(name, chainage, enu, sd)


def _aiding(t: _Table, odometer: OdometerConfig, loop: LoopConfig,
            alignment: AlignmentConfig) -> AidingSettings:
    from firmware_py.sim.errors import PRESETS  # the filter's figures come from a preset

    kinds = _kinds(t)
    if t.has("nhc_sd_mps"):
        t.fail(t.key("nhc_sd_mps"), "replaced by nhc_wobble_m (m): the NHC is a position "
               "residual, its noise the rack's wobble (docs/SERVICE.md)")
    pos = {"lo": 0.0, "lo_open": True}
    a = AidingSettings(
        kinds=kinds,
        filter_rate_hz=t.number("filter_rate_hz", _NAV.filter_rate_hz, hi=loop.rate_hz, **pos),
        nhc_wobble_m=t.number("nhc_wobble_m", _NAV.nhc_wobble_m, hi=1.0, **pos),
        odometer_sd_mps=t.number("odometer_sd_mps", _NAV.odometer_sd_mps, hi=10.0, **pos),
        still_window_s=t.number("still_window_s", _NAV.still_window_s, hi=60.0, **pos),
        heading_sd_deg=t.number("heading_sd_deg", HEADING_SD_DEG, hi=180.0, **pos),
        fix_window_m=t.number("fix_window_m", _NAV.fix_window_m, hi=1000.0, **pos),
        web_enu_m=_vec3(t, "web_enu_m", _NAV.web_enu_m),
        errors=t.string("errors", DEFAULT_ERRORS, choices=tuple(PRESETS)),
        scale_sd=t.number("scale_sd", DEFAULT_SCALE_SD, hi=1.0, **pos),
        odometer_noise_m=t.number("odometer_noise_m", _NAV.odometer_noise_m, hi=1.0, **pos),
        slip_sd=t.number("slip_sd", nav_eskf.ODO_SLIP_SIGMA, lo=0.0, hi=1.0),
        slip_tau_s=t.number("slip_tau_s", nav_eskf.ODO_SLIP_TAU_S, hi=86400.0, **pos),
    )
    if max(abs(x) for x in a.web_enu_m) > 10.0:
        t.fail(t.key("web_enu_m"), f"{list(a.web_enu_m)} out of range (|component| ≤ 10 m)")
    ends_raw = t.raw("face_ends", False)
    ends: list[FaceEndConfig] = []
    if ends_raw is not None:
        if not isinstance(ends_raw, list):
            t.fail(t.key("face_ends"), "expected [[aiding.face_ends]] tables")
        for i, e in enumerate(ends_raw):
            key = f"{t.key('face_ends')}[{i}]"
            end = _face_end(e, key, t.source)
            for j, other in enumerate(ends):
                if end.name == other.name:
                    t.fail(f"{key}.name", f"{end.name!r} already used by face_ends[{j}]")
                gap = abs(end.chainage_m - other.chainage_m)
                if gap <= 2.0 * a.fix_window_m:
                    t.fail(f"{key}.chainage_m",
                           f"{_fmt(gap)} m from face_ends[{j}] ({other.name}): the fix windows "
                           f"(±{_fmt(a.fix_window_m)} m, aiding.fix_window_m) overlap")
            ends.append(end)
    t.done()
    if kinds:
        n = loop.rate_hz / a.filter_rate_hz
        if abs(n - round(n)) > 1e-9:
            t.fail(t.key("filter_rate_hz"), f"{_fmt(a.filter_rate_hz)} Hz does not divide "
                                            f"loop.rate_hz ({_fmt(loop.rate_hz)} Hz)")
    if odometer.source == "none":
        for k in kinds:
            if k in NEEDS_ODOMETER:
                t.fail(t.key("kinds"), f"{k!r} needs an odometer ([odometer] source = "
                                       f"\"encoder\"): stand-still comes from its counts")
    if "fixes" in kinds and not ends:
        t.fail(t.key("face_ends"), "'fixes' needs at least one [[aiding.face_ends]]")
    if kinds and alignment.static_s <= 0.0:
        t.fail(t.key("kinds"), "aiding needs a static alignment (alignment.static_s > 0): the "
                               "filter starts from its samples")
    return dataclasses.replace(a, face_ends=tuple(ends))


def _calibration(t: _Table, units: tuple[UnitConfig, ...], base_dir: Path | None
                 ) -> CalibrationConfig:
    name = t.string("file")
    t.done()
    if name is None:
        return CalibrationConfig()
    from firmware_py.calib import CalibError, calfile

    path = Path(name) if base_dir is None else base_dir / name
    try:
        data = calfile.load(path)
        calfile.check_against(data, units)
    except CalibError as exc:
        t.fail(t.key("file"), str(exc))
    return CalibrationConfig(str(path), data)


def load_config_text(text: str, source_name: str = "<config>",
                     base_dir: Path | None = None) -> Config:
    """Parse and validate configuration text. Raises :class:`ConfigError` (one line).
    ``base_dir``: where relative file names in it are (the configuration file's directory)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source_name}: not valid TOML: {exc}") from None
    top = _Table(data, "", source_name)

    lp = top.table("loop")
    loop = LoopConfig(rate_hz=lp.number("rate_hz", 100.0, lo=1.0, hi=2000.0))
    lp.done()

    pt = top.table("position")
    if not top.has("position"):
        top.fail("position", "missing (required: lat_deg, lon_deg, h_m of the start point)")
    position = PositionConfig(
        lat_deg=pt.number("lat_deg", required=True, lo=-89.0, hi=89.0),
        lon_deg=pt.number("lon_deg", required=True, lo=-180.0, hi=180.0),
        h_m=pt.number("h_m", required=True, lo=-12000.0, hi=10000.0),
    )
    pt.done()

    at = top.table("alignment")
    alignment = AlignmentConfig(
        static_s=at.number("static_s", 10.0, lo=0.0, hi=600.0),
        heading_deg=at.number("heading_deg", 0.0, lo=-360.0, hi=360.0),
        pitch_deg=at.number("pitch_deg", 0.0, lo=-90.0, hi=90.0),
        roll_deg=at.number("roll_deg", 0.0, lo=-180.0, hi=180.0),
        gyro_bias_calibration=at.boolean("gyro_bias_calibration", False),
        accel_bias_calibration=at.boolean("accel_bias_calibration", False),
    )
    for key in ("gyro_bias_calibration", "accel_bias_calibration"):
        if getattr(alignment, key) and alignment.static_s == 0:
            at.fail(at.key(key), "needs alignment.static_s > 0 to measure")
    at.done()

    ut = top.table("uart")
    uart = UartConfig(
        port=ut.string("port", "/dev/serial0"),
        baud=ut.integer("baud", DEFAULT_BAUD, lo=1200, hi=4_000_000),
        queue_frames=ut.integer("queue_frames", 64, lo=1, hi=100_000),
        policy=ut.string("policy", "drop", choices=UART_POLICIES),
    )
    if not uart.port:
        ut.fail(ut.key("port"), "must not be empty")
    ut.done()

    units_raw = top.raw("units", True)
    if not isinstance(units_raw, list) or not units_raw:
        top.fail("units", "expected one or more [[units]] tables")
    if len(units_raw) > MAX_UNITS:
        top.fail(f"units[{MAX_UNITS}]", f"{len(units_raw)} units configured, at most "
                                        f"{MAX_UNITS} (the pose frame's unit mask has 4 bits)")
    units = tuple(_unit(u, i, source_name) for i, u in enumerate(units_raw))
    seen: dict[str, int] = {}
    where: dict[tuple[Any, ...], int] = {}
    for i, u in enumerate(units):
        if u.name in seen:
            top.fail(f"units[{i}].name", f"{u.name!r} already used by units[{seen[u.name]}]")
        seen[u.name] = i
        loc = (u.bus, u.mux_address if u.mux_channel is not None else None, u.mux_channel,
               u.address)
        if loc in where:
            top.fail(f"units[{i}].bus", f"same bus/mux/address as units[{where[loc]}] "
                                        f"({units[where[loc]].name})")
        where[loc] = i

    ar = top.table("array")
    array = ArrayConfig(min_units=ar.integer("min_units", min(3, len(units)), lo=1))
    if array.min_units > len(units):
        ar.fail(ar.key("min_units"), f"{array.min_units} out of range (only {len(units)} "
                                     f"units configured)")
    ar.done()

    it = top.table("integrity")
    integrity = IntegrityConfig(
        enabled=it.boolean("enabled", True),
        false_alarm_per_hour=it.number("false_alarm_per_hour", optional=True, lo=0.0,
                                       lo_open=True, hi=3600.0),
        persistence_cycles=it.integer("persistence_cycles", optional=True, lo=1, hi=10000),
        probation_s=it.number("probation_s", optional=True, lo=0.0, hi=3600.0),
        gyro_noise_dps=it.number("gyro_noise_dps", optional=True, lo=0.0, lo_open=True,
                                 hi=100.0),
        accel_noise_mg=it.number("accel_noise_mg", optional=True, lo=0.0, lo_open=True,
                                 hi=1000.0),
    )
    it.done()

    lg = top.table("logging")
    logging_cfg = LoggingConfig(
        level=lg.string("level", "info", choices=LOG_LEVELS),
        raw_rate_hz=lg.number("raw_rate_hz", 0.0, lo=0.0, hi=loop.rate_hz),
    )
    if logging_cfg.raw_rate_hz > 0:
        every = loop.rate_hz / logging_cfg.raw_rate_hz
        if abs(every - round(every)) > 1e-9 * every:
            ok = ", ".join(_fmt(loop.rate_hz / k) for k in range(1, 6))
            lg.fail(lg.key("raw_rate_hz"), f"{_fmt(logging_cfg.raw_rate_hz)} Hz does not divide "
                    f"the loop rate {_fmt(loop.rate_hz)} Hz by an integer ({ok}, … Hz do)")
    lg.done()

    zt = top.table("zupt")
    zupt = ZuptConfig(
        enabled=zt.boolean("enabled", False),
        window_s=zt.number("window_s", 1.0, lo=0.0, lo_open=True, hi=60.0),
        gyro_dps=zt.number("gyro_dps", 0.5, lo=0.0, lo_open=True, hi=100.0),
        accel_mg=zt.number("accel_mg", 20.0, lo=0.0, lo_open=True, hi=1000.0),
    )
    zt.done()

    odometer = _odometer(top.table("odometer"), units)
    aiding = _aiding(top.table("aiding"), odometer, loop, alignment)
    if aiding.kinds and zupt.enabled:
        zt.fail(zt.key("enabled"), "the aided filter ([aiding] kinds) decides stand-still "
                                   "itself and replaces this ZUPT: set it false")

    rt = top.table("realtime")
    realtime = RealtimeConfig(
        gc=rt.string("gc", "manual", choices=GC_MODES),
        sched_fifo_priority=rt.integer("sched_fifo_priority", 0, lo=0, hi=99),
        mlockall=rt.boolean("mlockall", False),
    )
    rt.done()

    calibration = _calibration(top.table("calibration"), units, base_dir)

    top.done()
    return Config(position=position, units=units, loop=loop, alignment=alignment, uart=uart,
                  array=array, integrity=integrity, logging=logging_cfg, zupt=zupt,
                  odometer=odometer, aiding=aiding, realtime=realtime, calibration=calibration, source=source_name)


def load_config(path: str | Path) -> Config:
    """Read and validate a configuration file. Raises :class:`ConfigError` (one line)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such configuration file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a configuration file") from None
    except PermissionError:
        raise ConfigError(f"{p}: permission denied") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    return load_config_text(text, str(p), p.parent)
