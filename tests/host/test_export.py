"""`telemetry-log export`: a session's raw array frames rebuild the service's samples exactly
(scale factors and calibration), gaps and restarts are reported, bad input is one line."""

from __future__ import annotations

import csv
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from service_helpers import ListWriter, config_text

from firmware_py import recording
from firmware_py.calib.calfile import CalibrationFile, UnitCorrection
from firmware_py.service.app import Service
from firmware_py.service.cli import rest_motion_for
from firmware_py.service.config import CalibrationConfig, load_config_text
from hal.array import ImuArray
from hal.clock import VirtualClock
from hal.fakes import fakes_for
from host.export import export
from host.session import SessionWriter
from host.telemetry_log import main
from protocol import Decoder, Event, RawArray, encode

RAW = "[logging]\nraw_rate_hz = 100\n"


def _calibration(cfg) -> CalibrationConfig:
    """Every unit with its own biases and a non-trivial matrix (values that are not round)."""
    units = []
    for k, u in enumerate(cfg.units):
        s = 1.0 + 1e-3 * (k + 1) / 3.0
        m = ((s, 2.1e-4, -1.3e-4), (-0.7e-4, 1.0 / s, 3.3e-4), (1.7e-4, -2.9e-4, 1.0 + 1e-4 / 7))
        units.append(UnitCorrection(u.name, u.chip, None, u.rotation,
                                    (0.013 / 3, -0.021 * k, 0.071), m,
                                    (1e-4 / 3, -2e-4 * k, 3.3e-5), m))  # fmt: skip
    return CalibrationConfig("cal.toml", CalibrationFile("cal.toml", "2026-12-18", 24,
                                                         tuple(units)))


def _run(text: str, *, calibrated: bool = False, cycles: int = 150):
    """The service on fakes: (its frames, the samples its array gave fusion, per cycle)."""
    cfg = load_config_text(text, "<test>")
    if calibrated:
        cfg = dataclasses.replace(cfg, calibration=_calibration(cfg))
    clock = VirtualClock()
    factory, _ = fakes_for(cfg.unit_specs(), rest_motion_for(cfg, seed=3), clock)
    writer = ListWriter()
    seen: list = []
    svc = Service(cfg, factory=factory, clock=clock, writer=writer)
    svc.start()
    # Record what the (possibly calibrated) array gave fusion, cycle by cycle.
    inner = svc.array.read
    svc.array.read = lambda: seen.append(inner()) or seen[-1]  # type: ignore[method-assign]
    svc.run(max_cycles=cycles)
    return writer.frames, seen, cfg


def _session(tmp_path: Path, frames: list[bytes], name: str = "S") -> Path:
    out = tmp_path / name
    w = SessionWriter(out)
    w.ingest(b"".join(frames), None)
    w.close()
    return out


@pytest.mark.parametrize("calibrated", [False, True])
def test_export_rebuilds_the_service_samples_bit_for_bit(tmp_path, calibrated):
    frames, seen, cfg = _run(config_text(static_s=0.2, extra=RAW), calibrated=calibrated)
    session = _session(tmp_path, frames)
    info = export(session, tmp_path / "D")
    rec = recording.read(tmp_path / "D")
    # The loop's cycles (the last 150 rows; the alignment's 20 come first).
    assert info["rows"] == info["frames"] == 20 + 150 and info["gaps"] == 0
    want_g = np.array([[s.gyro_rps for s in cyc] for cyc in seen]).transpose(1, 0, 2)
    want_a = np.array([[s.accel_mps2 for s in cyc] for cyc in seen]).transpose(1, 0, 2)
    assert np.array_equal(rec.gyro_rps[:, -150:], want_g)  # exact: no tolerance
    assert np.array_equal(rec.accel_mps2[:, -150:], want_a)
    raws = [m for m in Decoder().feed(b"".join(frames)) if isinstance(m, RawArray)]
    assert np.array_equal(rec.t_s, [r.t_ms / 1000.0 for r in raws])
    if calibrated:
        # The frames carry the chips' counts: uncorrected, so the correction is the export's.
        from hal.adis16448 import ACCEL_MPS2_PER_LSB as lsb

        az = raws[-1].unit_counts(0)[5] * lsb
        assert abs(az - seen[-1][0].accel_mps2[2]) > 2 * lsb
    # meta.json from the configuration document; the unit rows of every unit file agree.
    meta = json.loads((tmp_path / "D" / "meta.json").read_text())
    assert meta["rate_hz"] == 100.0 and meta["heading_deg"] == 30.0
    assert meta["lat_deg"] == cfg.position.lat_deg
    assert [u["rotation"] for u in meta["units"]] == [[list(r) for r in u.rotation]
                                                      for u in cfg.units]
    assert meta["navigate"]["align_s"] == 0.2
    assert (tmp_path / "D" / "gaps.csv").read_text() == "kind,unit,t_start_s,t_end_s,frames\n"
    assert not (tmp_path / "D" / "odometer.csv").exists()  # no odometer in this service


def _drop(frames: list[bytes], keep) -> list[bytes]:
    """The frames without the raw array frames ``keep(m)`` rejects (others unchanged)."""
    out = []
    for f in frames:
        (m,) = Decoder().feed(f)
        if isinstance(m, RawArray):
            m = keep(m)
            if m is None:
                continue
            f = encode(m)
        out.append(f)
    return out


