"""A register-level ADIS16448 emulator exposing the spidev subset (HARDWARE.md §1).

Written from the datasheet facts, not from the driver. Behaviour where HARDWARE.md is silent
(all configurable, marked UNCONFIRMED):

- MISO in a frame that follows a write, a burst, or nothing: ``idle_word`` (0x0000).
- During reset recovery (90 ms) and power-on start-up (205 ms) frames are ignored and MISO
  answers ``busy_word`` (0x0000): the driver sees PROD_ID 0x0000 when it reads too early.
- MSC_CTRL power-up value ``msc_ctrl_default`` (0x0006), SMPL_PRD ``smpl_prd_default`` (0x0001).
- DIAG_STAT clears on read when ``diag_clear_on_read`` (True).
- Bus violations give garbage *and* a flag: SPI mode other than 3 → the command is lost and MISO
  carries the answer shifted one bit right (clock-phase slip); a stall shorter than
  ``min_stall_s`` (9 µs) between frames, or SCLK above 2 MHz for a register frame → command
  lost, MISO inverted, DIAG_STAT b3 (SPI communication error) set; a burst above 1 MHz → every
  data word has its LSB flipped (so the CRC fails) and the burst's DIAG_STAT carries b3.
- A ``dead`` fault is a power loss: when it ends the part powers up again (registers at
  power-up values, 205 ms start-up).
- The outputs update at the output rate 819.2 / 2**D SPS on the chip's own clock: output n is
  taken at n × 2**D / 819.2 s / (1 + ``clock_error_ppm`` · 1e-6) on the shared clock (the
  internal clock's tolerance: default 0 = exact). A read returns the latest output, computed
  only when a read asks for it (cost per read independent of the rate).
- With no faults and a motion source that has ``batch`` (``firmware_py.sim.source``), the
  outputs are computed up to ``BLOCK_READS`` at a time (numpy, the same floats and the same
  rounding as one at a time) for the output instants the next bursts will read if they keep the
  mean interval of the bursts since the last block (every instant when bursts come faster than
  two output periods), for twice as many bursts as that mean was taken over (64 at least, 2048
  at most); a burst that reads another instant gets it computed alone, as without ``batch``,
  and a block that misses ``BLOCK_MISS_RUN`` bursts in a row is dropped for a fresh start.
- The Bartlett filter (SENS_AVG [2:0]) and any averaging in the decimation are not emulated:
  outputs are unfiltered samples of the motion at the update instants, quantised to the LSB and
  saturated at ±1000 °/s, ±18 g; the real filter's group delay is not modelled.
"""

from __future__ import annotations

import bisect
import errno
import math
import struct
from collections.abc import Sequence

import numpy as np

from hal.clock import Clock
from hal.fakes.faults import FaultHost, MotionSource, Vec3, quantise
from hal.fakes.spi import xfer2_result

_G0 = 9.80665
_DEG_PER_LSB = 0.04
_LSB_PER_G = 1200.0
_GYRO_FS = 25000  # ±1000 °/s at 0.04 °/s per LSB
_ACCEL_FS = 21600  # ±18 g at 1/1200 g per LSB
_MAG_GAUSS_PER_LSB = 142.9e-6
_BARO_MBAR_PER_LSB = 0.02
_TEMP_C_PER_LSB = 0.07386
_TEMP_C_AT_ZERO = 31.0
_INTERNAL_HZ = 819.2
_LSB_PER_RAD_S = math.degrees(1.0) / _DEG_PER_LSB
_LSB_PER_MPS2 = _LSB_PER_G / _G0

# addresses
_MSC_CTRL = 0x34
_SMPL_PRD = 0x36
_SENS_AVG = 0x38
_DIAG_STAT = 0x3C
_GLOB_CMD = 0x3E
_LOT_ID1 = 0x52
_LOT_ID2 = 0x54
_PROD_ID = 0x56
_SERIAL_NUM = 0x58
_OUTPUTS = (0x04, 0x06, 0x08, 0x0A, 0x0C, 0x0E, 0x10, 0x12, 0x14, 0x16, 0x18)
_WRITABLE = frozenset(
    list(range(0x1A, 0x32, 2)) + [0x32, _MSC_CTRL, _SMPL_PRD, _SENS_AVG, _GLOB_CMD]
    + list(range(0x40, 0x4A, 2))
)

