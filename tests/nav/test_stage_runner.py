"""``aided.StageRunner``, the filter's one-stage-a-cycle schedule (the service's loop and
``navigate``): fed sample by sample it gives, interval by interval, what whole ``epoch`` calls
on the same samples give, and completes each interval when the schedule says."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.nav import aided, earth, eskf, strapdown
from firmware_py.nav import attitude as att

LAT = math.radians(34.0)
RATE = 100.0


def _navigator(filter_hz: float) -> aided.Navigator:
    """A body cruising north at 0.1 m/s with NHC and the odometer on."""
    w_ie = np.asarray(earth.earth_rate_n(LAT))
    g = earth.gravity(LAT, 0.0)
    state = strapdown.NavState(t_s=0.0, q=att.quat_from_angles(0.0, 0.0, 0.0),
                               v_enu=(0.0, 0.1, 0.0), lat_rad=LAT, lon_rad=0.0, h_m=0.0,
                               d_enu=(0.0, 0.0, 0.0), gyro_prev_rps=tuple(w_ie),
                               accel_prev_mps2=(0.0, 0.0, g))
    p = eskf.FilterParams(gyro_noise=1e-4, accel_noise=1e-3, gyro_bias_sigma=1e-5,
                          gyro_bias_tau_s=100.0, accel_bias_rw=1e-5)
    cov = np.eye(eskf.N_STATES)[None] * 1e-6
    cfg = aided.AidingConfig(kinds=frozenset({"nhc", "odometer"}), filter_rate_hz=filter_hz)
    return aided.Navigator([state], cov, p, cfg, RATE, np.zeros((1, 3)), np.zeros((1, 3)),
                           odometer_m=np.zeros(1))


def _samples(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(5)
    w_ie = np.asarray(earth.earth_rate_n(LAT))
    g = earth.gravity(LAT, 0.0)
    gyro = w_ie + 1e-3 * rng.standard_normal((n, 3))
    accel = np.array([0.0, 0.0, g]) + 1e-2 * rng.standard_normal((n, 3))
    odo = np.floor(np.arange(1, n + 1) * 0.1 / RATE / 1e-3) * 1e-3  # 1 mm counts
    return gyro, accel, odo


@pytest.mark.parametrize("filter_hz", [2.0, 50.0])  # 50 samples an interval; 2, fewer than stages
def test_the_runner_gives_what_whole_epochs_give(filter_hz):
    ref, nav = _navigator(filter_hz), _navigator(filter_hz)
    c = nav.samples_per_epoch
    n_ep = 6
    gyro, accel, odo = _samples(n_ep * c)
    want = []
    for e in range(n_ep):
        sl = slice(e * c, e * c + c)
        res = ref.epoch(gyro[None, sl], accel[None, sl], odo[e * c + c - 1:e * c + c])
        want.append((res, ref.states[0], ref.cov.copy()))
    got = []
    pushed = 0

    def done(res: aided.EpochResult) -> None:
        got.append((res, nav.states[0], nav.cov.copy(), pushed, runner.n))

    runner = aided.StageRunner(nav, done)
    for i in range(n_ep * c):
        pushed = i + 1
        runner.push(tuple(gyro[i]), tuple(accel[i]), odo[i])
    assert len(got) == n_ep - 1  # the last interval's stages are still pending
    runner.finish()
    assert len(got) == n_ep
    stages = None
    for e, ((r0, s0, p0), (r1, s1, p1, at, since)) in enumerate(zip(want, got, strict=True)):
        assert r1.t_s == r0.t_s
        np.testing.assert_array_equal(r1.acted, r0.acted)
        assert s1 == s0
        np.testing.assert_array_equal(p1, p0)
        if e == n_ep - 1:
            continue
        end = (e + 1) * c  # the push that filled the interval
        if c == 2:
            # More stages than cycles: the next fill finishes them, before its own start.
            assert (at, since) == (end + c, c)
        else:
            # One stage a push, the first in the filling one: the same number each interval.
            stages = at - end + 1 if stages is None else stages
            assert at - end + 1 == stages and since == at - end
    assert stages is None or 3 <= stages < c
