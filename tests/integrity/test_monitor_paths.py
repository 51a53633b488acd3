"""ArrayMonitor's inlined common cycle (every unit in, baselines learned) against its general
path: two monitors fed the same samples, one never allowed the common cycle, must agree bit for
bit on every result and every piece of state, cycle by cycle, through learning, healthy
stretches, own-check failures of every kind, parity exclusions, probation and re-admission."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.integrity.monitor import ArrayMonitor
from hal.array import Health
from hal.sample import SampleFlag

from .conftest import ADIS, DEG, PAPER_R, RATE_HZ, Run

STUCK = 6


class _Counted:
    """Wraps a monitor's general path to count the cycles it served."""

    def __init__(self, fn):
        self.fn = fn
        self.calls = 0

    def __call__(self, *args):
        self.calls += 1
        return self.fn(*args)


def _pair(n_units: int, **kw) -> tuple[ArrayMonitor, ArrayMonitor, _Counted, _Counted]:
    args = {"rate_hz": RATE_HZ, "gyro_noise_rps": ADIS["gyro_sigma"],
            "accel_noise_mps2": ADIS["accel_sigma"], "baseline_s": 2.0, "probation_s": 2.0,
            "persistence_cycles": 5, "stuck_cycles": STUCK, "scale_tol": 0.01}
    args.update(kw)
    fast = ArrayMonitor(PAPER_R[:n_units], None, **args)
    slow = ArrayMonitor(PAPER_R[:n_units], None, **args)
    slow._learn_done = lambda: False  # never "learned": the common cycle is never taken
    fast._update_general = cf = _Counted(fast._update_general)
    slow._update_general = cs = _Counted(slow._update_general)
    return fast, slow, cf, cs


def _state(mon: ArrayMonitor) -> str:
    """Everything a cycle can change, as repr: floats compare bit for bit (−0.0 ≠ 0.0), lists
    against lists, tuples against tuples. Not the caches only the common cycle keeps (_learned,
    _ok_health, _own_reset, Channel.quiet): what they stand for is compared."""
    chans = [(ch.baseline, ch.version, ch.n_learned, ch.ref, ch.ref_unit, ch.last_stat,
              ch.last_thr, ch.run, ch.votes, ch.alarm_reported, sorted(ch.sub_learned.items()),
              sorted(ch.sub_cache.items())) for ch in mon.channels]
    return repr((chans, mon.excluded, mon.own_run, mon.own_reason, mon.stuck_run, mon.prev_g,
                 mon.prev_a, mon.clean_since, mon.cand_run, mon.cand_sum, mon.cand_dof,
                 mon.cand_n))


# Single-cycle own-check failures, each followed by a clean cycle: (offset, unit, kind).
_BATCH = ((0, 1, "saturated"), (2, 2, "crc-retried"), (4, 3, "diag"), (6, 0, "no force"),
          (8, 3, "nan rate"), (10, 2, "rate too high"), (12, 3, "health error"),
          (14, 0, "health text"), (16, 0, "missing"), (18, 3, "missing"), (19, 3, "missing"))
# Where the batches go: one per form of the health row (see health() below).
_BATCH_S = (3.0, 9.0, 14.3, 21.0)