def test_gaps_are_reported_and_navigate_refuses_them_naming_the_time(tmp_path, capsys):
    frames, _, _ = _run(config_text(static_s=0.2, extra=RAW), cycles=100)

    def damage(m: RawArray) -> RawArray | None:
        if m.seq in (50, 51, 52):
            return None  # lost on the link
        if m.seq == 80:
            return dataclasses.replace(m, present=m.present & ~0b100)  # unit 3 missing
        return m

    session = _session(tmp_path, _drop(frames, damage))
    rc = main(["export", str(session), "--out", str(tmp_path / "D")])
    err = capsys.readouterr().err
    assert rc == 0, err
    lines = err.strip().splitlines()
    assert any("3 raw frame(s) lost on the link between t" in ln for ln in lines)
    assert any("unit 3 had no sample in 1 frame(s)" in ln and "marked missing" in ln
               for ln in lines)
    assert any(ln.endswith(", 1 gaps → " + str(tmp_path / "D")) for ln in lines), lines
    rows = list(csv.DictReader((tmp_path / "D" / "gaps.csv").open()))
    assert [(r["kind"], r["unit"], r["frames"]) for r in rows] == [("lost", "", "3"),
                                                                   ("unit", "3", "1")]
    # The lost frames are a gap, refused; unit 3's missing sample is a row of its own, marked
    # with its time, the other units' samples there kept.
    with pytest.raises(recording.RecordingError) as info:
        recording.read(tmp_path / "D")
    msg = str(info.value)
    assert msg.startswith("unit1.csv line 52: t_s 0.71 follows 0.67: a gap of 0.04 s")
    assert "about 3 samples missing)" in msg and "\n" not in msg
    lines3 = (tmp_path / "D" / "unit3.csv").read_text().splitlines()
    lines1 = (tmp_path / "D" / "unit1.csv").read_text().splitlines()
    assert len(lines3) == len(lines1) == 1 + 120 - 3
    (i,) = [i for i, ln in enumerate(lines3) if ln.endswith(",,,,,,")]
    t = lines3[i].split(",")[0]
    assert lines1[i].startswith(t + ",") and ",," not in lines1[i] and len(t) > 2


def test_a_restart_is_a_second_run_reported_and_exported_on_request(tmp_path, capsys):
    a, _, _ = _run(config_text(static_s=0.2, extra=RAW), cycles=30)
    b, _, _ = _run(config_text(static_s=0.2, extra=RAW.replace("100", "50")), cycles=40)
    session = _session(tmp_path, a + b)
    assert main(["export", str(session), "--out", str(tmp_path / "D1")]) == 0
    err = capsys.readouterr().err
    assert "restart: another service run" in err and "--run selects it" in err
    rows = list(csv.DictReader((tmp_path / "D1" / "gaps.csv").open()))
    assert [r["kind"] for r in rows] == ["restart"]
    assert main(["export", str(session), "--out", str(tmp_path / "D2"), "--run", "2"]) == 0
    capsys.readouterr()
    assert recording.read(tmp_path / "D1").t_s.size == 20 + 30
    second = recording.read(tmp_path / "D2")
    assert second.rate_hz == 50.0 and second.t_s.size == (20 + 40) // 2
    assert main(["export", str(session), "--out", str(tmp_path / "D3"), "--run", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("telemetry-log: error: --run 3: the session has 2 service runs with raw "
                   "array frames")


def test_bad_input_is_one_line_with_its_exit_code(tmp_path, capsys):
    def one_line(argv: list[str], code: int) -> str:
        assert main(argv) == code
        err = capsys.readouterr().err.strip()
        assert err.startswith("telemetry-log: error: ") and "\n" not in err, err
        return err

    assert "is not a session folder" in one_line(
        ["export", str(tmp_path), "--out", str(tmp_path / "D")], 1)
    frames, _, _ = _run(config_text(static_s=0.2), cycles=10)  # raw frames off
    s = _session(tmp_path, frames, "off")
    assert "no raw array frames" in one_line(["export", str(s), "--out", str(tmp_path / "D")], 1)
    frames, _, _ = _run(config_text(static_s=0.2, extra=RAW), cycles=10)
    # The logger joined after the service's start: no configuration document.
    late = [f for f in frames if not isinstance(Decoder().feed(f)[0], Event)]
    s = _session(tmp_path, late, "late")
    assert "no configuration document" in one_line(
        ["export", str(s), "--out", str(tmp_path / "D")], 1)
    s = _session(tmp_path, frames, "ok")
    assert main(["export", str(s), "--out", str(tmp_path / "D")]) == 0
    capsys.readouterr()
    assert "already holds a recording" in one_line(
        ["export", str(s), "--out", str(tmp_path / "D")], 1)


def test_the_array_reports_its_drivers_scale_factors():
    from hal import adis16448

    cfg = load_config_text(config_text(), "<test>")
    clock = VirtualClock()
    factory, _ = fakes_for(cfg.unit_specs(), rest_motion_for(cfg, seed=1), clock)
    arr = ImuArray(cfg.unit_specs(), factory, clock)
    arr.start()
    g, a = adis16448.GYRO_RPS_PER_LSB, adis16448.ACCEL_MPS2_PER_LSB
    assert arr.scale_factors() == [((g, g, g), (a, a, a))] * 4
    s = arr.read()[0]
    assert s.gyro_rps == tuple(c * g for c in s.counts[:3])
    assert s.accel_mps2 == tuple(c * a for c in s.counts[3:])
