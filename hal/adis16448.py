"""ADIS16448 over SPI at register level (HARDWARE.md §1).

Register access is one ``xfer2([hi, lo])`` per 16-bit frame with a stall (CS high) between frames;
a read's answer comes back in the *next* frame. A sample is one burst: a single ``xfer2`` of
0x3E00 followed by 12 (13 with CRC) zero words, CS held low, at ≤ 1 MHz.

Raises: ``DeviceNotFoundError`` (PROD_ID 0x0000/0xFFFF), ``WrongDeviceError`` (another ID),
``SelfTestError``, ``CrcError`` (burst CRC failed twice), ``StuckError`` (bit-identical bursts),
``BusError`` (the bus raised ``OSError``), ``ConfigError`` (bad parameters).
"""

from __future__ import annotations

import functools
import logging
import math
import struct
from collections.abc import Sequence

from hal.bus import SpiBus
from hal.clock import Clock, SystemClock
from hal.device import (
    DEFAULT_READ_RATE_HZ,
    DeviceInfo,
    StartSteps,
    StuckDetector,
    run_blocking,
)
from hal.errors import (
    BusError,
    ConfigError,
    CrcError,
    DeviceNotFoundError,
    SelfTestError,
    WrongDeviceError,
)
from hal.regmap import Field, rmw
from hal.sample import G0_MPS2, ImuSample, SampleFlag

log = logging.getLogger(__name__)

# Register addresses (even = low byte; the high byte is at address + 1) [JC, WPI, K400, PX4A].
REG: dict[str, int] = {
    "FLASH_CNT": 0x00,
    "XGYRO_OUT": 0x04, "YGYRO_OUT": 0x06, "ZGYRO_OUT": 0x08,
    "XACCL_OUT": 0x0A, "YACCL_OUT": 0x0C, "ZACCL_OUT": 0x0E,
    "XMAGN_OUT": 0x10, "YMAGN_OUT": 0x12, "ZMAGN_OUT": 0x14,
    "BARO_OUT": 0x16, "TEMP_OUT": 0x18,
    "XGYRO_OFF": 0x1A, "YGYRO_OFF": 0x1C, "ZGYRO_OFF": 0x1E,
    "XACCL_OFF": 0x20, "YACCL_OFF": 0x22, "ZACCL_OFF": 0x24,
    "GPIO_CTRL": 0x32, "MSC_CTRL": 0x34, "SMPL_PRD": 0x36, "SENS_AVG": 0x38,
    "SEQ_CNT": 0x3A, "DIAG_STAT": 0x3C, "GLOB_CMD": 0x3E,
    "LOT_ID1": 0x52, "LOT_ID2": 0x54, "PROD_ID": 0x56, "SERIAL_NUM": 0x58,
}

FIELDS: dict[str, Field] = {
    "MSC_CTRL.MEM_TEST": Field(0x34, 11, 1),
    "MSC_CTRL.SELF_TEST": Field(0x34, 10, 1),  # self-clearing
    "MSC_CTRL.POP_ALIGN": Field(0x34, 6, 1),
    "MSC_CTRL.CRC_EN": Field(0x34, 4, 1),
    "MSC_CTRL.DR_EN": Field(0x34, 2, 1),
    "MSC_CTRL.DR_POL": Field(0x34, 1, 1),
    "MSC_CTRL.DR_LINE": Field(0x34, 0, 1),
    "SMPL_PRD.DEC": Field(0x36, 8, 5),  # output rate = 819.2 / 2**D
    "SMPL_PRD.INT_CLK": Field(0x36, 0, 1),
    "SENS_AVG.GYRO_RANGE": Field(0x38, 8, 3),  # 0b100 = ±1000 °/s (the only confirmed one)
    "SENS_AVG.FILTER": Field(0x38, 0, 3),  # Bartlett window, 2**B taps
    "GLOB_CMD.SW_RESET": Field(0x3E, 7, 1),
}