_CRC_LOT = 0x1824
BLOCK_READS = 2048  # output instants computed at once: 20 s of 100 Hz bursts, 48 KB
# The first block, before any interval is known, and the shortest: a block predicts no further
# ahead than twice the bursts its interval was measured over, so a start-up gap in a short
# measurement misleads one short block, not 20 s of bursts.
BLOCK_MIN = 64
# Bursts in a row that a block missed (each computed alone) before it is dropped: its phase is
# gone (a pause, a stalled loop), and the next block starts over as the first one did.
# Jitter near an output boundary misses single bursts, never eight in a row.
BLOCK_MISS_RUN = 8
_ROUND = 1.5 * 2.0**52


def _crc_bit_serial(data: bytes) -> int:
    """The HARDWARE.md burst CRC, bit by bit (the fake keeps its own, independent copy)."""
    reg = 0xFFFF
    for i in range(0, len(data), 2):
        for byte in (data[i + 1], data[i]):  # each word low byte first
            for bit in range(8):  # each byte LSB first
                if (reg ^ (byte >> bit)) & 1:
                    reg = (reg >> 1) ^ 0x1021
                else:
                    reg >>= 1
    reg = ~reg & 0xFFFF
    return ((reg & 0xFF) << 8) | (reg >> 8)


def _crc_table() -> list[int]:
    # The same recurrence one byte at a time: valid because it is linear in the register.
    out = []
    for i in range(256):
        reg = i
        for _ in range(8):
            reg = (reg >> 1) ^ 0x1021 if reg & 1 else reg >> 1
        out.append(reg)
    return out


_TABLE = _crc_table()


_TABLE16: list[int] = []


def _table16() -> list[int]:
    """Two byte steps (low byte first) fused into a 65536-entry table, filled on first use."""
    if not _TABLE16:
        t = _TABLE
        _TABLE16[:] = [((r := (x >> 8) ^ t[x & 0xFF]) >> 8) ^ t[r & 0xFF] for x in range(65536)]
    return _TABLE16


_UNPACK11 = struct.Struct(">11H").unpack_from  # a latched burst's 11 words


_TABLE16_ARRAY: list[np.ndarray] = []


def _table16_array() -> np.ndarray:
    if not _TABLE16_ARRAY:
        _TABLE16_ARRAY.append(np.array(_table16(), dtype=np.intp))
    return _TABLE16_ARRAY[0]


def _crc_words(words: tuple[int, ...]) -> int:
    """One table lookup per word."""
    t16 = _table16()
    reg = 0xFFFF
    for w in words:
        reg = t16[reg ^ w]
    reg = ~reg & 0xFFFF
    return ((reg & 0xFF) << 8) | (reg >> 8)


def _pack_with_crc(w: tuple[int, ...]) -> bytes:
    """The 11 output words and their burst CRC, as a burst carries them (24 bytes)."""
    t = _TABLE16  # _crc_words unrolled: every burst of the one-sample path comes here
    r = t[t[t[t[t[t[t[t[t[t[t[0xFFFF ^ w[0]] ^ w[1]] ^ w[2]] ^ w[3]] ^ w[4]] ^ w[5]] ^ w[6]]
                      ^ w[7]] ^ w[8]] ^ w[9]] ^ w[10]]
    r = ~r & 0xFFFF
    return struct.pack(">12H", *w, ((r & 0xFF) << 8) | (r >> 8))


_PACK = struct.Struct(">HH11H").pack  # the previous frame's answer, DIAG_STAT, 11 outputs
_PACK_CRC = struct.Struct(">HH11HH").pack  # ... and the CRC word


def _crc(data: bytes) -> int:
    return _crc_words(struct.unpack(f">{len(data) // 2}H", data))