def _scenario(n_cycles: int = 4000, seed: int = 71):
    """Samples and health per cycle, and the cycles that probe the common cycle's hand-over
    (each must find every unit in, so that the common cycle is the one to decline)."""
    run = Run(n_cycles, seed)
    c = run.cycle
    probes = []
    bad_health: dict[int, tuple[int, object]] = {}
    for t in _BATCH_S:
        for off, k, kind in _BATCH:
            i = c(t) + off
            probes.append((i, k))
            if kind == "saturated":
                run.flags[i, k] = int(SampleFlag.SATURATED)
            elif kind == "crc-retried":  # not a fault: the retry passed, the sample is fused
                run.flags[i, k] = int(SampleFlag.CRC_RETRIED)
            elif kind == "diag":
                run.flags[i, k] = int(SampleFlag.DIAG_ERROR)
                run.diag[i][k] = 0x0008
            elif kind == "no force":
                run.accel[i, k] = 0.0
            elif kind == "nan rate":
                run.gyro[i, k, 1] = math.nan
            elif kind == "rate too high":
                run.gyro[i, k] = 600.0 * DEG
            elif kind == "health error":
                bad_health[i] = (k, Health.ERROR)
            elif kind == "health text":
                bad_health[i] = (k, "errors")
            else:
                run.missing[i, k] = True
    # Repeats shorter than STUCK (the common cycle counts them), the same ImuSample object
    # handed back again, then a stuck unit 3: the third unit checked, so the common cycle
    # declines after two units passed; excluded, re-admitted after probation.
    for k, i0, m in ((2, c(5.0), STUCK - 2), (0, c(5.5), STUCK - 1), (1, c(5.6), 3)):
        run.gyro[i0:i0 + m, k] = run.gyro[i0, k]
        run.accel[i0:i0 + m, k] = run.accel[i0, k]
    run.gyro[c(6.0):c(6.4), 2] = run.gyro[c(6.0), 2]
    run.accel[c(6.0):c(6.4), 2] = run.accel[c(6.0), 2]
    probes.append((c(6.0) + STUCK - 1, 2))
    # Parity faults: a gyro step on unit 4 (the gyro test excludes inside the common cycle, the
    # accel channel then goes the general way), an accel step on unit 1, a small one-axis gyro
    # bias on unit 2 (exceedances, mostly not enough to exclude), a gyro step on unit 1 (with
    # two units: a parity alarm that cannot be isolated, then clean cycles clearing it).
    run.gyro[c(15.0):c(18.0), 3] += 1.0 * DEG
    run.accel[c(23.0):c(26.0), 0] += 0.05 * 9.80665
    run.gyro[c(29.0):c(31.0), 1, 0] += 0.12 * DEG
    run.gyro[c(33.0):c(34.0), 0] += 1.0 * DEG
    samples = [run.samples(i) for i in range(n_cycles)]
    for i in range(c(5.8), c(5.8) + 3):
        samples[i][3] = samples[c(5.8)][3]
    forms = ([None] * 4, [Health.OK] * 4, ["ok", Health.OK, None, True], None)

    def health(i: int):
        h = forms[(i // 700) % len(forms)]
        h = None if h is None else list(h)
        bad = bad_health.get(i)
        if bad is not None:
            h = h or [None] * 4
            h[bad[0]] = bad[1]
        if c(10.0) <= i < c(10.2):
            h = h or [None] * 4
            h[1] = Health.ABSENT  # excluded, back after probation
        return h

    return run, samples, health, probes


@pytest.mark.parametrize("n_units", [4, 3, 2])
def test_common_cycle_and_general_path_agree_bit_for_bit(n_units):
    run, samples, health, probes = _scenario()
    fast, slow, cf, cs = _pair(n_units)
    events = []
    common = []
    eligible = []
    repeats_counted = 0
    for i in range(run.n):
        s = samples[i][:n_units]
        h = health(i)
        h = None if h is None else h[:n_units]
        before = cf.calls
        eligible.append(fast._learned and not any(fast.excluded))
        ra = fast.update(float(run.t[i]), s, h)
        rb = slow.update(float(run.t[i]), s, h)
        assert repr((ra.usable, ra.events)) == repr((rb.usable, rb.events)), i
        assert _state(fast) == _state(slow), i
        events += [(i, *e) for e in ra.events]
        common.append(cf.calls == before)
        repeats_counted += common[-1] and max(fast.stuck_run) > 1
    # The general monitor never took the common cycle; the other one mostly did, and handed
    # over every probe (its own units' failures) with every unit in.
    assert cs.calls == run.n
    assert sum(common) > 0.5 * run.n  # the rest: learning, a unit out or on probation
    assert common.index(True) == fast.learn_cycles  # the first cycle after learning
    for i, k in probes:
        if k < n_units:
            assert eligible[i] and not common[i], i
    assert repeats_counted >= 3  # repeated samples counted inside the common cycle
    c = run.cycle
    faults = [(i, k, text) for i, kind, k, text in events if kind == "unit-fault"]
    recovered = [(i, k) for i, kind, k, _ in events if kind == "unit-recovered"]
    alarms = [i for i, kind, _, _ in events if kind == "parity-alarm"]
    texts = " | ".join(t for _, _, t in faults)
    assert "health absent" in texts, texts
    if n_units >= 3:
        assert "stuck output" in texts, texts
        assert "(gyro)" in texts and "(accel)" in texts, texts
        assert any(c(23.0) <= i < c(23.2) and k == 0 for i, k, _ in faults), faults
    if n_units == 4:
        assert any(c(15.0) <= i < c(15.2) and k == 3 for i, k, _ in faults), faults
    if n_units == 2:
        assert any(c(33.0) <= i < c(34.0) for i in alarms), alarms
        assert all(c(23.0) <= i < c(26.0) or c(33.0) <= i < c(34.0) for i in alarms), alarms
    # Every excluded unit came back (probation), ending with the full array in use.
    assert sorted(k for _, k, _ in faults) == sorted(k for _, k in recovered)
    assert all(fast.usable) and all(slow.usable)


def test_unit_absent_from_power_up_then_back_agrees():
    # The full set learns only once the unit is in: subset baselines first, then the full one
    # (the learning to learned switch happens late, with a unit re-admitted).
    run = Run(1500, 72)
    run.missing[:run.cycle(3.0), 2] = True
    run.gyro[run.cycle(11.0):, 1] += 0.8 * DEG
    fast, slow, cf, cs = _pair(4)
    for i in range(run.n):
        s = run.samples(i)
        ra = fast.update(float(run.t[i]), s, [None] * 4)
        rb = slow.update(float(run.t[i]), s, [None] * 4)
        assert repr((ra.usable, ra.events)) == repr((rb.usable, rb.events)), i
        assert _state(fast) == _state(slow), i
    assert cs.calls == run.n
    assert run.n - cf.calls > 300  # the common cycle, once the full set was learned
    assert fast._learned and fast.usable == (True, False, True, True)


def test_agreement_to_the_last_bit_when_the_scale_term_dominates():
    # Fast turning and a wide scale tolerance: σ² is mostly tol²·|z_ref − ref|², so an ulp
    # anywhere in that term (x ** 2 against x * x, say) reaches the statistic.
    run = Run(1500, 75)
    w = 0.6 * np.sin(2.0 * run.t)[:, None] * np.array([1.0, -0.5, 0.3])
    f = 2.0 * np.cos(1.3 * run.t)[:, None] * np.array([0.4, 1.0, -0.2])
    for k, r in enumerate(PAPER_R):
        run.gyro[:, k] += w @ r.T
        run.accel[:, k] += f @ r.T
    fast, slow, cf, cs = _pair(4, scale_tol=0.3)
    for i in range(run.n):
        s = run.samples(i)
        ra = fast.update(float(run.t[i]), s, None)
        rb = slow.update(float(run.t[i]), s, None)
        assert repr((ra.usable, ra.events)) == repr((rb.usable, rb.events)), i
        assert _state(fast) == _state(slow), i
    assert run.n - cf.calls > 1200 and cs.calls == run.n


def test_shared_result_is_not_changed_by_a_caller():
    run = Run(400, 73)
    fast, _, _, _ = _pair(4)
    for i in range(300):
        fast.update(float(run.t[i]), run.samples(i), None)
    r = fast.update(float(run.t[300]), run.samples(300), None)
    assert r.usable == (True,) * 4 and r.events == []
    r.events.append(("unit-fault", 0, "added by a caller"))
    assert fast.update(float(run.t[301]), run.samples(301), None).events == []


def test_a_sample_with_flags_takes_the_general_path_and_stays_usable():
    # CRC_RETRIED is not a fault: that sample is fused, and no state differs from the general
    # path's (covered above); here the result itself.
    run = Run(400, 74)
    run.flags[350, 2] = int(SampleFlag.CRC_RETRIED)
    run.flags[351, 2] = int(SampleFlag.SATURATED)
    fast, _, cf, _ = _pair(4)
    out = []
    for i in range(352):
        before = cf.calls
        res = fast.update(float(run.t[i]), run.samples(i), None)
        out.append((res.usable, cf.calls - before))
    assert out[349] == ((True,) * 4, 0)  # common cycle
    assert out[350] == ((True,) * 4, 1)  # general path, sample fused
    assert out[351] == ((True, True, False, True), 1)  # general path, sample not fused
