"""The aided filter on simulated motion: no harm to perfect data, stand-still only when the
machine stands, σ believable over seeds, and the offline ``navigate`` command."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import shutil

import numpy as np
import pytest

from firmware_py import cli
from firmware_py.nav import aided as nav_aided
from firmware_py.sim import aided, rack, scenarios
from firmware_py.sim import errors as sim_errors
from firmware_py.sim import odometer as sim_odometer

ALL = frozenset({"zupt", "nhc", "odometer", "fixes"})
LEAD_S = 30.0


def test_ideal_data_stays_on_the_reference() -> None:
    # Perfect sensors, odometer and heading: the filter must not move the solution.
    res = aided.run("shuttle", "none", kinds=frozenset({"zupt", "nhc", "odometer"}),
                    odometer="ideal", heading_sd_deg=0.0, static_lead_s=LEAD_S,
                    solutions=("differential",))
    err = res.err["differential"][0]
    assert np.abs(err[:, 6:9]).max() < 0.01  # m
    assert np.abs(err[:, 0]).max() < 0.001  # deg


def test_stand_still_is_declared_only_while_the_machine_stands(monkeypatch) -> None:
    # The inertial test alone would fire through a constant-speed cruise; with the odometer
    # the filter's ZUPTs all fall where the reference stands.
    seen: list[tuple[float, np.ndarray]] = []
    orig = nav_aided.Navigator.epoch

    def spy(self, g, a, o=None):
        r = orig(self, g, a, o)
        seen.append((r.t_s, r.standing.copy()))
        return r

    monkeypatch.setattr(nav_aided.Navigator, "epoch", spy)
    aided.run("shuttle", "mpu6050", runs=2, kinds=frozenset({"zupt", "nhc", "odometer"}),
              static_lead_s=LEAD_S, solutions=("differential",), workers=1)
    truth = scenarios.build("shuttle", static_lead_s=LEAD_S)
    speed = np.linalg.norm(truth.v_enu, axis=1)
    chain = truth.chainage_m
    standing_truth = []
    for t, standing in seen:
        i = round(t * truth.rate_hz)
        lo = max(0, i - 100)  # the odometer's stand-still window, 1 s
        # Allowed only where no count could have shown the motion: less than one 1 mm count
        # of travel in the window (a slow start, before its first count).
        moved = np.ptp(chain[lo:i + 1])
        assert not (standing.any() and moved >= 1e-3), f"ZUPT at t={t:.1f} s, {moved} m moved"
        standing_truth.append(speed[lo:i + 1].max() == 0.0)
    flagged = np.array([s.all() for _, s in seen])
    # ...and it does find the stands (all but the first interval or two of each).
    assert flagged.sum() >= 0.9 * (np.sum(standing_truth) - 3 * 2 * 2)


def test_reported_sigma_matches_the_errors_over_seeds() -> None:
    res = aided.run("shuttle", "adis16448", runs=20, kinds=frozenset({"zupt", "nhc", "odometer"}),
                    static_lead_s=LEAD_S, solutions=("differential",))
    err, sig = res.err["differential"], res.sigma["differential"]
    e, s = err[:, -1], sig[:, -1]
    nrms = {name: math.sqrt(np.mean((e[:, col] / s[:, col]) ** 2))
            for col, name in ((0, "heading"), (6, "east"), (7, "north"), (8, "up"))}
    for name in ("heading", "north", "up"):
        assert 0.5 < nrms[name] < 1.6, f"{name}: normalised RMS {nrms[name]:.2f} over 20 seeds"
    # Across this back-and-forth track the heading error largely cancels, and the filter's σ
    # stays cautious there (0.5 measured); it must never be overconfident.
    assert nrms["east"] < 1.8, f"east: normalised RMS {nrms['east']:.2f} over 20 seeds"
    # Pitch and roll over the whole run: the shuttle never rotates, so the levelled tilt and
    # the horizontal accelerometer bias stay one unobservable direction (nav.eskf) and the
    # tilt σ may not fall below what the levelling gives, the fused turn-on bias over g
    # (0.57°; measured 0.50° at the least, what the gyro's drift and its observation leave;
    # without the feedback's bias reset, nav.aided.bias_reset_rotation, it fell to 0.33° while the
    # errors grew to 1°, error/σ RMS 2.8).
    model = sim_errors.get_preset("adis16448")
    level_deg = math.degrees(aided.turn_on_accel_sd(model, 4) / 9.80)
    for col, name in ((1, "pitch"), (2, "roll")):
        assert sig[:, :, col].min() > 0.8 * level_deg, (
            f"{name}: σ fell to {sig[:, :, col].min():.3f}° below the levelling's {level_deg:.3f}°")
        ratio = math.sqrt(np.mean((err[:, :, col] / sig[:, :, col]) ** 2))
        assert 0.6 < ratio < 1.5, f"{name}: normalised RMS {ratio:.2f} over 20 seeds"


def test_simulate_aiding_table_and_json(capsys) -> None:
    rc = cli.main(["simulate", "--scenario", "shuttle", "--errors", "mpu6050",
                   "--aiding", "zupt,nhc,odometer", "--runs", "2", "--json"])
    assert rc == 2  # the shuttle starts moving at once: no stand for the alignment
    assert "moves within the first" in capsys.readouterr().err


def test_bench_calibration_takes_out_a_units_mounting_error() -> None:
    # Unit 1 turned 0.5° about z against its configured mounting, perfect sensors. Gravity
    # fixes the mountings only up to one common rotation; the calibration's gauge is the
    # plate's mean frame, so every corrected unit reads the body vector turned by the chordal
    # mean Q of the four mountings' errors: R_z(−φ), tan φ = sin 0.5° / (cos 0.5° + 3).
    from firmware_py.nav import fusion
    from firmware_py.sim import errors, evaluate

    rot = np.asarray(fusion.paper_layout()[0])
    true_rot, _ = evaluate.misaligned(fusion.paper_layout(), 0, 0.5, "z")
    rng = np.random.default_rng(3)
    w = rng.normal(0.0, 0.1, (40, 3))
    f = rng.normal(0.0, 1.0, (40, 3)) + [0.0, 0.0, 9.8]
    g = np.einsum("uij,nj->uni", true_rot, w)
    a = np.einsum("uij,nj->uni", true_rot, f)
    _, _, gc, ac = errors.apply_detailed(g, a, "none", rng, 100.0)
    cg, ca = aided._calibrated(g, a, "none", (gc, ac), true_rot, rot, seed=0)
    a5 = math.radians(0.5)
    phi = math.atan2(math.sin(a5), math.cos(a5) + 3.0)
    q = np.array([[math.cos(phi), math.sin(phi), 0.0], [-math.sin(phi), math.cos(phi), 0.0],
                  [0.0, 0.0, 1.0]])
    for k in range(4):
        np.testing.assert_allclose(cg[k], w @ (rot[k] @ q).T, atol=1e-9)
        np.testing.assert_allclose(ca[k], f @ (rot[k] @ q).T, atol=1e-7)
    before = np.degrees(np.arccos(np.clip(np.sum(g[0] * (w @ rot[0].T), 1)
                                          / np.sum(w * w, 1), -1, 1)))
    assert before.max() > 0.1  # the uncorrected unit really was off


def test_calibrated_needs_aiding(capsys) -> None:
    rc = cli.main(["simulate", "--scenario", "shuttle", "--errors", "adis16448",
                   "--calibrated"])
    err = capsys.readouterr().err
    assert rc == 2 and "--calibrated applies to --aiding only" in err


def test_simulate_aiding_refuses_an_unknown_kind(capsys) -> None:
    rc = cli.main(["simulate", "--scenario", "longwall-pass", "--errors", "mpu6050",
                   "--aiding", "zupt,gps"])
    err = capsys.readouterr().err
    assert rc == 2 and "'gps'" in err and len(err.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def recording_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    rc = cli.main(["simulate", "--scenario", "shuttle", "--errors", "adis16448",
                   "--calibrate", str(LEAD_S), "--export", str(out)])
    assert rc == 0
    return out


def test_navigate_a_recording(recording_dir, tmp_path) -> None:
    out = tmp_path / "nav"
    rc = cli.main(["navigate", str(recording_dir), "--out", str(out),
                   "--aiding", "zupt,nhc,odometer"])
    assert rc == 0
    with (out / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    with (recording_dir / "truth.csv").open() as fh:
        truth = list(csv.DictReader(fh))
    last, ref = rows[-1], truth[-1]
    assert float(last["t_s"]) == pytest.approx(float(ref["t_s"]), abs=0.5)
    err = math.hypot(float(last["d_e"]) - float(ref["d_e"]), float(last["d_n"]) - float(ref["d_n"]))
    sd = math.hypot(float(last["sd_d_e"]), float(last["sd_d_n"]))
    assert err < max(0.5, 4 * sd)
    assert list(rows[0])[:10] == ["t_s", "heading_deg", "pitch_deg", "roll_deg", "v_e", "v_n",
                                  "v_u", "d_e", "d_n", "d_u"]


def test_navigate_without_odometer_refuses_zupt(recording_dir, tmp_path, capsys) -> None:
    bare = tmp_path / "bare"
    bare.mkdir()
    meta = json.loads((recording_dir / "meta.json").read_text())
    (bare / "meta.json").write_text(json.dumps(meta))
    for k in range(1, 5):
        (bare / f"unit{k}.csv").write_bytes((recording_dir / f"unit{k}.csv").read_bytes())
    # --quiet: no progress lines, so the error is all there is on stderr.
    rc = cli.main(["navigate", str(bare), "--out", str(tmp_path / "o"), "--aiding", "zupt",
                   "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "odometer" in err and len(err.strip().splitlines()) == 1


def test_navigate_refuses_a_sample_with_no_unit_fused(recording_dir, tmp_path, capsys) -> None:
    # The service holds its solution in a cycle with no unit usable: not reproduced offline,
    # so navigate names the sample rather than bridging it.
    d = tmp_path / "all-out"
    shutil.copytree(recording_dir, d)
    t = (d / "unit1.csv").read_text().split("\n", 1502)[1501].split(",")[0]
    (d / "exclusions.csv").write_text("t_s,unit,event\n" + "".join(
        f"{t},{k},rejected\n" for k in range(1, 5)))
    rc = cli.main(["navigate", str(d), "--out", str(tmp_path / "o"), "--aiding", "nhc",
                   "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert f"unit1.csv line 1502: t_s {float(t)!r}: no unit present and admitted" in err


def test_height_and_across_sigma_stay_bounded_on_a_cruise_and_match_the_spread(
        monkeypatch) -> None:
    # A 180 s cruise at 3 m/min (9.5 m), noise-only units (`paper`), a perfect odometer and
    # survey but the rack's 3 mm wobble: what holds height (and across-track) is the NHC. Its
    # residuals are positions, so the σ stays bounded, where the velocity NHC's white noise
    # (σ_v per interval) grew as σ_v √(Δt t): 1.9 cm at 2 mm/s by the end. The σ against the
    # spread of 20 seeds' errors (the truth's own wobble, not the filter's model), with the
    # wobble's knots 1 cm apart, so that the filter's intervals (2.5 cm of travel) see
    # independent values, as its white measurement noise says (at the default 0.25 m the
    # values are correlated over ten intervals here and height error/σ is 1.8: AIDING.md §5).
    # Height minus its residual is constant, and the residual's reference, the wobble where
    # the machine set off, is never seen again: the height σ tends to √(σ_0² + σ_w²), σ_0 the
    # alignment's 1 mm, σ_w the wobble's 3 mm.
    monkeypatch.setattr(rack, "WOBBLE_STEP_M", 0.01)
    model = dataclasses.replace(sim_odometer.get("ideal"), wobble_sd=0.003)
    res = aided.run("straight", "paper", runs=20, kinds=frozenset({"zupt", "nhc", "odometer"}),
                    odometer=model, heading_sd_deg=0.0, static_lead_s=LEAD_S,
                    solutions=("differential",), workers=1)
    err, sig = res.err["differential"], res.sigma["differential"]
    k_mid = int(np.argmin(np.abs(res.t_s - (LEAD_S + 70.0))))  # a third into the cruise
    up_end = float(np.sqrt(np.mean(sig[:, -1, 8] ** 2)))
    assert up_end == pytest.approx(math.sqrt(0.001**2 + 0.003**2), rel=0.1)
    mid = float(np.sqrt(np.mean(sig[:, k_mid, 8] ** 2)))
    assert up_end < 1.05 * mid, f"up: σ grew from {mid:.4f} to {up_end:.4f} m"
    # Across, the heading's drift (unobservable) times the distance adds to it: not bounded,
    # but believable.
    for col, name in ((8, "up"), (10, "across")):
        ratio = math.sqrt(np.mean((err[:, -1, col] / sig[:, -1, col]) ** 2))
        assert 0.6 < ratio < 1.5, f"{name}: normalised RMS {ratio:.2f} over 20 seeds"
