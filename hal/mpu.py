"""MPU-6050 / MPU-6500 / MPU-9250 at register level (HARDWARE.md §2), over I2C or SPI.

``Mpu6050`` drives any of the three over I2C (the part is told apart by WHO_AM_I); ``MpuSpi``
drives a 6500/9250 over SPI. A sample is one 14-byte auto-increment read from ACCEL_XOUT_H
(one bus transaction), big-endian (smbus2's ``read_word_data`` is little-endian: not used).

Raises: ``DeviceNotFoundError`` (no ACK, or WHO_AM_I 0x00/0xFF), ``WrongDeviceError``,
``StuckError``, ``BusError`` (``OSError`` from the bus), ``ConfigError``.
"""

from __future__ import annotations

import errno
import logging
import math
import struct
from collections.abc import Sequence

from hal.bus import I2cBus, SpiBus
from hal.clock import Clock
from hal.device import (
    DEFAULT_READ_RATE_HZ,
    DeviceInfo,
    StartSteps,
    StuckDetector,
    run_blocking,
)
from hal.errors import BusError, ConfigError, DeviceNotFoundError, WrongDeviceError
from hal.regmap import Field
from hal.sample import G0_MPS2, ImuSample, SampleFlag

log = logging.getLogger(__name__)

REG: dict[str, int] = {
    "SMPLRT_DIV": 0x19, "CONFIG": 0x1A, "GYRO_CONFIG": 0x1B, "ACCEL_CONFIG": 0x1C,
    "ACCEL_CONFIG2": 0x1D, "FIFO_EN": 0x23, "INT_PIN_CFG": 0x37, "INT_ENABLE": 0x38,
    "INT_STATUS": 0x3A, "ACCEL_XOUT_H": 0x3B, "TEMP_OUT_H": 0x41, "GYRO_XOUT_H": 0x43,
    "SIGNAL_PATH_RESET": 0x68, "USER_CTRL": 0x6A, "PWR_MGMT_1": 0x6B, "PWR_MGMT_2": 0x6C,
    "FIFO_COUNTH": 0x72, "FIFO_R_W": 0x74, "WHO_AM_I": 0x75,
}

FIELDS: dict[str, Field] = {
    "PWR_MGMT_1.DEVICE_RESET": Field(0x6B, 7, 1),
    "PWR_MGMT_1.SLEEP": Field(0x6B, 6, 1),
    "PWR_MGMT_1.CYCLE": Field(0x6B, 5, 1),
    "PWR_MGMT_1.CLKSEL": Field(0x6B, 0, 3),
    "CONFIG.DLPF_CFG": Field(0x1A, 0, 3),  # bits [2:0], as the kernel writes it
    "GYRO_CONFIG.FS_SEL": Field(0x1B, 3, 2),
    "ACCEL_CONFIG.AFS_SEL": Field(0x1C, 3, 2),
    # 6500/9250 only; from RM-MPU-9250 (not in HARDWARE.md: UNCONFIRMED).
    "ACCEL_CONFIG2.A_DLPF_CFG": Field(0x1D, 0, 3),
    "USER_CTRL.FIFO_EN": Field(0x6A, 6, 1),
    "USER_CTRL.I2C_IF_DIS": Field(0x6A, 4, 1),
    "USER_CTRL.FIFO_RESET": Field(0x6A, 2, 1),
    "INT_ENABLE.DATA_RDY_EN": Field(0x38, 0, 1),
}

WHO_AM_I_PART: dict[int, str] = {0x68: "mpu6050", 0x70: "mpu6500", 0x71: "mpu9250"}
# The drivers' ranges unless told otherwise: the finest LSBs, ample for a shearer's motion.
DEFAULT_GYRO_FS_DPS = 250
DEFAULT_ACCEL_FS_G = 2
GYRO_FS_DPS: dict[int, int] = {250: 0, 500: 1, 1000: 2, 2000: 3}
GYRO_LSB_PER_DPS: dict[int, float] = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}
ACCEL_FS_G: dict[int, int] = {2: 0, 4: 1, 8: 2, 16: 3}
# Temperature: (LSB per °C, °C at 0 LSB) per part [PS6050, PS9250]
TEMP_SCALE: dict[str, tuple[float, float]] = {
    "mpu6050": (340.0, 36.53),
    "mpu6500": (333.87, 21.0),
    "mpu9250": (333.87, 21.0),
}
RESET_S = 0.100  # write 0x80 to PWR_MGMT_1, wait 100 ms [KMPU, ADA]
RESET_POLL_S = 0.010
RESET_POLL_MAX_S = 0.100
CLKSEL_PLL = 1
_NACK_ERRNOS = (errno.EREMOTEIO, errno.ENXIO)  # i2c-bcm2835, i2c-gpio (algo-bit)
_ALL_FF = b"\xff" * 14
_ALL_00 = bytes(14)


