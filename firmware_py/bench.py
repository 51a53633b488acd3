"""``shearer-ins bench``: the hardware-in-the-loop bench (docs/BENCH.md).

The simulator produces the four units' outputs for a scenario (inverse strapdown plus an error
preset); register-level fakes of the chips serve them on their emulated buses; the service code
runs unchanged (same configuration loader, same ``Service`` start-up and loop, same
``UartWriter``) on virtual time or real time; its frames cross a real pseudo-terminal to a
``telemetry-log`` subprocess. The accuracy table is computed from what ``telemetry-log``
recorded, so it covers the registers, the fusion, the strapdown and the wire.

Exit codes: 0 done, 1 runtime failure (the service or the logger failed), 2 usage error.
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import logging
import math
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tty
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

HELP = "hardware-in-the-loop bench: the service against emulated sensors, frames over a pty"

DEFAULT_SCENARIO = "undulation"
DEFAULT_ERRORS = "paper"
RATE_HZ = 100.0
# Standstill before the alignment window: covers the units' start-up (resets, self-test).
STARTUP_MARGIN_S = 1.0
LOGGER_START_TIMEOUT_S = 20.0
DRAIN_TIMEOUT_S = 30.0

# Bus placement of four units per chip (docs/HARDWARE.md): ADIS16448s on SPI0 with four chip
# selects; MPU-6050s two per I2C bus (addresses 0x68/0x69) on i2c-1 and i2c-3.
_PLACEMENT: dict[str, list[dict[str, Any]]] = {
    "adis16448": [{"bus": f"spi0.{k}"} for k in range(4)],
    "mpu6050": [
        {"bus": "i2c-1", "address": 0x68},
        {"bus": "i2c-1", "address": 0x69},
        {"bus": "i2c-3", "address": 0x68},
        {"bus": "i2c-3", "address": 0x69},
    ],
}
CHIPS = tuple(_PLACEMENT)


class BenchError(RuntimeError):
    """The bench could not run (logger failed to start, frames did not arrive, …)."""


class BenchUsageError(ValueError):
    """An option the run cannot honour (exit 2), found once the run's length is known."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from firmware_py.integrity.faults import GRAMMAR, KINDS
    from firmware_py.sim import errors as sim_errors
    from firmware_py.sim import scenarios

    parser.add_argument("--scenario", default=DEFAULT_SCENARIO,
                        help=f"motion scenario: {', '.join(scenarios.list_scenarios())} (default "
                             f"{DEFAULT_SCENARIO}; `shearer-ins simulate --list` says what each is)")
    parser.add_argument("--errors", default=DEFAULT_ERRORS, metavar="PRESET",
                        help=f"sensor error preset: {', '.join(sim_errors.list_presets())} "
                             f"(default {DEFAULT_ERRORS})")
    parser.add_argument("--chip", choices=CHIPS, default="adis16448",
                        help="emulated chip for all four units (default adis16448)")
    parser.add_argument("--realtime", action="store_true",
                        help="run on the real clock at 100 Hz (default: virtual time, flat out)")
    parser.add_argument("--seed", type=int, default=0, help="error-model seed (default 0)")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="stop after S seconds of the scenario's motion (default: all of it)")
    parser.add_argument("--misalign", action="append", default=[], metavar="K:DEG[:AXIS]",
                        help="emulate unit K (1..4) turned DEG degrees about body AXIS (x, y or "
                             "z, default z) while the service keeps the nominal mounting "
                             "(repeatable)")
    parser.add_argument("--align-s", type=float, default=2.0, metavar="S",
                        help="static levelling time before the motion (default 2; 0 = start "
                             "from the reference attitude, as `simulate` does)")
    parser.add_argument("--calibrate", action="store_true",
                        help="also remove the fused gyro bias and the vertical accelerometer "
                             "bias measured during the levelling (needs --align-s > 0)")
    from protocol import DEFAULT_BAUD

    parser.add_argument("--baud", type=int, default=DEFAULT_BAUD,
                        help="link rate the pseudo-terminal is paced to in --realtime "
                             f"(default {DEFAULT_BAUD}, as the service and telemetry-log)")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="inject a unit fault, e.g. 3:stuck@8, 2:dead@5-9, "
                             "4:bias-step=0.5dps@6 (repeatable; times in s from service start, "
                             "before the run's end)")
    parser.add_argument("--aiding", default="none", metavar="LIST",
                        help="run the service's aided filter: zupt,nhc,odometer,fixes (any of "
                             "them) or none (default); the haulage encoder is emulated on "
                             "gpiozero's mock pins from the simulator's odometer model")
    parser.add_argument("--out", metavar="DIR",
                        help="keep telemetry-log's session files here (default: a temporary "
                             "folder, removed afterwards)")
    parser.add_argument("--raw-rate", type=float, default=0.0, metavar="HZ",
                        help="also send raw array frames at HZ (the loop rate divided by an "
                             "integer: 100, 50, 25, …), for `telemetry-log export` and "
                             "`shearer-ins navigate` after the run (default 0: none)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.epilog = (f"fault specs: {GRAMMAR}\nfault kinds: {', '.join(KINDS)}\n\n"
                     "exit codes: 0 done, 1 the service or the logger failed, 2 usage error")


# --- inputs ---------------------------------------------------------------------------------


