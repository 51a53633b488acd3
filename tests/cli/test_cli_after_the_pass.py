"""The after-the-pass chain on the bench (docs/BENCH.md): bench with raw array frames →
telemetry-log export → shearer-ins navigate → shearer-ins profile, on a short longwall pass; and
the recorded solution matches navigate's of the exported data within pose v2's quantisation."""

import csv
import math

import numpy as np

from firmware_py.cli import main as shearer_ins
from host.attitude import heading_pitch_roll_deg
from host.session import load_pose
from host.telemetry_log import main as telemetry_log
from protocol import FILTER_EPOCH

AIDING = "zupt,nhc,odometer,fixes"


def _ulp32(x: float) -> float:
    """One float32 step at ``x``: the pose frame's resolution there."""
    return float(np.spacing(np.float32(abs(x))))


def test_bench_export_navigate_profile_and_the_recorded_solution_matches_offline(
        tmp_path, capsys):
    s, d, n, p = (tmp_path / x for x in "SDNP")
    # 60 s of stand at the maingate (the fix), then about 5 m of cutting.
    assert shearer_ins(["bench", "--quiet", "--scenario", "longwall-pass", "--errors",
                        "adis16448", "--aiding", AIDING, "--duration", "100", "--raw-rate",
                        "100", "--out", str(s)]) == 0
    capsys.readouterr()
    assert telemetry_log(["export", str(s), "--out", str(d)]) == 0
    err = capsys.readouterr().err
    assert "0 gaps" in err, err
    assert shearer_ins(["navigate", str(d), "--aiding", AIDING, "--out", str(n)]) == 0
    assert shearer_ins(["navigate", str(d), "--aiding", AIDING, "--every-sample", "--quiet",
                        "--out", str(tmp_path / "every")]) == 0
    assert shearer_ins(["profile", str(n / "trajectory.csv"), "--min-pass", "0.01",
                        "--out", str(p)]) == 0
    capsys.readouterr()
    rows = list(csv.DictReader((p / "pass-01" / "profile.csv").open()))
    assert len(rows) > 3 and float(rows[-1]["chainage_m"]) > 3.0

    # The solution telemetry-log recorded against navigate's of the same data. The service
    # lands each interval's correction a few cycles after the interval's end (its filter work
    # is spread over cycles), in the frame flagged FILTER_EPOCH: from there on it is on the
    # corrected track, which navigate --every-sample writes for every sample.
    pose = load_pose(s)
    every = np.loadtxt(tmp_path / "every" / "trajectory.csv", delimiter=",", skiprows=1,
                       ndmin=2)
    per_interval = np.loadtxt(n / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)
    ends = np.searchsorted(every[:, 0], per_interval[:, 0])
    assert np.array_equal(every[ends], per_interval)  # its interval ends are the default rows
    landed = np.flatnonzero(((pose["flags"].astype(int) & FILTER_EPOCH) != 0)
                            & (pose["t_s"] <= every[-1, 0] + 1e-6))
    assert len(landed) >= len(per_interval) - 2
    j = np.searchsorted(every[:, 0], pose["t_s"][landed] - 1e-6)
    assert np.allclose(every[j, 0], pose["t_s"][landed], atol=1e-9, rtol=0)
    traj, i = every[j], landed
    for col, name in ((7, "d_e_m"), (8, "d_n_m"), (9, "d_u_m"), (4, "v_e_mps"), (5, "v_n_mps"),
                      (6, "v_u_mps")):
        rec = pose[name][i]
        # One float32 step at the run's largest value: the frame rounds by up to half of it,
        # and navigate's batch fusion and the loop's per-cycle one differ far below it.
        bound = _ulp32(np.max(np.abs(rec)))
        assert np.all(np.abs(traj[:, col] - rec) <= bound), name
    assert np.max(np.abs(pose["d_n_m"][i])) > 3.0  # the machine moved
    hpr = np.array([heading_pitch_roll_deg((pose["q0"][k], pose["q1"][k], pose["q2"][k],
                                            pose["q3"][k])) for k in i])  # fmt: skip
    dh = (traj[:, 1] - hpr[:, 0] + 180.0) % 360.0 - 180.0
    # A float32 quaternion resolves 6e-8 per component: ~1e-5° of angle.
    assert np.max(np.abs(dh)) < 2e-5 and np.max(np.abs(traj[:, 2:4] - hpr[:, 1:3])) < 2e-5
    assert math.isfinite(float(traj[-1, 16]))
