"""`shearer-ins bench`: the service against register-level fakes, frames over a real pty to a
telemetry-log subprocess. Short runs only (the long scenarios are the bench command's job)."""

import json
import math

import pytest

from firmware_py.cli import main

S_KEYS = {"heading_deg", "pitch_deg", "roll_deg", "vel_e", "vel_n", "vel_u",
          "disp_e", "disp_n", "disp_u"}


def _bench(capsys, *argv):
    rc = main(["bench", "--json", "--quiet", *argv])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return json.loads(out.out)


@pytest.fixture(scope="module")
def paper_run():
    """One short bench run shared by the checks below (virtual time)."""
    import io
    from contextlib import redirect_stderr, redirect_stdout

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main(["bench", "--json", "--quiet", "--scenario", "undulation", "--errors", "paper",
                   "--duration", "4"])
    assert rc == 0, err.getvalue()
    return json.loads(out.getvalue())


def test_json_has_the_documented_keys(paper_run):
    r = paper_run
    for key in ("scenario", "errors", "chip", "cycles", "cycles_per_s", "frames_sent",
                "frames_received", "frames_lost", "crc_errors", "timing", "solutions"):
        assert key in r
    assert set(r["timing"]) >= {"period_ms_p50", "jitter_ms_p99", "jitter_ms_max", "overruns"}
    s = r["solutions"]["differential"]
    assert set(s) == {"final", "final_rms", "max_abs"}
    for e in s.values():
        assert set(e) == S_KEYS


def test_virtual_time_delivers_every_frame_at_a_fixed_period(paper_run):
    r = paper_run
    assert r["frames_sent"] > 0
    assert r["frames_received"] == r["frames_sent"]
    assert r["frames_lost"] == 0 and r["crc_errors"] == 0
    assert r["timing"]["period_ms_p50"] == pytest.approx(10.0)
    assert r["timing"]["overruns"] == 0
    # Levelling (2 s) then the motion up to lead + duration: 100 pose frames per second.
    lead_s = 1.0 + 2.0
    nav_s = lead_s + 4.0 - 2.0  # minus the levelling window (start-up itself is < 1 s)
    assert nav_s * 100 - 100 < r["cycles"] <= nav_s * 100 + 1