@dataclass
class BenchInputs:
    """The reference and the four units' sensor outputs (unit axes, before quantisation)."""

    truth: Any
    rotations: np.ndarray
    lever_arms_m: np.ndarray
    unit_data: list[np.ndarray]  # per unit (K, 6): gyro rad/s, accel m/s²
    end_s: float
    gyro_noise_rps: float  # the preset's white noise per 100 Hz sample, 1σ
    accel_noise_mps2: float

    @property
    def noisy(self) -> bool:
        return self.gyro_noise_rps > 0 and self.accel_noise_mps2 > 0


def make_inputs(scenario: str, errors: str, seed: int, *, align_s: float,
                duration_s: float | None = None,
                misalign: Sequence[tuple[int, float, str]] = ()) -> BenchInputs:
    """``misalign``: (0-based unit, degrees, body axis) turns of the emulated units; the
    configuration (``rotations``) stays nominal."""
    from firmware_py.nav import fusion
    from firmware_py.sim import errors as sim_errors
    from firmware_py.sim import evaluate, inverse, scenarios

    lead_s = STARTUP_MARGIN_S + align_s
    truth = scenarios.build(scenario, rate_hz=RATE_HZ, static_lead_s=lead_s)
    rots, arms = fusion.paper_layout()
    rot = np.asarray(rots, dtype=float)
    arm = np.asarray(arms, dtype=float)
    true_rot = rot
    for k, deg, axis in misalign:
        true_rot, _ = evaluate.misaligned((true_rot, arm), k, deg, axis)
    ideal_g, ideal_a = inverse.unit_outputs(truth, true_rot, arm)
    # Same generator and call as `simulate` (seed → identical noise); the fakes quantise.
    g, a = sim_errors.apply(ideal_g, ideal_a, errors, np.random.default_rng(seed), RATE_HZ,
                            quantise=False)
    data = [np.ascontiguousarray(np.concatenate([g[k], a[k]], axis=1)) for k in range(len(rot))]
    end_s = float(truth.t_s[-1])
    if duration_s is not None:
        end_s = min(end_s, lead_s + duration_s)
    model = sim_errors.get_preset(errors)
    root_hz = math.sqrt(RATE_HZ)
    return BenchInputs(truth, rot, arm, data, end_s, model.gyro.noise_density * root_hz,
                       model.accel.noise_density * root_hz)


# The emulated haulage encoder's pins (free in every layout of HARDWARE.md).
ENCODER_PINS = (17, 27)


def config_text(inputs: BenchInputs, chip: str, *, align_s: float, port: str, realtime: bool,
                baud: int, calibrate: bool = False, aiding: Sequence[str] = (),
                errors: str = DEFAULT_ERRORS, raw_rate_hz: float = 0.0) -> str:
    """The bench's configuration, written as a user would write it (same loader as `run`).

    The integrity monitor's noise figures are the error preset's (the emulated sensors carry
    the preset's noise, not the chip's datasheet noise); with a noiseless preset the monitor is
    off, since ideal outputs repeat bit for bit at rest and would read as stuck units.
    ``aiding``: the filter's kinds; the encoder is then configured as the simulator's default
    odometer model (``sim.odometer``), the face ends as the scenario's, the filter's noise
    figures as the ``errors`` preset's. ``raw_rate_hz``: raw array frames at that rate (0: none).
    """
    truth = inputs.truth
    heading, pitch, roll = (math.degrees(x) for x in truth.angles_rad[0])
    if inputs.noisy:
        integrity = ["[integrity]", "enabled = true",
                     f"gyro_noise_dps = {math.degrees(inputs.gyro_noise_rps)!r}",
                     f"accel_noise_mg = {inputs.accel_noise_mps2 / 9.80665e-3!r}"]
    else:
        integrity = ["[integrity]", "enabled = false"]
    lines = [
        "[loop]", f"rate_hz = {RATE_HZ:g}",
        "[position]",
        f"lat_deg = {math.degrees(truth.lat_rad[0])!r}",
        f"lon_deg = {math.degrees(truth.lon_rad[0])!r}",
        f"h_m = {float(truth.h_m[0])!r}",
        "[alignment]", f"static_s = {align_s!r}",
        f"heading_deg = {heading % 360.0!r}", f"pitch_deg = {pitch!r}", f"roll_deg = {roll!r}",
        f"gyro_bias_calibration = {'true' if calibrate else 'false'}",
        f"accel_bias_calibration = {'true' if calibrate else 'false'}",
        "[uart]", f"port = {json.dumps(port)}", f"baud = {baud}",
        f"policy = {json.dumps('drop' if realtime else 'block')}",
        "[array]", "min_units = 3",
        "[logging]", f"raw_rate_hz = {raw_rate_hz!r}",
        *integrity,
        # As the example configuration on the Pi; on virtual time the loop runs flat out and
        # must not starve the writer thread and the logger.
        "[realtime]", f"sched_fifo_priority = {20 if realtime else 0}",
    ]
    for k, (r, arm) in enumerate(zip(inputs.rotations, inputs.lever_arms_m, strict=True)):
        lines += ["[[units]]", f'name = "u{k + 1}"', f'chip = "{chip}"']
        for key, value in _PLACEMENT[chip][k].items():
            lines.append(f"{key} = {json.dumps(value)}")
        rows = ", ".join("[" + ", ".join(f"{x:g}" for x in row) + "]" for row in r)
        lines += [f"rotation = [{rows}]",
                  "lever_arm_m = [" + ", ".join(f"{x!r}" for x in arm.tolist()) + "]"]
    if aiding:
        from firmware_py.sim import odometer as sim_odometer

        model = sim_odometer.get("default")
        lines += ["[odometer]", 'source = "encoder"', f"pin_a = {ENCODER_PINS[0]}",
                  f"pin_b = {ENCODER_PINS[1]}", f"m_per_count = {model.m_per_count!r}",
                  "lever_arm_m = [" + ", ".join(f"{x!r}" for x in model.lever_arm_m) + "]",
                  "[aiding]", "kinds = " + json.dumps(list(aiding)),
                  f"errors = {json.dumps(errors)}",
                  "web_enu_m = [" + ", ".join(f"{float(x)!r}" for x in truth.web_enu_m) + "]"]
        for e in truth.face_ends if "fixes" in aiding else ():
            lines += ["[[aiding.face_ends]]", f"name = {json.dumps(e.name)}",
                      f"chainage_m = {float(e.chainage_m)!r}",
                      "enu_m = [" + ", ".join(f"{float(x)!r}" for x in e.enu_m) + "]"]
    return "\n".join(lines) + "\n"


