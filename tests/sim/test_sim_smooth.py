"""The smoother on simulated motion: a short pass between two surveyed face ends (the
longwall pass in miniature), its recording against what the Navigator computed, perfect data
left alone, and ``navigate --smooth``."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from firmware_py import cli
from firmware_py.nav import attitude as att
from firmware_py.nav import eskf, smoother
from firmware_py.sim import aided, scenarios

ALL = frozenset({"zupt", "nhc", "odometer", "fixes"})
MINI = "mini-pass"
COLS = {name: i for name, i in aided._COLUMNS}


def _mini_pass() -> scenarios.Profile:
    # 30 s stand, 45.9 m at 0.15 m/s, 30 s stand, back at 0.2 m/s without a stop, 30 s stand
    # where it started (each ramp 0.45 m).
    b = scenarios.ProfileBuilder().stand(30.0)
    b.accelerate(0.15, 6.0).cruise(45.0).accelerate(0.0, 6.0)
    t_far = b.t_s + 15.0
    b.stand(30.0).accelerate(-0.2, 4.5).cruise(45.0).accelerate(0.0, 4.5).stand(30.0)
    return b.build(ends=(("maingate", 15.0), ("tailgate", t_far)))


@pytest.fixture(scope="module", autouse=True)
def mini_scenario():
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(scenarios._SCENARIOS, MINI, ("a 45 m face, there and back", _mini_pass))
        yield
    scenarios._PROFILE_CACHE.pop((MINI, None), None)


def _run(preset: str, runs: int, **kw) -> aided.AidedResult:
    return aided.run(MINI, preset, runs=runs, kinds=ALL, solutions=("differential",),
                     workers=1, smooth=True, **kw)


@pytest.fixture(scope="module")
def noisy() -> aided.AidedResult:
    return _run("adis16448", 8, seed=100)


def test_smoothed_errors_within_sigma_and_better_than_live_mid_pass(noisy) -> None:
    live, sm = noisy.err["differential"], noisy.err_smooth["differential"]
    sig_live, sig = noisy.sigma["differential"], noisy.sigma_smooth["differential"]
    assert len(noisy.mid_face) == 2  # the middle of the face, going and coming back
    for key in ("cross_track", "along_face", "disp_u", "heading_deg"):
        i = COLS[key]
        # The errors are those the smoothed σ says, over seeds and the whole pass.
        nrm = np.sqrt(np.mean((sm[..., i] / sig[..., i]) ** 2))
        assert 0.4 < nrm < 1.8, (key, nrm)
        assert np.mean(np.abs(sm[..., i]) > 4.0 * sig[..., i]) < 0.005, key
        assert np.all(sig[..., i] <= sig_live[..., i] * (1 + 1e-6) + 1e-9), key
        rms = lambda e: np.sqrt(np.mean(e**2))
        assert rms(sm[..., i]) < 0.7 * rms(live[..., i]), key  # over the whole pass
    # At the middle of the face: going, before the far end's fix has told the odometer's
    # scale and the heights; coming back, after 2 min without a stop (heading drift).
    going, back = noisy.mid_face
    for key, k in (("along_face", going), ("disp_u", going), ("cross_track", back)):
        i = COLS[key]
        rms_live = np.sqrt(np.mean(live[:, k, i] ** 2))
        rms_sm = np.sqrt(np.mean(sm[:, k, i] ** 2))
        assert rms_sm < 0.7 * rms_live, (key, rms_sm, rms_live)
        assert np.sqrt(np.mean(sig[:, k, i] ** 2)) < np.sqrt(np.mean(sig_live[:, k, i] ** 2))


def test_summary_reports_the_smoothed_solution(noisy) -> None:
    obj = aided.summary(noisy)
    sm = obj["solutions"]["differential"]["smoothed"]
    c = sm["cross_track"]
    assert c["rms_along_pass"] < c["live_rms_along_pass"]
    assert len(c["mid_face"]) == 2 and c["mid_face"][1]["rms"] < c["mid_face"][1]["live_rms"]
    assert 0.4 < c["normalised_rms"] < 1.8
    text = aided.format_summary(obj)
    assert "smoothed (RTS)" in text and "cross_track" in text.split("smoothed (RTS)")[1]


def test_ideal_data_stay_at_the_truth() -> None:
    res = _run("none", 1, odometer="ideal", heading_sd_deg=0.0, fix_sd_m=0.0)
    sm = res.err_smooth["differential"][0]
    assert np.abs(sm[:, 6:9]).max() < 0.01  # m
    assert np.abs(sm[:, 0:3]).max() < 0.001  # deg


def test_the_recording_is_what_the_filter_computed(monkeypatch) -> None:
    # Per interval: Φ, Q recomputed from the stored inputs give the filter's own prior
    # covariance from the stored posterior, and the summed feedback is the step from the
    # propagated nominal state to the one after the updates.
    made: list[smoother.Recorder] = []

    class Spy(smoother.Recorder):
        def __init__(self, nav):
            super().__init__(nav)
            self.nav, self.p_prior, self.d_prior, self.q_prior = nav, [], [], []
            made.append(self)

        def prior(self, *a):
            super().prior(*a)
            self.p_prior.append(self.nav.cov.copy())
            self.d_prior.append(self.nav.d.copy())
            self.q_prior.append(self.nav.q.copy())

        def posterior(self, nav):
            super().posterior(nav)
            self.nav = nav

    monkeypatch.setattr(smoother, "Recorder", Spy)
    _run("adis16448", 2, seed=7)
    rec = made[0]
    nom = rec.nominal()
    fixes = 0
    for k in range(1, len(rec)):
        phi, qd = rec.transition(k)
        p_pri = eskf.propagate(rec.posterior_cov(k - 1), phi, qd)
        # The recorder's transition ends with the interval's reset G (rotations of the
        # accelerometer bias block, nav.aided.bias_reset_rotation, and of the velocity block,
        # nav.aided.velocity_reset_rotation): the filter's prior turned by it.
        g = np.broadcast_to(np.eye(eskf.N_STATES), p_pri.shape).copy()
        g[:, eskf.BA, eskf.BA] = rec._reset[k].reshape(-1, 3, 3)
        g[:, eskf.VEL, eskf.VEL] = rec._v_reset[k].reshape(-1, 3, 3)
        np.testing.assert_allclose(np.einsum("rij,rjk->rik", g, g.transpose(0, 2, 1)),
                                   np.broadcast_to(np.eye(eskf.N_STATES), g.shape), atol=1e-12)
        # (atol: the rounding of P's largest entries, 1e-3 × 2e-16, where entries cancel)
        np.testing.assert_allclose(p_pri, g @ rec.p_prior[k] @ g.transpose(0, 2, 1), rtol=1e-8,
                                   atol=1e-17)
        dx = rec.feedback_sum(k)
        np.testing.assert_allclose(dx[:, eskf.POS], rec.d_prior[k] - nom["d"][:, k],
                                   atol=1e-12)
        # q⁺ = rot(−ε) q⁻ for the interval's ε; several updates' rotations add to first order
        # (what is left is of the order of their products, ½ Σ_{i<j} ε_i × ε_j: for the three
        # updates of a moving interval at most 1.5 × the square of the step).
        q_step = att.quat_mul_array(rec.q_prior[k], att.quat_conj_array(nom["q"][:, k]))
        eps = 2.0 * q_step[:, 1:] * np.sign(q_step[:, :1])
        np.testing.assert_allclose(eps, dx[:, eskf.ATT],
                                   atol=1e-9 + 1.5 * np.abs(dx[:, eskf.ATT]).max() ** 2)
        fixes += int(np.abs(dx[:, eskf.POS]).max() > 0.01)
    assert fixes >= 2  # the face-end fixes are among them


def test_navigate_smooth(tmp_path, capsys) -> None:
    rec = tmp_path / "rec"
    assert cli.main(["simulate", "--scenario", MINI, "--errors", "adis16448", "--seed", "3",
                     "--calibrate", "0", "--export", str(rec)]) == 0
    fwd, smo = tmp_path / "fwd", tmp_path / "smo"
    capsys.readouterr()
    assert cli.main(["navigate", str(rec), "--out", str(fwd), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    assert cli.main(["navigate", str(rec), "--out", str(smo), "--smooth"]) == 0
    err = capsys.readouterr().err
    assert "forward filter: 100 %" in err and "smoother: 100 %" in err and "(smoothed)" in err

    def load(p):
        with p.open() as fh:
            rows = list(csv.reader(fh))
        return rows[0], np.array(rows[1:], dtype=float)

    head_f, f = load(fwd / "trajectory.csv")
    head_s, s = load(smo / "trajectory.csv")
    _, truth = load(rec / "truth.csv")
    assert head_f == head_s and f.shape == s.shape
    np.testing.assert_array_equal(f[:, 0], s[:, 0])  # the same rows, one per interval
    np.testing.assert_array_equal(f[:, 17], s[:, 17])  # chainage: the forward odometer's
    assert np.all(s[:, 10:17] <= f[:, 10:17] * (1 + 1e-6) + 1e-9)  # smoothed σ ≤ forward σ
    idx = np.searchsorted(truth[:, 0], s[:, 0] - 1e-6)
    for col, tcol in ((7, 10), (8, 11), (9, 12)):  # d_e, d_n, d_u
        err_s = np.abs(s[:, col] - truth[idx, tcol])
        assert np.all(err_s < 4.0 * s[:, col + 3] + 0.01), col
    # Along the face (it runs north) and in height the live solution learns the odometer's
    # scale and the heights only at the far end's fix; the smoothed one has it all along.
    for col, tcol in ((8, 11), (9, 12)):
        err_f = np.abs(f[:, col] - truth[idx, tcol])
        err_s = np.abs(s[:, col] - truth[idx, tcol])
        assert err_s.max() < 0.5 * err_f.max(), col


@pytest.mark.parametrize("args", [["--smooth"], ["--scale-rw", "1e-5"],
                                  ["--aiding", "zupt", "--scale-rw", "-1"]])
def test_simulate_smooth_options_are_checked(args, capsys) -> None:
    rc = cli.main(["simulate", "--scenario", "shuttle", "--errors", "none", *args])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "--" in err
