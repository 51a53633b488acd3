"""The error-state filter's algebra against closed forms (nav.eskf)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.nav import earth, eskf
from firmware_py.nav.errors import NavInputError

LAT = math.radians(34.0)


def _params(**kw: float) -> eskf.FilterParams:
    base = {"gyro_noise": 0.0, "accel_noise": 0.0, "gyro_bias_sigma": 0.0,
            "gyro_bias_tau_s": 100.0, "accel_bias_rw": 0.0, "odo_scale_rw": 0.0}
    base.update(kw)
    return eskf.FilterParams(**base)


def _at_rest(dt: float, p: eskf.FilterParams) -> tuple[np.ndarray, np.ndarray]:
    c = np.eye(3)[None]
    g = earth.gravity(LAT, 0.0)
    return eskf.transition(c, np.array([[0.0, 0.0, g]]), np.zeros((1, 3)), np.array([LAT]),
                           np.zeros(1), dt, p)


def test_scalar_update_is_the_closed_form_kalman_update() -> None:
    # One measured state of variance P, measurement variance R: gain P/(P+R), posterior PR/(P+R).
    cov = np.diag(np.arange(1.0, eskf.N_STATES + 1.0))[None]
    h = np.zeros((1, 1, eskf.N_STATES))
    h[0, 0, 4] = 1.0
    z = np.array([[0.3]])
    u = eskf.update(cov, z, h, np.array([2.0]), np.array([True]), 1e-9)
    p, r = cov[0, 4, 4], 2.0
    assert u.applied[0]
    assert u.dx[0, 4] == pytest.approx(p / (p + r) * 0.3, rel=1e-12)
    assert u.cov[0, 4, 4] == pytest.approx(p * r / (p + r), rel=1e-12)
    assert np.delete(u.dx[0], 4) == pytest.approx(np.zeros(eskf.N_STATES - 1))
    assert u.nis[0] == pytest.approx(0.3**2 / (p + r))


def test_gate_rejects_with_the_stated_probability() -> None:
    rng = np.random.default_rng(1)
    n, m, prob = 20000, 2, 0.05
    cov = np.broadcast_to(np.eye(eskf.N_STATES) * 0.5, (n, eskf.N_STATES, eskf.N_STATES)).copy()
    h = np.zeros((n, m, eskf.N_STATES))
    h[:, 0, 0] = 1.0
    h[:, 1, 1] = 1.0
    var = np.array([0.25, 0.25])
    z = rng.standard_normal((n, m)) * math.sqrt(0.75)  # innovations drawn from S = HPHᵀ + R
    u = eskf.update(cov, z, h, var, np.ones(n, dtype=bool), prob)
    rejected = u.gated.mean()
    assert abs(rejected - prob) < 4 * math.sqrt(prob * (1 - prob) / n)
    assert np.all(u.cov[u.gated] == cov[u.gated])  # a rejected update changes nothing
    assert np.all(u.dx[u.gated] == 0.0)


def test_inactive_runs_are_left_alone() -> None:
    cov = np.stack([np.eye(eskf.N_STATES)] * 2)
    h = np.zeros((2, 1, eskf.N_STATES))
    h[:, 0, 0] = 1.0
    u = eskf.update(cov, np.array([[1.0], [1.0]]), h, np.array([1.0]), np.array([True, False]),
                    1e-6)
    assert u.applied.tolist() == [True, False]
    assert np.array_equal(u.cov[1], cov[1]) and not u.dx[1].any()


def test_tilt_error_follows_the_schuler_loop() -> None:
    # A tilt error at rest oscillates with ω_s = √(g/R): ε(t) = ε0 cos ω_s t (Earth rate aside).
    g = earth.gravity(LAT, 0.0)
    rm, rn = earth.radii(LAT)
    ws = math.sqrt(g / math.sqrt(rm * rn))
    dt = 1.0
    phi, _ = _at_rest(dt, _params())
    x = np.zeros(eskf.N_STATES)
    x[6] = 1e-4  # ε_E
    period = 2 * math.pi / ws
    quarter = round(period / 4 / dt)
    xs = [x]
    for _ in range(2 * quarter):
        xs.append(phi[0] @ xs[-1])
    # After a quarter period the tilt has gone into velocity: |δv_N| = ε0 √(gR).
    assert abs(xs[quarter][6]) < 0.05 * 1e-4
    assert abs(xs[quarter][4]) == pytest.approx(1e-4 * g / ws, rel=0.05)
    assert xs[2 * quarter][6] == pytest.approx(-1e-4, rel=0.05)


def test_vertical_channel_diverges_as_cosh() -> None:
    # δḧ = (2g/R) δh: δh(t) = δh0 cosh(t √(2g/R)).
    g = earth.gravity(LAT, 0.0)
    rm, rn = earth.radii(LAT)
    k = math.sqrt(2 * g / math.sqrt(rm * rn))
    phi, _ = _at_rest(1.0, _params())
    x = np.zeros(eskf.N_STATES)
    x[2] = 1.0
    for _ in range(1200):
        x = phi[0] @ x
    # Coriolis couples the vertical to the east channel and slows the growth by ~(2Ω cosL/k)².
    assert x[2] == pytest.approx(math.cosh(1200 * k), rel=5e-3)


def test_process_noise_integrates_to_a_random_walk() -> None:
    # Velocity variance from white accelerometer noise N over T: N² T (tilt and Schuler aside).
    n = 1e-3
    phi, qd = _at_rest(0.5, _params(accel_noise=n))
    cov = np.zeros((1, eskf.N_STATES, eskf.N_STATES))
    for _ in range(200):
        cov = eskf.propagate(cov, phi, qd)
    assert cov[0, 3, 3] == pytest.approx(n * n * 100.0, rel=0.02)


@pytest.mark.parametrize("field,value", [("gyro_noise", -1.0), ("gyro_bias_tau_s", 0.0),
                                         ("gate_prob", 1.5), ("accel_noise", math.nan),
                                         ("odo_slip_tau_s", 0.0), ("odo_slip_sigma", -0.1)])
def test_bad_parameters_name_the_field(field: str, value: float) -> None:
    with pytest.raises(NavInputError, match=field):
        _params(**{field: value})


def _rot(v: np.ndarray) -> np.ndarray:
    """exp([v×]), Rodrigues."""
    a = float(np.linalg.norm(v))
    k = eskf.skew(v / a)
    return np.eye(3) + math.sin(a) * k + (1.0 - math.cos(a)) * (k @ k)


def _log(c: np.ndarray) -> np.ndarray:
    """The rotation vector of rotation matrix c (angle below π)."""
    a = math.acos(max(-1.0, min(1.0, 0.5 * (np.trace(c) - 1.0))))
    w = 0.5 * np.array([c[2, 1] - c[1, 2], c[0, 2] - c[2, 0], c[1, 0] - c[0, 1]])
    return w * (a / math.sin(a) if a > 1e-12 else 1.0)


def test_transition_against_the_nonlinear_strapdown() -> None:
    # Two strapdown runs over one interval, the truth and an estimate started off by a small
    # error state x0 and fed samples with bias errors: the error state at the end, formed from
    # its definitions (ε = log(ĈCᵀ), ξ_v = v̂ − ĈCᵀv, δr = d̂ − d), must be Φ x0. A fast,
    # accelerating and turning machine makes the ξ_v form's terms large: −[v̂×]ε into position,
    # [v̂̇×]ε and −[v̂×]Ĉδb_g into velocity (the δv form's Φ is 60 % off the position's
    # change here, 20 % off the velocity's).
    from firmware_py.nav import attitude as att
    from firmware_py.nav import strapdown

    rate, k = 100.0, 10
    dt = k / rate
    g = earth.gravity(LAT, 100.0)
    q0 = att.quat_from_angles(0.4, 0.05, -0.03)
    c0 = np.asarray(att.dcm_from_quat(q0))
    v0 = np.array([3.0, -4.0, 0.5])
    w_b = np.array([0.02, -0.01, 0.05])
    f_b = c0.T @ np.array([0.4, 0.3, g - 0.1])  # 0.5 m/s² horizontal, 0.1 down
    x0 = np.zeros(eskf.N_STATES)
    x0[eskf.POS] = [0.2, -0.1, 0.05]
    x0[eskf.VEL] = [1e-3, -2e-3, 5e-4]
    x0[eskf.ATT] = [2e-4, -1e-4, 3e-4]
    x0[eskf.BG] = [1e-4, 2e-4, -1.5e-4]
    x0[eskf.BA] = [2e-3, -1e-3, 1e-3]
    rm, rn = earth.radii(LAT)
    dc0 = _rot(x0[eskf.ATT])

    def run(q, v, lat, lon, h, d, gyro, acc):
        st = strapdown.NavState(t_s=0.0, q=q, v_enu=tuple(v), lat_rad=lat, lon_rad=lon,
                                h_m=h, d_enu=tuple(d), gyro_prev_rps=tuple(gyro),
                                accel_prev_mps2=tuple(acc))
        hist = strapdown.integrate(st, np.tile(gyro, (k, 1)), np.tile(acc, (k, 1)), 1 / rate)
        return (np.asarray(att.dcm_from_quat(hist.q[-1])), hist.v_enu[-1], hist.d_enu[-1],
                hist.lat_rad[-1], hist.h_m[-1])

    c1, v1, d1, _, _ = run(q0, v0, LAT, 0.0, 100.0, np.zeros(3), w_b, f_b)
    q_hat = att.quat_from_dcm(dc0 @ c0)
    acc_hat = f_b - x0[eskf.BA]
    c1h, v1h, d1h, lat1h, h1h = run(
        q_hat, dc0 @ v0 + x0[eskf.VEL], LAT + x0[1] / (rm + 100.0),
        x0[0] / ((rn + 100.0) * math.cos(LAT)), 100.0 + x0[2], x0[eskf.POS],
        w_b - x0[eskf.BG], acc_hat)
    dc1 = c1h @ c1.T
    x1 = x0.copy()
    x1[eskf.POS] = d1h - d1
    x1[eskf.VEL] = v1h - dc1 @ v1
    x1[eskf.ATT] = _log(dc1)
    # The filter's nominal at the interval's end (``Navigator.epoch_stages``).
    phi, _ = eskf.transition(c1h[None], (c1h @ acc_hat)[None], v1h[None], np.array([lat1h]),
                             np.array([h1h]), dt, _params())
    pred = phi[0] @ x0
    for blk in (eskf.POS, eskf.VEL, eskf.ATT):
        change = np.linalg.norm(x1[blk] - x0[blk])
        assert np.linalg.norm(pred[blk] - x1[blk]) < 0.01 * change, blk


def test_delta_v_covariance_is_that_of_the_sampled_velocity_errors() -> None:
    # Draw (ξ_v, ε) from a covariance about a nominal v̂, form the truth from the definition,
    # v = exp(−[ε×])(v̂ − ξ_v), and compare the sample covariance of δv = v̂ − v (and its
    # cross term with ε) with delta_v_cov's.
    rng = np.random.default_rng(7)
    v_hat = np.array([0.12, -0.15, 0.01])
    a = rng.standard_normal((6, 6)) * np.r_[1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 2e-2][:, None]
    p6 = a @ a.T
    cov = np.eye(eskf.N_STATES) * 1e-6
    cov[3:9, 3:9] = p6
    xs = rng.multivariate_normal(np.zeros(6), p6, size=40000)
    dv = np.array([v_hat - _rot(-x[3:]) @ (v_hat - x[:3]) for x in xs])
    emp = np.cov(np.c_[dv, xs[:, 3:]].T)
    want = eskf.delta_v_cov(cov[None], v_hat[None])[0][3:9, 3:9]
    sd = np.sqrt(np.diag(want))
    # Sampling error of a covariance over 40000 draws: ≈ 1 % of σ_i σ_j.
    assert np.all(np.abs(emp - want) < 0.03 * np.outer(sd, sd))
    assert not np.allclose(want[0:3, 0:3], p6[0:3, 0:3], rtol=0.1)  # the conversion matters


def test_odometer_residual_grows_as_scale_times_distance() -> None:
    # A constant scale error δs at a constant forward speed v: the residual of the distance
    # the odometer reads grows as ξ(t) = δs v t / (1 + ŝ), and its variance as (v t σ_s)²/(1+ŝ)²
    # (the slip the same, decaying with its τ), whatever the interval.
    from firmware_py.nav import aiding

    v, s_hat, ds, dm, dt, n = 0.15, 0.01, 0.004, 0.003, 0.5, 40
    tau = 60.0
    p = _params(odo_slip_sigma=0.0, odo_slip_tau_s=tau)
    h_fwd = np.zeros((1, eskf.N_STATES))
    h_fwd[0, 4] = 1.0  # the forward velocity error: δv_N (body y = north)
    row = aiding.odometer_residual_rate(h_fwd, np.array([s_hat]), np.array([v]))
    c = np.eye(3)[None]
    g = earth.gravity(LAT, 0.0)
    phi, qd = eskf.transition(c, np.array([[0.0, 0.0, g]]), np.array([[0.0, v, 0.0]]),
                              np.array([LAT]), np.zeros(1), dt, p, row)
    x = np.zeros(eskf.N_STATES)
    x[eskf.SCALE], x[eskf.SLIP] = ds, dm
    cov = np.zeros((1, eskf.N_STATES, eskf.N_STATES))
    cov[0, eskf.SCALE, eskf.SCALE] = 1e-4
    for _ in range(n):
        x = phi[0] @ x
        cov = eskf.propagate(cov, phi, qd)
    t = n * dt
    slip_area = dm * tau * (1.0 - math.exp(-t / tau))  # ∫ δm e^{−t/τ} dt
    assert x[eskf.ODO] == pytest.approx(v * (ds * t + slip_area) / (1.0 + s_hat), rel=1e-4)
    assert cov[0, eskf.ODO, eskf.ODO] == pytest.approx((v * t * 0.01 / (1 + s_hat)) ** 2,
                                                       rel=1e-9)


def test_a_rebased_residual_forgets_its_value_and_starts_with_the_reading_noise() -> None:
    from firmware_py.nav import aiding

    p = _params()
    h_fwd = np.zeros((2, eskf.N_STATES))
    row = aiding.odometer_residual_rate(h_fwd, np.zeros(2), np.zeros(2))
    c = np.broadcast_to(np.eye(3), (2, 3, 3))
    g = earth.gravity(LAT, 0.0)
    phi, qd = eskf.transition(c, np.tile([0.0, 0.0, g], (2, 1)), np.zeros((2, 3)),
                              np.full(2, LAT), np.zeros(2), 0.5, p, row,
                              np.array([True, False]), 4e-6)
    cov = np.broadcast_to(np.eye(eskf.N_STATES) * 1e-2, (2, eskf.N_STATES, eskf.N_STATES))
    new = eskf.propagate(cov.copy(), phi, qd)
    assert new[0, eskf.ODO, eskf.ODO] == pytest.approx(4e-6)
    assert new[1, eskf.ODO, eskf.ODO] == pytest.approx(1e-2)


def test_slip_is_a_gauss_markov_state() -> None:
    p = _params(odo_slip_sigma=0.005, odo_slip_tau_s=60.0)
    phi, qd = _at_rest(0.5, p)
    cov = np.zeros((1, eskf.N_STATES, eskf.N_STATES))
    for _ in range(2000):  # 1000 s ≫ τ: the stationary variance
        cov = eskf.propagate(cov, phi, qd)
    assert math.sqrt(cov[0, eskf.SLIP, eskf.SLIP]) == pytest.approx(0.005, rel=0.01)
    assert phi[0, eskf.SLIP, eskf.SLIP] == pytest.approx(math.exp(-0.5 / 60.0), rel=1e-6)


def _nhc_rows(n: int, c: np.ndarray) -> np.ndarray:
    """The NHC residuals' rows of F for a body at ``c`` (n,3,3), contact point at the origin."""
    from firmware_py.nav import aiding

    _, h = aiding.body_velocity(np.zeros((n, 3)), c, np.zeros((n, 3)), np.zeros(3))
    return h[:, ::2]


