"""The service on register-level fakes and virtual time: start-up, degraded start, the loop."""

from __future__ import annotations

import math

import pytest
from service_helpers import ListWriter, config_text

from firmware_py.service.app import Service
from firmware_py.service.cli import rest_motion_for
from firmware_py.service.config import load_config_text
from firmware_py.service.errors import StartupError
from hal.clock import VirtualClock
from hal.fakes import fakes_for
from protocol import ALIGNED, DEGRADED, Event, Pose, Status, units_healthy


def _service(text: str, writer, *, present=None, clock=None, notifier=None, **kw):
    cfg = load_config_text(text, "test.toml")
    clock = clock or VirtualClock()
    specs = cfg.unit_specs()
    if present is not None:
        specs = [s for s in specs if s.name in present]
    factory, devices = fakes_for(specs, rest_motion_for(cfg, seed=1), clock)
    svc = Service(cfg, factory=factory, clock=clock, writer=writer, notifier=notifier, **kw)
    return svc, clock, devices


def _events(msgs):
    """The events, without the session configuration document's chunks."""
    from protocol import session_chunk_index

    return [(m.kind, m.unit, m.text) for m in msgs
            if isinstance(m, Event) and session_chunk_index(m.code) is None]


def test_full_array_starts_aligns_and_streams(list_writer: ListWriter):
    svc, clock, _ = _service(config_text(static_s=0.5), list_writer)
    svc.start()
    assert svc.aligned
    t_aligned = clock.monotonic_ns()
    summary = svc.run(max_cycles=250)
    msgs = list_writer.messages()
    kinds = [e[0] for e in _events(msgs)]
    assert kinds[:3] == ["start", "config", "aligned"] and kinds[-1] == "stop"
    poses = [m for m in msgs if isinstance(m, Pose)]
    assert len(poses) == 250 == summary["cycles"]
    assert [p.seq for p in poses] == list(range(250))
    assert all(p.flags & ALIGNED and not p.flags & DEGRADED for p in poses)
    assert all(units_healthy(p.flags) == 0b1111 for p in poses)
    # Virtual time: exactly one period per cycle, the pose clock follows the deadlines.
    assert clock.monotonic_ns() - t_aligned == 249 * 10_000_000
    assert poses[1].t_ms - poses[0].t_ms == 10
    statuses = [m for m in msgs if isinstance(m, Status)]
    # 1 Hz: none in the 0.5 s alignment, 2 over the 2.5 s loop, plus the final one.
    assert len(statuses) == 2 + 1
    assert statuses[-1].unit_health == (0, 0, 0, 0)
    assert statuses[-1].period_ms_p50 == pytest.approx(10.0)
    assert abs(statuses[-1].lat_deg - 34.2) < 1e-4
    assert list_writer.closed


def test_alignment_levels_and_keeps_the_configured_heading(list_writer: ListWriter):
    from firmware_py.nav.attitude import angles_from_quat

    svc, _, _ = _service(config_text(static_s=2.5), list_writer)
    svc.start()
    # The host hears from the service during alignment: a status each second.
    assert sum(isinstance(m, Status) for m in list_writer.messages()) == 2
    heading, pitch, roll = angles_from_quat(svc.state.q)
    assert math.degrees(heading) == pytest.approx(30.0, abs=1e-9)
    # The fakes stand level: levelling from noisy 1 s means must land within 0.05°.
    assert abs(math.degrees(pitch)) < 0.05 and abs(math.degrees(roll)) < 0.05


def test_missing_unit_starts_degraded_and_names_it(list_writer: ListWriter):
    svc, _, _ = _service(config_text(min_units=3), list_writer, present={"u1", "u2", "u4"})
    svc.start()
    svc.run(max_cycles=120)
    msgs = list_writer.messages()
    faults = [e for e in _events(msgs) if e[0] == "unit-fault"]
    assert len(faults) == 1  # reported once, at start-up, by name and bus
    assert faults[0][1] == 2 and "u3" in faults[0][2] and "spi0.2" in faults[0][2]
    poses = [m for m in msgs if isinstance(m, Pose)]
    assert all(p.flags & DEGRADED for p in poses)
    assert all(units_healthy(p.flags) == 0b1011 for p in poses)
    status = [m for m in msgs if isinstance(m, Status)][-1]
    assert status.unit_health[2] == 3  # HEALTH_ABSENT
    # Still navigating at rest: the held common mode keeps three units from drifting away.
    assert math.hypot(*poses[-1].v_enu) < 0.05


