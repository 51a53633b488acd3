"""The service: start-up, static alignment, and the fixed-rate loop.

Everything from outside comes in through the constructor, so the Pi and the bench run this
same code: ``factory`` (bus factory for ``hal.array.ImuArray``: real ``LinuxBusFactory`` or
register-level fakes), ``clock`` (``SystemClock`` or ``VirtualClock``), ``writer`` (frames out:
``UartWriter`` or anything with ``send(bytes)``, ``flush``, ``close`` and ``frames_dropped``),
``notifier`` (sd_notify or a no-op) and ``monitor`` (unit integrity; presence by default).

One cycle (SPEC §3–§4), one method per stage: ``_read`` every unit → ``_check`` (the monitor
decides which samples are usable) → ``_fuse`` (each unit's held residual removed, see
``nav.fusion.UnitResiduals``; the common-mode estimate is held while any unit is excluded) →
``_navigate`` (strapdown step, ZUPT) → ``_publish`` (pose frame to the writer;
once a second a status frame and ``STATUS=`` text; ``WATCHDOG=1``). The watchdog ping comes
from the loop itself, so a stalled loop stops pinging and systemd restarts the service.

**Aided** (``[aiding] kinds`` not empty; off by default, and then nothing here changes): the
aided filter ``nav.aided.Navigator`` (one run) replaces the plain strapdown and its
``strapdown.zupt``. It starts from ``align_start`` over the alignment's fused samples. Each
cycle ``_navigate`` reads the odometer, advances the solution with ``strapdown.step`` with the
filter's bias estimates removed and hands the fused sample to the filter's schedule
(``nav.aided.StageRunner``, the one ``navigate`` runs offline: one stage a cycle), and the cycle
that finishes an interval's work (``_filter_done``) makes the navigator's corrected
interval-end state, advanced over the samples since with the new biases (the integration the
next ``epoch`` starts with), the solution: the filter is authoritative from then on, and the
pose moves only by its correction.
Pose frames are version 2 (the filter's σ and what aided), status frames carry the filter's
estimates, each applied face-end fix sends a ``face-end-fix`` event, and the filter's exclusion
of a failing odometer and its readmission (``Navigator._odometer_health``) an
``odometer-fault`` / ``odometer-recovered`` event.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from firmware_py.integrity.monitor import Monitor, MonitorResult, PresenceMonitor
from firmware_py.nav import earth, strapdown
from firmware_py.nav.attitude import quat_from_angles
from firmware_py.nav.errors import NavError
from firmware_py.nav.fusion import Fusion, UnitResiduals
from firmware_py.service.config import Config
from firmware_py.service.errors import LoopError, StartupError
from firmware_py.service.realtime import GcBudget
from firmware_py.service.timing import LoopStats, Schedule
from hal.clock import Clock
from hal.sample import G0_MPS2, ImuSample
from protocol import (
    HEALTH_ABSENT,
    HEALTH_DEGRADED,
    HEALTH_FAULT,
    HEALTH_OK,
    Event,
    Pose,
    PoseV2,
    RawArray,
    Status,
    encode,
    face_end_fix_event,
    make_flags,
    odometer_event,
    session_config_events,
)

log = logging.getLogger(__name__)

U32 = 0xFFFFFFFF
Vec3 = tuple[float, float, float]
# With every unit lost the solution cannot be propagated; after this long the service gives up
# (exit 1) so systemd restarts it and re-probes the bus.
ALL_LOST_GRACE_S = 2.0


class Writer(Protocol):
    frames_dropped: int

    def send(self, frame: bytes) -> bool: ...

    def flush(self, timeout_s: float | None = None) -> bool: ...

    def close(self, timeout_s: float = 2.0) -> None: ...


class Notify(Protocol):
    watchdog_interval_s: float | None

    def ready(self, status: str | None = None) -> bool: ...

    def status(self, text: str) -> bool: ...

    def watchdog(self) -> bool: ...

    def stopping(self) -> bool: ...


class NullNotifier:
    """No service manager (tests, bench): accepts everything, sends nothing."""

    watchdog_interval_s: float | None = None

    def ready(self, status: str | None = None) -> bool:
        return False

    def status(self, text: str) -> bool:
        return False

    def watchdog(self) -> bool:
        return False

    def stopping(self) -> bool:
        return False


def make_monitor(config: Config, rotations: Sequence[Any], lever_arms_m: Sequence[Any],
                 rate_hz: float) -> Monitor:
    """The unit monitor for ``config``: the parity-space ``ArrayMonitor`` when
    ``[integrity] enabled`` and at least two units are configured, else :class:`PresenceMonitor`.

    The noise figures are those of the noisiest configured chip unless overridden.
    """
    names = [u.name for u in config.units]
    if not config.integrity.enabled or len(names) < 2:
        if config.integrity.enabled:
            log.info("integrity: one unit, nothing to compare it with; presence only")
        return PresenceMonitor(names)
    from firmware_py.integrity.monitor import CHIP_NOISE, ArrayMonitor

    chips = {u.chip for u in config.units}
    chip = max(chips, key=lambda c: CHIP_NOISE[c].gyro_noise_dps if c in CHIP_NOISE else 0.0)
    return ArrayMonitor.for_chip(chip, rotations, lever_arms_m, rate_hz=rate_hz,
                                 **config.integrity.overrides())


def _stop_fn(stop: threading.Event | Callable[[], bool] | None) -> Callable[[], bool]:
    if stop is None:
        return lambda: False
    if isinstance(stop, threading.Event):
        return stop.is_set
    return stop


class Service:
    """The navigation service. ``start()`` once, then ``run(stop)``; see the module docstring.

    ``wall_clock``: Unix time for status frames (``time.time``; the bench may inject its own).
    ``cost_timer``: ns counter for stage costs (real even on virtual time).
    ``build_array``: makes the unit array, ``hal.array.ImuArray`` unless given (tests and
    benchmarks inject their own).
    ``odometer``: a ``hal.odometer.Odometer`` (the bench and tests inject one); None opens the
    configured one (``Config.open_odometer``) at start-up when aiding is on.
    """

    def __init__(self, config: Config, *, factory: Any, clock: Clock, writer: Writer,
                 notifier: Notify | None = None, monitor: Monitor | None = None,
                 wall_clock: Callable[[], float] = time.time,
                 cost_timer: Callable[[], int] = time.perf_counter_ns,
                 build_array: Callable[..., Any] | None = None,
                 odometer: Any = None) -> None:
        self.config = config
        self.factory = factory
        self.clock = clock
        self.writer = writer
        self.notifier: Notify = notifier if notifier is not None else NullNotifier()
        self.monitor = monitor
        self.wall_clock = wall_clock
        self.cost_timer = cost_timer
        self._build_array = build_array
        self.odometer = odometer
        self._own_odometer = False
        self.aiding = config.to_aiding_config() if config.aiding.kinds else None
        self.navigator: Any = None  # nav.aided.Navigator once aligned, with aiding on
        self._runner: Any = None  # nav.aided.StageRunner: the filter's schedule
        self._cycle_ns = 0  # the cycle's time, for the events of an interval completed in it
        self._hist: list[strapdown.NavState] = []  # the loop's states since the interval began
        self._bias_g: Vec3 = (0.0, 0.0, 0.0)  # the filter's biases for the steps in between
        self._bias_a: Vec3 = (0.0, 0.0, 0.0)
        self._sigma: Any = None  # the filter's 1σ (eskf.N_STATES,), as of the last interval end
        self._estimates: dict[str, Any] = {}  # status frame's filter fields, as of then too
        self._acted = 0  # ACT_* bits of the interval whose filter work ended in this cycle
        self._epoch = False  # whether one did
        self.rate_hz = config.loop.rate_hz
        self.schedule = Schedule(clock, self.rate_hz)
        self.stats = LoopStats(self.schedule.period_ns, cost_timer=cost_timer)
        self.array: Any = None
        self.fusion: Fusion | None = None
        self.state: Any = None
        self.names: list[str] = [u.name for u in config.units]
        self.unit_starts: list[Any] = []
        self.started_units: list[bool] = []
        self.gyro_bias_b: tuple[float, float, float] = (0.0, 0.0, 0.0)
        # Each unit's gyro and accelerometer residual against the fused solution, removed
        # before fusion so that a unit dropping out does not shift the fused rate and specific
        # force by its share (nav.fusion.UnitResiduals); estimated at the alignment and, with
        # the aided filter's stand-still decision, at every stand.
        self.residuals: UnitResiduals | None = None
        self._stand_samples = False  # whether _fuse feeds the residuals' stand sums
        self.accel_bias_b: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.aligned = False
        self.cycles = 0
        self.events_sent = 0
        self.zupts = 0
        self._t_start_ns = 0
        self._seq = {"pose": 0, "status": 0, "event": 0, "raw_array": 0}
        self._last_ping_ns: int | None = None
        self._ping_every_ns: int | None = None
        self._closed = False
        self._aligned_from_schedule = False
        self._pitch_rad = self._roll_rad = 0.0
        self.flush_timeout_s = 2.0
        self._usable: tuple[bool, ...] = ()
        # Loop state carried from cycle to cycle (set by run()).
        self._still = 0  # consecutive still cycles, for ZUPT
        self._lost_since_ns: int | None = None  # when every unit was lost
        self._last_step_deadline = 0
        self._overrun_pending = False
        # Read cycles between raw array frames (0: none); the config loader allows only
        # integer decimations of the loop rate.
        self._raw_every = (round(self.rate_hz / config.logging.raw_rate_hz)
                           if config.logging.raw_rate_hz > 0 else 0)
        self._raw_cycles = 0  # read cycles so far, alignment included
        self._odo_reading: Any = None  # the odometer's latest reading (hal.odometer)
        self._g_local = 0.0  # normal gravity at the configured position, for ZUPT
        wd = self.notifier.watchdog_interval_s
        if wd:
            # sd_watchdog_enabled(3): ping at least twice per interval.
            self._ping_every_ns = int(wd * 1e9 / 2)

    # -- frames ------------------------------------------------------------------------------
    @property
    def frames_offered(self) -> int:
        """Frames handed to the writer so far (every type; exact below 2³² of each)."""
        return sum(self._seq.values())

    @property
    def t_start_ns(self) -> int:
        """The clock's reading at ``start``: the frames' ``t_ms`` count from it."""
        return self._t_start_ns

    def _t_ms(self, now_ns: int) -> int:
        return ((now_ns - self._t_start_ns) // 1_000_000) & U32

    def _next_seq(self, kind: str) -> int:
        s = self._seq[kind]
        self._seq[kind] = (s + 1) & U32
        return s

    def send_event(self, kind: str, unit: int | None, text: str) -> None:
        now = self.clock.monotonic_ns()
        log.info("event %s%s: %s", kind, "" if unit is None else f" unit {unit}", text)
        if len(text.encode()) > 900:
            text = text.encode()[:896].decode("utf-8", "ignore") + "..."
        self.writer.send(encode(Event(self._next_seq("event"), self._t_ms(now), kind, unit, text)))
        self.events_sent += 1

    def _status_msg(self, now_ns: int) -> Status:
        st = self.state
        snap = self.stats.snapshot()
        fu = self.fusion
        cg = fu.common_mode_gyro_rps if fu is not None else (0.0, 0.0, 0.0)
        ca = fu.common_mode_accel_mps2 if fu is not None else (0.0, 0.0, 0.0)
        if st is not None:
            lat, lon, h = math.degrees(st.lat_rad), math.degrees(st.lon_rad), st.h_m
        else:
            p = self.config.position
            lat, lon, h = p.lat_deg, p.lon_deg, p.h_m
        return Status(
            seq=self._next_seq("status"), t_ms=self._t_ms(now_ns),
            lat_deg=lat, lon_deg=lon, h_m=h, wall_time_s=self.wall_clock(),
            unit_health=self.health_codes(),
            common_mode_gyro_rps=cg, common_mode_accel_mps2=ca,
            period_ms_p50=snap.period_ms_p50, jitter_ms_p99=snap.jitter_ms_p99,
            jitter_ms_max=snap.jitter_ms_max, overruns=snap.overruns,
            frames_dropped=min(int(self.writer.frames_dropped), U32),
            **self._filter_status(),
        )

    def _filter_status(self) -> dict[str, Any]:
        """The status frame's filter fields (none without the filter), as of the last
        completed filter interval (``_interval_done``)."""
        return self._estimates

    def _interval_done(self) -> None:
        """The filter's 1σ and the status frame's estimates as the interval just completed
        left them: the pose and status frames of the cycles while the next interval's stages
        run carry these, never a set that the stages have half updated. The biases are those
        of the fused samples: the start-up's removed in ``_fuse`` plus the filter's own."""
        nav = self.navigator
        self._sigma = nav.sigma()[0]
        g, a = self.gyro_bias_b, self.accel_bias_b
        bg = nav.bg[0] + nav.mg[0]
        gated = nav.counts.gated
        self._estimates = {
            "gyro_bias_rps": tuple(float(g[j] + bg[j]) for j in range(3)),
            "accel_bias_mps2": tuple(float(a[j] + nav.ba[0][j]) for j in range(3)),
            "odometer_scale": float(nav.scale[0] + nav.slip[0]),  # the drive's scale now
            "gated": tuple(int(gated[k][0]) for k in ("zupt", "nhc", "odometer", "fixes")),
        }

    def _status_text(self) -> str:
        snap = self.stats.snapshot()
        up = sum(self._usable) if self._usable else 0
        return (f"{'navigating' if self.aligned else 'aligning'}; units {up}/{len(self.names)}; "
                f"cycles {self.cycles}; jitter p99 {snap.jitter_ms_p99:.2f} ms; "
                f"overruns {snap.overruns}; frames dropped {self.writer.frames_dropped}")

    def _watchdog(self, now_ns: int) -> None:
        every = self._ping_every_ns
        if every is None:
            return
        last = self._last_ping_ns
        if last is None or now_ns - last >= every:
            self._last_ping_ns = now_ns
            self.notifier.watchdog()

    # -- start-up ----------------------------------------------------------------------------
    def start(self, stop: threading.Event | Callable[[], bool] | None = None) -> None:
        """Probe and start every unit, align, announce; then READY=1.

        ``stop`` set during the alignment ends it early: ``start`` returns with
        ``aligned`` False and without READY (the caller then calls :meth:`shutdown`).

        Raises StartupError (exit 1) when fewer than ``array.min_units`` units start, listing
        every failure by name and bus; ``hal`` errors from building the array propagate as
        StartupError too.
        """
        cfg = self.config
        self._t_start_ns = self.clock.monotonic_ns()
        self.send_event("start", None, f"shearer-ins starting, {len(cfg.units)} units configured")
        self.send_event("config", None, cfg.summary())
        self.notifier.status("probing units")
        from firmware_py.calib.apply import wrap as calibrated
        from hal.array import ImuArray

        build = self._build_array or ImuArray
        try:
            # Each unit's samples corrected by its calibration (if configured) before fusion.
            self.array = calibrated(build(cfg.unit_specs(), self.factory, self.clock,
                                          read_rate_hz=self.rate_hz), cfg.calibration.data)
            starts = list(self.array.start())
        except (OSError, ValueError, RuntimeError) as exc:
            raise StartupError(f"building the unit array failed: {exc}") from exc
        self.unit_starts = starts
        self._send_session_config()
        ok = [bool(getattr(s, "ok", False)) for s in starts]
        self.started_units = ok
        failed = []
        for k, (u, s) in enumerate(zip(cfg.units, starts)):
            if ok[k]:
                log.info("unit %s (%s %s): started", u.name, u.chip, u.bus)
            else:
                why = getattr(s, "error", None) or "did not start"
                failed.append(f"{u.name} ({u.chip} on {u.bus}): {why}")
                log.error("unit %s (%s on %s): %s", u.name, u.chip, u.bus, why)
                self.send_event("unit-fault", k, f"{u.name} ({u.bus}): {why}")
        n_ok = sum(ok)
        if n_ok < cfg.array.min_units:
            msg = (f"{n_ok} of {len(cfg.units)} units started, min_units is "
                   f"{cfg.array.min_units}; failed: " + "; ".join(failed))
            self.send_event("stop", None, f"start-up failed: {msg}")
            raise StartupError(msg)
        if failed:
            log.warning("starting degraded: %d of %d units", n_ok, len(cfg.units))
        self.fusion = Fusion(self.array.rotations, self.array.lever_arms_m, rate_hz=self.rate_hz)
        self.residuals = UnitResiduals.at_rate(self.fusion, self.rate_hz)
        if self.monitor is None:
            self.monitor = make_monitor(cfg, self.array.rotations, self.array.lever_arms_m,
                                        self.rate_hz)
            if isinstance(self.monitor, PresenceMonitor):
                self.monitor.set_up(ok)  # start-up already reported the absent ones
        self._usable = tuple(ok)
        if self.aiding is not None and self.odometer is None and cfg.odometer.source != "none":
            try:
                self.odometer = cfg.open_odometer()
            except (OSError, ValueError, RuntimeError) as exc:
                self.send_event("stop", None, f"start-up failed: {exc}")
                raise StartupError(str(exc)) from exc
            self._own_odometer = True
        if not self._align(_stop_fn(stop)):
            log.info("stopped during alignment")
            return
        self.aligned = True
        st = self.state
        text = (f"heading {cfg.alignment.heading_deg:.3f} deg, pitch "
                f"{math.degrees(self._pitch_rad):.3f} deg, roll {math.degrees(self._roll_rad):.3f}"
                f" deg ({'levelled' if cfg.alignment.static_s > 0 else 'configured'}), units "
                f"{n_ok}/{len(cfg.units)}, gyro bias "
                f"{tuple(round(math.degrees(b) * 3600, 2) for b in self.gyro_bias_b)} deg/h, "
                f"accel bias {tuple(round(c / 9.80665e-3, 3) for c in self.accel_bias_b)} mg"
                f"{self._residuals_text()}")
        self.send_event("aligned", None, text)
        self.notifier.ready(f"aligned; navigating from {math.degrees(st.lat_rad):.6f}, "
                            f"{math.degrees(st.lon_rad):.6f}")

    def _send_session_config(self) -> None:
        """The session's configuration document (``Config.session_document``: what the host
        needs to rebuild the raw array frames' samples and re-navigate them) as ``config``
        events, once, after the units started (their drivers know the scale factors)."""
        scales = getattr(self.array, "scale_factors", None)
        odometer = self.odometer is not None or (
            self.aiding is not None and self.config.odometer.source != "none")
        doc = self.config.session_document(
            scales() if scales is not None else [None] * len(self.names), self._raw_every,
            odometer)
        for ev in session_config_events(self._seq["event"], self._t_ms(self.clock.monotonic_ns()),
                                        doc):
            self._next_seq("event")
            self.writer.send(encode(ev))
            self.events_sent += 1

    def _align(self, is_stopped: Callable[[], bool]) -> bool:
        """Static levelling over ``static_s`` at the loop rate (SPEC §4: pitch/roll from the
        fused accelerometers; heading from configuration; optional gyro bias). The cycles
        read, check and fuse as the loop does; the biases are not yet removed (all zero)."""
        from firmware_py.nav.align import accel_bias_at_rest, gyro_bias_at_rest, level

        cfg = self.config
        al = cfg.alignment
        pos = cfg.position
        n = round(al.static_s * self.rate_hz)
        pitch = math.radians(al.pitch_deg)
        roll = math.radians(al.roll_deg)
        heading = math.radians(al.heading_deg)
        prev_g: tuple[float, float, float] | None = None
        prev_a: tuple[float, float, float] | None = None
        if n > 0:
            self.notifier.status(f"aligning: standing still for {al.static_s:g} s")
            sg = [0.0, 0.0, 0.0]
            sa = [0.0, 0.0, 0.0]
            used = 0
            # With aiding the filter starts from the alignment's fused samples themselves.
            keep = self.aiding is not None
            kept_g: list[Vec3] = []
            kept_a: list[Vec3] = []
            self._start_residuals()
            sched = self.schedule
            status_every = max(1, round(self.rate_hz))
            sched.start()
            for i in range(n):
                if i:
                    sched.wait()
                if is_stopped():
                    return False
                now = self.clock.monotonic_ns()
                self._watchdog(now)
                if i and i % status_every == 0:
                    # The host sees the service alive (and the units' health) while it levels.
                    self.writer.send(encode(self._status_msg(now)))
                    self.notifier.status(f"aligning: {i / self.rate_hz:.0f} of {al.static_s:g} s")
                samples = self._read()
                self._raw_cycle(samples, now)
                usable = self._check(now, samples)
                fused = self._fuse(samples, usable)
                if fused is None:
                    continue
                g_b, a_b, _ = fused
                used += 1
                if keep:
                    kept_g.append(g_b)
                    kept_a.append(a_b)
                for j in range(3):
                    sg[j] += g_b[j]
                    sa[j] += a_b[j]
            if used < max(1, n // 2):
                raise StartupError(f"alignment: only {used} of {n} cycles had a usable sample")
            mean_a = (sa[0] / used, sa[1] / used, sa[2] / used)
            pitch, roll = level(mean_a)
            mean_g = (sg[0] / used, sg[1] / used, sg[2] / used)
            if al.gyro_bias_calibration:
                q = quat_from_angles(heading, pitch, roll)
                self.gyro_bias_b = gyro_bias_at_rest(mean_g, math.radians(pos.lat_deg), q)
            self._end_alignment_stand()
            if al.accel_bias_calibration:
                self.accel_bias_b = accel_bias_at_rest(mean_a, math.radians(pos.lat_deg),
                                                       pos.h_m)
            b = self.gyro_bias_b
            prev_g = (mean_g[0] - b[0], mean_g[1] - b[1], mean_g[2] - b[2])
            c = self.accel_bias_b
            prev_a = (mean_a[0] - c[0], mean_a[1] - c[1], mean_a[2] - c[2])
            if keep:
                self._start_filter(np.asarray(kept_g) - np.asarray(b),
                                   np.asarray(kept_a) - np.asarray(c))
            sched.wait()  # the loop's first cycle is the next deadline
        self._pitch_rad, self._roll_rad = pitch, roll
        # The mean samples seed the step's previous-sample terms (coning/sculling).
        self.state = strapdown.initial_state(pos.lat_deg, pos.lon_deg, pos.h_m, al.heading_deg,
                                             math.degrees(pitch), math.degrees(roll),
                                             gyro_b_rps=prev_g, accel_b_mps2=prev_a)
        if self.navigator is not None:
            # The filter's start (its own levelling of the same samples) is the solution's.
            self.state = self.navigator.states[0]
        self._aligned_from_schedule = n > 0
        return True

    def _start_residuals(self) -> None:
        """The per-unit residuals (``nav.fusion.UnitResiduals``) fed by ``_fuse`` from now on:
        the alignment is the first stand."""
        self._stand_samples = True

    def _end_alignment_stand(self) -> None:
        """The alignment's stand gives the first residuals (whatever the bias-calibration
        keys: they are the array's own disagreement, not a calibration against a reference;
        the all-present fused samples the alignment averaged do not depend on them). Later
        stands need a stand-still decision that can be trusted, the aided filter's (odometer
        and inertial test, ``_residuals_interval``); without it the residuals stay those of
        the alignment: the inertial detector also fires in a slow turn, whose rate × a
        unit's mounting error would be learned as that unit's gyro residual."""
        res = self.residuals
        assert res is not None
        if not res.end_alignment():
            log.warning("alignment: fewer than %g s with every unit usable; per-unit residuals "
                        "not estimated (a unit dropping out shifts the fused solution by its "
                        "share)", UnitResiduals.MIN_STAND_S)
        self._stand_samples = self.aiding is not None and self.odometer is not None

    def _residuals_text(self) -> str:
        """For the ``aligned`` event: the largest per-unit residual (what a dropout of that
        unit would have shifted the rest by, times N − 1), or nothing when none is held."""
        res = self.residuals
        if res is None or not res.updates:
            return ""
        g = max(math.hypot(*e) for e in res.gyro)
        a = max(math.hypot(*e) for e in res.accel)
        return (f", unit residuals up to {math.degrees(g) * 3600:.1f} deg/h and "
                f"{a / 9.80665e-3:.2f} mg")

    def _residuals_interval(self, standing: bool) -> None:
        """One filter interval ended, standing or not (the navigator's decision): a stand that
        ends re-estimates every unit's residuals (``UnitResiduals.end_interval``)."""
        res = self.residuals
        if res is None or not self._stand_samples:
            return
        if res.end_interval(standing):
            log.info("stand: per-unit residuals re-estimated (update %d)", res.updates)

    def _start_filter(self, gyro_b: Any, accel_b: Any) -> None:
        """The aided filter from the alignment's fused samples ((K, 3) each, the start-up's
        biases already removed as ``_fuse`` will remove them in the loop, so the filter's
        bias estimates start near zero and stay those of what the loop feeds it)."""
        from firmware_py.nav import aided
        from firmware_py.sim import aided as sim_aided
        from firmware_py.sim import errors as sim_errors

        cfg = self.config
        assert self.aiding is not None
        # The noise figures of the configured error preset ([aiding] errors, the ADIS16448's
        # by default) for the units that started: they average as √units in the fused array.
        model = sim_errors.get_preset(cfg.aiding.errors)
        units = max(1, sum(self.started_units))
        params = dataclasses.replace(sim_aided.filter_params(model, units, self.rate_hz),
                                     odo_slip_sigma=cfg.aiding.slip_sd,
                                     odo_slip_tau_s=cfg.aiding.slip_tau_s)
        pos = cfg.position
        start = aided.align_start(
            gyro_b, accel_b, self.rate_hz, 0.0, pos.lat_deg, pos.lon_deg, pos.h_m,
            cfg.alignment.heading_deg, cfg.aiding.heading_sd_deg, params,
            sim_aided.turn_on_accel_sd(model, units), cfg.aiding.scale_sd)
        odo = None
        if self.odometer is not None:
            odo = np.array([self._read_odometer()])
        try:
            nav = aided.Navigator([start.state], start.cov[None], params, self.aiding,
                                  self.rate_hz, start.gyro_bias[None], start.accel_bias[None],
                                  odometer_m=odo)
        except NavError as exc:
            raise StartupError(f"aiding: {exc}") from exc
        self.navigator = nav
        self._runner = aided.StageRunner(nav, self._filter_done, self._interval_history)
        self._hist = [nav.states[0]]
        self._filter_biases()
        self._interval_done()

    # -- the stages of a cycle -----------------------------------------------------------------
    def _read(self) -> list[ImuSample | None]:
        """Read: one sample per unit (None: none from that unit this cycle)."""
        return self.array.read()

    def _check(self, now_ns: int, samples: Sequence[ImuSample | None]) -> tuple[bool, ...]:
        """Check: the monitor's decision which samples fusion may use; its events are sent."""
        res: MonitorResult = self.monitor.update((now_ns - self._t_start_ns) * 1e-9, samples,
                                                 self.array.health)
        for kind, unit, text in res.events:
            self.send_event(kind, unit if unit is not None and unit >= 0 else None, text)
        self._usable = res.usable
        return res.usable

    def _fuse(self, samples: Sequence[ImuSample | None], usable: Sequence[bool]
              ) -> tuple[Vec3, Vec3, int] | None:
        """Fuse the usable samples: (body rate rad/s, specific force m/s², mask of the units
        used), the calibrated biases removed; None when no unit is usable. Each unit's held
        residual is removed first (the samples feed the current stand's sums while stands are
        counted); the common-mode estimate is held while any unit is out."""
        gyro: list[Vec3 | None] = []
        accel: list[Vec3 | None] = []
        mask = 0
        for k, (s, u) in enumerate(zip(samples, usable)):
            if u and s is not None:
                gyro.append(s.gyro_rps)
                accel.append(s.accel_mps2)
                mask |= 1 << k
            else:
                gyro.append(None)
                accel.append(None)
        if not mask:
            return None
        res = self.residuals
        assert res is not None
        try:
            g_b, a_b = res.fuse(gyro, accel, stand=self._stand_samples)
        except NavError as exc:
            raise LoopError(f"fusion failed: {exc}") from exc
        bx, by, bz = self.gyro_bias_b
        cx, cy, cz = self.accel_bias_b
        return ((g_b[0] - bx, g_b[1] - by, g_b[2] - bz),
                (a_b[0] - cx, a_b[1] - cy, a_b[2] - cz), mask)

    def _navigate(self, fused: tuple[Vec3, Vec3, int] | None, now_ns: int, deadline_ns: int
                  ) -> bool:
        """Navigate: one strapdown step over the time since the last step, then ZUPT if the
        machine has stood still long enough (returns whether it was applied). With no unit
        usable the solution is held; after ``ALL_LOST_GRACE_S`` the loop gives up."""
        if fused is None:
            if self._lost_since_ns is None:
                self._lost_since_ns = now_ns
                log.error("every unit lost; holding the solution")
            elif now_ns - self._lost_since_ns > ALL_LOST_GRACE_S * 1e9:
                raise LoopError(f"every unit lost for more than {ALL_LOST_GRACE_S:g} s")
            return False
        self._lost_since_ns = None
        g_b, a_b, _ = fused
        dt = (deadline_ns - self._last_step_deadline) * 1e-9
        self._last_step_deadline = deadline_ns
        if self.navigator is not None:
            return self._navigate_aided(g_b, a_b, dt, now_ns)
        self.state = strapdown.step(self.state, g_b, a_b, dt)
        zc = self.config.zupt
        if not zc.enabled:
            return False
        gx, gy, gz = g_b
        ax, ay, az = a_b
        if (gx * gx + gy * gy + gz * gz < math.radians(zc.gyro_dps) ** 2 and
                abs(math.sqrt(ax * ax + ay * ay + az * az) - self._g_local)
                < zc.accel_mg * 1e-3 * G0_MPS2):
            self._still += 1
            if self._still >= max(1, round(zc.window_s * self.rate_hz)):
                self.state = strapdown.zupt(self.state)
                self.zupts += 1
                return True
        else:
            self._still = 0
        return False

    def _navigate_aided(self, g_b: Vec3, a_b: Vec3, dt: float, now_ns: int) -> bool:
        """Navigate with the filter (module doc): one ``strapdown.step`` with the filter's
        biases, and the sample to the filter's schedule (``nav.aided.StageRunner``). A cycle
        late by k deadlines (overrun, or no unit usable before) enters its sample k + 1 times,
        so the filter's sample clock stays the loop's. Returns whether a ZUPT acted."""
        from firmware_py.nav.aided import ACT_ZUPT

        odo = None
        if self.odometer is not None:
            odo = self._read_odometer()
        self._acted = 0
        self._epoch = False
        self._cycle_ns = now_ns
        for _ in range(max(1, round(dt * self.rate_hz))):
            self._step(g_b, a_b)
            try:
                self._runner.push(g_b, a_b, odo)
            except NavError as exc:
                raise LoopError(f"aided filter failed: {exc}") from exc
        return bool(self._acted & ACT_ZUPT)

    def _step(self, g_b: Vec3, a_b: Vec3) -> None:
        bg, ba = self._bias_g, self._bias_a
        self.state = strapdown.step(
            self.state, (g_b[0] - bg[0], g_b[1] - bg[1], g_b[2] - bg[2]),
            (a_b[0] - ba[0], a_b[1] - ba[1], a_b[2] - ba[2]), 1.0 / self.rate_hz)
        self._hist.append(self.state)

    def _interval_history(self) -> strapdown.NavHistory:
        """The loop's own steps over the interval just filled: its integration."""
        hist = strapdown.history_of([self._hist])
        self._hist = [self.state]
        return hist

    def _filter_done(self, res: Any) -> None:
        """An interval's filter work done (``nav.aided.EpochResult``): the corrected state at
        the interval's end is the solution, advanced over the samples since then with the new
        biases (the integration the next interval's ``epoch`` starts with)."""
        from firmware_py.nav.aided import ACT_FIX, ACT_ZUPT

        nav = self.navigator
        self.state = nav.states[0]
        self._hist = [self.state]
        # The decision comes a few cycles after the interval's end, so those cycles' samples
        # join its stand (or not): 40 ms at a stand's edge, against a 1 s stand minimum.
        self._residuals_interval(bool(res.standing[0]))
        self._filter_biases()
        r = self._runner
        for k in range(r.n):
            self._step(tuple(r.gyro[0, k].tolist()), tuple(r.accel[0, k].tolist()))
        self._interval_done()
        acted = int(res.acted[0])
        self._acted |= acted
        self._epoch = True
        if acted & ACT_ZUPT:
            self.zupts += 1
        if acted & ACT_FIX:
            self._send_fix_event(self._cycle_ns)
        if nav.odometer_changed[0]:
            self._send_odometer_event(self._cycle_ns)

    def _filter_biases(self) -> None:
        """The biases the steps of the next interval remove: the filter's, its in-run part
        decayed as ``Navigator.epoch`` decays it before integrating the same samples."""
        nav = self.navigator
        k = math.exp(-nav.epoch_s / nav.params.gyro_bias_tau_s)
        bg = nav.bg[0] + k * nav.mg[0]
        self._bias_g = (float(bg[0]), float(bg[1]), float(bg[2]))
        ba = nav.ba[0]
        self._bias_a = (float(ba[0]), float(ba[1]), float(ba[2]))

    def _send_fix_event(self, now_ns: int) -> None:
        nav = self.navigator
        end = self.aiding.face_ends[int(nav.fix_end[0])]
        ev = face_end_fix_event(self._next_seq("event"), self._t_ms(now_ns), end.name,
                                nav.fix_innovation_m[0].tolist(), float(nav.chainage_m[0]))
        log.info("event face-end-fix: %s", ev.text)
        self.writer.send(encode(ev))
        self.events_sent += 1

    def _send_odometer_event(self, now_ns: int) -> None:
        """The filter excluded the odometer from aiding (``odometer-fault``, with why) or
        readmitted it after its probation (``odometer-recovered``)."""
        from firmware_py.nav.aided import ODOMETER_REASONS

        nav = self.navigator
        cfg = nav.config
        nis = float(nav.odometer_nis[0])
        if nav.odometer_ok[0]:
            ev = odometer_event(self._next_seq("event"), self._t_ms(now_ns), False, "probation",
                                f"{cfg.odometer_probation_s:g} s of consistent speed; "
                                f"NIS {nis:.1f}")
        else:
            ev = odometer_event(self._next_seq("event"), self._t_ms(now_ns), True,
                                ODOMETER_REASONS[int(nav.odometer_reason[0])],
                                f"speed NIS {nis:.1f}; chainage from the filter's speed")
        log.info("event %s: %s", ev.kind, ev.text)
        self.writer.send(encode(ev))
        self.events_sent += 1

    def _pose_frame(self, now_ns: int, mask: int, zupt: bool) -> bytes:
        """The cycle's pose frame (docs/PROTOCOL.md §4.1 for the flags): version 2 with the
        filter's σ and aiding bits when the filter runs, version 1 otherwise."""
        degraded = mask != (1 << len(self.names)) - 1
        flags = make_flags(aligned=True, degraded=degraded, overrun=self._overrun_pending,
                           zupt=zupt, units_healthy=mask)
        self._overrun_pending = False
        st = self.state
        if self.navigator is not None:
            acted, epoch = self._acted, self._epoch
            self._acted, self._epoch = 0, False  # a cycle with no unit usable runs no interval
            return encode(PoseV2.from_filter(self._next_seq("pose"), self._t_ms(now_ns), st.q,
                                             st.v_enu, st.d_enu, flags, self._sigma, acted,
                                             epoch))
        return encode(Pose(self._next_seq("pose"), self._t_ms(now_ns), st.q, st.v_enu,
                           st.d_enu, flags))

    def _publish(self, frame: bytes, samples: Sequence[ImuSample | None], now_ns: int) -> None:
        """Publish: the pose frame to the writer; raw samples at their rate; once a second a
        status frame and ``STATUS=`` text; the watchdog ping."""
        self.writer.send(frame)
        self.cycles += 1
        self._raw_cycle(samples, now_ns)
        if self.cycles % max(1, round(self.rate_hz)) == 0:
            self._once_a_second(now_ns)
        self._watchdog(now_ns)

    def health_codes(self) -> tuple[int, ...]:
        """Per-unit HEALTH_* code from the array's health and the monitor's decision."""
        if self.array is None:
            return tuple(HEALTH_ABSENT for _ in self.names)
        health = self.array.health
        usable = self._usable
        codes = []
        for k in range(len(self.names)):
            hname = getattr(health[k], "name", str(health[k]))
            if hname == "ABSENT":
                codes.append(HEALTH_ABSENT)
            elif k >= len(usable) or not usable[k]:
                codes.append(HEALTH_FAULT)
            elif hname != "OK":
                codes.append(HEALTH_DEGRADED)
            else:
                codes.append(HEALTH_OK)
        return tuple(codes)

    # -- the loop ----------------------------------------------------------------------------
    def run(self, stop: threading.Event | Callable[[], bool] | None = None,
            max_cycles: int | None = None) -> dict[str, Any]:
        """Run cycles until ``stop`` is set (or ``max_cycles``); then final status, ``stop``
        event, flush and close the writer. Returns :meth:`summary`.

        Raises LoopError when every unit stays lost for ``ALL_LOST_GRACE_S``.
        """
        if not self.aligned:
            raise RuntimeError("Service.run() before a completed start()")
        is_stopped = _stop_fn(stop)
        cfg = self.config
        clock = self.clock
        sched = self.schedule
        stats = self.stats
        perf = self.cost_timer
        period_ns = sched.period_ns
        self._g_local = earth.gravity(math.radians(cfg.position.lat_deg), cfg.position.h_m)
        gc_budget = GcBudget(cfg.realtime.gc)
        if not self._aligned_from_schedule or \
                clock.monotonic_ns() - sched.deadline_ns > period_ns // 2:
            # No alignment on the schedule, or time passed between start() and run() (the
            # caller's gc.freeze, SCHED_FIFO set-up): the loop's deadlines start now rather
            # than counting that gap as an overrun.
            sched.start()
        self._last_step_deadline = sched.deadline_ns - period_ns
        skipped = 0
        cycles_here = 0
        gc_budget.enter_loop()
        try:
            while not is_stopped() and (max_cycles is None or max_cycles > 0):
                now = clock.monotonic_ns()
                deadline = sched.deadline_ns
                c0 = perf()
                samples = self._read()
                c1 = perf()
                usable = self._check(now, samples)
                c2 = perf()
                fused = self._fuse(samples, usable)
                c3 = perf()
                zupt = self._navigate(fused, now, deadline)
                c4 = perf()
                frame = self._pose_frame(now, 0 if fused is None else fused[2], zupt)
                c5 = perf()
                self._publish(frame, samples, now)
                c6 = perf()
                stats.record_marks(now, deadline, c0, c1, c2, c3, c4, c5, c6, skipped)
                cycles_here += 1
                gc_budget.between_cycles()
                if is_stopped() or (max_cycles is not None and cycles_here >= max_cycles):
                    break
                skipped = sched.wait()
                if skipped:
                    self._overrun_pending = True
                    if stats.overruns < 10 or stats.overruns % 100 == 0:
                        log.warning("overrun: %d deadline(s) skipped (%d overruns so far)",
                                    skipped, stats.overruns + 1)
        except BaseException as exc:
            gc_budget.exit_loop()
            self.shutdown(f"failed: {exc}")
            raise
        gc_budget.exit_loop()
        self.shutdown("stopped")
        return self.summary()

    def _read_odometer(self) -> float:
        """Read the odometer (the filter's reading of the cycle); the raw array frame of the
        cycle carries the same reading's count."""
        r = self.odometer.read()
        self._odo_reading = r
        return float(r.distance_m)

    def _raw_cycle(self, samples: Sequence[ImuSample | None], now_ns: int) -> None:
        """Every read cycle (alignment and loop): a raw array frame each ``_raw_every``-th,
        the first one in the first cycle."""
        every = self._raw_every
        if every:
            if self._raw_cycles % every == 0:
                self._send_raw(samples, now_ns)
            self._raw_cycles += 1

    def _send_raw(self, samples: Sequence[ImuSample | None], now_ns: int) -> None:
        """The cycle's raw array frame: each unit's register counts as its driver read them
        (before any calibration) and the odometer's count of this cycle's reading (read now
        if the filter did not read it in this cycle)."""
        counts: list[int] = []
        present = 0
        for k, s in enumerate(samples):
            c = None if s is None else s.counts
            if c is None:
                counts += (0, 0, 0, 0, 0, 0)
            else:
                counts += c
                present |= 1 << k
        odo = 0
        if self.odometer is not None:
            r = self._odo_reading
            if r is None or r.t_ns < now_ns:
                self._read_odometer()
                r = self._odo_reading
            odo = int(r.count)
        self.writer.send(encode(RawArray(self._next_seq("raw_array"), self._t_ms(now_ns),
                                         present, odo, tuple(counts))))

    def _once_a_second(self, now_ns: int) -> None:
        self.writer.send(encode(self._status_msg(now_ns)))
        self.notifier.status(self._status_text())

    def shutdown(self, reason: str) -> None:
        """Final status, ``stop`` event, STOPPING=1, flush and close the writer (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.notifier.stopping()
        now = self.clock.monotonic_ns()
        try:
            self.writer.send(encode(self._status_msg(now)))
            self.send_event("stop", None, f"{reason} after {self.cycles} cycles")
        finally:
            self._close_odometer()
            if not self.writer.flush(self.flush_timeout_s):
                # The link is gone (or stalled): say so, and still stop cleanly.
                log.warning("UART: the final frames could not be drained: %s",
                            getattr(self.writer, "last_error", None) or "timed out")
            self.writer.close(self.flush_timeout_s)

    def close(self) -> None:
        """Close the writer without the final frames (start-up failure paths)."""
        if not self._closed:
            self._closed = True
            self._close_odometer()
            self.writer.flush(1.0)
            self.writer.close()

    def _close_odometer(self) -> None:
        """Close the odometer this service opened (an injected one is its owner's)."""
        if self._own_odometer and self.odometer is not None:
            self._own_odometer = False
            self.odometer.close()

    def summary(self) -> dict[str, Any]:
        d: dict[str, Any] = {"cycles": self.cycles, "zupts": self.zupts,
                             "timing": self.stats.summary()}
        for k in ("frames_sent", "bytes_sent", "frames_dropped"):
            d[k] = getattr(self.writer, k, None)
        nav = self.navigator
        if nav is not None:
            d["aiding"] = {"applied": {k: int(v[0]) for k, v in nav.counts.applied.items()},
                           "gated": {k: int(v[0]) for k, v in nav.counts.gated.items()},
                           "odometer_exclusions": int(nav.odometer_exclusions[0]),
                           "odometer_admitted": bool(nav.odometer_ok[0])}
        return d


def serve(service: Service, stop: threading.Event | Callable[[], bool] | None = None
          ) -> dict[str, Any] | None:
    """Start-up, then the loop, as on the Pi: ``start()``; freeze the start-up heap, SCHED_FIFO
    and mlockall as ``[realtime]`` says; ``run()``. The bench calls this too.

    Returns :meth:`Service.summary`, or None when ``stop`` came during the alignment (the stop
    frames are sent). Raises StartupError from ``start()`` (the caller closes the service) and
    ServiceError from the loop (the stop frames are already sent).
    """
    from firmware_py.service import realtime

    service.start(stop)
    if not service.aligned:
        service.shutdown("stopped during alignment")
        return None
    rt = service.config.realtime
    frozen = realtime.freeze_after_startup() if rt.gc == "manual" else 0
    if frozen:
        log.info("gc: %d start-up objects frozen; manual young collections in the loop", frozen)
    realtime.set_fifo(rt.sched_fifo_priority)
    if rt.mlockall:
        realtime.lock_memory()
    return service.run(stop)