class FakeAdis16448(FaultHost):
    """One emulated ADIS16448 on SPI; set ``mode``/``max_speed_hz`` like a ``spidev.SpiDev``."""

    part = "adis16448"

    def __init__(
        self,
        motion: MotionSource,
        clock: Clock,
        *,
        prod_id: int = 0x4040,
        lot_id1: int = 0x1824,
        lot_id2: int = 0x0A5B,
        serial: int = 0x1234,
        msc_ctrl_default: int = 0x0006,  # UNCONFIRMED
        smpl_prd_default: int = 0x0001,  # UNCONFIRMED
        crc_supported: bool | None = None,  # None: only lot 0x1824 has the burst CRC [PX4A]
        idle_word: int = 0x0000,  # UNCONFIRMED
        busy_word: int = 0x0000,  # UNCONFIRMED
        diag_clear_on_read: bool = True,  # UNCONFIRMED
        reset_s: float = 0.090,
        power_on_s: float = 0.205,
        self_test_s: float = 0.045,
        self_test_fail_bits: int = 0x0000,
        min_stall_s: float = 9e-6,
        powered_at_s: float | None = None,
        temp_c: float = 25.0,
        mag_gauss: Vec3 = (0.2, 0.0, 0.45),
        pressure_mbar: float = 1013.25,
        clock_error_ppm: float = 0.0,  # UNCONFIRMED: the internal clock vs the shared one
        seed: int = 0,
    ) -> None:
        self.motion = motion
        self.clock_error_ppm = clock_error_ppm
        self.clock = clock
        self._init_faults(seed)
        _table16()  # the burst CRC tables, before the first burst
        _table16_array()
        self.prod_id = prod_id
        self.lot_id1 = lot_id1
        self.lot_id2 = lot_id2
        self.serial = serial
        self.msc_ctrl_default = msc_ctrl_default
        self.smpl_prd_default = smpl_prd_default
        self.crc_supported = lot_id1 == _CRC_LOT if crc_supported is None else crc_supported
        self.idle_word = idle_word
        self.busy_word = busy_word
        self.diag_clear_on_read = diag_clear_on_read
        self.reset_ns = round(reset_s * 1e9)
        self.power_on_ns = round(power_on_s * 1e9)
        self.self_test_ns = round(self_test_s * 1e9)
        self.self_test_fail_bits = self_test_fail_bits
        self.min_stall_ns = round(min_stall_s * 1e9)
        self.temp_c = temp_c
        self.mag_gauss = mag_gauss
        self.pressure_mbar = pressure_mbar
        self._slow_key: tuple[object, ...] | None = None
        self._slow = (0, 0, 0, 0, 0)
        self._batch = getattr(motion, "batch", None)
        # The block: output instants _blk_idx (ascending) at period _blk_period_s, 24 bytes
        # each (11 words and their CRC, big-endian as on MISO), for slow words _blk_slow;
        # _blk_pos is where the next burst is expected in it.
        self._blk = b""
        self._blk_idx: list[int] = []
        self._blk_pos = 0
        self._blk_period_s = 0.0
        self._blk_slow: tuple[object, ...] | None = None
        # Bursts served since the last fill and that fill's (on-time) instant: their mean
        # interval predicts the next block's instants (on real time one interval carries the
        # jitter).
        self._bursts = 0
        self._first_burst_ns: int | None = None  # None: no block yet, so no interval measured
        self._last_burst_ns = 0  # the previous burst served by the block path
        self._miss_pos = -1  # _blk_pos at the current run of misses, and its length
        self._miss_run = 0
        self.mode = 0  # spidev opens in mode 0
        self.max_speed_hz = 500_000
        self.frames = 0  # transfers seen (for tests and the bench)
        self.writes: list[tuple[int, int]] = []  # (address, byte) of every accepted write
        self._last_xfer_ns: int | None = None
        self._dead_until: int | None = None
        self._was_dead = False
        self._power_up(None if powered_at_s is None else round(powered_at_s * 1e9))

    # --- state ---------------------------------------------------------------------------------

    def _power_up(self, at_ns: int | None) -> None:
        self._restore_defaults()
        self._busy_until = -1 if at_ns is None else at_ns + self.power_on_ns

    def _restore_defaults(self) -> None:
        self.regs: dict[int, int] = {
            _MSC_CTRL: self.msc_ctrl_default & 0xFFFF,
            _SMPL_PRD: self.smpl_prd_default,
            _SENS_AVG: 0x0402,
            _GLOB_CMD: 0,
            _DIAG_STAT: 0,
        }
        if not self.crc_supported:
            self.regs[_MSC_CTRL] &= ~0x0010
        self._pending: int | None = None
        self._self_test_until = -1
        # The latched output: instant _sample_idx, its 11 words (_words), or, when a burst
        # served it from the block, None and its 24 bytes (_latched) instead. Both paths read
        # and set this one latch, so an instant read twice answers the same both ways.
        self._sample_idx = -1
        self._sample_period_s = 0.0  # an index means an instant only with its period
        self._words: tuple[int, ...] | None = (0,) * 11
        self._latched = b""
        self._frozen: tuple[int, ...] | None = None

    @property
    def output_period_s(self) -> float:
        """The output period on the shared clock (the chip's runs ``clock_error_ppm`` fast)."""
        d = (self.regs[_SMPL_PRD] >> 8) & 0x1F
        return (1 << d) / _INTERNAL_HZ / (1.0 + self.clock_error_ppm * 1e-6)

    @property
    def output_period_ns(self) -> int:
        return round(1e9 * self.output_period_s)

    @property
    def crc_enabled(self) -> bool:
        return bool(self.regs[_MSC_CTRL] & 0x0010)

    def _outputs(self, now: int) -> tuple[int, ...]:
        """The 11 output words XGYRO..TEMP at the latest internal sample instant."""
        if self.faults:
            if self.active("stuck", now):
                if self._frozen is None:
                    self._frozen = self._compute(now)
                return self._frozen
            self._frozen = None
            if self.active("saturation", now) or self.active("noise-burst", now):
                return self._compute(now)
        # Latest output instant, in exact float periods (1/819.2 s is not a whole ns: a rounded
        # period would drift 0.3 ppm). output_period_s inlined (the same expression).
        d = (self.regs[_SMPL_PRD] >> 8) & 0x1F
        period_s = (1 << d) / _INTERNAL_HZ / (1.0 + self.clock_error_ppm * 1e-6)
        idx = math.floor(now * 1e-9 / period_s + 1e-9)
        if idx != self._sample_idx or period_s != self._sample_period_s:
            self._sample_idx = idx
            self._sample_period_s = period_s
            self._words = self._compute(round(idx * period_s * 1e9))
        elif self._words is None:
            self._words = _UNPACK11(self._latched)
        return self._words

    def _slow_words(self) -> tuple[int, int, int, int, int]:
        """MAG x/y/z, BARO, TEMP: constant environment, quantised once per change."""
        key = (self.mag_gauss, self.pressure_mbar, self.temp_c)
        if key != self._slow_key:
            m = [quantise(b, _MAG_GAUSS_PER_LSB, -32768, 32767) & 0xFFFF for b in self.mag_gauss]
            baro = quantise(self.pressure_mbar, _BARO_MBAR_PER_LSB, 0, 0xFFFF)
            temp = quantise(self.temp_c - _TEMP_C_AT_ZERO, _TEMP_C_PER_LSB, -2048, 2047)
            self._slow = (m[0], m[1], m[2], baro, temp & 0x0FFF)
            self._slow_key = key
        return self._slow

    def _compute(self, t_ns: int) -> tuple[int, ...]:
        gyro, accel = self.motion(t_ns)
        sat = None
        if self.faults:
            gyro, accel = self._perturb(t_ns, gyro, accel)
            sat = self.active("saturation", t_ns)
        if sat is not None:
            s = -1 if (sat.value is not None and float(sat.value) < 0) else 1
            gx = gy = gz = (s * _GYRO_FS) & 0xFFFF
            ax = ay = az = (s * _ACCEL_FS) & 0xFFFF
        else:
            # Round to the LSB, saturate at the range (inlined: this runs every sample).
            kg = _LSB_PER_RAD_S
            gf = _GYRO_FS
            gx = round(gyro[0] * kg)
            gx = (-gf if gx < -gf else gf if gx > gf else gx) & 0xFFFF  # noqa: FURB136 (inline: hot path)
            gy = round(gyro[1] * kg)
            gy = (-gf if gy < -gf else gf if gy > gf else gy) & 0xFFFF  # noqa: FURB136 (inline: hot path)
            gz = round(gyro[2] * kg)
            gz = (-gf if gz < -gf else gf if gz > gf else gz) & 0xFFFF  # noqa: FURB136 (inline: hot path)
            ka = _LSB_PER_MPS2
            af = _ACCEL_FS
            ax = round(accel[0] * ka)
            ax = (-af if ax < -af else af if ax > af else ax) & 0xFFFF  # noqa: FURB136 (inline: hot path)
            ay = round(accel[1] * ka)
            ay = (-af if ay < -af else af if ay > af else ay) & 0xFFFF  # noqa: FURB136 (inline: hot path)
            az = round(accel[2] * ka)
            az = (-af if az < -af else af if az > af else az) & 0xFFFF  # noqa: FURB136 (inline: hot path)
        if (self.mag_gauss, self.pressure_mbar, self.temp_c) != self._slow_key:
            self._slow_words()
        mx, my, mz, baro, temp = self._slow
        return (gx, gy, gz, ax, ay, az, mx, my, mz, baro, temp)

    def _latched_bytes(self) -> bytes:
        """The latched instant's 11 words and CRC as a burst carries them."""
        if self._words is None:
            return self._latched
        self._latched = _pack_with_crc(self._words)
        self._words = None
        return self._latched

    def _block_words(self, idx: int, period_s: float, now: int) -> bytes:
        """The 24 bytes of output ``idx`` when it is not where the block expected the burst."""
        slow = (self.mag_gauss, self.pressure_mbar, self.temp_c)
        if period_s == self._blk_period_s and slow == self._blk_slow:
            pos = bisect.bisect_left(self._blk_idx, idx)
            if pos < len(self._blk_idx) and self._blk_idx[pos] == idx:
                self._blk_pos = pos + 1
                return self._blk[24 * pos : 24 * pos + 24]
            if pos < len(self._blk_idx):  # between two expected instants: this one alone
                # A miss leaves _blk_pos where it was: an unchanged one is a run of misses.
                if self._blk_pos != self._miss_pos:
                    self._miss_pos = self._blk_pos
                    self._miss_run = 0
                self._miss_run += 1
                if self._miss_run < BLOCK_MISS_RUN:
                    return _pack_with_crc(self._compute(round(idx * period_s * 1e9)))
                self._first_burst_ns = None  # the interval since the last block is spoilt too
        self._miss_pos = -1
        self._fill_block(idx, period_s, now)
        if self._blk_idx[:1] == [idx]:
            self._blk_pos = 1
            return self._blk[:24]
        # Left out of the block (not finite): alone, which raises as one at a time does.
        return _pack_with_crc(self._compute(round(idx * period_s * 1e9)))

    def _fill_block(self, idx: int, period_s: float, now: int) -> None:
        """Outputs for the next bursts (up to ``BLOCK_READS``) from output ``idx`` at once:
        ``_compute`` without faults, element by element the same operations (instants,
        interpolation, round half to even, saturation), then the burst CRC per sample."""
        assert self._batch is not None
        first = self._first_burst_ns
        # Bursts before the first block (answered from the latch) measured nothing.
        bursts = self._bursts if first is not None else 0
        reads = min(BLOCK_READS, max(BLOCK_MIN, 2 * bursts))
        anchor = now
        step_ns = 0
        if first is not None and bursts:
            step_ns = (now - first) // bursts
            # On real time this burst may come late: the other units' blocks, filled in the
            # same cycle just before it, delay it by up to milliseconds. Predicting from it
            # would put every later instant an output early; one step after the previous
            # burst is on time (and the window's first instant was anchored the same way).
            prev = self._last_burst_ns
            if 0 < now - (prev + step_ns) < step_ns // 2:
                anchor = prev + step_ns
                step_ns = (anchor - first) // bursts
        self._bursts = 0
        self._first_burst_ns = anchor
        if step_ns >= 2e9 * period_s:
            # Where bursts every step_ns from the anchor will land (the loop's next reads).
            t = anchor + step_ns * np.arange(reads, dtype=np.int64)
            k = np.floor(t * 1e-9 / period_s + 1e-9).astype(np.int64)
            # This burst's own instant first (the anchor may lie an output or more before it).
            k = np.concatenate((np.array([idx], dtype=np.int64), k[k > idx]))
        else:
            k = np.arange(idx, idx + reads, dtype=np.int64)
        m = self._batch(np.rint(k * period_s * 1e9).astype(np.int64))  # (6, n)
        with np.errstate(over="ignore"):  # an overflow to inf is left out just below
            m[:3] *= _LSB_PER_RAD_S
            m[3:] *= _LSB_PER_MPS2
        finite = np.isfinite(m).all(axis=0)
        if not finite.all():
            # round() raises on these one at a time: leave them to a burst that reads one.
            m = m[:, finite]
            k = k[finite]
        n = len(k)
        g = m[:3]
        a = m[3:]
        # Saturate, then round half to even (adding and removing 1.5·2**52 leaves the nearest
        # integer, as round() gives, for |x| < 2**51): with integer bounds the order is moot.
        np.maximum(g, -_GYRO_FS, out=g)
        np.minimum(g, _GYRO_FS, out=g)
        np.maximum(a, -_ACCEL_FS, out=a)
        np.minimum(a, _ACCEL_FS, out=a)
        m += _ROUND
        m -= _ROUND
        w = np.empty((12, n), dtype=np.intp)
        w[:6] = m
        self._slow_words()
        w[6:11] = np.array(self._slow, dtype=np.intp)[:, None]
        w[:11] &= 0xFFFF
        t16 = _table16_array()
        r = t16.take(0xFFFF ^ w[0])
        for c in range(1, 11):
            r ^= w[c]
            r = t16.take(r)
        r = ~r & 0xFFFF
        w[11] = ((r & 0xFF) << 8) | (r >> 8)
        self._blk = w.T.astype(">u2").tobytes()
        self._blk_idx = k.tolist()
        self._blk_period_s = period_s
        self._blk_slow = (self.mag_gauss, self.pressure_mbar, self.temp_c)

    def _read_register(self, addr: int, now: int) -> int:
        if addr in _OUTPUTS:
            return self._outputs(now)[_OUTPUTS.index(addr)]
        if addr == _PROD_ID:
            f = self.active("wrong-id", now) if self.faults else None
            return self.prod_id if f is None else (0x4041 if f.value is None else f.value)
        if addr == _LOT_ID1:
            return self.lot_id1
        if addr == _LOT_ID2:
            return self.lot_id2
        if addr == _SERIAL_NUM:
            return self.serial
        if addr == _MSC_CTRL:
            value = self.regs[_MSC_CTRL]
            return value | 0x0400 if now < self._self_test_until else value
        if addr == _DIAG_STAT:
            value = self._diag(now)
            if self.diag_clear_on_read:
                self.regs[_DIAG_STAT] = 0
            return value
        return self.regs.get(addr, 0)

    def _diag(self, now: int) -> int:
        return self.regs[_DIAG_STAT]

    def _write(self, addr: int, value: int, now: int) -> None:
        reg = addr & 0x7E
        if reg not in _WRITABLE:
            return
        self.writes.append((addr, value))
        if reg == _GLOB_CMD:
            if addr == _GLOB_CMD and value & 0x80:  # software reset
                self._restore_defaults()
                self._busy_until = now + self.reset_ns
            return
        old = self.regs.get(reg, 0)
        new = (old & 0xFF00) | value if addr == reg else (old & 0x00FF) | (value << 8)
        if reg == _MSC_CTRL:
            if addr != reg and value & 0x04:  # b10: self-test, self-clearing
                self._self_test_until = now + self.self_test_ns
                if self.self_test_fail_bits:
                    self.regs[_DIAG_STAT] |= self.self_test_fail_bits | 0x0020
            new &= ~0x0C00  # self-test and memory-test bits self-clear
            if not self.crc_supported:
                new &= ~0x0010
        self.regs[reg] = new & 0xFFFF

    # --- the bus -------------------------------------------------------------------------------

    def xfer2(self, data: Sequence[int]) -> list[int] | tuple[int, ...]:
        """One transfer with CS held low; the answer comes back as spidev returns it."""
        now = self.clock.monotonic_ns()
        self.frames += 1
        if (not self.faults and self._pending is None and now >= self._busy_until
                and self.mode == 3 and self.max_speed_hz <= 1_000_000 and len(data) > 2
                and data[0] == 0x3E and data[1] == 0x00):
            # The loop's every read: a burst at a legal speed, nothing pending, no fault.
            # _burst and _outputs inlined (the same steps in the same order).
            self._last_xfer_ns = now
            regs = self.regs
            d = (regs[_SMPL_PRD] >> 8) & 0x1F
            period_s = (1 << d) / _INTERNAL_HZ / (1.0 + self.clock_error_ppm * 1e-6)
            idx = math.floor(now * 1e-9 / period_s + 1e-9)
            if idx == self._sample_idx and period_s == self._sample_period_s:
                words = self._latched_bytes()  # the latched instant again: the same answer
            else:
                if self._batch is None:
                    words = _pack_with_crc(self._compute(round(idx * period_s * 1e9)))
                else:
                    pos = self._blk_pos
                    blk_idx = self._blk_idx
                    if (pos < len(blk_idx) and blk_idx[pos] == idx
                            and period_s == self._blk_period_s and self._blk_slow == (
                                self.mag_gauss, self.pressure_mbar, self.temp_c)):
                        self._blk_pos = pos + 1
                        j = 24 * pos
                        words = self._blk[j : j + 24]
                    else:
                        words = self._block_words(idx, period_s, now)
                self._sample_idx = idx
                self._sample_period_s = period_s
                self._words = None
                self._latched = words
            self._last_burst_ns = now  # after the block: a fill looks at the previous one
            self._bursts += 1
            diag = regs[_DIAG_STAT]
            if self.diag_clear_on_read:
                regs[_DIAG_STAT] = 0
            idle = self.idle_word
            rx = [idle >> 8, idle & 0xFF, diag >> 8, diag & 0xFF]
            rx += words if regs[_MSC_CTRL] & 0x0010 else words[:22]
            n = len(data)
            if len(rx) != n:
                rx = rx[:n] if len(rx) > n else rx + [0] * (n - len(rx))
            return xfer2_result(data, rx)
        return xfer2_result(data, self._transfer(data, now))

    def _transfer(self, data: Sequence[int], now: int) -> list[int]:
        """``xfer2`` for everything but the loop's plain burst: faults, frames, start-up."""
        if self.faults:
            dead = self.active("dead", now)
            if dead is not None:
                self._was_dead = True
                self._dead_until = dead.end_ns
                return [0xFF if dead.value is None else dead.value & 0xFF] * len(data)
            if self._was_dead:
                self._was_dead = False
                assert self._dead_until is not None
                self._power_up(self._dead_until)
            if self.active("io-error", now):
                raise OSError(errno.EIO, "Input/output error")
        last = self._last_xfer_ns
        self._last_xfer_ns = now
        n = len(data)
        if now < self._busy_until:
            return [self.busy_word >> 8, self.busy_word & 0xFF] * (n // 2) + [0] * (n % 2)
        if n > 2 and data[0] == 0x3E and data[1] == 0x00:
            return self._burst(n, now)
        if n != 2:
            # Several frames without a stall, or an odd byte count: a communication error.
            self.regs[_DIAG_STAT] |= 0x0008
            self._pending = None
            return [0xFF] * n
        answer = self.idle_word if self._pending is None else self._read_register(
            self._pending, now
        )
        if self.mode != 3:
            self._pending = data[0] & 0x7E if not data[0] & 0x80 else None
            answer >>= 1
            return [answer >> 8, answer & 0xFF]
        violated = self.max_speed_hz > 2_000_000 or (
            last is not None and now - last < self.min_stall_ns
        )
        if violated:
            self.regs[_DIAG_STAT] |= 0x0008
            self._pending = None
            answer = ~answer & 0xFFFF
            return [answer >> 8, answer & 0xFF]
        hi, lo = data[0], data[1]
        if hi & 0x80:
            self._write(hi & 0x7F, lo, now)
            self._pending = None
        else:
            self._pending = hi & 0x7E
        return [answer >> 8, answer & 0xFF]

    def _burst(self, n: int, now: int) -> list[int]:
        first = self.idle_word if self._pending is None else self._read_register(
            self._pending, now
        )
        self._pending = None
        if self.mode != 3:
            first >>= 1
            return [first >> 8, first & 0xFF] + [0] * (n - 2)
        words = self._outputs(now)
        regs = self.regs
        diag = self._diag(now)
        if self.diag_clear_on_read:
            regs[_DIAG_STAT] = 0
        crc = _crc_words(words)
        if self.max_speed_hz > 1_000_000:  # too fast: every data word's LSB flipped, b3 set
            diag |= 0x0008
            words = tuple(w ^ 0x0001 for w in words)
        if regs[_MSC_CTRL] & 0x0010:  # CRC_EN
            if self.faults and self.active("crc", now):
                crc ^= 0x00A5
            rx = list(_PACK_CRC(first, diag, *words, crc))
        else:
            rx = list(_PACK(first, diag, *words))
        if len(rx) >= n:
            return rx if len(rx) == n else rx[:n]
        return rx + [0] * (n - len(rx))