# --- the logger on the far side of the pseudo-terminal ---------------------------------------


class LoggerProcess:
    """``telemetry-log`` recording from the slave side of a fresh pseudo-terminal."""

    def __init__(self, out_dir: Path, baud: int) -> None:
        self.master_fd, self._slave_fd = os.openpty()
        tty.setraw(self._slave_fd)
        self.port = os.ttyname(self._slave_fd)
        self.out_dir = out_dir
        from host.session import list_parts

        self._parts_before = {p.path for p in list_parts(out_dir)}  # not its own
        root = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ)
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "host.telemetry_log", "--port", self.port,
             "--baud", str(baud), "--out", str(out_dir), "--quiet"],
            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True,
        )
        self.stdout = ""
        self.stderr = ""

    def _recording(self) -> bool:
        """This logger holds open the capture.bin of a part that was not there before it
        started. A part existing is not enough (a folder holding a session has some, and the
        logger refuses it), nor a new part alone (another logger's, appending to the folder)."""
        from host.session import list_parts

        targets = {str((p.path / "capture.bin").resolve()) for p in list_parts(self.out_dir)
                   if p.path not in self._parts_before}
        if not targets:
            return False
        fd_dir = f"/proc/{self.proc.pid}/fd"
        try:
            fds = os.listdir(fd_dir)
        except OSError:
            return False
        for fd in fds:
            try:
                if os.readlink(f"{fd_dir}/{fd}") in targets:
                    return True
            except OSError:
                continue
        return False

    def wait_ready(self) -> None:
        # The logger opens its session files only after opening the port, and pyserial
        # flushes the input on open: frames written before that would be lost.
        deadline = time.monotonic() + LOGGER_START_TIMEOUT_S
        while not self._recording():
            if self.proc.poll() is not None:
                self.stop()
                raise BenchError(f"telemetry-log exited at start-up: {self._last_line()}")
            if time.monotonic() > deadline:
                self.stop()
                raise BenchError("telemetry-log did not open the pseudo-terminal in "
                                 f"{LOGGER_START_TIMEOUT_S:.0f} s")
            time.sleep(0.01)

    def wait_drained(self, nbytes: int) -> bool:
        """Until the capture holds ``nbytes`` (everything written) or the timeout."""
        from host.session import capture_bytes

        deadline = time.monotonic() + DRAIN_TIMEOUT_S
        last, still_since = -1, time.monotonic()
        while time.monotonic() < deadline:
            size = capture_bytes(self.out_dir) or 0  # over all the session's parts
            if size >= nbytes:
                return True
            if size != last:
                last, still_since = size, time.monotonic()
            elif time.monotonic() - still_since > 3.0:
                return False  # nothing more is coming
            if self.proc.poll() is not None:
                return False
            time.sleep(0.02)
        return False

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.stdout, self.stderr = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.stdout, self.stderr = self.proc.communicate()
        for fd in (self.master_fd, self._slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass
        return self.proc.returncode

    def _last_line(self) -> str:
        _out, err = self.proc.communicate()
        lines = [ln for ln in (err or "").splitlines() if ln.strip()]
        return lines[-1] if lines else f"exit code {self.proc.returncode}"


# --- one bench run ----------------------------------------------------------------------------


@dataclass
class BenchRun:
    cycles: int = 0
    wall_s: float = 0.0
    frames_sent: int = 0
    frames_received: int = 0
    frames_dropped: int = 0
    bytes_sent: int = 0
    crc_errors: int = 0
    decoder: dict[str, Any] = field(default_factory=dict)
    timing: dict[str, Any] = field(default_factory=dict)
    differential: dict[str, Any] = field(default_factory=dict)
    series: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[tuple[float, str, int, str]] = field(default_factory=list)
    pose_frames: int = 0
    rss_mb: float = 0.0
    aided: dict[str, Any] | None = None  # with aiding: the final errors against the final σ


def _split_cpus(logger_pid: int) -> set[int] | None:
    """On virtual time the loop runs flat out: keep it (and the writer thread, created after
    this) on one CPU and ``telemetry-log`` on the others, so the logger's decoding never
    preempts the loop and neither migrates. Returns the CPUs to restore afterwards, or None
    when there is nothing to split (one CPU, or no affinity call on this platform)."""
    get = getattr(os, "sched_getaffinity", None)
    put = getattr(os, "sched_setaffinity", None)
    if get is None or put is None:
        return None
    cpus = get(0)
    if len(cpus) < 2:
        return None
    first, *rest = sorted(cpus)
    try:
        put(logger_pid, set(rest))
        put(0, {first})
    except OSError as exc:  # the logger already gone, or a restricted container
        log.debug("CPU affinity not set: %s", exc)
        return None
    return cpus


def run_once(inputs: BenchInputs, chip: str, *, out_dir: Path, realtime: bool, align_s: float,
             baud: int, calibrate: bool = False, faults: Sequence[Any] = (),
             progress: Callable[[float], None] | None = None, aiding: Sequence[str] = (),
             errors: str = DEFAULT_ERRORS, seed: int = 0, raw_rate_hz: float = 0.0,
             odometer_faults: Sequence[Any] = ()) -> BenchRun:
    """Service + fakes + pty + telemetry-log for one scenario run. Raises BenchError.

    With ``aiding`` the haulage encoder is emulated: ``hal.fakes.encoder.FakeEncoder`` drives
    gpiozero ``MockFactory`` pins, edge by edge, from the simulator's odometer model as virtual
    time passes, and the service reads them through the configured ``hal.odometer`` encoder;
    ``odometer_faults`` (parsed ``--fault odometer:...``) act on that encoder."""
    from firmware_py.service.app import Service, serve
    from firmware_py.service.config import load_config_text
    from firmware_py.service.errors import ServiceError, StartupError
    from firmware_py.service.uart import UartWriter
    from firmware_py.sim import evaluate
    from firmware_py.sim.source import unit_source
    from hal.array import ImuArray
    from hal.clock import SystemClock, VirtualClock
    from hal.fakes import fakes_for
    from host.session import load_pose

    out_dir.mkdir(parents=True, exist_ok=True)
    logger = LoggerProcess(out_dir, baud)
    restore_cpus = None if realtime else _split_cpus(logger.proc.pid)
    try:
        logger.wait_ready()
        config = load_config_text(
            config_text(inputs, chip, align_s=align_s, port=logger.port, realtime=realtime,
                        baud=baud, calibrate=calibrate, aiding=aiding, errors=errors,
                        raw_rate_hz=raw_rate_hz),
            "bench.toml")
        clock: Any = SystemClock() if realtime else VirtualClock()
        # The reference's t = 0 is now; the service's own clock starts with start() below. On
        # virtual time that is the same instant; in real time the set-up between takes wall
        # time (the odometer's reads over the whole pass: ≈ 0.2 s), so the pose times are put
        # on the reference's clock by the service's start instant (``t_start_ns``).
        t0_ns = clock.monotonic_ns()
        names = [u.name for u in config.units]
        sources = dict(zip(names, (
            unit_source(d[:, :3], d[:, 3:], RATE_HZ, t0_ns) for d in inputs.unit_data),
            strict=True))
        factory, devices = fakes_for(config.unit_specs(), lambda spec: sources[spec.name], clock)
        writer = UartWriter(logger.master_fd, queue_frames=config.uart.queue_frames,
                            policy=config.uart.policy, pace_baud=baud if realtime else None)
        build = None
        if not inputs.noisy:
            # Ideal outputs repeat bit for bit at rest: the drivers' stuck-output check is off.
            build = functools.partial(ImuArray, driver_kw={"stuck_reads": None})
        odometer = encoder = None
        if config.odometer.source != "none":
            from gpiozero.pins.mock import MockFactory

            from firmware_py.sim import odometer as sim_odometer
            from hal.fakes.encoder import FakeEncoder

            model = sim_odometer.get("default")
            reads = sim_odometer.measure(inputs.truth, model, np.random.default_rng(seed + 1))
            pins = MockFactory()
            odometer = config.open_odometer(pin_factory=pins, clock=clock)
            encoder = FakeEncoder(pins, *ENCODER_PINS, inputs.truth.t_s, reads,
                                  model.m_per_count,
                                  faults=[f.encoder_fault() for f in odometer_faults])
        service = Service(config, factory=factory, clock=clock, writer=writer,
                          build_array=build, odometer=odometer)
        t0_s = t0_ns / 1e9
        for f in faults:
            devices[names[f.unit_index]].add_fault(
                f.fake_kind, t0_s + f.start_s, None if f.end_s is None else t0_s + f.end_s,
                f.value)
        end_ns = t0_ns + round(inputs.end_s * 1e9)
        next_report = [0.0]
        loop_w0: list[float] = []  # wall time of the loop's first cycle (after alignment)

        def stop() -> bool:
            if not loop_w0 and service.aligned:
                loop_w0.append(time.perf_counter())
            now = clock.monotonic_ns()
            if encoder is not None:  # the drive moves the encoder between the loop's reads
                encoder.advance_to((now - t0_ns) / 1e9)
            if progress is not None and now >= next_report[0]:
                next_report[0] = now + 10e9  # every 10 s of scenario time
                progress((now - t0_ns) / 1e9)
            return now >= end_ns

        try:
            summary = serve(service, stop)
        except StartupError as exc:
            service.close()
            raise BenchError(f"service start-up failed: {exc}") from None
        except ServiceError as exc:
            raise BenchError(f"service stopped: {exc}") from None
        finally:
            gc.unfreeze()
            if odometer is not None:
                odometer.close()
                pins.close()
        if summary is None:
            raise BenchError("the service stopped during its alignment")
        wall = time.perf_counter() - loop_w0[0]
        drained = logger.wait_drained(writer.bytes_sent)
    finally:
        if restore_cpus is not None:
            os.sched_setaffinity(0, restore_cpus)
        logger.stop()
    if not drained and not realtime:
        raise BenchError(f"telemetry-log received fewer bytes than the {writer.bytes_sent} sent")

    res = BenchRun(cycles=summary["cycles"], wall_s=wall, timing=summary["timing"],
                   frames_sent=service.frames_offered, frames_dropped=writer.frames_dropped,
                   bytes_sent=writer.bytes_sent)
    session = json.loads((out_dir / "session.json").read_text())
    dec = session.get("decoder", {})
    res.decoder = dec
    res.frames_received = int(dec.get("frames", 0))
    res.crc_errors = int(dec.get("crc_errors", 0))
    pose = load_pose(out_dir)
    pose["t_s"] = pose["t_s"] + (service.t_start_ns - t0_ns) / 1e9
    res.pose_frames = len(pose["seq"])
    if res.pose_frames == 0:
        raise BenchError("telemetry-log recorded no pose frames")
    q = np.column_stack([pose[k] for k in ("q0", "q1", "q2", "q3")])
    v = np.column_stack([pose[k] for k in ("v_e_mps", "v_n_mps", "v_u_mps")])
    d = np.column_stack([pose[k] for k in ("d_e_m", "d_n_m", "d_u_m")])
    res.series = evaluate.error_series(inputs.truth, pose["t_s"], q, v, d)
    res.series["t_s"] = pose["t_s"]
    if aiding:
        res.aided = aided_report(res.series, pose)
        for col in ("sd_h_m", "sd_u_m", "sd_heading_deg"):
            res.series[col] = np.asarray(pose[col], dtype=float)
    res.differential = evaluate.summarize([res.series])
    res.events = _device_events(out_dir)
    res.rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return res


def outage_figures(series: dict[str, np.ndarray], fault: dict[str, Any], end_s: float
                   ) -> dict[str, Any]:
    """For a detected odometer fault: the recorded horizontal 1σ when it was excluded and its
    largest value until readmission (or the run's end), and the largest horizontal error / σ
    over that outage (from what telemetry-log recorded)."""
    if not fault["detected"]:
        return {}
    t = series["t_s"]
    t_out = fault["t_excluded_s"]
    t_in = fault["t_readmitted_s"] if fault["recovered"] else end_s
    sel = (t >= t_out) & (t <= t_in)
    if not sel.any():
        return {}
    err = np.hypot(series["disp_e"], series["disp_n"])[sel]
    sd = series["sd_h_m"][sel]
    return {"sd_h_at_exclusion_m": float(sd[0]), "sd_h_max_out_m": float(sd.max()),
            "err_h_max_out_m": float(err.max()), "max_ratio_out": float(np.max(err / sd)),
            "out_s": float(t_in - t_out)}


def aided_report(series: dict[str, np.ndarray], pose: dict[str, np.ndarray]) -> dict[str, Any]:
    """The aided solution's final horizontal, height and heading errors (from what
    telemetry-log recorded) beside the filter's own final 1σ (pose v2) and their ratio (≈ 1 or
    below when the σ is believable), and the largest ratio over the run."""
    s = series
    err = {"horizontal_m": np.hypot(s["disp_e"], s["disp_n"]), "height_m": np.abs(s["disp_u"]),
           "heading_deg": np.abs(s["heading_deg"])}
    out: dict[str, Any] = {}
    for (key, e), col in zip(err.items(), ("sd_h_m", "sd_u_m", "sd_heading_deg"), strict=True):
        sd = np.asarray(pose[col], dtype=float)
        ratio = e / np.where(sd > 0, sd, np.nan)
        out[key] = {"final_error": float(e[-1]), "final_sd": float(sd[-1]),
                    "final_ratio": float(ratio[-1]), "max_ratio": float(np.nanmax(ratio))}
    return out


def register_steps(chip: str) -> tuple[float, float, float, float]:
    """The output registers of ``chip`` as the drivers set them up: gyro LSB (rad/s), accel LSB
    (m/s²) and the largest magnitude of each in LSBs (round to nearest, saturate: the fakes)."""
    if chip == "adis16448":
        from hal import adis16448 as a

        return (a.GYRO_RPS_PER_LSB, a.ACCEL_MPS2_PER_LSB, float(a.GYRO_FULL_SCALE_LSB),
                float(a.ACCEL_FULL_SCALE_LSB))
    from hal import mpu
    from hal.sample import G0_MPS2

    gyro = math.radians(1.0 / mpu.GYRO_LSB_PER_DPS[mpu.DEFAULT_GYRO_FS_DPS])
    accel = G0_MPS2 * mpu.DEFAULT_ACCEL_FS_G / 32768.0  # as the driver scales it
    return gyro, accel, 32767.0, 32767.0


def _through_registers(data: np.ndarray, chip: str) -> np.ndarray:
    """(U, K, 6) unit outputs rounded to ``chip``'s LSBs and saturated, as its registers hold
    them (the sample instants stay the simulator's)."""
    g_lsb, a_lsb, g_fs, a_fs = register_steps(chip)
    out = np.empty_like(data)
    out[..., :3] = np.clip(np.rint(data[..., :3] / g_lsb), -g_fs, g_fs) * g_lsb
    out[..., 3:] = np.clip(np.rint(data[..., 3:] / a_lsb), -a_fs, a_fs) * a_lsb
    return out


def offline_solution(inputs: BenchInputs, t_s: np.ndarray, *, units: Sequence[int] | None,
                     align_s: float, calibrate: bool, chip: str | None = None) -> dict[str, Any]:
    """The same run's unit outputs (unquantised, on the simulator's grid) fused and integrated
    offline by the same strapdown from the first pose's time to the last, with the service's
    start-up done the same way offline: pitch and roll levelled over the ``align_s`` before the
    first pose (else the reference's), heading and position from the reference, and with
    ``calibrate`` the mean rate over that window less the Earth rate removed and the specific
    force's excess over normal gravity along the vertical. Summarised like the
    bench's own solution. ``units=[0]``: unit 1 alone (the "original" solution). ``chip``: the
    data first rounded to that chip's register LSBs (``_through_registers``)."""
    from firmware_py.nav import align, attitude, fusion, strapdown
    from firmware_py.sim import evaluate

    truth = inputs.truth
    k0 = round(float(t_s[0]) * RATE_HZ)
    k1 = round(float(t_s[-1]) * RATE_HZ)
    data = np.stack(inputs.unit_data)
    if chip is not None:
        data = _through_registers(data, chip)
    w_b, f_b = fusion.fuse_array(data[:, :, :3], data[:, :, 3:], inputs.rotations,
                                 inputs.lever_arms_m, RATE_HZ, units=units)
    heading, pitch, roll = (float(x) for x in truth.angles_rad[k0])
    lat = float(truth.lat_rad[k0])
    ka = max(0, k0 - round(align_s * RATE_HZ))
    if k0 > ka:
        pitch, roll = align.level(f_b[ka:k0].mean(axis=0))
        if calibrate:
            q = attitude.quat_from_angles(heading, pitch, roll)
            w_b = w_b - np.asarray(align.gyro_bias_at_rest(w_b[ka:k0].mean(axis=0), lat, q))
            f_b = f_b - np.asarray(
                align.accel_bias_at_rest(f_b[ka:k0].mean(axis=0), lat, float(truth.h_m[k0])))
    state0 = strapdown.initial_state(
        math.degrees(lat), math.degrees(truth.lon_rad[k0]), float(truth.h_m[k0]),
        math.degrees(heading), math.degrees(pitch), math.degrees(roll),
        v_enu=tuple(truth.v_enu[k0]), t_s=float(truth.t_s[k0]),
        gyro_b_rps=tuple(w_b[k0]), accel_b_mps2=tuple(f_b[k0]))
    hist = strapdown.integrate(state0, w_b[k0 + 1:k1 + 1], f_b[k0 + 1:k1 + 1], 1.0 / RATE_HZ)
    # Displacement counts from the start point, as the reference's does.
    d = hist.d_enu + truth.d_enu[k0]
    series = evaluate.error_series(truth, truth.t_s[k0:k1 + 1], hist.q, hist.v_enu, d)
    return evaluate.summarize([series])


def _device_events(session_dir: Path) -> list[tuple[float, str, int, str]]:
    from host.session import load_events

    return [(e["t_ms"] / 1000.0, e["kind"], e.get("unit"), e.get("text", ""))
            for e in load_events(session_dir) if e.get("source") == "device"]


# --- the command ------------------------------------------------------------------------------


def bench(args: argparse.Namespace, faults: Sequence[Any] = ()) -> dict[str, Any]:
    """Run the bench as ``args`` says (``faults``: parsed ``--fault`` specs); the ``--json``
    object. Raises BenchError."""
    from firmware_py.integrity.faults import OdometerFaultSpec, fault_report, odometer_fault_report

    say = (lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr))
    from firmware_py.sim.cli import parse_misalign

    misalign = [parse_misalign(m, 4) for m in getattr(args, "misalign", [])]
    from firmware_py.nav.aided import parse_kinds

    aiding = tuple(sorted(parse_kinds(getattr(args, "aiding", "none"))))
    odo_faults = [f for f in faults if isinstance(f, OdometerFaultSpec)]
    faults = [f for f in faults if not isinstance(f, OdometerFaultSpec)]
    if odo_faults and not aiding:
        raise BenchUsageError(f"--fault {odo_faults[0].spec!r}: the encoder is emulated only "
                              "with --aiding (e.g. zupt,nhc,odometer)")
    inputs = make_inputs(args.scenario, args.errors, args.seed, align_s=args.align_s,
                         duration_s=args.duration, misalign=misalign)
    total = inputs.end_s
    for f in [*faults, *odo_faults]:
        if f.start_s >= total:
            raise BenchUsageError(
                f"--fault {f.spec!r} starts at {f.start_s:g} s, at or after the end of the run "
                f"at {total:g} s (the {args.scenario} scenario"
                + (f" cut by --duration {args.duration:g}" if args.duration else "") + ")")

    def progress(t_s: float) -> None:
        say(f"bench: {t_s:7.1f} / {total:.1f} s of scenario time")

    say(f"bench: {args.scenario} with {args.errors} errors on four emulated {args.chip} units, "
        f"{total:.0f} s ({'real time' if args.realtime else 'virtual time'})")
    tmp = None
    if args.out:
        out = Path(args.out)
    else:
        tmp = Path(tempfile.mkdtemp(prefix="shearer-bench-"))
        out = tmp
    try:
        aided_kw = {"aiding": aiding, "errors": args.errors, "seed": args.seed,
                    "raw_rate_hz": getattr(args, "raw_rate", 0.0)}
        any_fault = bool(faults or odo_faults)
        run = run_once(inputs, args.chip, out_dir=out / "session" if any_fault else out,
                       realtime=args.realtime, align_s=args.align_s, baud=args.baud,
                       calibrate=args.calibrate, faults=faults, progress=progress,
                       odometer_faults=odo_faults, **aided_kw)
        baseline = None
        if any_fault:
            say("bench: the same run without the faults, for comparison")
            baseline = run_once(inputs, args.chip, out_dir=out / "no-fault",
                                realtime=args.realtime, align_s=args.align_s, baud=args.baud,
                                calibrate=args.calibrate, progress=progress, **aided_kw)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    t = run.timing
    offline_kw = {"align_s": args.align_s, "calibrate": args.calibrate}
    result: dict[str, Any] = {
        "scenario": args.scenario,
        "errors": args.errors,
        "chip": args.chip,
        "seed": args.seed,
        "realtime": bool(args.realtime),
        "duration_s": total,
        "cycles": run.cycles,
        "cycles_per_s": run.cycles / run.wall_s if run.wall_s > 0 else math.nan,
        "frames_sent": run.frames_sent,
        "frames_received": run.frames_received,
        "frames_lost": run.frames_sent - run.frames_received,
        "frames_dropped_at_writer": run.frames_dropped,
        "crc_errors": run.crc_errors,
        "timing": {
            "period_ms_p50": t["period_ms_p50"],
            "jitter_ms_p50": t["jitter_ms_p50"],
            "jitter_ms_p99": t["jitter_ms_p99"],
            "jitter_ms_max": t["jitter_ms_max"],
            "overruns": t["overruns"],
            "cycle_cost_us_p50": t["cycle_cost_us_p50"],
            "stage_us_p50": t["stage_us_p50"],
        },
        "rss_mb": run.rss_mb,
        "session_dir": str(out) if args.out else None,
        "solutions": {
            "differential": run.differential,
            # The same data offline (docs/BENCH.md): all four units, which isolates what
            # registers and wire add; unit 1 alone, for contrast.
            "differential_offline": offline_solution(inputs, run.series["t_s"], units=None,
                                                     **offline_kw),
            # Unit 1 alone through its registers' LSBs, as the four units' data came: with a
            # noiseless preset the rounding swallows Earth rate in both (docs/BENCH.md).
            "original": offline_solution(inputs, run.series["t_s"], units=[0], chip=args.chip,
                                         **offline_kw),
        },
    }
    if run.aided is not None:
        result["aided"] = {"kinds": list(aiding), **run.aided}
    if misalign:
        result["misalign"] = list(args.misalign)
    if faults:
        result["faults"] = fault_report(faults, run.events, RATE_HZ, total)
    if odo_faults:
        result["odometer_faults"] = [
            {**f, **outage_figures(run.series, f, total)}
            for f in odometer_fault_report(odo_faults, run.events, RATE_HZ, total)]
    if faults or odo_faults:
        assert baseline is not None
        result["solutions_without_faults"] = {"differential": baseline.differential}
    return result


