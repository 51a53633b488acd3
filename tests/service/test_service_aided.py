"""The service with the aided filter on, on register-level fakes and virtual time: a stand,
then the machine drives off; the odometer is the simulator's odometer model behind the
``hal.odometer.Odometer`` protocol (what the loop sees of any odometer)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from service_helpers import ListWriter

from firmware_py import bench
from firmware_py.nav.aided import ACT_NHC, ACT_ODOMETER, ACT_ZUPT
from firmware_py.service.app import Service
from firmware_py.service.config import load_config_text
from firmware_py.sim import evaluate
from firmware_py.sim import odometer as sim_odometer
from firmware_py.sim.source import unit_source
from hal.clock import VirtualClock
from hal.fakes import fakes_for
from hal.fakes.encoder import faulted_distance
from hal.odometer import Odometer, OdometerReading
from protocol import Event, Pose, PoseV2, Status, aiding_acted

ALIGN_S = 10.0
STAND_S = 14.0  # the scenario's stand before it drives off: alignment, then 4 s of ZUPTs
MOTION_S = 26.0


class RecordingService(Service):
    """The service, keeping what fusion gave each cycle (alignment and loop) and the odometer
    distance the loop read, so the same data can be navigated offline."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.fused_align: list = []
        self.fused_loop: list = []
        self.odo_loop: list = []
        self.completed: list = []  # the filter's estimates as each interval's stages ended
        self.statuses: list = []  # (stages pending, the frame's, the filter's live ones)

    def _estimates_now(self) -> tuple:
        nav = self.navigator
        g = tuple(float(self.gyro_bias_b[j] + (nav.bg[0] + nav.mg[0])[j]) for j in range(3))
        a = tuple(float(self.accel_bias_b[j] + nav.ba[0][j]) for j in range(3))
        return g, a, float(nav.scale[0] + nav.slip[0])  # the drive's scale now

    def _filter_done(self, res):
        super()._filter_done(res)
        self.completed.append(self._estimates_now())

    def _status_msg(self, now_ns):
        msg = super()._status_msg(now_ns)
        if self.navigator is not None and self.completed:
            self.statuses.append((self._runner.stages is not None, (msg.gyro_bias_rps,
                                  msg.accel_bias_mps2, msg.odometer_scale),
                                  self._estimates_now(), self.completed[-1]))
        return msg

    def _fuse(self, samples, usable):
        out = super()._fuse(samples, usable)
        if out is not None:
            (self.fused_loop if self.aligned else self.fused_align).append(out[:2])
            if self.aligned:
                self.odo_loop.append(self.odometer.read().distance_m)
        return out


class SeriesOdometer:
    """An odometer reading a cumulative-distance series on the service's clock."""

    def __init__(self, clock: VirtualClock, t0_ns: int, distance_m: np.ndarray,
                 rate_hz: float) -> None:
        self.clock, self.t0_ns, self.d, self.rate_hz = clock, t0_ns, distance_m, rate_hz
        self.closed = False

    def read(self) -> OdometerReading:
        now = self.clock.monotonic_ns()
        i = min(len(self.d) - 1, max(0, math.floor((now - self.t0_ns) * 1e-9 * self.rate_hz)))
        d = float(self.d[i])
        return OdometerReading(now, round(d / 1e-3), d, None)

    def close(self) -> None:
        self.closed = True


