"""``shearer-ins run --config FILE``: the Pi service's entry point (systemd ExecStart).

Exit codes: 0 clean stop (SIGTERM/SIGINT), 1 start-up or runtime failure (one line on
stderr), 2 configuration error (one line naming the key).
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
from typing import Any

from firmware_py.service.config import Config, load_config
from firmware_py.service.errors import ConfigError, ServiceError, StartupError

HELP = "run the navigation service (100 Hz loop, pose frames on the UART)"

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, metavar="FILE",
                        help="TOML configuration (see systemd/config.example.toml)")
    parser.add_argument("--fake", action="store_true",
                        help="no hardware: register-level fakes of the configured chips, at rest "
                             "(for trying the service on any machine; the UART may be a pty)")
    parser.add_argument("--check", action="store_true",
                        help="validate the configuration, print its summary and exit")


def rest_motion_for(config: Config, *, seed: int = 0, noise: bool = True) -> Any:
    """Motion sources for fakes of a level array at rest at the configured start point.

    Unit k reads ``R_k·ω_ie^b`` and ``R_k·(0, 0, g)`` (body = ENU turned by the heading) plus
    white noise at its chip's datasheet level (``firmware_py.integrity.CHIP_NOISE``): a real
    unit at rest is never bit-identical from one burst to the next, and the HAL takes frozen
    outputs for a fault. ``seed`` makes the noise reproducible.
    """
    import random

    from firmware_py.integrity import CHIP_NOISE
    from firmware_py.nav import earth

    lat = math.radians(config.position.lat_deg)
    g = earth.gravity(lat, config.position.h_m)
    w_n = earth.earth_rate_n(lat)
    psi = math.radians(config.alignment.heading_deg)
    # C_b^n = Rz(ψ) for a level body (SPEC §2), so ω_b = Rz(ψ)ᵀ ω_n.
    c, s = math.cos(psi), math.sin(psi)
    w_b = (c * w_n[0] + s * w_n[1], -s * w_n[0] + c * w_n[1], w_n[2])
    f_b = (0.0, 0.0, g)
    index = {u.name: i for i, u in enumerate(config.units)}

    def motion_for(spec: Any) -> Any:
        r = spec.rotation

        def mv(v: tuple[float, float, float]) -> tuple[float, float, float]:
            return (r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
                    r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
                    r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2])

        (wx, wy, wz), (fx, fy, fz) = mv(w_b), mv(f_b)
        if not noise:
            return lambda t_ns: ((wx, wy, wz), (fx, fy, fz))
        cn = CHIP_NOISE[spec.chip]
        sg = math.radians(cn.gyro_noise_dps)
        sa = cn.accel_noise_mg * 1e-3 * 9.80665
        gauss = random.Random(seed * 1000 + index.get(spec.name, 0)).gauss

        def motion(t_ns: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
            return ((wx + gauss(0.0, sg), wy + gauss(0.0, sg), wz + gauss(0.0, sg)),
                    (fx + gauss(0.0, sa), fy + gauss(0.0, sa), fz + gauss(0.0, sa)))

        return motion

    return motion_for


def bus_factory(config: Config, clock: Any, *, fake: bool) -> Any:
    """The real buses (``/dev/spidev*``, ``/dev/i2c-*``), or with ``fake`` register-level fakes
    of the configured chips standing level at rest (``rest_motion_for``)."""
    if fake:
        from hal.fakes import fakes_for

        factory, _devices = fakes_for(config.unit_specs(), rest_motion_for(config), clock)
        return factory
    from hal.linux import LinuxBusFactory

    return LinuxBusFactory()


def load_config_or_report(path: str) -> Config | None:
    """The configuration at ``path``, or None after one line on stderr naming what is wrong
    (the commands then exit 2)."""
    try:
        return load_config(path)
    except ConfigError as exc:
        print(f"shearer-ins: config error: {exc}", file=sys.stderr)
        return None


def run(args: argparse.Namespace) -> int:
    config = load_config_or_report(args.config)
    if config is None:
        return 2
    if not getattr(args, "debug", False):
        logging.getLogger().setLevel(config.logging.level.upper())
    if args.check:
        print(config.summary())
        return 0

    from firmware_py.service.app import Service, serve
    from firmware_py.service.sdnotify import Notifier
    from firmware_py.service.uart import UartWriter, open_serial
    from hal.clock import SystemClock

    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("%s received: stopping after this cycle", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    clock = SystemClock()
    factory = bus_factory(config, clock, fake=args.fake)
    notifier = Notifier()
    try:
        port = open_serial(config.uart.port, config.uart.baud)
    except OSError as exc:
        print(f"shearer-ins: error: {exc}", file=sys.stderr)
        return 1
    writer = UartWriter(port, queue_frames=config.uart.queue_frames, policy=config.uart.policy)
    service = Service(config, factory=factory, clock=clock, writer=writer, notifier=notifier)
    try:
        try:
            summary = serve(service, stop)
        except StartupError as exc:
            print(f"shearer-ins: error: {exc}", file=sys.stderr)
            service.close()
            return 1
        except ServiceError as exc:
            print(f"shearer-ins: error: {exc}", file=sys.stderr)
            return 1  # run() already sent the final status and stop event
    finally:
        notifier.close()
    if summary is None:
        return 0  # stopped during alignment
    t = summary["timing"]
    log.info("stopped after %d cycles: period p50 %.3f ms, jitter p99 %.3f ms max %.3f ms, "
             "%d overruns, %s frames sent, %s dropped", summary["cycles"], t["period_ms_p50"],
             t["jitter_ms_p99"], t["jitter_ms_max"], t["overruns"], summary["frames_sent"],
             summary["frames_dropped"])
    return 0