_ROWS = (
    ("heading_deg", "heading", "deg"), ("pitch_deg", "pitch", "deg"), ("roll_deg", "roll", "deg"),
    ("vel_e", "vel E", "m/s"), ("vel_n", "vel N", "m/s"), ("vel_u", "vel U", "m/s"),
    ("disp_e", "disp E", "m"), ("disp_n", "disp N", "m"), ("disp_u", "disp U", "m"),
)


def format_report(r: dict[str, Any]) -> str:
    s = r["solutions"]["differential"]
    orig = r["solutions"].get("original")
    base = r.get("solutions_without_faults", {}).get("differential")
    head = f"{'':10s} {'final':>11s} {'max |err|':>11s}"
    if orig:
        head += f" {'one unit alone':>15s}"
    if base:
        head += f" {'final, no fault':>16s}"
    lines = [
        (f"shearer-ins bench: {r['scenario']} / {r['errors']} / {r['chip']}, seed {r['seed']}, "
         f"{r['duration_s']:.0f} s, {'real' if r['realtime'] else 'virtual'} time"),
        "",
        "four-unit differential solution against the reference, from what telemetry-log recorded",
        ("(one unit alone: unit 1's data of the same run rounded to its registers' LSBs, same "
         "strapdown, offline, final error):"),
        head,
    ]
    for key, label, unit in _ROWS:
        row = f"{label + ' ' + unit:10s} {s['final'][key]:+11.4f} {s['max_abs'][key]:11.4f}"
        if orig:
            row += f" {orig['final'][key]:+15.4f}"
        if base:
            row += f" {base['final'][key]:+16.4f}"
        lines.append(row)
    a = r.get("aided")
    if a:
        lines += ["", (f"aided ({','.join(a['kinds'])}): the recorded solution's error against "
                       "the filter's own 1σ (pose v2)"),
                  f"{'':14s} {'final err':>10s} {'final 1σ':>10s} {'ratio':>7s} {'max ratio':>10s}"]
        for key, label in (("horizontal_m", "horizontal m"), ("height_m", "height m"),
                           ("heading_deg", "heading deg")):
            x = a[key]
            lines.append(f"{label:14s} {x['final_error']:10.4f} {x['final_sd']:10.4f} "
                         f"{x['final_ratio']:7.2f} {x['max_ratio']:10.2f}")
    t = r["timing"]
    st = t["stage_us_p50"]
    lines += [
        "",
        (f"link:    {r['frames_sent']} frames sent, {r['frames_received']} received, "
        f"{r['frames_lost']} lost ({r['frames_dropped_at_writer']} dropped at the writer), "
        f"{r['crc_errors']} CRC errors"),
        (f"loop:    {r['cycles']} cycles at {r['cycles_per_s']:.0f} cycles/s; period p50 "
        f"{t['period_ms_p50']:.3f} ms, jitter p50 {t['jitter_ms_p50']:.3f} ms, p99 "
        f"{t['jitter_ms_p99']:.3f} ms, max "
        f"{t['jitter_ms_max']:.3f} ms, {t['overruns']} overruns"),
        "cost:    " + ", ".join(f"{k} {v:.1f}" for k, v in st.items())
        + f" µs (p50; whole cycle {t['cycle_cost_us_p50']:.1f} µs)",
        f"memory:  {r['rss_mb']:.0f} MB peak resident (bench process: simulator + service)",
    ]
    if r.get("faults"):
        lines += ["", "faults:"]
        for f in r["faults"]:
            if not f["detected"]:
                det = "NOT detected"
            elif f["unit_excluded"] is None:
                det = (f"detected after {f['detection_delay_cycles']} cycles; too few units "
                       "left to tell which one")
            else:
                det = (f"detected after {f['detection_delay_cycles']} cycles, unit "
                       f"{f['unit_excluded']} excluded")
            lines.append(f"  {f['spec']:24s} {det}"
                         + (", recovered" if f["recovered"] else ""))
    if r.get("odometer_faults"):
        lines += ["", "odometer faults:"]
        for f in r["odometer_faults"]:
            if not f["detected"]:
                det = "NOT detected"
            else:
                det = f"detected after {f['detection_delay_s']:.1f} s ({f['reason']}), excluded"
            if f["recovered"]:
                det += ", readmitted" + (f" {f['recovered_after_end_s']:.1f} s after its end"
                                         if f["recovered_after_end_s"] is not None else "")
            if "sd_h_max_out_m" in f:
                det += (f"; out {f['out_s']:.0f} s: horizontal 1σ {f['sd_h_at_exclusion_m']:.3f}"
                        f" → {f['sd_h_max_out_m']:.3f} m, max error {f['err_h_max_out_m']:.3f} m"
                        f" = {f['max_ratio_out']:.2f}σ")
            lines.append(f"  {f['spec']:24s} {det}")
    if r.get("session_dir"):
        lines += ["", f"session files: {r['session_dir']}"]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from firmware_py.sim import errors as sim_errors
    from firmware_py.sim import scenarios

    scen = scenarios.list_scenarios()
    presets = sim_errors.list_presets()
    if args.scenario not in scen:
        print(f"shearer-ins: error: unknown scenario {args.scenario!r} "
              f"(choose from: {', '.join(scen)})", file=sys.stderr)
        return 2
    if args.errors not in presets:
        print(f"shearer-ins: error: unknown error preset {args.errors!r} "
              f"(choose from: {', '.join(presets)})", file=sys.stderr)
        return 2
    problem = None
    if not (math.isfinite(args.align_s) and args.align_s >= 0):
        problem = f"--align-s must be a number of seconds ≥ 0, got {args.align_s}"
    elif args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        problem = f"--duration must be a number of seconds > 0, got {args.duration}"
    elif args.seed < 0:
        problem = f"--seed must be ≥ 0, got {args.seed}"
    elif args.baud <= 0:
        problem = f"--baud must be > 0, got {args.baud}"
    elif args.calibrate and args.align_s == 0:
        problem = "--calibrate measures the biases while levelling: it needs --align-s > 0"
    elif not (args.raw_rate == 0 or (0 < args.raw_rate <= RATE_HZ and abs(
            RATE_HZ / args.raw_rate - round(RATE_HZ / args.raw_rate)) < 1e-9 * RATE_HZ)):
        problem = (f"--raw-rate {args.raw_rate:g}: must be 0 or the loop rate {RATE_HZ:g} Hz "
                   "divided by an integer (100, 50, 33.333…, 25, …)")
    elif args.aiding.strip() != "none" and args.align_s == 0:
        problem = "--aiding: the filter starts from the levelling: it needs --align-s > 0"
    if problem:
        print(f"shearer-ins: error: {problem}", file=sys.stderr)
        return 2
    from firmware_py.nav.aided import parse_kinds
    from firmware_py.nav.errors import NavError

    try:
        parse_kinds(args.aiding)
    except NavError as exc:
        print(f"shearer-ins: error: --aiding: {exc}", file=sys.stderr)
        return 2
    from firmware_py.integrity.faults import parse_fault_specs

    if not args.debug:  # the report says what matters; the service's own log is for the Pi
        logging.getLogger().setLevel(logging.WARNING)
    try:
        faults = parse_fault_specs(args.fault, n_units=4)
    except ValueError as exc:
        print(f"shearer-ins: error: --fault: {exc}", file=sys.stderr)
        return 2
    from firmware_py.sim.cli import parse_misalign

    for spec in args.misalign:
        try:
            parse_misalign(spec, 4)
        except ValueError as exc:
            print(f"shearer-ins: error: {exc}", file=sys.stderr)
            return 2
    try:
        result = bench(args, faults)
    except BenchError as exc:
        print(f"shearer-ins: error: {exc}", file=sys.stderr)
        return 1
    except BenchUsageError as exc:
        print(f"shearer-ins: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_report(result))
    return 0