def test_too_few_units_fail_with_the_list(list_writer: ListWriter):
    svc, _, _ = _service(config_text(min_units=3), list_writer, present={"u1", "u4"})
    with pytest.raises(StartupError) as info:
        svc.start()
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("2 of 4 units started, min_units is 3; failed: ")
    assert "u2 (adis16448 on spi0.1)" in msg and "u3 (adis16448 on spi0.2)" in msg
    assert "u1" not in msg.split("failed:")[1]
    assert _events(list_writer.messages())[-1][0] == "stop"


def test_unit_lost_mid_run_is_an_event_and_degrades(list_writer: ListWriter):
    svc, clock, devices = _service(config_text(static_s=0.2), list_writer)
    svc.start()
    t0 = clock.monotonic_ns() * 1e-9
    devices["u2"].add_fault("dead", t0 + 0.5)
    svc.run(max_cycles=150)
    msgs = list_writer.messages()
    faults = [e for e in _events(msgs) if e[0] == "unit-fault"]
    assert [f[1] for f in faults] == [1]
    poses = [m for m in msgs if isinstance(m, Pose)]
    assert not poses[10].flags & DEGRADED
    assert poses[-1].flags & DEGRADED and units_healthy(poses[-1].flags) == 0b1101


def test_integrity_monitor_is_used_when_enabled(list_writer: ListWriter):
    from firmware_py.integrity import ArrayMonitor

    overrides = "persistence_cycles = 7\nprobation_s = 3.0\ngyro_noise_dps = 0.2\n"
    svc, _, _ = _service(config_text(static_s=0.2, integrity=True, extra=overrides),
                         list_writer)
    svc.start()
    assert isinstance(svc.monitor, ArrayMonitor)
    # The [integrity] overrides reach the monitor by name.
    assert svc.monitor.persistence == 7 and svc.monitor.probation_s == 3.0
    # (the monitor adds the ADIS quantisation variance, LSB²/12, to the configured noise)
    assert svc.monitor.channels[0].var == pytest.approx(math.radians(0.2) ** 2, rel=0.01)
    svc.run(max_cycles=50)
    assert all(isinstance(m, Pose) or not isinstance(m, Event) or m.kind != "unit-fault"
               for m in list_writer.messages())


def test_gyro_bias_calibration_removes_a_common_offset(list_writer: ListWriter):
    extra = ""
    text = config_text(static_s=1.0, extra=extra).replace(
        "heading_deg = 30.0", "heading_deg = 30.0\ngyro_bias_calibration = true")
    svc, _, _ = _service(text, list_writer)
    svc.start()
    # The fakes read Earth rate exactly (plus noise): the estimated bias is noise only,
    # 0.095 °/s per sample / sqrt(4 units x 100 samples) ≈ 0.005 °/s; allow 4 sigma.
    assert max(abs(math.degrees(b)) for b in svc.gyro_bias_b) < 0.02
    assert any(b != 0.0 for b in svc.gyro_bias_b)


def test_stop_during_alignment_returns_without_ready(list_writer: ListWriter):
    class Notes:
        watchdog_interval_s = None
        readies = 0

        def ready(self, status=None):
            self.readies += 1

        def status(self, text):
            pass

        def watchdog(self):
            pass

        def stopping(self):
            pass

    notes = Notes()
    svc, clock, _ = _service(config_text(static_s=5.0), list_writer, notifier=notes)
    t0 = clock.monotonic_ns()
    svc.start(stop=lambda: clock.monotonic_ns() - t0 > 1_000_000_000)
    assert not svc.aligned and notes.readies == 0
    svc.shutdown("stopped during alignment")
    assert _events(list_writer.messages())[-1][0] == "stop"


def test_raw_frames_at_the_configured_rate(list_writer: ListWriter):
    """Raw array frames every 10th read cycle from the first alignment cycle on, and the
    session document's scale factors rebuild the driver's own samples bit for bit."""
    from hal.array import ImuArray
    from protocol import RawArray, join_session_config, rebuild_sample

    seen: list[list] = []

    class Recording(ImuArray):
        def read(self):
            out = super().read()
            seen.append(out)
            return out

    text = config_text(static_s=0.2).replace("[integrity]", "[logging]\nraw_rate_hz = 10\n\n"
                                             "[integrity]")
    svc, _, _ = _service(text, list_writer, build_array=Recording)
    svc.start()
    svc.run(max_cycles=100)
    msgs = list_writer.messages()
    raws = [m for m in msgs if isinstance(m, RawArray)]
    assert len(seen) == 20 + 100  # the alignment's 0.2 s, then the loop's cycles
    assert len(raws) == 12 and [r.seq for r in raws] == list(range(12))
    assert [r.t_ms for r in raws] == [raws[0].t_ms + 100 * i for i in range(12)]
    doc = join_session_config([(m.code, m.text) for m in msgs if isinstance(m, Event)])
    assert doc["raw_decimation"] == 10 and doc["rate_hz"] == 100.0
    units = doc["units"]
    for r, samples in zip(raws, seen[::10], strict=True):
        assert r.present == 0b1111 and r.odometer_count == 0
        for k, s in enumerate(samples):
            g, a = rebuild_sample(r.unit_counts(k), units[k]["gyro_scale"],
                                  units[k]["accel_scale"])
            assert g == s.gyro_rps and a == s.accel_mps2  # exact, not approximate
    # Unit 2 is mounted 180° about y: its z axis reads -g at rest, in its own axes.
    assert all(r.unit_counts(1)[5] * units[1]["accel_scale"][2] < -9.0 for r in raws)


