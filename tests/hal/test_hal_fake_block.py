"""The ADIS16448 fake's block path (outputs of many instants computed at once) answers every
burst with exactly the bytes of its one-sample-at-a-time path."""

import numpy as np
import pytest

from firmware_py.sim.source import unit_source
from hal.clock import VirtualClock
from hal.fakes.adis16448 import BLOCK_MIN, BLOCK_MISS_RUN, BLOCK_READS, FakeAdis16448

BURST = [0x3E, 0x00] + [0] * 26


def _pair(g, a, t0_ns=0, **kw):
    clock = VirtualClock(t0_ns)
    src = unit_source(g, a, 100.0, t0_ns)
    block = FakeAdis16448(src, clock, **kw)
    scalar = FakeAdis16448(lambda t: src(t), clock, **kw)  # no ``batch``: one sample per read
    for dev in (block, scalar):
        dev.mode = 3
        dev.max_speed_hz = 1_000_000
    return clock, block, scalar


def _motion(n=3000, seed=5, scale=1.0):
    rng = np.random.default_rng(seed)
    g = rng.normal(0.0, 0.5 * scale, (n, 3))
    a = rng.normal(0.0, 3.0 * scale, (n, 3)) + (0.0, 0.0, 9.80665)
    return g, a


@pytest.mark.parametrize("crc", [True, False])
def test_block_bursts_equal_scalar_bursts(crc):
    g, a = _motion()
    clock, block, scalar = _pair(g, a, t0_ns=7_000_000_123)
    for dev in (block, scalar):
        if crc:
            dev.regs[0x34] |= 0x0010  # MSC_CTRL CRC_EN, as the driver sets it
        assert dev.crc_enabled is crc
    assert block._batch is not None and scalar._batch is None
    rng = np.random.default_rng(1)
    # Steady 100 Hz bursts (the block's expected instants), then jittered ones (instants it
    # did not expect), then bursts every 0.5 ms (every instant), past the end of the motion.
    steps = ([10_000_000] * (2 * BLOCK_READS + 10)
             + rng.integers(9_000_000, 11_000_000, 3 * BLOCK_READS).tolist()
             + [500_000] * (2 * BLOCK_READS) + [10_000_000] * 300)
    first = []
    for step in steps:
        clock.advance_ns(int(step))
        assert block.xfer2(list(BURST)) == scalar.xfer2(list(BURST))
        if block._blk_idx[:1] != first[-1:]:
            first.append(block._blk_idx[0])
    assert len(first) >= 4  # several blocks were filled
    # Short and long bursts are cut or padded the same way.
    for length in (4, 26, 40):
        clock.advance_ns(10_000_000)
        assert block.xfer2([0x3E, 0x00] + [0] * (length - 2)) == scalar.xfer2(
            [0x3E, 0x00] + [0] * (length - 2))


def test_block_follows_saturation_rate_and_environment_changes():
    g, a = _motion(scale=40.0)  # beyond ±1000 °/s and ±18 g: saturation at the range
    clock, block, scalar = _pair(g, a)
    outs = []
    for step in range(300):
        clock.advance_ns(10_000_000)
        if step == 100:
            for dev in (block, scalar):
                dev.temp_c = 40.0
                dev.regs[0x36] = (2 << 8) | 1  # SMPL_PRD: D = 2, 204.8 SPS
        got = block.xfer2(list(BURST))
        assert got == scalar.xfer2(list(BURST)), step
        outs.append(got)
    gyro = np.frombuffer(bytes(b for o in outs for b in o[4:10]), dtype=">i2")
    assert gyro.max() == 25000 and gyro.min() == -25000  # the range was reached both ways
    assert len({tuple(o[4:10]) for o in outs}) > 250  # and the outputs kept changing


def test_faults_take_the_scalar_path():
    g, a = _motion()
    clock, block, scalar = _pair(g, a)
    for dev in (block, scalar):
        dev.add_fault("gyro-bias-step", 0.5, None, 0.01)
    for _ in range(100):
        clock.advance_ns(10_000_000)
        assert block.xfer2(list(BURST)) == scalar.xfer2(list(BURST))


