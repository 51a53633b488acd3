"""The heading bound without fixes (sim/bounds.py) against a closed form, and the navigator's
own heading σ against the bound: a filter that reports less than the bound claims heading
information no measurement gives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.sim import aided
from firmware_py.sim.bounds import bound_from_timeline, heading_bound


def test_bound_matches_the_closed_form_of_a_stand_then_a_run():
    """A stand of S seconds measures b + m to arw²/S, but not how it splits (the turn-on b is far
    less certain than the in-run m); then T seconds of motion add the angle random walk, that
    residual times T, and the integral of the in-run bias's change from its value at the stand,
    m(0) unknown within its stationary σ (x = T/τ):
    Var ∫(m(t) − m(0)) dt = σ²(2τ²(x − 1 + e^(−x)) − 2Tτ(1 − e^(−x)) + T²)."""
    sig, tau, arw, h0 = math.radians(7.0) / 3600, 1000.0, math.radians(0.3) / 60, 0.002
    stand, run = 300, 1500
    still = np.r_[np.ones(stand, bool), np.zeros(run, bool)]
    got = bound_from_timeline(np.zeros(stand + run), still, sig, tau, arw, h0, 1.0)
    x = run / tau
    ou = sig**2 * (2 * tau**2 * (x - 1 + math.exp(-x)) - 2 * run * tau * (1 - math.exp(-x))
                   + run**2)
    want = h0**2 + arw**2 * run + (arw**2 / stand) * run**2 + ou
    assert math.radians(got["heading_deg"]) == pytest.approx(math.sqrt(want), rel=0.02)


def test_across_face_grows_as_heading_times_distance():
    """No bias, no noise: the survey's heading error alone turns D metres into D·δψ across."""
    v = np.full(1000, 0.2)
    got = bound_from_timeline(v, np.zeros(1000, bool), 1e-12, 100.0, 0.0, 0.01, 1.0,
                              turn_on_sd=0.0)
    assert got["across_m"] == pytest.approx(200.0 * 0.01, rel=1e-6)
    assert got["heading_deg"] == pytest.approx(math.degrees(0.01), rel=1e-9)


@pytest.mark.parametrize("preset", ["adis16448"])  # mpu6050 agrees too (1.00° against 1.00°)
def test_navigator_sigma_without_fixes_is_the_bound(preset):
    """longwall-pass without fixes, four units: the filter's final heading and across-face σ
    against the bound (the σ is the covariance's, a property of the model and the trajectory,
    so one seed; 10 Hz keeps it short). Below the bound the filter claims heading no
    measurement gives (the δv-form filter reported 1.50° against 2.18° for the ADIS16448);
    far above it, it throws away what the stops' bias measurements give."""
    res = aided.run("longwall-pass", preset, runs=1, rate_hz=10.0,
                    kinds=frozenset({"zupt", "nhc", "odometer"}), solutions=("differential",))
    sigma = res.sigma["differential"][0, -1]
    bound = heading_bound(preset, 4, "longwall-pass", 0.1)
    assert 0.95 * bound["heading_deg"] <= sigma[0] <= 1.2 * bound["heading_deg"]
    assert 0.95 * bound["across_m"] <= sigma[-1] <= 1.2 * bound["across_m"]