def test_zupt_holds_velocity_at_rest(list_writer: ListWriter):
    from protocol import ZUPT

    def final_speed(zupt: bool) -> tuple[float, int]:
        w = ListWriter()
        extra = f"\n[zupt]\nenabled = {'true' if zupt else 'false'}\nwindow_s = 0.5\n" \
            "gyro_dps = 1.0\naccel_mg = 30.0\n"
        svc, _, _ = _service(config_text(static_s=0.2, extra=extra), w)
        svc.start()
        svc.run(max_cycles=1000)
        poses = [m for m in w.messages() if isinstance(m, Pose)]
        return math.hypot(*poses[-1].v_enu), sum(bool(p.flags & ZUPT) for p in poses)

    free, n_free = final_speed(False)
    held, n_held = final_speed(True)
    assert n_free == 0
    assert n_held >= 1000 - 50 - 1  # every cycle after the first 0.5 s window
    assert held < 1e-6 < free


def test_every_unit_lost_holds_then_fails_after_the_grace_time(list_writer: ListWriter):
    from firmware_py.service.app import ALL_LOST_GRACE_S
    from firmware_py.service.errors import LoopError

    svc, clock, devices = _service(config_text(static_s=0.2), list_writer)
    svc.start()
    t_dead = clock.monotonic_ns() * 1e-9 + 0.5
    for dev in devices.values():
        dev.add_fault("dead", t_dead)
    with pytest.raises(LoopError, match="every unit lost for more than 2 s"):
        svc.run(max_cycles=1000)
    msgs = list_writer.messages()
    poses = [m for m in msgs if isinstance(m, Pose)]
    held = [p for p in poses if units_healthy(p.flags) == 0]
    # The solution was held (no step) and poses kept flowing for the grace time.
    assert len(held) >= ALL_LOST_GRACE_S * 100
    assert all(p.d_enu == held[0].d_enu for p in held)
    stop = _events(msgs)[-1]
    assert stop[0] == "stop" and "failed" in stop[2]
    assert list_writer.closed


def test_accel_bias_calibration_removes_the_vertical_excess_over_gravity(list_writer: ListWriter):
    # Every unit reads +30 mg along its own z on top of the rest motion: in the paper layout
    # units 2 and 4 have z reversed, so the fused body z sees (30 - 30 + 30 - 30)/4 = 0 of it;
    # shift units 1 and 3 only, which the fusion averages to +15 mg along body z.
    text = config_text(static_s=1.0).replace(
        "heading_deg = 30.0", "heading_deg = 30.0\naccel_bias_calibration = true")
    cfg = load_config_text(text, "test.toml")
    clock = VirtualClock()
    rest = rest_motion_for(cfg, seed=1)
    bias = 30e-3 * 9.80665

    def motion_for(spec):
        m = rest(spec)
        if spec.name not in ("u1", "u3"):
            return m
        return lambda t: (m(t)[0], (m(t)[1][0], m(t)[1][1], m(t)[1][2] + bias))

    factory, _ = fakes_for(cfg.unit_specs(), motion_for, clock)
    svc = Service(cfg, factory=factory, clock=clock, writer=list_writer)
    svc.start()
    # Fused noise over 100 cycles: ~1.9 mg / sqrt(4 x 100) ≈ 0.1 mg; the LSB is 0.83 mg.
    assert abs(svc.accel_bias_b[2] / 9.80665e-3 - 15.0) < 1.0
    svc.run(max_cycles=500)
    # Without the calibration 15 mg would give ½·0.147·5² ≈ 1.8 m of height in 5 s.
    assert abs(svc.state.h_m - cfg.position.h_m) < 0.1
