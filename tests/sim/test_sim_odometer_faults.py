"""A failing odometer in the aided filter (``Navigator._odometer_health``): detected from the
speed innovations, excluded from aiding (no speed, no stand-still, chainage from the filter's
speed), the σ growing while it is out, and readmitted after a clean probation. The faults act
on the odometer series as the bench's emulated encoder applies them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.nav import aided as nav_aided
from firmware_py.sim import aided
from hal.fakes.encoder import faulted_distance

KINDS = frozenset({"zupt", "nhc", "odometer"})
LEAD_S = 30.0  # the straight run moves from 30 s to 230 s


def _run(faults):
    return aided.run("straight", "adis16448", kinds=KINDS, static_lead_s=LEAD_S,
                     solutions=("differential",), workers=1, odometer_faults=faults)


def _changes(res):
    ok = res.odometer_ok["differential"][0]
    i = np.flatnonzero(np.diff(ok.astype(int))) + 1
    return [(float(res.t_s[k]), bool(ok[k])) for k in i]


def test_faulted_distance_closed_form() -> None:
    t = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    d = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    # stuck 2–4 s: frozen at the value before 2 s, then counting on: the 2 m travelled lost.
    assert faulted_distance(t, d, [("stuck", 2.0, 4.0, None)]) == [0, 1, 1, 1, 2, 3]
    # slip 50 % from 1 to 3 s: the samples at 1 and 2 s read half of the travel since 0 s
    # (each increment into a faulty sample), so 1 m is missing afterwards.
    assert faulted_distance(t, d, [("slip", 1.0, 3.0, 0.5)]) == [0, 0.5, 1, 2, 3, 4]
    assert faulted_distance(t, d, [("dead", 3.0, None, None)]) == [0, 1, 2, 2, 2, 2]
    assert faulted_distance(t, d, [("jump", 4.0, None, 0.25)])[3:] == [3, 4.25, 5.25]
    # A dead or stuck encoder holds its count exactly, in floating point too: a held value
    # an ulp off reads as counts (a dead odometer was readmitted that way).
    t = [0.01 * k for k in range(200)]
    d = [math.floor(0.05 * x / 0.001) * 0.001 for x in t]  # whole counts, as the model reads
    for kind in ("dead", "stuck"):
        out = faulted_distance(t, d, [(kind, 0.5, 1.5 if kind == "stuck" else None, None)])
        held = out[50:150] if kind == "stuck" else out[50:]
        assert held == [d[49]] * len(held), kind


def test_a_healthy_odometer_is_never_excluded() -> None:
    res = aided.run("shuttle", "mpu6050", runs=3, kinds=KINDS, static_lead_s=LEAD_S,
                    solutions=("differential",), workers=1)
    assert res.odometer_ok["differential"].all()


def test_stuck_odometer_excluded_sigma_grows_and_readmitted(monkeypatch) -> None:
    zupt_times: list[float] = []
    orig = nav_aided.Navigator.epoch

    def spy(self, g, a, o=None):
        r = orig(self, g, a, o)
        if r.acted[0] & nav_aided.ACT_ZUPT:
            zupt_times.append(r.t_s)
        return r

    monkeypatch.setattr(nav_aided.Navigator, "epoch", spy)
    res = _run((("stuck", 80.0, 110.0, None),))
    ch = _changes(res)
    assert ch[0][1] is False and 80.0 < ch[0][0] <= 81.5, ch  # excluded within 1.5 s
    assert ch[1][1] is True and 110.0 < ch[1][0] <= 110.0 + 10.0 + 2.0, ch  # probation 10 s
    # A stuck odometer looks like a stand: no ZUPT may follow (the truth moves until its final stop).
    assert not [t for t in zupt_times if 79.0 < t < 225.0]
    t = res.t_s
    e, s = res.err["differential"][0], res.sigma["differential"][0]
    out = (t >= ch[0][0]) & (t < ch[1][0])
    along_sd = s[:, 9]
    assert along_sd[out].max() > 3.0 * along_sd[np.searchsorted(t, 79.0)]  # σ grows while out
    assert np.all(np.abs(e[out, 9]) < 3.0 * along_sd[out])  # and bounds the error


def test_an_outage_sigma_is_believable_over_seeds() -> None:
    # 130 s with the odometer dead, 12 seeds: the RMS over seeds of the along-face error / σ
    # at the outage's end (a max over time of a random process is not expected ≤ 1). Without
    # the feedback's velocity reset (nav.aided.velocity_reset_rotation) it was 4.3 (2.0 with
    # the NHC's variance inflated by σ²_v,fwd σ²_ε), now 1.2 (over 100 seeds 0.96).
    res = aided.run("straight", "adis16448", runs=12, kinds=KINDS, static_lead_s=LEAD_S,
                    solutions=("differential",), workers=1,
                    odometer_faults=(("dead", 100.0, None, None),))
    t = res.t_s
    assert not res.odometer_ok["differential"][:, -1].any()
    e, s = res.err["differential"][..., 9], res.sigma["differential"][..., 9]
    i_out = np.searchsorted(t, 100.0)
    assert np.all(s[:, -1] > 300.0 * s[:, i_out])  # the σ grows while it is out
    for tt in (160.0, t[-1]):
        j = np.searchsorted(t, tt)
        rms = float(np.sqrt(np.mean((e[:, j] / s[:, j]) ** 2)))
        assert 0.6 <= rms <= 1.5, (tt, rms)


def test_dead_odometer_stays_excluded() -> None:
    res = _run((("dead", 100.0, None, None),))
    ch = _changes(res)
    assert len(ch) == 1 and ch[0][1] is False and 100.0 < ch[0][0] <= 101.5, ch


def test_a_jump_is_excluded_at_once_and_readmitted() -> None:
    res = _run((("jump", 100.0, None, 0.3),))
    ch = _changes(res)
    assert ch[0] == (100.0, False) or (ch[0][1] is False and 100.0 <= ch[0][0] <= 100.5), ch
    assert ch[1][1] is True and ch[1][0] <= 100.5 + 10.0 + 1.0, ch
    # The 0.3 m never reaches the chainage: it follows the filter's speed while excluded.
    assert abs(res.odometer_err["differential"][0, -1]) < 0.15


@pytest.mark.parametrize("bad", ["odometer:bogus@3", "odometer:slip=5@1-2", "odometer:stuck=3@1",
                                 "odometer:stuck@x", "odometer:slip=5%@5-2", "odometer:stuck"])
def test_odometer_fault_spec_errors_are_one_line_naming_the_token(bad) -> None:
    from firmware_py.integrity.faults import parse_fault_spec

    with pytest.raises(ValueError) as exc:
        parse_fault_spec(bad)
    msg = str(exc.value)
    assert "\n" not in msg and bad in msg
    token = {"odometer:bogus@3": "'bogus'", "odometer:slip=5@1-2": "'5'",
             "odometer:stuck=3@1": "takes no value", "odometer:stuck@x": "'x'",
             "odometer:slip=5%@5-2": "end 2 s", "odometer:stuck": "@START"}[bad]
    assert token in msg


def test_odometer_fault_specs_parse() -> None:
    from firmware_py.integrity.faults import OdometerFaultSpec, parse_fault_spec

    assert parse_fault_spec("odometer:slip=5%@60-90") == OdometerFaultSpec(
        "odometer:slip=5%@60-90", "slip", 60.0, 90.0, 0.05)
    assert parse_fault_spec("odometer:stuck@8").encoder_fault() == ("stuck", 8.0, None, None)
    assert parse_fault_spec("odometer:dead@3").kind == "dead"


def test_reason_names_are_the_wire_names() -> None:
    from protocol import ODOMETER_FAULT_REASONS

    assert set(nav_aided.ODOMETER_REASONS[1:]) == set(ODOMETER_FAULT_REASONS)


def test_counts_while_standing_are_excluded_as_such(monkeypatch) -> None:
    # During the stand before the drive-off (the filter starts at 10 s), the drive reports
    # 15 mm every half second: 3 cm/s that the IMUs, standing against the stand's reference,
    # do not see.
    reasons: list[tuple[float, str]] = []
    orig = nav_aided.Navigator.epoch

    def spy(self, g, a, o=None):
        r = orig(self, g, a, o)
        if self.odometer_changed[0] and not self.odometer_ok[0]:
            reasons.append((r.t_s, nav_aided.ODOMETER_REASONS[self.odometer_reason[0]]))
        return r

    monkeypatch.setattr(nav_aided.Navigator, "epoch", spy)
    creep = tuple(("jump", 20.0 + 0.5 * k, None, 0.015) for k in range(6))
    _run(creep)
    assert reasons and reasons[0][1] == "counts-standing" and 20.0 < reasons[0][0] <= 21.5