def test_fake_answers_as_spidev_does():
    """A list comes back filled with the answer (the same object), a tuple is left alone and the
    answer is a new tuple: a driver that kept one transmit list would send its last answer."""
    g, a = _motion()
    clock, block, _ = _pair(g, a)
    clock.advance_ns(10_000_000)
    tx = list(BURST)
    rx = block.xfer2(tx)
    assert rx is tx and tx[:2] == [0x00, 0x00] and any(tx[4:])
    clock.advance_ns(10_000_000)
    tx_t = tuple(BURST)
    rx_t = block.xfer2(tx_t)
    assert isinstance(rx_t, tuple) and tx_t == tuple(BURST) and any(rx_t[4:])
    # The same list sent again is no longer a burst command: a register frame of 28 bytes,
    # which the part flags as an SPI error and answers with 0xFF.
    clock.advance_ns(10_000_000)
    assert block.xfer2(tx) == [0xFF] * len(BURST)


def test_random_register_environment_and_fault_changes_keep_the_paths_equal():
    """A seeded run of everything that can change between bursts: the output rate, CRC_EN,
    DIAG_STAT, the pending register read, the temperature, the clock error, faults added and
    cleared, odd burst lengths and intervals, and an instant read twice."""
    import random

    g, a = _motion(n=2000, scale=20.0)
    clock, block, scalar = _pair(g, a, t0_ns=1_500_000_000)
    devs = (block, scalar)
    r = random.Random(7)
    for step in range(3000):
        clock.advance_ns(r.choice([10_000_000, 10_000_000 + r.randint(-300_000, 300_000),
                                   r.randint(10_000, 30_000_000), 0]))
        x = r.random()
        dec = r.randint(0, 5)
        for dev in devs:
            if x < 0.01:
                dev.regs[0x36] = (dec << 8) | 1
            elif x < 0.02:
                dev.regs[0x34] ^= 0x0010
            elif x < 0.03:
                dev.temp_c = 10.0 + step % 7
            elif x < 0.04:
                dev.clock_error_ppm = float(step % 11 - 5) * 20.0
            elif x < 0.045:
                t = clock.monotonic_ns() / 1e9
                dev.add_fault(("gyro-bias-step", "crc", "stuck")[step % 3], t, t + 0.2, 0.01)
            elif x < 0.05:
                dev.clear_faults()
            elif x < 0.06:
                dev._pending = (0x04, 0x3C, 0x00)[step % 3]
            elif x < 0.07:
                dev.regs[0x3C] |= 0x0008
        n = r.choice([28, 28, 28, 26, 3, 14, 40])
        assert block.xfer2([0x3E, 0x00] + [0] * (n - 2)) == scalar.xfer2(
            [0x3E, 0x00] + [0] * (n - 2)), step


def test_exact_ties_round_half_to_even():
    """Rates and forces that land exactly on half an LSB: both paths round to even."""
    from hal.fakes.adis16448 import _LSB_PER_MPS2, _LSB_PER_RAD_S

    half = np.arange(-40, 40) + 0.5
    g = np.repeat((half / _LSB_PER_RAD_S)[:, None], 3, axis=1)
    a = np.repeat((half / _LSB_PER_MPS2)[:, None], 3, axis=1)
    clock, block, scalar = _pair(np.repeat(g, 8, axis=0), np.repeat(a, 8, axis=0))
    for _ in range(60):
        clock.advance_ns(10_000_000)
        assert block.xfer2(list(BURST)) == scalar.xfer2(list(BURST))


def test_non_finite_motion_raises_only_where_it_is_read():
    """A NaN 20 s ahead does not stop the bursts before it; reading it raises as one sample
    at a time does."""
    g, a = _motion(n=3000)
    g[2000, 1] = np.nan
    clock, block, scalar = _pair(g, a)
    for _ in range(500):  # 5 s
        clock.advance_ns(10_000_000)
        assert block.xfer2(list(BURST)) == scalar.xfer2(list(BURST))
    clock.advance_ns(15_000_000_000)  # t = 20 s: the NaN's sample
    for dev in (block, scalar):
        with pytest.raises(ValueError, match="NaN"):
            dev.xfer2(list(BURST))


