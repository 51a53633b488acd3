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
            update: bool = True, slip: float = 0.0, slip_from_s: float = 0.0,
            read_noise_m: float = 0.0, v_sd: float = 1e-5, events: list | None = None):
    """A body heading north at a constant ``speed`` (ideal samples), its odometer reading
    (1 + scale_error)× the distance (and ``slip`` more after ``slip_from_s``, with white noise
    of ``read_noise_m``; the filter is told ``noise_m``, its velocity's σ ``v_sd``); the residual handed to each distance update. Without ``update`` the
    distance is never applied and never re-referenced: the bare nominal. ``events`` gets
    (t, admitted, reason) at each exclusion and readmission."""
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
    cov[0, eskf.SLIP, eskf.SLIP] = p.odo_slip_sigma**2
    cov[0, eskf.VEL, eskf.VEL] = np.eye(3) * v_sd**2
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
    rng = np.random.default_rng(1)
    read = 0.0
    aided.aiding.odometer_distance = spy
    try:
        for k in range(1, intervals + 1):
            t = k * nav.epoch_s
            read += (1.0 + scale_error + (slip if t > slip_from_s else 0.0)) * speed * nav.epoch_s
            nav.epoch(gyro, accel, np.array([read + read_noise_m * rng.standard_normal()]))
            if not update:
                nav._odo_rebase[:] = False
            if events is not None and nav.odometer_changed[0]:
                events.append((t, bool(nav.odometer_ok[0]),
                               aided.ODOMETER_REASONS[nav.odometer_reason[0]]))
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
    # Ideal samples, a 2 % scale error: the estimate of scale + slip moves to the truth within
    # its own σ, which falls below the prior's (1.1 %; at a constant speed the scale is
    # told from a velocity error only as far as the velocity is known), and the residual stays
    # at the reading's noise.
    nav, seen = _cruise(0.1, 0.02, 120, noise_m=0.002)
    c = nav.cov[0]
    sd = math.sqrt(c[eskf.SCALE, eskf.SCALE] + c[eskf.SLIP, eskf.SLIP]
                   + 2.0 * c[eskf.SCALE, eskf.SLIP])
    total = float(nav.scale[0] + nav.slip[0])
    assert sd < 0.7 * math.hypot(0.01, 0.005)
    assert abs(total - 0.02) < 3.0 * sd and total > 0.01
    assert abs(seen[-1]) < 0.002


@pytest.mark.parametrize("slip", [0.0, 0.1])
def test_a_slip_far_beyond_its_prior_is_excluded_where_the_imu_holds_the_velocity(slip) -> None:
    # Ideal samples hold the velocity to 1 mm/s (its start σ): a 10 % slip of 0.1 m/s (10 mm/s,
    # twenty times the slip state's 0.5 %) shows in the distance innovations' windowed mean and
    # is excluded as a slip; without it (the same noise of 2 mm) the odometer is never excluded.
    # (5 % is not found within 100 s even here at the test's 1e-9; with the ADIS16448 preset the
    # filter's forward velocity σ is 2–2.5 mm/s and the velocity follows such a slip: AIDING.md
    # §2, "What it cannot see".)
    events: list = []
    _cruise(0.1, 0.0, 240, noise_m=0.002, slip=slip, slip_from_s=20.0, read_noise_m=0.002,
            v_sd=1e-3, events=events)
    if slip:
        assert events and events[0][1] is False and events[0][2] == "slip", events
        assert 20.0 < events[0][0] <= 40.0, events
    else:
        assert events == []