def test_nhc_residuals_follow_the_position_error_in_body_axes() -> None:
    # A level machine heading north at constant speed, no attitude error: the residuals are
    # the contact point's displacement error across (east = body x) and up (body z) since
    # their reference, so δr − ζ keeps its start value while a velocity error moves both
    # (a conservation of the two rows, whatever the interval; to the 10 nm the transport
    # rate's turn of the attitude error, −[v̂×]ε, gives over 100 s).
    v, dt, n = 0.15, 0.5, 200
    c = np.eye(3)[None]
    g = earth.gravity(LAT, 0.0)
    phi, _ = eskf.transition(c, np.array([[0.0, 0.0, g]]), np.array([[0.0, v, 0.0]]),
                             np.array([LAT]), np.zeros(1), dt, _params(), nhc_rows=_nhc_rows(1, c))
    x = np.zeros(eskf.N_STATES)
    x[0], x[2] = 0.01, -0.02  # position error at the reference
    x[3], x[5] = 2e-4, -1e-4  # velocity error east, up
    start = x[[0, 2]] - x[eskf.NHC]
    for _ in range(n):
        x = phi[0] @ x
    assert x[[0, 2]] - x[eskf.NHC] == pytest.approx(start, rel=0.0, abs=1e-7)
    # ... and the residuals grew by the velocity error times the time (to the Coriolis terms
    # over 100 s; up also the gravity gradient's 2g/R δr_U, 2 %).
    assert x[eskf.NHC.start] == pytest.approx(2e-4 * n * dt, rel=2e-3)
    assert x[eskf.NHC.start + 1] == pytest.approx(-1e-4 * n * dt, rel=3e-2)


