"""A session in which a unit drops out and the service's monitor excludes it, navigated offline:
bench with raw array frames → telemetry-log export (the missing samples marked, the exclusions
and the samples the service rejected in exclusions.csv) → shearer-ins navigate --every-sample equals the solution telemetry-log
recorded, within pose v2's quantisation (docs/BENCH.md)."""

import csv
import shutil

import numpy as np
import pytest

from firmware_py import recording
from firmware_py.cli import main as shearer_ins
from host.attitude import heading_pitch_roll_deg
from host.session import load_pose
from host.telemetry_log import main as telemetry_log
from protocol import FILTER_EPOCH

RUNS = {
    # The dropout run (MPU-6050 turn-on biases, calibrated levelling), unit 3 dead for
    # 4 s: its samples missing, then present but excluded for the monitor's 10 s probation.
    "straight": ["--scenario", "straight", "--chip", "mpu6050", "--errors", "mpu6050",
                 "--calibrate", "--align-s", "10", "--duration", "40", "--fault", "3:dead@20-24",
                 "--aiding", "zupt,nhc,odometer"],
    # Unit 3 saturated: the monitor rejects its samples for a few cycles before it excludes
    # the unit (no event for those: the pose frames' unit masks say it, exclusions.csv has
    # them as "rejected"); fused offline they would cost hundreds of metres.
    "rejected": ["--scenario", "straight", "--chip", "mpu6050", "--errors", "mpu6050",
                 "--calibrate", "--align-s", "10", "--duration", "40", "--fault",
                 "3:saturation@20-24", "--aiding", "zupt,nhc,odometer"],
    # Unit 3 out across the end of the maingate stand: the stand re-estimates the per-unit
    # residuals while the three others are fused (the service's UnitResiduals at its stages).
    "stand": ["--scenario", "longwall-pass", "--errors", "adis16448", "--duration", "75",
              "--fault", "3:dead@60-64", "--aiding", "zupt,nhc,odometer,fixes"],
}


def _largest_difference(session, trajectory):
    """Over the frames where the service landed a correction: per column the largest
    |offline − recorded| in float32 steps at the run's largest value, and the largest angle
    difference in degrees."""
    pose = load_pose(session)
    every = np.loadtxt(trajectory, delimiter=",", skiprows=1, ndmin=2)
    i = np.flatnonzero(((pose["flags"].astype(int) & FILTER_EPOCH) != 0)
                       & (pose["t_s"] <= every[-1, 0] + 1e-6))
    j = np.searchsorted(every[:, 0], pose["t_s"][i] - 1e-6)
    assert len(i) > 50 and np.allclose(every[j, 0], pose["t_s"][i], atol=1e-9, rtol=0)
    steps = {}
    for col, name in ((7, "d_e_m"), (8, "d_n_m"), (9, "d_u_m"), (4, "v_e_mps"), (5, "v_n_mps"),
                      (6, "v_u_mps")):
        rec = pose[name][i]
        ulp = float(np.spacing(np.float32(np.max(np.abs(rec)))))
        steps[name] = float(np.max(np.abs(every[j, col] - rec))) / ulp
    hpr = np.array([heading_pitch_roll_deg((pose["q0"][k], pose["q1"][k], pose["q2"][k],
                                            pose["q3"][k])) for k in i])  # fmt: skip
    dh = (every[j, 1] - hpr[:, 0] + 180.0) % 360.0 - 180.0
    angle = max(float(np.max(np.abs(dh))), float(np.max(np.abs(every[j, 2:4] - hpr[:, 1:3]))))
    return steps, angle


@pytest.mark.parametrize("run", RUNS)
def test_a_dropout_session_navigates_offline_to_the_recorded_solution(tmp_path, capsys, run):
    s, d = tmp_path / "S", tmp_path / "D"
    assert shearer_ins(["bench", "--quiet", "--raw-rate", "100", "--out", str(s), *RUNS[run]]) == 0
    capsys.readouterr()
    assert telemetry_log(["export", str(s / "session"), "--out", str(d)]) == 0
    err = capsys.readouterr().err
    assert "0 gaps" in err and "unit samples marked missing" in err, err
    # Unit 3 missing for the fault (or rejected), excluded and readmitted by the monitor.
    rows = list(csv.DictReader((d / "exclusions.csv").open()))
    ex = [r for r in rows if r["event"] != "rejected"]
    rejected = [float(r["t_s"]) for r in rows if r["event"] == "rejected"]
    assert [(r["unit"], r["event"]) for r in ex] == [("3", "excluded"), ("3", "readmitted")]
    assert bool(rejected) == (run == "rejected"), rows
    assert all(r["unit"] == "3" for r in rows)
    rec = recording.read(d)
    assert rec.present is not None and not rec.present[2].all() and rec.present[[0, 1, 3]].all()
    fused = rec.fused_mask()
    t_out, t_in = float(ex[0]["t_s"]), float(ex[1]["t_s"])
    inside = (rec.t_s >= t_out) & (rec.t_s < t_in)
    assert not fused[2, inside].any() and (rec.present[2] & inside).any()  # present, excluded
    want = rec.present[2] & ~np.isin(rec.t_s, rejected)
    assert np.array_equal(fused[2, ~inside], want[~inside]) and fused[[0, 1, 3]].all()

    assert shearer_ins(["navigate", str(d), "--every-sample", "--quiet",
                        "--out", str(tmp_path / "N")]) == 0
    steps, angle = _largest_difference(s / "session", tmp_path / "N" / "trajectory.csv")
    # Within one float32 step of the pose frame (it rounds by up to half of one), the angles
    # within a float32 quaternion's resolution (~1e-5°).
    assert max(steps.values()) <= 1.0 and angle < 2e-5, (steps, angle)

    # Without the exclusions (every present sample fused) the offline solution parts from the
    # recorded one by far more: what the exclusions carry is needed.
    shutil.copytree(d, tmp_path / "D2")
    (tmp_path / "D2" / "exclusions.csv").unlink()
    assert shearer_ins(["navigate", str(tmp_path / "D2"), "--every-sample", "--quiet",
                        "--out", str(tmp_path / "N2")]) == 0
    steps2, _ = _largest_difference(s / "session", tmp_path / "N2" / "trajectory.csv")
    assert max(steps2.values()) > 1e3, steps2