OVERSAMPLE = 8  # the sample rate is at least this many times the read rate

# DLPF_CFG → (accel, gyro) bandwidth Hz and delay ms. MPU-6050 [RM6050]; MPU-6500/9250 gyro
# (FCHOICE_B = 00) and accel A_DLPF_CFG (ACCEL_FCHOICE_B = 0) from RM-MPU-9250, which
# HARDWARE.md does not carry: UNCONFIRMED. 7 is reserved on the 6050.
DLPF_6050: dict[int, tuple[float, float, float, float]] = {
    0: (260.0, 0.0, 256.0, 0.98),
    1: (184.0, 2.0, 188.0, 1.9),
    2: (94.0, 3.0, 98.0, 2.8),
    3: (44.0, 4.9, 42.0, 4.8),
    4: (21.0, 8.5, 20.0, 8.3),
    5: (10.0, 13.8, 10.0, 13.4),
    6: (5.0, 19.0, 5.0, 18.6),
}
DLPF_9250: dict[int, tuple[float, float, float, float]] = {
    0: (218.1, 1.88, 250.0, 0.97),
    1: (218.1, 1.88, 184.0, 2.9),
    2: (99.0, 2.88, 92.0, 3.9),
    3: (44.8, 4.88, 41.0, 5.9),
    4: (21.2, 8.87, 20.0, 9.9),
    5: (10.2, 16.83, 10.0, 17.85),
    6: (5.05, 32.48, 5.0, 33.48),
}


def _check_read_rate(read_rate_hz: float) -> None:
    if not 0 < read_rate_hz <= 8000.0:
        raise ConfigError(f"read_rate_hz {read_rate_hz} outside (0, 8000]")


def dlpf_cfg_for(read_rate_hz: float) -> int:
    """The widest DLPF_CFG (0..6) whose accel and gyro bandwidths on every part stay below
    the read's Nyquist rate ``read_rate_hz`` / 2: the chip's filter is the anti-alias filter
    for the loop (3 at 100 Hz: 44/42 Hz; 6 if even 5 Hz is too wide)."""
    _check_read_rate(read_rate_hz)
    nyquist_hz = read_rate_hz / 2.0
    for cfg in range(7):
        if max(DLPF_6050[cfg][0], DLPF_6050[cfg][2], DLPF_9250[cfg][0], DLPF_9250[cfg][2]) < nyquist_hz:
            return cfg
    return 6


def smplrt_div_for(read_rate_hz: float, dlpf_cfg: int) -> int:
    """Largest SMPLRT_DIV with gyro output rate / (1 + div) ≥ 8 × ``read_rate_hz`` (0 when the
    undivided rate is already slower): 0 at a 100 Hz read, 1 kHz samples.

    A read returns the last sample, up to one sample period old, and the chip's clock is not
    the loop's (PLL tolerance): a sample rate near the read rate makes that age a slow
    sawtooth that aliases motion into integrated angle. Sampling ≥ 8× faster keeps the age
    small and the beat far above the motion; DLPF_CFG band-limits for the loop's read.
    """
    _check_read_rate(read_rate_hz)
    base_hz = 8000.0 if dlpf_cfg in (0, 7) else 1000.0
    div = int(base_hz / (OVERSAMPLE * read_rate_hz) + 1e-9) - 1
    return max(0, min(255, div))