PROD_ID_16448 = 0x4040
LOT_ID1_WITH_CRC = 0x1824  # PX4 enables the burst CRC only for this lot [PX4A]
INTERNAL_RATE_HZ = 819.2
RESET_S = 0.090  # reset recovery [PX4A, K400]
POWER_ON_S = 0.205  # power-on start-up [PX4A]
ID_POLL_S = 0.020
SELF_TEST_WAIT_S = 0.090  # PX4 waits 90 ms, then polls MSC_CTRL b10 (K400 says 45 ms)
SELF_TEST_POLLS = 5
SELF_TEST_POLL_S = 0.010
BURST_MAX_HZ = 1_000_000
REGISTER_MAX_HZ = 2_000_000

# DIAG_STAT bits [PX4A]
DIAG_SELF_TEST_FAIL_MASK = 0xFC00  # b15..b10 per-axis accel/gyro self-test fail
DIAG_NEW_MAG_BARO = 1 << 7
DIAG_FLASH = 1 << 6
DIAG_SELF_TEST_ERR = 1 << 5
DIAG_SPI_ERR = 1 << 3
DIAG_ERROR_MASK = 0xFFFF & ~DIAG_NEW_MAG_BARO

# Scales [K400, JC, WPI, PX4A]
GYRO_RPS_PER_LSB = math.radians(0.04)
ACCEL_MPS2_PER_LSB = G0_MPS2 / 1200.0
MAG_GAUSS_PER_LSB = 142.9e-6
BARO_MBAR_PER_LSB = 0.02
TEMP_C_PER_LSB = 0.07386
TEMP_C_AT_ZERO = 31.0
GYRO_FULL_SCALE_LSB = 25000  # ±1000 °/s
ACCEL_FULL_SCALE_LSB = 21600  # ±18 g

_BURST_WORDS = 12  # DIAG_STAT, 3 gyro, 3 accel, 3 mag, BARO, TEMP
_GFS = GYRO_FULL_SCALE_LSB
_AFS = ACCEL_FULL_SCALE_LSB


def _crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        reg = i
        for _ in range(8):
            reg = (reg >> 1) ^ 0x1021 if reg & 1 else reg >> 1
        table.append(reg)
    return tuple(table)


CRC_TABLE = _crc_table()


@functools.cache
def _crc_table16() -> list[int]:
    """Two table steps fused: one lookup per 16-bit word (built on first use, ~15 ms)."""
    t = CRC_TABLE
    # r = (x >> 8) ^ t[x & 0xFF] (the low byte goes in first), then the high byte's step
    return [((r := (x >> 8) ^ t[x & 0xFF]) >> 8) ^ t[r & 0xFF] for x in range(65536)]


def burst_crc_words(words: Sequence[int]) -> int:
    """ADIS16448 burst CRC over the 11 words XGYRO..TEMP (unsigned, as read MSB first).

    Per HARDWARE.md: words fed low byte first, bits LSB first, register 0xFFFF, shift right and
    xor 0x1021; complement and byte-swap at the end. A word read MSB first *is* the value whose
    low byte enters first, so one 16-bit table lookup per word does it.
    """
    t = _crc_table16()
    reg = 0xFFFF
    for w in words:
        reg = t[reg ^ w]
    reg = ~reg & 0xFFFF
    return ((reg & 0xFF) << 8) | (reg >> 8)


def burst_crc_bytes(data: bytes | bytearray | list[int]) -> int:
    """The burst CRC of the 22 bytes XGYRO..TEMP as they arrive on MISO."""
    b = bytes(data)
    return burst_crc_words(struct.unpack(f">{len(b) // 2}H", b))


def burst_crc(words: Sequence[int]) -> int:
    """The burst CRC of 16-bit words (XGYRO..TEMP)."""
    return burst_crc_words([w & 0xFFFF for w in words])


OVERSAMPLE = 8  # the chip's output rate is at least this many times the read rate


def _check_read_rate(read_rate_hz: float) -> None:
    if not 0 < read_rate_hz <= INTERNAL_RATE_HZ:
        raise ConfigError(f"read_rate_hz {read_rate_hz} outside (0, {INTERNAL_RATE_HZ}]")