def test_rebased_nhc_residuals_forget_their_value_and_start_with_the_wobble() -> None:
    c = np.broadcast_to(np.eye(3), (2, 3, 3))
    g = earth.gravity(LAT, 0.0)
    phi, qd = eskf.transition(c, np.tile([0.0, 0.0, g], (2, 1)), np.zeros((2, 3)),
                              np.full(2, LAT), np.zeros(2), 0.5, _params(),
                              nhc_rows=_nhc_rows(2, c), nhc_rebase=np.array([True, False]),
                              nhc_rebase_var=9e-6)
    cov = np.zeros((2, eskf.N_STATES, eskf.N_STATES))
    for k in (3, 4, 5, eskf.NHC.start, eskf.NHC.start + 1):
        cov[:, k, k] = 1e-2
    new = eskf.propagate(cov, phi, qd)
    i, j = eskf.NHC.start, eskf.NHC.start + 1
    # ζ's increment over the interval is the velocity error's: 1e-2 × (0.5 s)² on top.
    assert new[0, i, i] == pytest.approx(9e-6 + 1e-2 * 0.25, rel=1e-6)
    assert new[1, j, j] == pytest.approx(1e-2 + 1e-2 * 0.25, rel=1e-6)
    assert new[0, i, j] == pytest.approx(0.0, abs=1e-12)