def _run(kinds: str, odometer_faults=()):
    inputs = bench.make_inputs("straight", "adis16448", 3, align_s=STAND_S - 1.0,
                               duration_s=MOTION_S)
    model = sim_odometer.get("default")
    lever = ", ".join(repr(x) for x in model.lever_arm_m)
    text = bench.config_text(inputs, "adis16448", align_s=ALIGN_S, port="/dev/null",
                             realtime=False, baud=230400, calibrate=True) + f"""
[odometer]
source = "encoder"
pin_a = 17
pin_b = 27
m_per_count = {model.m_per_count!r}
lever_arm_m = [{lever}]

[aiding]
kinds = [{kinds}]
"""
    cfg = load_config_text(text, "aided.toml")
    clock = VirtualClock()
    t0 = clock.monotonic_ns()
    names = [u.name for u in cfg.units]
    sources = dict(zip(names, (unit_source(d[:, :3], d[:, 3:], bench.RATE_HZ, t0)
                               for d in inputs.unit_data), strict=True))
    factory, _ = fakes_for(cfg.unit_specs(), lambda spec: sources[spec.name], clock)
    odo_m = sim_odometer.measure(inputs.truth, model, np.random.default_rng(3))
    if odometer_faults:
        odo_m = np.asarray(faulted_distance(inputs.truth.t_s.tolist(), odo_m.tolist(),
                                            odometer_faults))
    odo = SeriesOdometer(clock, t0, odo_m, bench.RATE_HZ)
    assert isinstance(odo, Odometer)
    writer = ListWriter()
    svc = RecordingService(cfg, factory=factory, clock=clock, writer=writer, odometer=odo)
    svc.start()
    assert svc.aligned
    svc.odo_start = odo.read().distance_m
    end = t0 + round(inputs.end_s * 1e9)
    summary = svc.run(lambda: clock.monotonic_ns() >= end)
    return inputs, svc, writer.messages(), summary, odo


@pytest.fixture(scope="module")
def aided_run():
    return _run('"zupt", "nhc", "odometer"')


def test_aided_loop_sends_pose_v2_with_finite_sigma(aided_run):
    _, _, msgs, summary, odo = aided_run
    poses = [m for m in msgs if isinstance(m, Pose)]
    assert poses and all(isinstance(p, PoseV2) for p in poses)
    sd = np.array([p.sd for p in poses])
    assert np.isfinite(sd).all() and (sd > 0).all()
    acted = [aiding_acted(p.flags) for p in poses]
    # A stand's interval ZUPTs; driving, NHC and the odometer act.
    assert any(a & ACT_ZUPT for a in acted)
    assert any(a & ACT_NHC and a & ACT_ODOMETER for a in acted)
    # One interval end every 50 cycles (2 Hz filter), flagged.
    epochs = [p for p in poses if p.flags & 0x1000]
    assert len(epochs) == len(poses) // 50
    applied = summary["aiding"]["applied"]
    assert applied["zupt"] > 0 and applied["nhc"] > 0 and applied["odometer"] > 0
    statuses = [m for m in msgs if isinstance(m, Status)]
    assert statuses[-1].gated is not None and statuses[-1].odometer_scale is not None
    assert not odo.closed  # an injected odometer is its owner's


def test_aided_solution_stays_within_its_sigma_of_truth(aided_run):
    inputs, _, msgs, _, _ = aided_run
    poses = [m for m in msgs if isinstance(m, Pose)]
    t = np.array([p.t_ms for p in poses]) * 1e-3
    q = np.array([p.q for p in poses])
    v = np.array([p.v_enu for p in poses])
    d = np.array([p.d_enu for p in poses])
    err = evaluate.error_series(inputs.truth, t, q, v, d)
    sd = np.array([p.sd for p in poses])
    horiz = np.hypot(err["disp_e"], err["disp_n"])
    # The machine drove off and went somewhere: the test sees motion, not a stand.
    assert float(inputs.truth.chainage_m[-1]) > 1.0
    # The filter's own 1σ (float16 on the wire) bounds its error: 4σ plus the wire's rounding
    # of the displacement (float32) at every cycle; and never more than a few centimetres.
    assert np.all(horiz <= 4.0 * np.maximum(sd[:, 0], 1e-3) + 1e-3)
    assert np.all(np.abs(err["disp_u"]) <= 4.0 * np.maximum(sd[:, 1], 1e-3) + 1e-3)
    assert np.all(np.abs(err["heading_deg"]) <= 4.0 * sd[:, 2] + 1e-3)
    assert float(horiz.max()) < 0.05



