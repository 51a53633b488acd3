"""The odometer's distance residual in the navigator (``Navigator.odo_x``, eskf state ξ): the
filter's forward distance of the contact point less the scale-corrected odometer's, against the
closed form for a constant-speed run with a scale error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.nav import aided, aiding, earth, eskf, strapdown
from firmware_py.nav import attitude as att

LAT = math.radians(34.0)


def _cruise(speed: float, scale_error: float, intervals: int, noise_m: float,
            update: bool = True):
    """A body heading north at a constant ``speed`` (ideal samples), its odometer reading
    (1 + scale_error)× the distance; the residual handed to each distance update. Without
    ``update`` the distance is never applied and never re-referenced: the bare nominal."""
    rate = 100.0
    q = att.quat_from_angles(0.0, 0.0, 0.0)
    w_ie = np.asarray(earth.earth_rate_n(LAT))
    g = earth.gravity(LAT, 0.0)
    state = strapdown.NavState(t_s=0.0, q=q, v_enu=(0.0, speed, 0.0), lat_rad=LAT, lon_rad=0.0,
                               h_m=0.0, d_enu=(0.0, 0.0, 0.0), gyro_prev_rps=tuple(w_ie),
                               accel_prev_mps2=(0.0, 0.0, g))
    p = eskf.FilterParams(gyro_noise=1e-6, accel_noise=1e-5, gyro_bias_sigma=0.0,
                          gyro_bias_tau_s=100.0, accel_bias_rw=0.0)
    cov = np.eye(eskf.N_STATES)[None] * 1e-10
    cov[0, eskf.SCALE, eskf.SCALE] = 1e-4
    cfg = aided.AidingConfig(kinds=frozenset({"odometer"}), odometer_noise_m=noise_m)
    nav = aided.Navigator([state], cov, p, cfg, rate, np.zeros((1, 3)), np.zeros((1, 3)),
                          odometer_m=np.zeros(1))
    c = nav.samples_per_epoch
    gyro = np.broadcast_to(w_ie, (1, c, 3)).copy()
    accel = np.broadcast_to([0.0, 0.0, g], (1, c, 3)).copy()
    seen = []
    orig = aiding.odometer_distance

    def spy(residual_m, *a):
        seen.append(float(residual_m[0]))
        return orig(residual_m, *a)

    apply = nav._apply
    if not update:
        nav._apply = lambda kind, z, h, var, active: (
            np.zeros(1, bool) if kind == "odometer" else apply(kind, z, h, var, active))
    aided.aiding.odometer_distance = spy
    try:
        for k in range(1, intervals + 1):
            nav.epoch(gyro, accel, np.array([(1.0 + scale_error) * speed * k * nav.epoch_s]))
            if not update:
                nav._odo_rebase[:] = False
    finally:
        aided.aiding.odometer_distance = orig
    return nav, np.array(seen)


def test_residual_grows_as_minus_scale_times_distance() -> None:
    # Without updates the residual is the closed form x(t) = v t − (1 + s) v t = −s v t: the
    # odometer's distance, not a differenced speed.
    speed, s, n = 0.1, 0.02, 20
    nav, seen = _cruise(speed, s, n, noise_m=0.002, update=False)
    t = nav.epoch_s * np.arange(1, n + 1)
    # (within 0.1 mm: the samples leave out the Coriolis term, 1e-5 m/s² here)
    assert seen == pytest.approx(-s * speed * t, abs=1e-4)


def test_distance_updates_learn_the_scale_of_a_cruise() -> None:
    # Ideal samples, a 2 % scale error, 2 mm reading noise: the scale estimate converges on
    # the truth, and the residual stays at the reading's noise.
    nav, seen = _cruise(0.1, 0.02, 120, noise_m=0.002)
    assert float(nav.scale[0] + nav.slip[0]) == pytest.approx(0.02, abs=2e-3)
    assert abs(seen[-1]) < 0.002