def decimation_for(read_rate_hz: float) -> int:
    """Largest D with 819.2 / 2**D ≥ 8 × ``read_rate_hz`` (0 when even D = 0 is slower).

    The loop's clock and the chip's are independent, so a read returns the last output, up to
    one output period old; a chip output rate near the read rate makes that age a slow
    sawtooth (a sample skipped at the beat frequency) that aliases motion into integrated
    angle. Running the chip ≥ 8× faster keeps the age under 1/8 of a loop period and pushes
    the beat far above the motion's band.
    """
    _check_read_rate(read_rate_hz)
    d = 0
    while d < 31 and INTERNAL_RATE_HZ / 2 ** (d + 1) >= OVERSAMPLE * read_rate_hz:
        d += 1
    return d


def filter_log2_for(read_rate_hz: float, decimation: int) -> int:
    """Bartlett B = floor(log2(819.2 / ``read_rate_hz``)) − D, in 0..7.

    2**B taps at the internal 819.2 SPS span about one read period (8 taps = 9.8 ms at a
    100 Hz read): the chip's filter is the anti-alias filter for the loop's read rate.
    """
    _check_read_rate(read_rate_hz)
    b = math.floor(math.log2(INTERNAL_RATE_HZ / read_rate_hz) + 1e-9) - decimation
    return max(0, min(7, b))