def test_pose_is_continuous_between_interval_ends(aided_run):
    # Between interval ends each cycle's displacement is its velocity's (trapezoid, float32 on
    # the wire); only a cycle that ends an interval may move by the filter's correction, and
    # that correction is small against the filter's own σ.
    _, _, msgs, _, _ = aided_run
    poses = [m for m in msgs if isinstance(m, Pose)]
    d = np.array([p.d_enu for p in poses], dtype=float)
    v = np.array([p.v_enu for p in poses], dtype=float)
    epoch = np.array([bool(p.flags & 0x1000) for p in poses])
    jump = np.linalg.norm(d[1:] - d[:-1] - 0.5 * (v[1:] + v[:-1]) * 0.01, axis=1)
    between = ~epoch[1:]
    assert between.sum() > 0.9 * len(between)
    assert float(jump[between].max()) < 2e-5  # float32 of a few metres: ~1e-6 m
    sd_h = np.array([p.sd[0] for p in poses])[1:]
    assert np.all(jump[~between] <= 2.0 * sd_h[~between])


def test_recorded_solution_is_the_filter_run_offline_on_the_same_samples(aided_run):
    # The loop's buffering, biases and hand-over must be invisible: the fused samples it used,
    # navigated offline by nav.aided alone (align_start over the alignment's samples less the
    # start-up biases the loop's fusion removes, then one epoch per 50 samples), give the
    # poses to float32 (the wire's) precision in the cycle that ends each interval's filter
    # work, a few cycles after the interval (one stage a cycle): the corrected state at the
    # interval's end, advanced over the samples since with the filter's biases.
    from firmware_py.nav import aided, strapdown
    from firmware_py.sim import aided as sim_aided
    from firmware_py.sim import errors as sim_errors

    _, svc, msgs, _, _ = aided_run
    cfg = svc.config
    poses = [m for m in msgs if isinstance(m, Pose)]
    ga = np.array(svc.fused_align)
    gl = np.array(svc.fused_loop)
    assert len(gl) == len(poses)  # every unit usable in every cycle: one sample each
    model = sim_errors.get_preset("adis16448")
    params = sim_aided.filter_params(model, 4, 100.0)
    p = cfg.position
    start = aided.align_start(
        ga[:, 0] - np.array(svc.gyro_bias_b), ga[:, 1] - np.array(svc.accel_bias_b), 100.0,
        0.0, p.lat_deg, p.lon_deg, p.h_m, cfg.alignment.heading_deg, 0.1, params,
        sim_aided.turn_on_accel_sd(model, 4), 0.01)
    nav = aided.Navigator([start.state], start.cov[None], params, cfg.to_aiding_config(),
                          100.0, start.gyro_bias[None], start.accel_bias[None],
                          odometer_m=np.array([svc.odo_start]))
    odo = np.array(svc.odo_loop)
    done = [i for i, q in enumerate(poses) if q.flags & 0x1000]
    assert len(done) >= len(poses) // 50 - 1
    worst = 0.0
    for e, i in enumerate(done):
        lo = 50 * e
        end = lo + 49
        assert end < i <= end + 5  # hand-over, propagation, stand-still, NHC, odometer
        res = nav.epoch(gl[None, lo:lo + 50, 0], gl[None, lo:lo + 50, 1], odo[end:end + 1])
        assert aiding_acted(poses[i].flags) == int(res.acted[0])
        k = math.exp(-nav.epoch_s / nav.params.gyro_bias_tau_s)
        bg = nav.bg[0] + k * nav.mg[0]
        now = strapdown.integrate(nav.states[0], gl[end + 1:i + 1, 0] - bg,
                                  gl[end + 1:i + 1, 1] - nav.ba[0], 0.01)
        worst = max(worst, float(np.abs(now.d_enu[-1] - np.array(poses[i].d_enu)).max()),
                    float(np.abs(now.v_enu[-1] - np.array(poses[i].v_enu)).max()))
        sd = nav.sigma()[0]
        assert poses[i].sd[0] == pytest.approx(math.hypot(sd[0], sd[1]), rel=2e-3)
    assert worst < 1e-5