class _MpuBase:
    """Shared start-up and decode; subclasses supply the three register accessors.

    ``read_rate_hz``: how often the caller reads (the loop rate, 100 Hz). The chip samples much
    faster (``smplrt_div_for``: SMPLRT_DIV 0, 1 kHz at a 100 Hz read) and DLPF_CFG band-limits for the read (``dlpf_cfg_for``: 3 at 100 Hz), both
    overridable (``smplrt_div``, ``dlpf_cfg``). ``self.output_rate_hz`` and
    ``DeviceInfo.output_rate_hz`` are the chip's sample rate, gyro output / (1 + SMPLRT_DIV).
    """

    bus_name = "?"

    def __init__(
        self,
        *,
        clock: Clock,
        read_rate_hz: float,
        dlpf_cfg: int | None,
        smplrt_div: int | None,
        gyro_fs_dps: int,
        accel_fs_g: int,
        expected_part: str | None,
        accel_dlpf_cfg: int | None,
        stuck_reads: int | None,
    ) -> None:
        self.read_rate_hz = float(read_rate_hz)
        _check_read_rate(self.read_rate_hz)
        if dlpf_cfg is None:
            dlpf_cfg = dlpf_cfg_for(self.read_rate_hz)
        if not 0 <= dlpf_cfg <= 7:
            raise ConfigError(f"dlpf_cfg {dlpf_cfg} outside 0..7")
        if smplrt_div is not None and not 0 <= smplrt_div <= 255:
            raise ConfigError(f"smplrt_div {smplrt_div} outside 0..255")
        if gyro_fs_dps not in GYRO_FS_DPS:
            raise ConfigError(f"gyro_fs_dps {gyro_fs_dps} not one of {sorted(GYRO_FS_DPS)}")
        if accel_fs_g not in ACCEL_FS_G:
            raise ConfigError(f"accel_fs_g {accel_fs_g} not one of {sorted(ACCEL_FS_G)}")
        if expected_part is not None and expected_part not in TEMP_SCALE:
            raise ConfigError(f"expected_part {expected_part!r} not one of {sorted(TEMP_SCALE)}")
        self.clock = clock
        self.dlpf_cfg = dlpf_cfg
        self.smplrt_div = (
            smplrt_div_for(self.read_rate_hz, dlpf_cfg) if smplrt_div is None else smplrt_div
        )
        base_hz = 8000.0 if dlpf_cfg in (0, 7) else 1000.0
        self.output_rate_hz = base_hz / (1 + self.smplrt_div)
        self.gyro_fs_dps = gyro_fs_dps
        self.accel_fs_g = accel_fs_g
        self.expected_part = expected_part
        self.accel_dlpf_cfg = dlpf_cfg if accel_dlpf_cfg is None else accel_dlpf_cfg
        self.stuck_reads = stuck_reads
        self.part: str | None = None
        self.info: DeviceInfo | None = None
        self._gyro_scale = math.radians(1.0 / GYRO_LSB_PER_DPS[gyro_fs_dps])
        self._accel_scale = G0_MPS2 * accel_fs_g / 32768.0  # 16384 LSB/g at ±2 g
        self._temp_lsb, self._temp_off = TEMP_SCALE["mpu6050"]
        self._unpack = struct.Struct(">7h").unpack
        self._stuck = StuckDetector(stuck_reads, "samples")

    # Subclass hooks -------------------------------------------------------------------------
    def _read_reg(self, reg: int) -> int:
        raise NotImplementedError

    def _write_reg(self, reg: int, value: int) -> None:
        raise NotImplementedError

    def _read_block(self, reg: int, n: int) -> bytes:
        raise NotImplementedError

    def _after_reset(self) -> None:
        """Interface-specific set-up right after reset (SPI: disable the I2C interface)."""

    # ----------------------------------------------------------------------------------------
    def start(self) -> DeviceInfo:
        """Reset, identify, wake on the gyro PLL, configure (blocking on the clock, ~100 ms)."""
        return run_blocking(self.start_steps(), self.clock)

    def config_bytes(self) -> list[tuple[int, int]]:
        """(register, value) pairs written after wake-up, in order."""
        out = [
            (REG["CONFIG"], FIELDS["CONFIG.DLPF_CFG"].insert(0, self.dlpf_cfg)),
            (REG["SMPLRT_DIV"], self.smplrt_div),
            (REG["GYRO_CONFIG"], FIELDS["GYRO_CONFIG.FS_SEL"].insert(0, GYRO_FS_DPS[self.gyro_fs_dps])),
            (REG["ACCEL_CONFIG"], FIELDS["ACCEL_CONFIG.AFS_SEL"].insert(0, ACCEL_FS_G[self.accel_fs_g])),
        ]
        if self.part in ("mpu6500", "mpu9250"):
            out.append(
                (
                    REG["ACCEL_CONFIG2"],
                    FIELDS["ACCEL_CONFIG2.A_DLPF_CFG"].insert(0, self.accel_dlpf_cfg),
                )
            )
        return out

    def start_steps(self) -> StartSteps:
        self._stuck.reset()
        try:
            self._write_reg(REG["PWR_MGMT_1"], 0x80)  # DEVICE_RESET (self-clearing)
        except BusError as exc:
            if exc.errno in _NACK_ERRNOS:
                raise DeviceNotFoundError(
                    f"no answer ({exc.strerror}) — check wiring, address and mux channel"
                ) from exc
            raise
        yield RESET_S
        # Some parts may need a little longer than the 100 ms everyone waits (UNCONFIRMED):
        # poll a NACKing part for up to RESET_POLL_MAX_S more before calling it absent.
        waited_s = 0.0
        while True:
            try:
                self._after_reset()
                who = self._read_reg(REG["WHO_AM_I"])
                break
            except BusError as exc:
                if exc.errno not in _NACK_ERRNOS or waited_s >= RESET_POLL_MAX_S:
                    if exc.errno in _NACK_ERRNOS:
                        raise DeviceNotFoundError(
                            f"no answer after reset ({exc.strerror}) — check wiring, address "
                            "and mux channel"
                        ) from exc
                    raise
            yield RESET_POLL_S
            waited_s += RESET_POLL_S
        part = WHO_AM_I_PART.get(who)
        if part is None:
            err = DeviceNotFoundError if who in (0x00, 0xFF) else WrongDeviceError
            raise err(
                f"WHO_AM_I 0x{who:02X}, expected 0x68 (MPU-6050), 0x70 (MPU-6500) or "
                "0x71 (MPU-9250) — check wiring and address"
            )
        if self.expected_part is not None and part != self.expected_part:
            raise WrongDeviceError(
                f"WHO_AM_I 0x{who:02X} is an {part}, configured as {self.expected_part}"
            )
        self._check_part(part)
        self.part = part
        self._temp_lsb, self._temp_off = TEMP_SCALE[part]
        # Wake with the gyro PLL as clock, SLEEP clear [KMPU].
        pwr = FIELDS["PWR_MGMT_1.CLKSEL"].insert(0, CLKSEL_PLL)
        self._write_reg(REG["PWR_MGMT_1"], pwr)
        config = self.config_bytes()
        for reg, value in config:
            self._write_reg(reg, value)
        for reg, value in [(REG["PWR_MGMT_1"], pwr), *config]:
            back = self._read_reg(reg)
            if back != value:
                raise BusError(
                    f"register 0x{reg:02X} reads 0x{back:02X} after writing 0x{value:02X}"
                )
        self.info = DeviceInfo(
            part=part,
            product_id=who,
            serial=None,
            lot=None,
            self_test=None,
            crc_enabled=False,
            output_rate_hz=self.output_rate_hz,
        )
        return self.info

    def _check_part(self, part: str) -> None:
        pass

    def scale_factors(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(gyro rad/s per LSB, accel m/s² per LSB) per axis for the configured ranges: what
        ``read`` multiplies the register counts by."""
        g, a = self._gyro_scale, self._accel_scale
        return (g, g, g), (a, a, a)

    def read(self) -> ImuSample:
        """One 14-byte block read from ACCEL_XOUT_H, decoded into SI in the unit's axes."""
        t_ns = self.clock.monotonic_ns()
        raw = self._read_block(0x3B, 14)
        if raw == _ALL_FF or raw == _ALL_00:
            # Floating (SPI) MISO, or a part asleep / just reset: no sample, not zeros.
            raise DeviceNotFoundError(
                f"sample block read all 0x{raw[0]:02X}: part not answering or asleep"
            )
        if self.stuck_reads is not None:
            self._stuck.check(raw)
        ax, ay, az, t, gx, gy, gz = self._unpack(raw)
        # Any axis at either end of int16 (chained compares: no tuples built per read).
        flags = 0 if (
            -32768 < ax < 32767 and -32768 < ay < 32767 and -32768 < az < 32767
            and -32768 < gx < 32767 and -32768 < gy < 32767 and -32768 < gz < 32767
        ) else int(SampleFlag.SATURATED)
        a = self._accel_scale
        g = self._gyro_scale
        return ImuSample(
            t_ns,
            (gx * g, gy * g, gz * g),
            (ax * a, ay * a, az * a),
            t / self._temp_lsb + self._temp_off,
            flags,
            counts=(gx, gy, gz, ax, ay, az),
        )


class Mpu6050(_MpuBase):
    """An MPU-6050/6500/9250 on an I2C bus (or a ``MuxChannel``)."""

    def __init__(
        self,
        bus: I2cBus,
        address: int = 0x68,
        *,
        clock: Clock,
        read_rate_hz: float = DEFAULT_READ_RATE_HZ,
        dlpf_cfg: int | None = None,
        smplrt_div: int | None = None,
        gyro_fs_dps: int = DEFAULT_GYRO_FS_DPS,
        accel_fs_g: int = DEFAULT_ACCEL_FS_G,
        expected_part: str | None = None,
        accel_dlpf_cfg: int | None = None,
        stuck_reads: int | None = 200,
    ) -> None:
        super().__init__(
            clock=clock,
            read_rate_hz=read_rate_hz,
            dlpf_cfg=dlpf_cfg,
            smplrt_div=smplrt_div,
            gyro_fs_dps=gyro_fs_dps,
            accel_fs_g=accel_fs_g,
            expected_part=expected_part,
            accel_dlpf_cfg=accel_dlpf_cfg,
            stuck_reads=stuck_reads,
        )
        if address not in (0x68, 0x69):
            raise ConfigError(f"address 0x{address:02X}: an MPU answers at 0x68 or 0x69")
        self.bus = bus
        self.address = address

    def _read_reg(self, reg: int) -> int:
        try:
            return self.bus.read_byte_data(self.address, reg)
        except OSError as exc:
            raise BusError(exc.errno, f"I2C read 0x{self.address:02X}/0x{reg:02X}: {exc.strerror or exc}") from exc

    def _write_reg(self, reg: int, value: int) -> None:
        try:
            self.bus.write_byte_data(self.address, reg, value)
        except OSError as exc:
            raise BusError(exc.errno, f"I2C write 0x{self.address:02X}/0x{reg:02X}: {exc.strerror or exc}") from exc

    def _read_block(self, reg: int, n: int) -> bytes:
        try:
            return bytes(self.bus.read_i2c_block_data(self.address, reg, n))
        except OSError as exc:
            raise BusError(exc.errno, f"I2C block read 0x{self.address:02X}: {exc.strerror or exc}") from exc


class MpuSpi(_MpuBase):
    """An MPU-6500/9250 on SPI (the MPU-6050 has no SPI): first byte 0x80 | address to read."""

    def __init__(
        self,
        spi: SpiBus,
        *,
        clock: Clock,
        read_rate_hz: float = DEFAULT_READ_RATE_HZ,
        dlpf_cfg: int | None = None,
        smplrt_div: int | None = None,
        gyro_fs_dps: int = DEFAULT_GYRO_FS_DPS,
        accel_fs_g: int = DEFAULT_ACCEL_FS_G,
        expected_part: str | None = None,
        accel_dlpf_cfg: int | None = None,
        stuck_reads: int | None = 200,
    ) -> None:
        super().__init__(
            clock=clock,
            read_rate_hz=read_rate_hz,
            dlpf_cfg=dlpf_cfg,
            smplrt_div=smplrt_div,
            gyro_fs_dps=gyro_fs_dps,
            accel_fs_g=accel_fs_g,
            expected_part=expected_part,
            accel_dlpf_cfg=accel_dlpf_cfg,
            stuck_reads=stuck_reads,
        )
        if expected_part == "mpu6050":
            raise ConfigError("the MPU-6050 has no SPI interface: put it on I2C")
        self.spi = spi

    def _xfer(self, data: list[int]) -> Sequence[int]:
        try:
            return self.spi.xfer2(data)
        except OSError as exc:
            raise BusError(exc.errno, f"SPI transfer failed: {exc.strerror or exc}") from exc

    def _read_reg(self, reg: int) -> int:
        return self._xfer([0x80 | reg, 0x00])[1]

    def _write_reg(self, reg: int, value: int) -> None:
        self._xfer([reg & 0x7F, value & 0xFF])

    def _read_block(self, reg: int, n: int) -> bytes:
        return bytes(self._xfer([0x80 | reg] + [0] * n)[1:])

    def start_steps(self) -> StartSteps:
        # 1 MHz covers every register; 20 MHz would be allowed for sensor reads only [PS9250].
        if self.spi.mode not in (0, 3):
            self.spi.mode = 0  # 0 works on SPI0 and SPI1 (SPI1 has no mode 3)
        if not self.spi.max_speed_hz or self.spi.max_speed_hz > 1_000_000:
            self.spi.max_speed_hz = 1_000_000
        return (yield from super().start_steps())

    def _after_reset(self) -> None:
        # USER_CTRL.I2C_IF_DIS when on SPI [PS9250, KMPU]
        self._write_reg(REG["USER_CTRL"], FIELDS["USER_CTRL.I2C_IF_DIS"].insert(0, 1))

    def _check_part(self, part: str) -> None:
        if part == "mpu6050":
            raise WrongDeviceError("WHO_AM_I 0x68 (MPU-6050) on SPI: the 6050 has no SPI")
