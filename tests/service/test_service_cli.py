"""``shearer-ins run``: exit codes and one-line errors; a real SIGTERM against a subprocess."""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import time
import tty

from service_helpers import ROOT, config_text

from firmware_py.cli import main
from protocol import Decoder, Event, Pose, Status


def _run(capsys, *argv: str) -> tuple[int, str]:
    rc = main(["run", *argv])
    err = capsys.readouterr().err
    return rc, err


def test_config_errors_exit_2_with_one_line(tmp_path, capsys):
    cases = {
        "key": ("[loop]\nrate_hz = 100\nratehz = 5\n", "loop.ratehz: unknown key"),
        "type": ("[loop]\nrate_hz = 'fast'\n", "loop.rate_hz: expected a number"),
        "range": ("[zupt]\nwindow_s = -1\n", "zupt.window_s: -1 out of range"),
    }
    for name, (bad, expect) in cases.items():
        p = tmp_path / f"{name}.toml"
        p.write_text(config_text() + "\n" + bad)
        rc, err = _run(capsys, "--config", str(p))
        assert rc == 2, name
        lines = err.strip().splitlines()
        assert len(lines) == 1 and expect in lines[0] and str(p) in lines[0], err
    rc, err = _run(capsys, "--config", str(tmp_path / "absent.toml"))
    assert rc == 2 and err.strip().endswith("absent.toml: no such configuration file")


def test_check_prints_the_summary(tmp_path, capsys):
    p = tmp_path / "ok.toml"
    p.write_text(config_text())
    assert main(["run", "--config", str(p), "--check"]) == 0
    assert "units u1=adis16448@spi0.0" in capsys.readouterr().out


def test_missing_serial_port_exits_1_with_one_line(tmp_path, capsys):
    p = tmp_path / "c.toml"
    p.write_text(config_text(port=str(tmp_path / "ttyNOPE")))
    rc, err = _run(capsys, "--config", str(p), "--fake")
    assert rc == 1
    assert err.strip().splitlines() == [(f"shearer-ins: error: serial port {tmp_path}/ttyNOPE: "
                                        "no such device (is the UART enabled in config.txt?)")]


def test_sigterm_during_the_loop_stops_cleanly(tmp_path):
    master, slave = os.openpty()
    tty.setraw(slave)
    notify_path = str(tmp_path / "notify")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(notify_path)
    cfg = tmp_path / "c.toml"
    cfg.write_text(config_text(static_s=0.3, port=os.ttyname(slave)))
    env = dict(os.environ, PYTHONPATH=str(ROOT), NOTIFY_SOCKET=notify_path,
               WATCHDOG_USEC="2000000")
    proc = subprocess.Popen([sys.executable, "-m", "firmware_py.cli", "run", "--config", str(cfg),
                             "--fake"], cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    notes: list[str] = []
    data = bytearray()
    try:
        srv.settimeout(30)
        while not any("READY=1" in n for n in notes):
            notes.append(srv.recv(4096).decode())
        # Let it stream a little, then the signal systemd sends on `systemctl stop`.
        deadline = time.monotonic() + 30
        while data.count(b"\0") < 40 and time.monotonic() < deadline:
            if select.select([master], [], [], 1)[0]:
                data.extend(os.read(master, 65536))
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(30)
        while select.select([master], [], [], 0.2)[0]:
            try:
                chunk = os.read(master, 65536)
            except OSError:
                break
            if not chunk:
                break
            data.extend(chunk)
        srv.settimeout(0.5)
        try:
            while True:
                notes.append(srv.recv(4096).decode())
        except TimeoutError:
            pass
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
        os.close(slave)
        srv.close()
    err = proc.stderr.read() if proc.stderr else ""
    assert rc == 0, err
    assert "Traceback" not in err
    d = Decoder()
    msgs = d.feed(bytes(data))
    assert d.stats.crc_errors == 0
    assert sum(isinstance(m, Pose) for m in msgs) >= 30
    # Finished the cycle, then: a final status and the stop event, in that order, last.
    assert isinstance(msgs[-2], Status)
    assert isinstance(msgs[-1], Event) and msgs[-1].kind == "stop"
    assert [m.kind for m in msgs if isinstance(m, Event) and not m.code][:3] == \
        ["start", "config", "aligned"]
    assert "WATCHDOG=1" in notes and "STOPPING=1" in notes
    assert notes.index("STOPPING=1") > max(i for i, n in enumerate(notes) if "READY=1" in n)


def test_too_few_units_exit_1_listing_them(tmp_path, capsys, monkeypatch):
    import hal.fakes

    real = hal.fakes.fakes_for

    def without_u2_u3(specs, motion_for, clock, **kw):  # two units not wired
        return real([s for s in specs if s.name not in ("u2", "u3")], motion_for, clock, **kw)

    monkeypatch.setattr(hal.fakes, "fakes_for", without_u2_u3)
    master, slave = os.openpty()
    try:
        p = tmp_path / "c.toml"
        p.write_text(config_text(min_units=3, port=os.ttyname(slave)))
        rc, err = _run(capsys, "--config", str(p), "--fake")
    finally:
        os.close(master)
        os.close(slave)
    assert rc == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("shearer-ins: error: 2 of 4 units started, min_units is 3; failed:")
    assert "u2 (adis16448 on spi0.1)" in lines[0] and "u3 (adis16448 on spi0.2)" in lines[0]


def test_sigterm_after_the_link_is_gone_stops_cleanly_with_its_summary(tmp_path):
    # The far end of the UART vanishes (a pty master closed: writes and tcdrain fail with EIO),
    # then systemd stops the service: the dead link is logged, the stop is still clean.
    master, slave = os.openpty()
    tty.setraw(slave)
    cfg = tmp_path / "c.toml"
    cfg.write_text(config_text(static_s=0.3, port=os.ttyname(slave)))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.Popen([sys.executable, "-m", "firmware_py.cli", "run", "--config", str(cfg),
                             "--fake"], cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    data = bytearray()
    try:
        deadline = time.monotonic() + 30
        while data.count(b"\0") < 40 and time.monotonic() < deadline:
            if select.select([master], [], [], 1)[0]:
                data.extend(os.read(master, 65536))
        os.close(slave)
        os.close(master)
        time.sleep(0.3)  # the loop keeps writing into the dead link
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read() if proc.stderr else ""
    assert data.count(b"\0") >= 40, err
    assert rc == 0, err
    assert "Traceback" not in err and "internal" not in err, err
    assert "INFO firmware_py.service.cli: stopped after" in err, err
    assert "WARNING firmware_py.service.app: UART: the final frames could not be drained" in err, err