class Adis16448:
    """One ADIS16448 on an opened SPI bus.

    ``read_rate_hz``: how often the caller reads (the loop rate, 100 Hz). The chip runs much
    faster and filters (``decimation_for``, ``filter_log2_for``): at 100 Hz, D = 0 (819.2 SPS
    out) and B = 3 (8-tap Bartlett). ``self.output_rate_hz`` and ``DeviceInfo.output_rate_hz``
    are the chip's real output rate, 819.2 / 2**D.
    ``decimation``: D (0..31), None = ``decimation_for(read_rate_hz)``.
    ``filter_log2``: Bartlett taps 2**B (0..7), None = ``filter_log2_for(read_rate_hz, D)``.
    ``crc``: None enables the burst CRC when LOT_ID1 = 0x1824; True requires it; False disables.
    ``stuck_reads``: this many bit-identical bursts in a row raise ``StuckError`` (real sensor
    noise never repeats 11 words for long; None disables).
    """

    def __init__(
        self,
        spi: SpiBus,
        *,
        clock: Clock,
        read_rate_hz: float = DEFAULT_READ_RATE_HZ,
        decimation: int | None = None,
        crc: bool | None = None,
        self_test: bool = True,
        stall_s: float = 10e-6,
        filter_log2: int | None = None,
        stuck_reads: int | None = 200,
    ) -> None:
        self.spi = spi
        self.clock = clock
        self.read_rate_hz = float(read_rate_hz)
        _check_read_rate(self.read_rate_hz)
        if decimation is not None and not 0 <= decimation <= 31:
            raise ConfigError(f"decimation {decimation} outside 0..31")
        self.decimation = decimation_for(self.read_rate_hz) if decimation is None else decimation
        self.output_rate_hz = INTERNAL_RATE_HZ / 2**self.decimation
        self.filter_log2 = (
            filter_log2_for(self.read_rate_hz, self.decimation)
            if filter_log2 is None
            else filter_log2
        )
        if not 0 <= self.filter_log2 <= 7:
            raise ConfigError(f"filter_log2 {self.filter_log2} outside 0..7")
        self.crc_request = crc
        self.self_test = self_test
        self.stall_s = stall_s
        self._stall_ns = round(stall_s * 1e9)
        self._last_xfer_ns = -(1 << 62)
        self.stuck_reads = stuck_reads
        self.crc_enabled = False
        self.info: DeviceInfo | None = None
        # A tuple: spidev writes its answer into a list it is given (hal.bus.SpiBus).
        self._burst_tx: tuple[int, ...] = (0x3E, 0x00) + (0,) * (2 * _BURST_WORDS)
        self._all_ff = b"\xff" * (2 * _BURST_WORDS)
        self._all_00 = bytes(2 * _BURST_WORDS)
        # Bursts are decoded as received: the first word answers the previous frame. DIAG_STAT,
        # the 11 outputs as signed words (BARO and TEMP are fixed up in _decode), and the CRC.
        self._unpack = struct.Struct(">2xH11h").unpack_from
        self._unpack_crc = struct.Struct(">2xH11hH").unpack_from
        self._unpack_u = struct.Struct(">2x13H").unpack_from
        self._t16 = _crc_table16()  # built now, not inside the first timed read
        self._stuck = StuckDetector(stuck_reads, "bursts")

    # --- 16-bit frames -------------------------------------------------------------------------

    def _stall(self) -> None:
        """CS high ≥ 9 µs between frames [PX4A]: wait out what is left of ``stall_s`` since the
        last transfer. On the real clock a busy-wait (``time.sleep`` would take ~60 µs+); on
        any other clock ``sleep``, which for a virtual clock just advances it."""
        if self.stall_s <= 0:
            return
        clock = self.clock
        due = self._last_xfer_ns + self._stall_ns
        now = clock.monotonic_ns()
        if now >= due:
            return
        if isinstance(clock, SystemClock):
            while clock.monotonic_ns() < due:
                pass
        else:
            clock.sleep((due - now) / 1e9)

    def _frame(self, hi: int, lo: int) -> int:
        self._stall()
        try:
            rx = self.spi.xfer2([hi, lo])
        except OSError as exc:
            raise BusError(exc.errno, f"SPI transfer failed: {exc.strerror or exc}") from exc
        finally:
            self._last_xfer_ns = self.clock.monotonic_ns()
        return (rx[0] << 8) | rx[1]

    def read_reg(self, addr: int) -> int:
        """Read one 16-bit register: the command frame, then a frame that clocks out the answer."""
        self._frame(addr & 0x7E, 0x00)
        return self._frame(0x00, 0x00)

    def read_regs(self, addrs: list[int]) -> list[int]:
        """Pipelined reads: each frame carries the next command and returns the previous answer."""
        self._frame(addrs[0] & 0x7E, 0x00)
        out = []
        for a in addrs[1:]:
            out.append(self._frame(a & 0x7E, 0x00))
        out.append(self._frame(0x00, 0x00))
        return out

    def write_byte(self, addr: int, value: int) -> None:
        self._frame(0x80 | (addr & 0x7F), value & 0xFF)

    def write_reg(self, addr: int, value: int) -> None:
        """A 16-bit register: low byte to the even address first, then the high byte [KADIS]."""
        self.write_byte(addr & 0x7E, value & 0xFF)
        self.write_byte((addr & 0x7E) + 1, (value >> 8) & 0xFF)

    def set_field(self, name: str, value: int) -> int:
        return rmw(self.read_reg, self.write_reg, FIELDS[name], value)

    # --- start-up ------------------------------------------------------------------------------

    def start(self) -> DeviceInfo:
        """Reset, identify, self-test, configure (blocking on the injected clock, ~200 ms)."""
        return run_blocking(self.start_steps(), self.clock)

    def start_steps(self) -> StartSteps:
        """Start-up as a generator of waits (see ``hal.device``)."""
        self.crc_enabled = False
        self._stuck.reset()
        if self.spi.mode != 3:
            self.spi.mode = 3
        if not self.spi.max_speed_hz or self.spi.max_speed_hz > BURST_MAX_HZ:
            self.spi.max_speed_hz = BURST_MAX_HZ
        self.write_byte(0x3E, 0x80)  # GLOB_CMD b7: software reset, the frame 0xBE80
        yield RESET_S
        # WPI reads PROD_ID twice and keeps the second. A part still in its 205 ms power-on
        # start-up (e.g. just back from a power loss) ignored the reset and answers nothing
        # yet: poll until POWER_ON_S has passed before calling it absent.
        waited_s = RESET_S
        while True:
            prod_id = self.read_regs([REG["PROD_ID"], REG["PROD_ID"]])[1]
            if prod_id not in (0x0000, 0xFFFF) or waited_s >= POWER_ON_S:
                break
            yield ID_POLL_S
            waited_s += ID_POLL_S
        if prod_id in (0x0000, 0xFFFF):
            raise DeviceNotFoundError(
                f"PROD_ID 0x{prod_id:04X}, expected 0x{PROD_ID_16448:04X} — no ADIS16448 "
                "answered: check wiring, chip select and SPI mode 3"
            )
        if prod_id != PROD_ID_16448:
            raise WrongDeviceError(
                f"PROD_ID 0x{prod_id:04X}, expected 0x{PROD_ID_16448:04X} — check wiring and "
                "SPI mode 3"
            )
        lot1, lot2, serial = self.read_regs([REG["LOT_ID1"], REG["LOT_ID2"], REG["SERIAL_NUM"]])
        yield 0.0
        st_result: bool | None = None
        if self.self_test:
            self.write_byte(0x35, 0x04)  # MSC_CTRL b10 via its high byte: the frame 0xB504
            yield SELF_TEST_WAIT_S
            for _ in range(SELF_TEST_POLLS):
                if not FIELDS["MSC_CTRL.SELF_TEST"].extract(self.read_reg(REG["MSC_CTRL"])):
                    break
                yield SELF_TEST_POLL_S
            else:
                raise SelfTestError("self-test did not finish (MSC_CTRL b10 still set)")
            diag = self.read_reg(REG["DIAG_STAT"])
            if diag & (DIAG_SELF_TEST_FAIL_MASK | DIAG_SELF_TEST_ERR):
                raise SelfTestError(f"self-test failed: DIAG_STAT 0x{diag:04X}")
            st_result = True
            yield 0.0
        # Decimation, filter, range (±1000 °/s kept: the only range whose scale is confirmed).
        self.write_reg(REG["SMPL_PRD"], (self.decimation << 8) | 0x01)
        self.write_reg(REG["SENS_AVG"], (0b100 << 8) | self.filter_log2)
        want_crc = self.crc_request if self.crc_request is not None else lot1 == LOT_ID1_WITH_CRC
        msc = self.read_reg(REG["MSC_CTRL"])
        new_msc = FIELDS["MSC_CTRL.CRC_EN"].insert(msc, 1 if want_crc else 0)
        if new_msc != msc:
            self.write_byte(REG["MSC_CTRL"], new_msc & 0xFF)  # CRC_EN is in the low byte
        smpl, avg, msc_back = self.read_regs([REG["SMPL_PRD"], REG["SENS_AVG"], REG["MSC_CTRL"]])
        if smpl != (self.decimation << 8) | 0x01 or avg != (0b100 << 8) | self.filter_log2:
            raise BusError(
                f"configuration did not stick: SMPL_PRD 0x{smpl:04X}, SENS_AVG 0x{avg:04X}"
            )
        crc_on = bool(FIELDS["MSC_CTRL.CRC_EN"].extract(msc_back))
        if want_crc and not crc_on and self.crc_request is None:
            log.warning(
                "LOT_ID1 0x%04X should have the burst CRC but MSC_CTRL b4 did not stick: "
                "reading without CRC", lot1,
            )
        if self.crc_request and not crc_on:
            raise ConfigError(
                f"burst CRC requested but this part (LOT_ID1 0x{lot1:04X}) does not keep "
                "MSC_CTRL b4: use crc=None or False"
            )
        self.crc_enabled = crc_on
        words = _BURST_WORDS + (1 if crc_on else 0)
        self._burst_tx = (0x3E, 0x00) + (0,) * (2 * words)
        self._all_ff = b"\xff" * (2 * words)
        self._all_00 = bytes(2 * words)
        self.info = DeviceInfo(
            part="adis16448",
            product_id=prod_id,
            serial=serial,
            lot=(lot1, lot2),
            self_test=st_result,
            crc_enabled=crc_on,
            output_rate_hz=self.output_rate_hz,
        )
        log.debug("ADIS16448 serial 0x%04X lot %04X/%04X started", serial, lot1, lot2)
        return self.info

    # --- sample --------------------------------------------------------------------------------

    def _burst(self, now_ns: int) -> bytes:
        """One burst's bytes as received, the previous frame's answer first (``now_ns``: the
        clock just before, to see whether a stall is still due)."""
        if now_ns < self._last_xfer_ns + self._stall_ns:
            self._stall()
        try:
            rx = self.spi.xfer2(self._burst_tx)
        except OSError as exc:
            raise BusError(exc.errno, f"SPI burst failed: {exc.strerror or exc}") from exc
        finally:
            self._last_xfer_ns = self.clock.monotonic_ns()
        return bytes(rx)

    def scale_factors(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(gyro rad/s per LSB, accel m/s² per LSB) per axis: what ``read`` multiplies the
        register counts by."""
        g, a = GYRO_RPS_PER_LSB, ACCEL_MPS2_PER_LSB
        return (g, g, g), (a, a, a)

    def read(self) -> ImuSample:
        """One burst (retried once on a CRC mismatch) decoded into SI, in the unit's axes."""
        # The common case inline (CRC and decode: locals only); a CRC mismatch or a bad/stuck
        # burst take the general path below.
        t_ns = self.clock.monotonic_ns()
        raw = self._burst(t_ns)
        if self.crc_enabled:
            if len(raw) < 28:
                return self._read_retry(raw, t_ns)
            t = self._t16
            words = self._unpack_crc(raw)
            (_, w1, w2, w3, w4, w5, w6, w7, w8, w9, w10, w11, crc) = words
            # burst_crc_words over XGYRO..TEMP, unrolled. The words are signed here: for a
            # negative word r ^ w is the unsigned index minus 65536, and a negative index reads
            # the 65536-entry table from its end, i.e. the same entry.
            r = t[t[t[t[t[t[t[t[t[t[t[0xFFFF ^ w1] ^ w2] ^ w3] ^ w4] ^ w5] ^ w6] ^ w7] ^ w8]
                          ^ w9] ^ w10] ^ w11]
            r = ~r & 0xFFFF
            if ((r & 0xFF) << 8) | (r >> 8) != crc:
                return self._read_retry(raw, t_ns)
            return self._decode(raw, words[:12], t_ns, 0)
        return self._decode(raw, self._unpack(raw), t_ns, 0)

    def _read_retry(self, raw: bytes, t_ns: int) -> ImuSample:
        """The first burst failed its CRC: one more burst, which must pass."""
        t_ns = self.clock.monotonic_ns()
        raw = self._burst(t_ns)
        if not self._crc_ok(raw):
            raise CrcError("burst CRC mismatch twice in a row")
        return self._decode(raw, self._unpack(raw), t_ns, SampleFlag.CRC_RETRIED)

    def _crc_ok(self, raw: bytes) -> bool:
        if len(raw) < 28:
            return False
        words = self._unpack_u(raw)
        return burst_crc_words(words[1:12]) == words[12]

    def _decode(self, raw: bytes, words: tuple[int, ...], t_ns: int, flags: int) -> ImuSample:
        """``words``: DIAG_STAT and the 11 outputs (signed) of the burst ``raw``."""
        body = raw[2:]
        if body == self._all_ff or body == self._all_00:
            raise DeviceNotFoundError(
                f"burst read all 0x{body[0]:02X}: nothing drives MISO (power, wiring, CS)"
            )
        if self.stuck_reads is not None:
            self._stuck.check(body)  # the words, not the answer to the previous frame
        diag, gx, gy, gz, ax, ay, az, mx, my, mz, baro, temp = words
        baro &= 0xFFFF  # unsigned: 1013 mbar = 50650 LSB [PX4A]
        temp &= 0x0FFF
        if temp & 0x0800:  # 12-bit two's complement
            temp -= 0x1000
        if diag & DIAG_ERROR_MASK:
            flags |= SampleFlag.DIAG_ERROR
        # Any axis at |x| ≥ full scale (chained compares: no max/abs calls per read).
        if not (
            -_GFS < gx < _GFS and -_GFS < gy < _GFS and -_GFS < gz < _GFS
            and -_AFS < ax < _AFS and -_AFS < ay < _AFS and -_AFS < az < _AFS
        ):
            flags |= SampleFlag.SATURATED
        g = GYRO_RPS_PER_LSB
        a = ACCEL_MPS2_PER_LSB
        m = MAG_GAUSS_PER_LSB
        return ImuSample(
            t_ns,
            (gx * g, gy * g, gz * g),
            (ax * a, ay * a, az * a),
            temp * TEMP_C_PER_LSB + TEMP_C_AT_ZERO,
            int(flags),
            diag,
            (mx * m, my * m, mz * m),
            baro * BARO_MBAR_PER_LSB,
            (gx, gy, gz, ax, ay, az),
        )