def test_a_gap_in_the_bursts_mispredicts_a_short_stretch_only():
    """Bursts at 100 Hz with one 47 ms gap early on (as between alignment and loop): the block
    that spans the gap and the one predicted from the interval measured across it miss, and
    their instants are computed alone; both are short, and the blocks after them hit."""
    g, a = _motion(n=6000)
    clock, block, scalar = _pair(g, a)
    alone = []
    orig = block._compute
    block._compute = lambda t_ns: alone.append(t_ns) or orig(t_ns)
    steps = [10_000_000] * 30 + [47_000_000] + [10_000_000] * (2 * BLOCK_READS)
    for i, step in enumerate(steps):
        clock.advance_ns(step)
        assert block.xfer2(list(BURST)) == scalar.xfer2(list(BURST))
        if i == len(steps) - BLOCK_READS:
            missed_early = len(alone)
    # The gap falls in the first predicted block (BLOCK_MIN bursts); the next is measured
    # across it and predicts at most twice as many: 3 * BLOCK_MIN, not a 2048-burst block.
    assert 0 < missed_early <= 3 * BLOCK_MIN
    assert len(alone) == missed_early  # the last 2048 bursts: every one from a block


def test_a_burst_delayed_by_another_units_fill_does_not_shift_the_block():
    """Two units read one after the other every 10 ms on real time: when the first fills its
    block (about a millisecond of work) the second's burst comes late, and a block predicted
    from that late instant would put every later burst an output early. It predicts from
    one interval after the second unit's previous burst instead, and keeps hitting."""
    g, a = _motion(n=6000)
    clock, first, _ = _pair(g, a)
    second = FakeAdis16448(unit_source(g, a, 100.0, 0), clock)
    second.mode = 3
    second.max_speed_hz = 1_000_000
    fill = first._fill_block
    delayed = []

    def slow_fill(*args):
        fill(*args)
        clock.advance_ns(1_300_000)  # more than one output period (1.22 ms)
        delayed.append(clock.monotonic_ns())

    first._fill_block = slow_fill
    alone = []
    orig = second._compute
    second._compute = lambda t_ns: alone.append(clock.monotonic_ns()) or orig(t_ns)
    deadline = 0
    for _ in range(3 * BLOCK_READS):
        deadline += 10_000_000
        clock.advance_ns(deadline - clock.monotonic_ns() + 50_000)
        first.xfer2(list(BURST))
        second.xfer2(list(BURST))
    # The block measured from the very first burst (late, with nothing earlier to anchor
    # on) misses, at most BLOCK_MIN bursts in the first second; after that only a late
    # burst itself, one per fill of the first unit, is computed alone.
    early = [t for t in alone if t < 1_000_000_000]
    assert len(early) <= BLOCK_MIN
    assert set(alone) - set(early) <= set(delayed)
    assert len(delayed) >= 6


def test_the_first_block_after_a_latched_burst_measures_no_interval():
    """An output register read latches the current instant, and a burst in the same output
    period answers from that latch without a block. The first block then has no interval to
    go by (not one measured from clock 0, the whole clock reading): it is the dense one."""
    g, a = _motion(n=20000)
    clock, block, scalar = _pair(g, a, t0_ns=0)
    clock.advance_ns(2_000_000_000)
    alone = []
    orig = block._compute
    block._compute = lambda t_ns: alone.append(t_ns) or orig(t_ns)
    for frame in ([0x04, 0x00], [0xA0, 0x00]):  # read XGYRO_OUT; its answer (a no-op write)
        assert block.xfer2(list(frame)) == scalar.xfer2(list(frame))
        clock.advance_ns(20_000)
    for _ in range(1000):
        assert block.xfer2(list(BURST)) == scalar.xfer2(list(BURST))
        clock.advance_ns(10_000_000)
    assert len(alone) <= BLOCK_MIN


@pytest.mark.parametrize("pause_ns", [47_000_000, 60_000_300_000, 10_003_000_000])
def test_a_block_that_keeps_missing_is_replaced(pause_ns):
    """Steady bursts, a pause (a stalled loop) that moves their phase, then steady bursts again:
    the block predicted before the pause misses every burst after it. After BLOCK_MISS_RUN
    misses in a row it is dropped and the next starts over, so a pause costs a few bursts
    computed alone, not the rest of a 2048-burst block."""
    g, a = _motion(n=16000)
    clock, block, scalar = _pair(g, a)
    alone = []
    orig = block._compute
    block._compute = lambda t_ns: alone.append(t_ns) or orig(t_ns)
    for i in range(3000 + 3000):
        clock.advance_ns(pause_ns if i == 3000 else 10_000_000)
        assert block.xfer2(list(BURST)) == scalar.xfer2(list(BURST))
        if i == 2999:
            before = len(alone)
    assert len(alone) - before <= 3 * BLOCK_MISS_RUN