def test_without_aiding_kinds_the_loop_sends_pose_v1(list_writer: ListWriter):
    from service_helpers import config_text

    from firmware_py.service.cli import rest_motion_for

    cfg = load_config_text(config_text(static_s=0.5), "test.toml")
    clock = VirtualClock()
    factory, _ = fakes_for(cfg.unit_specs(), rest_motion_for(cfg, seed=1), clock)
    svc = Service(cfg, factory=factory, clock=clock, writer=list_writer)
    svc.start()
    summary = svc.run(max_cycles=120)
    assert svc.navigator is None and "aiding" not in summary
    msgs = list_writer.messages()
    poses = [m for m in msgs if isinstance(m, Pose)]
    assert len(poses) == 120 and all(type(p) is Pose for p in poses)
    assert all(m.gated is None for m in msgs if isinstance(m, Status))


def test_a_stuck_odometer_is_excluded_and_readmitted_with_events():
    # The machine cruises from 24 s; its odometer freezes from 25 to 28 s.
    _inputs, _svc, msgs, summary, _odo = _run('"zupt", "nhc", "odometer"',
                                              (("stuck", 25.0, 28.0, None),))
    events = [m for m in msgs if isinstance(m, Event) and m.kind.startswith("odometer")]
    assert [(e.kind, e.code) for e in events] == [("odometer-fault", "no-counts"),
                                                   ("odometer-recovered", "probation")]
    t_out, t_back = (e.t_ms / 1000.0 for e in events)
    assert 25.0 < t_out <= 26.5 and 28.0 < t_back <= 28.0 + 10.0 + 1.5
    assert summary["aiding"]["odometer_exclusions"] == 1
    assert summary["aiding"]["odometer_admitted"] is True
    # While it is out, no pose frame says the odometer acted, and the σ grows.
    poses = [m for m in msgs if isinstance(m, PoseV2)]
    out = [p for p in poses if t_out < p.t_ms / 1000.0 < t_back]
    assert out and not any(aiding_acted(p.flags) & ACT_ODOMETER for p in out)
    assert out[-1].sd_h_m > 2.0 * out[0].sd_h_m


def test_the_stand_before_driving_off_re_estimates_the_unit_residuals(aided_run):
    # The alignment is the first stand; the navigator's stand after it (ZUPTs until the
    # machine drives off) is the second, closed by the first moving interval.
    _, svc, _, _, _ = aided_run
    res = svc.residuals
    assert res.updates == 2
    stand_s = (res.weight - round(ALIGN_S * 100)) / 100
    # (the stand seen lasts about a second into the drive-off: the odometer's first count
    # comes only after the machine has crept a count's length)
    assert STAND_S - ALIGN_S - 1.0 <= stand_s <= STAND_S - ALIGN_S + 2.0
    # Held residuals are residuals: they sum to zero in unit and in body axes.
    rot = np.array(svc.array.rotations)
    for e in (np.array(res.gyro), np.array(res.accel)):
        assert np.abs(e.sum(axis=0)).max() < 1e-12
        assert np.abs(np.einsum("nji,nj->i", rot, e)).max() < 1e-12


def test_status_frames_carry_the_last_completed_interval_estimates(aided_run):
    # The filter's work is spread over cycles (Navigator.epoch_stages): a status frame built
    # while an interval's stages run carries the estimates as the previous interval left
    # them, never a half-updated set.
    _, svc, _, _, _ = aided_run
    mid = [x for x in svc.statuses if x[0]]
    assert len(mid) > 5  # status frames do fall between stages
    for _, frame, _, done in svc.statuses:
        assert frame == done
    # and there the filter's own values were half-updated (the in-run bias already decayed,
    # some measurements applied): what the frame would have carried, read live.
    assert any(live != done for _, _, live, done in mid)