def test_unknown_scenario_is_one_line_exit_2(capsys):
    assert main(["bench", "--scenario", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0] and "undulation" in err[0]


def test_misalign_turns_the_emulated_unit_not_the_configuration():
    import numpy as np

    from firmware_py.bench import make_inputs
    from firmware_py.nav import fusion
    from firmware_py.sim import evaluate, inverse

    inp = make_inputs("climb", "none", 0, align_s=0.0, misalign=[(2, 0.5, "x")])
    rots, arms = fusion.paper_layout()
    np.testing.assert_array_equal(inp.rotations, rots)  # what the service is configured with
    true_rot, _ = evaluate.misaligned((rots, arms), 2, 0.5, "x")
    g, a = inverse.unit_outputs(inp.truth, true_rot, arms)
    for k in range(4):
        np.testing.assert_array_equal(inp.unit_data[k], np.concatenate([g[k], a[k]], axis=1))
    _, a0 = inverse.unit_outputs(inp.truth, rots, arms)
    # 0.5° about x tips unit 3's y axis into gravity: g·sin 0.5° = 0.086 m/s².
    assert np.abs(inp.unit_data[2][:, 4] - a0[2][:, 1]).max() == pytest.approx(0.0855, abs=2e-3)


def test_bad_misalign_is_one_line_exit_2(capsys):
    assert main(["bench", "--misalign", "5:0.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--misalign '5:0.5': unit 5 outside 1..4" in err[0]


def test_bad_fault_spec_is_one_line_exit_2(capsys):
    assert main(["bench", "--fault", "9:stuck@1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--fault" in err[0]


def test_session_files_are_kept_with_out(tmp_path, capsys):
    r = _bench(capsys, "--scenario", "undulation", "--errors", "paper", "--duration", "1",
               "--out", str(tmp_path))
    (part,) = tmp_path.glob("date=*/part=*")  # one part: the logger's session layout
    for name in ("pose.csv", "capture.bin", "events.jsonl", "status.jsonl", "part.json"):
        assert (part / name).exists(), name
    rows = (part / "pose.csv").read_text().splitlines()
    pose_frames = len(rows) - 1
    assert 0 < pose_frames <= r["frames_received"]


def test_out_holding_a_session_fails_with_the_loggers_reason_before_the_run(
        tmp_path, capsys, monkeypatch):
    _bench(capsys, "--duration", "1", "--out", str(tmp_path))

    def files():
        return {p.relative_to(tmp_path): p.read_bytes() for p in tmp_path.rglob("*")
                if p.is_file()}

    before = files()
    assert any(p.name == "pose.csv" for p in before), before.keys()  # a session in parts
    from firmware_py.service import app

    def no_run(*a, **kw):
        raise AssertionError("the scenario ran although the logger refused the folder")

    monkeypatch.setattr(app, "serve", no_run)
    rc = main(["bench", "--quiet", "--duration", "1", "--out", str(tmp_path)])
    out = capsys.readouterr()
    assert rc == 1 and out.out == ""
    err = out.err.strip().splitlines()
    assert len(err) == 1, out.err
    assert err[0].startswith("shearer-ins: error: telemetry-log")
    assert "already holds a session" in err[0] and str(tmp_path) in err[0]
    assert files() == before  # nothing recorded is lost, no part or lock added


def test_ideal_sensors_lose_exactly_the_earth_rate_the_gyro_quantiser_swallows(capsys, tmp_path):
    """With no sensor errors the only error left between the reference and what the logger
    recorded is the ADIS16448's 0.04 °/s LSB: Earth rate (0.0034 °/s north, 0.0023 °/s up at
    34°) rounds to zero at rest, so the solution loses it: roll (about North, the body y axis at
    heading 0) errs by −Ω cos L · t, heading by −Ω sin L · t, and the roll error integrates
    through gravity into an East displacement error −g Ω cos L t³/6. "One unit alone" goes
    through the same registers' LSB, so it loses the same (it used to read 0.0000: unquantised
    data, better than the four units)."""
    import math

    from host.session import load_pose

    r = _bench(capsys, "--scenario", "undulation", "--errors", "none", "--align-s", "0",
               "--out", str(tmp_path))
    omega, lat, g = 7.292115e-5, math.radians(34.0), 9.79
    t_s = load_pose(tmp_path)["t_s"]
    t_end = float(t_s[-1] - t_s[0])  # the strapdown runs from the first pose
    roll = -math.degrees(omega * math.cos(lat) * t_end)
    heading = -math.degrees(omega * math.sin(lat) * t_end)
    disp_e = -g * omega * math.cos(lat) * t_end**3 / 6.0
    for name in ("differential", "original"):
        s = r["solutions"][name]["final"]
        assert s["roll_deg"] == pytest.approx(roll, rel=0.05), name
        assert s["heading_deg"] == pytest.approx(heading, rel=0.05), name
        # The undulation's pitch and height changes add a little to the East error; 20 %.
        assert s["disp_e"] == pytest.approx(disp_e, rel=0.2), name
        # Nothing else: pitch and the along-track (North) error stay small.
        assert abs(s["pitch_deg"]) < 0.01, name
        assert abs(s["disp_n"]) < 0.05, name


def test_registers_and_wire_add_only_what_quantisation_explains(paper_run):
    """The bench's solution (through fakes, drivers, the service, the pty and the logger) against
    the same run's data levelled, fused and integrated offline the same way.

    What may differ: the ADIS16448's LSBs (0.04 °/s, 1/1200 g) — quantisation noise
    LSB/√12 per axis, halved by the four-unit mean: 0.0058 °/s per sample, an attitude random
    walk of 0.0058·0.01·√N ≈ 0.0015° after N = 700 cycles, 4σ ≈ 0.006°; its effect through
    gravity on velocity (g·δθ·t ≈ 0.004 m/s) and position (≈ 0.01 m); the chip's update instant
    (≤ 1.2 ms before the read) during the motion; float32 on the wire (1e-7 relative). Bounds:
    0.01°, 0.01 m/s, 0.05 m.
    """
    s = paper_run["solutions"]
    bench, offline = s["differential"]["final"], s["differential_offline"]["final"]
    for key in ("heading_deg", "pitch_deg", "roll_deg"):
        assert abs(bench[key] - offline[key]) < 0.01, (key, bench[key], offline[key])
    for key in ("vel_e", "vel_n", "vel_u"):
        assert abs(bench[key] - offline[key]) < 0.01, (key, bench[key], offline[key])
    for key in ("disp_e", "disp_n", "disp_u"):
        assert abs(bench[key] - offline[key]) < 0.05, (key, bench[key], offline[key])


def test_the_single_unit_contrast_is_the_papers_original_column(paper_run):
    # The paper preset's drift was fitted so that unit 1 alone lands near the paper's original
    # column on the undulation; over this short run it must already be far worse than four.
    s = paper_run["solutions"]
    for key in ("heading_deg", "pitch_deg", "roll_deg"):
        assert abs(s["original"]["final"][key]) > 5 * abs(s["differential"]["final"][key])


@pytest.mark.parametrize("argv, word", [
    (["--calibrate", "--align-s", "0"], "--calibrate"),
    (["--duration", "0"], "--duration"),
    (["--align-s", "-1"], "--align-s"),
    (["--baud", "0"], "--baud"),
    (["--seed", "-1"], "--seed must be ≥ 0, got -1"),
])
def test_bad_bench_options_are_one_line_exit_2(capsys, argv, word):
    assert main(["bench", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0]


@pytest.mark.parametrize("spec", ["3:stuck@20", "4:bias-step=0.5dps@17"])
def test_a_fault_after_the_end_of_the_run_is_a_usage_error(capsys, spec):
    # The default run: 1 s start-up, 2 s levelling, 14 s of the undulation = 17 s.
    assert main(["bench", "--quiet", "--fault", spec]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert repr(spec) in err[0] and "17 s" in err[0] and "end of the run" in err[0]


def test_the_documented_fault_examples_fall_inside_their_run():
    import re
    from pathlib import Path

    from firmware_py.bench import DEFAULT_ERRORS, DEFAULT_SCENARIO, make_inputs
    from firmware_py.integrity.faults import GRAMMAR, parse_fault_spec
    from firmware_py.sim import scenarios

    root = Path(__file__).resolve().parents[2]
    end_s = {DEFAULT_SCENARIO: make_inputs(DEFAULT_SCENARIO, DEFAULT_ERRORS, 0,
                                           align_s=2.0).end_s}
    texts = [(root / "README.md").read_text(), (root / "docs" / "BENCH.md").read_text(),
             GRAMMAR]
    specs = set()
    for t in texts:
        for m in re.finditer(r"\b\d:[a-z-]+(?:=[\w.]+)?@[\d.]+(?:-[\d.]+)?", t):
            # In a code block whose command names another scenario: inside that one's run.
            scenario = DEFAULT_SCENARIO
            if t.count("```", 0, m.start()) % 2:
                named = re.findall(r"--scenario (\S+)", t[t.rfind("```", 0, m.start()):m.start()])
                scenario = named[-1] if named else DEFAULT_SCENARIO
            specs.add((m.group(), scenario))
    assert len(specs) >= 5, specs
    for spec, scenario in specs:
        if scenario not in end_s:
            end_s[scenario] = float(scenarios.build(scenario, rate_hz=100.0,
                                                    static_lead_s=3.0).t_s[-1])
        assert parse_fault_spec(spec, n_units=4).start_s < end_s[scenario], (spec, scenario)


def test_a_dropped_unit_leaves_the_solution_within_2x_of_the_fault_free_run(capsys):
    # MPU-6050 turn-on biases of degrees per second and tens of mg per unit: with one fused
    # bias removed at start-up, dropping a unit let its share leak through (heading -66° and
    # 2.7 km after 30 s; with per-unit gyro biases only, 25 m horizontal and 32 m vertical
    # against 8 m and 0.8 m). With each unit's residuals held, the three left agree with the
    # four; the fault-free twin is the same run without the fault.
    r = _bench(capsys, "--scenario", "straight", "--chip", "mpu6050", "--errors", "mpu6050",
               "--calibrate", "--align-s", "10", "--duration", "40", "--fault", "3:dead@20",
               "--misalign", "1:0.5:x")
    got = r["solutions"]["differential"]["final"]
    ref = r["solutions_without_faults"]["differential"]["final"]
    assert abs(got["heading_deg"]) < 0.5
    assert math.hypot(got["disp_e"], got["disp_n"]) < 2 * math.hypot(ref["disp_e"], ref["disp_n"])
    assert abs(got["disp_u"]) < 2 * abs(ref["disp_u"])
