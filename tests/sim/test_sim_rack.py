"""The rack's wobble (``sim.rack``) in the truth: consistent, bounded, what the NHC sees."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.nav import attitude as att
from firmware_py.nav import fusion, strapdown
from firmware_py.sim import inverse, rack, scenarios


@pytest.fixture(scope="module")
def moved() -> tuple[scenarios.Trajectory, scenarios.Trajectory]:
    truth = scenarios.build("straight", static_lead_s=2.0)  # no turn: body axes = nav axes
    return truth, rack.wobbled(truth, 0.003, np.random.default_rng(3))


def test_the_wobble_is_a_bounded_deviation_of_the_stated_size(moved) -> None:
    truth, w = moved
    c = att.dcm_from_quat_array(truth.q)
    dev = np.einsum("kji,kj->ki", c, w.d_enu - truth.d_enu)  # body axes, less the start's
    moving = np.linalg.norm(truth.v_enu, axis=1) > 0.0
    assert np.abs(dev[:, 1]).max() < 1e-12  # never along the track
    sd = dev[moving][:, ::2].std(axis=0)
    assert 0.0025 < sd.min() and sd.max() < 0.0035  # 3 mm, over 9.5 m of knots 5 cm apart
    assert np.abs(dev).max() < 6 * 0.003 * math.sqrt(2.0)  # bounded: no random walk
    # Standing, the machine still stands exactly still.
    assert np.all(w.v_enu[~moving] == 0.0)


def test_the_wobbled_truth_is_one_trajectory_with_its_imu_samples(moved) -> None:
    # The strapdown fed the wobbled truth's ideal body outputs reproduces its position (a
    # round trip: the wobble's velocity and acceleration are the derivatives of its position,
    # and the IMU samples those of the whole motion); without the wobble in the samples it
    # would be the wobble's millimetres off. (What is left, 25 µm over 200 s, is the 100 Hz
    # integration of the wobble's accelerations: at 400 Hz it is 3 µm.)
    truth, w = moved
    base = inverse.body_outputs(truth)
    g, a = inverse.body_outputs(w)[0], inverse.body_outputs(w)[2]
    s0 = strapdown.NavState(0.0, tuple(w.q[0]), tuple(w.v_enu[0]), float(w.lat_rad[0]),
                            float(w.lon_rad[0]), float(w.h_m[0]), (0.0, 0.0, 0.0),
                            tuple(g[0]), tuple(a[0]))
    hist = strapdown.integrate_many(s0, g[None, 1:], a[None, 1:], 1.0 / w.rate_hz)
    assert np.abs(hist.d_enu[0] - w.d_enu).max() < 5e-5
    hist0 = strapdown.integrate_many(s0, g[None, 1:], base[2][None, 1:], 1.0 / w.rate_hz)
    assert np.abs(hist0.d_enu[0] - w.d_enu).max() > 1e-3
    # The units' samples: the ideal outputs plus the wobble's change are the wobbled truth's.
    rot, arm = (np.asarray(x, dtype=float) for x in fusion.paper_layout())
    g0, a0 = inverse.unit_outputs(truth, rot, arm)
    dg, da = rack.unit_output_change(base, w, rot)
    g1, a1 = inverse.unit_outputs(w, rot, arm)
    assert np.abs(g0 + dg - g1).max() < 1e-12 and np.abs(a0 + da - a1).max() < 1e-9


def test_no_wobble_is_the_truth_itself() -> None:
    truth = scenarios.build("climb")
    assert rack.wobbled(truth, 0.0, np.random.default_rng(0)) is truth
    assert math.isfinite(rack.WOBBLE_STEP_M)
