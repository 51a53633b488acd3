"""Per-unit residuals held against the fused solution (``Fusion.unit_residuals``,
``UnitResiduals``): they sum to zero, keep a dropout continuous, and each stand follows a
changed per-unit bias."""

import math

import numpy as np
import pytest

from firmware_py.nav import fusion as fu
from firmware_py.nav.errors import FusionError

ROT, ARM = fu.paper_layout()
R = np.array(ROT)
RATE = 100.0
G_B = np.array((0.0, 0.0, 9.80))  # body specific force at rest, level
W_B = np.array((0.0, 5.0e-5, 4.0e-5))  # Earth rate in body axes (rad/s), roughly


def misaligned_layout(seed=5, scale=0.01):
    rng = np.random.default_rng(seed)
    rot = []
    for rk in R:
        v = rng.normal(scale=scale, size=3)
        a = np.linalg.norm(v)
        k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / a
        rot.append((np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k) @ rk)
    return np.array(rot)


def lstsq_residuals(rot, z):
    """The residuals of z = H [x; c] by numpy's least squares: an independent solver."""
    h = np.vstack([np.hstack([rk, np.eye(3)]) for rk in rot])
    sol, *_ = np.linalg.lstsq(h, z.reshape(-1), rcond=None)
    return (z.reshape(-1) - h @ sol).reshape(len(rot), 3)


@pytest.mark.parametrize("layout", ["paper", "misaligned"])
def test_residuals_sum_to_zero_and_are_each_units_own_error(layout):
    rot = R if layout == "paper" else misaligned_layout()
    rng = np.random.default_rng(1)
    b = rng.normal(scale=0.05, size=(4, 3))  # per-unit accelerometer biases, m/s²
    c = np.array((0.2, -0.1, 0.3))  # common mode
    z = np.einsum("nij,j->ni", rot, G_B) + c + b
    fus = fu.Fusion(rot, ARM)
    eg, ea = fus.unit_residuals(z, z)
    e = np.array(ea)
    assert np.array(eg) == pytest.approx(e)
    np.testing.assert_allclose(e.sum(axis=0), 0, atol=1e-14)  # Σ e_k
    np.testing.assert_allclose(np.einsum("nji,nj->i", rot, e), 0, atol=1e-14)  # Σ R_kᵀ e_k
    np.testing.assert_allclose(e, lstsq_residuals(rot, z), atol=1e-13)
    if layout == "paper":
        # Closed form for Σ R_k = 0: e_k = b_k − R_k mean_j(R_jᵀ b_j) − mean_j(b_j).
        want = b - np.einsum("nij,j->ni", R, np.einsum("nji,nj->i", R, b) / 4) - b.mean(0)
        np.testing.assert_allclose(e, want, atol=1e-15)
    # Neither the force nor the common mode reaches them: only the per-unit biases do.
    np.testing.assert_allclose(e, fus.unit_residuals(b, b)[1], atol=1e-13)


def test_residuals_of_a_one_unit_array_are_zero_and_bad_input_is_named():
    fus = fu.Fusion(R[:1], ARM[:1])
    eg, ea = fus.unit_residuals([(1e-3, 2e-3, 3e-3)], [(0.1, 0.2, 9.8)])
    assert eg == ((0.0, 0.0, 0.0),) and max(map(abs, ea[0])) < 1e-15
    with pytest.raises(FusionError, match="expected 4 finite 3-vectors"):
        fu.Fusion(R, ARM).unit_residuals([(0, 0, 0)] * 3, [(0, 0, 0)] * 3)
    with pytest.raises(FusionError, match="min_samples"):
        fu.UnitResiduals(fus, min_samples=0, memory=10)


def static_samples(rot, bg, ba, k, rng, sg=1e-3, sa=5e-3):
    """k cycles of per-unit (gyro, accel) tuples at rest, biases (4,3) each, white noise."""
    g = np.einsum("nij,j->ni", rot, W_B)[:, None, :] + bg[:, None, :]
    a = np.einsum("nij,j->ni", rot, G_B)[:, None, :] + ba[:, None, :]
    g = g + rng.normal(scale=sg, size=(len(rot), k, 3))
    a = a + rng.normal(scale=sa, size=(len(rot), k, 3))
    return ([[tuple(g[n, i]) for n in range(len(rot))] for i in range(k)],
            [[tuple(a[n, i]) for n in range(len(rot))] for i in range(k)])


def stand(res, gs, as_):
    for g, a in zip(gs, as_):
        res.add(g, a)
    res.end_interval(True)


def mean_fused(fus, res, gs, as_, drop=None):
    out_w, out_f = [], []
    for g, a in zip(gs, as_):
        if drop is not None:
            g, a = list(g), list(a)
            g[drop] = a[drop] = None
        if res is not None:
            g, a = res.remove(g, a)
        fus.hold = drop is not None
        w, f = fus.fuse(g, a)
        out_w.append(w)
        out_f.append(f)
    return np.mean(out_w, axis=0), np.mean(out_f, axis=0)


@pytest.mark.parametrize("layout", ["paper", "misaligned"])
def test_a_dropout_is_continuous_with_the_residuals_held(layout):
    # MPU-6050-sized per-unit biases: 1 °/s and 50 mg per unit and axis.
    rot = R if layout == "paper" else misaligned_layout()
    rng = np.random.default_rng(2)
    bg = rng.normal(scale=math.radians(1.0), size=(4, 3))
    ba = rng.normal(scale=0.5, size=(4, 3))
    n_stand, n_test = 1000, 500
    gs, as_ = static_samples(rot, bg, ba, n_stand + 2 * n_test, rng)
    fus = fu.Fusion(rot, ARM, rate_hz=RATE)
    res = fu.UnitResiduals(fus, min_samples=100, memory=6000)
    stand(res, gs[:n_stand], as_[:n_stand])
    assert res.end_stand() and res.updates == 1
    mean_fused(fus, res, gs[:n_stand], as_[:n_stand])  # the common mode learned while all in
    w4, f4 = mean_fused(fus, res, gs[n_stand:n_stand + n_test], as_[n_stand:n_stand + n_test])
    w3, f3 = mean_fused(fus, res, gs[n_stand + n_test:], as_[n_stand + n_test:], drop=2)
    # Within noise: the residual's own error over the stand (σ/√n per unit) shared by 3, and
    # the two test windows' means (σ/√(n·units)).
    tol_w = 4 * 1e-3 * (1 / math.sqrt(n_stand) + 2 / math.sqrt(3 * n_test))
    tol_f = 4 * 5e-3 * (1 / math.sqrt(n_stand) + 2 / math.sqrt(3 * n_test))
    assert np.abs(w3 - w4).max() < tol_w
    assert np.abs(f3 - f4).max() < tol_f
    # Without the hold the fused vector jumps by the departed unit's share, −R_3ᵀ e_3 / 3
    # (closed form, paper layout), tens of times the noise.
    fus2 = fu.Fusion(rot, ARM, rate_hz=RATE)
    mean_fused(fus2, None, gs[:n_stand], as_[:n_stand])
    v4 = mean_fused(fus2, None, gs[n_stand:n_stand + n_test], as_[n_stand:n_stand + n_test])
    v3 = mean_fused(fus2, None, gs[n_stand + n_test:], as_[n_stand + n_test:], drop=2)
    if layout == "paper":
        eg, ea = fus2.unit_residuals(bg, ba)
        np.testing.assert_allclose(v3[0] - v4[0], -R[2].T @ np.array(eg[2]) / 3, atol=tol_w)
        np.testing.assert_allclose(v3[1] - v4[1], -R[2].T @ np.array(ea[2]) / 3, atol=tol_f)
    assert np.abs(v3[1] - v4[1]).max() > 20 * tol_f


def test_each_stand_follows_a_changed_unit_bias_and_motion_does_not_count():
    rng = np.random.default_rng(3)
    bg = rng.normal(scale=math.radians(1.0), size=(4, 3))
    ba = rng.normal(scale=0.5, size=(4, 3))
    fus = fu.Fusion(R, ARM, rate_hz=RATE)
    res = fu.UnitResiduals(fus, min_samples=100, memory=2000)
    noise = {"sg": 0.0, "sa": 0.0}
    gs, as_ = static_samples(R, bg, ba, 1000, rng, **noise)
    stand(res, gs, as_)
    assert res.end_stand() and res.weight == 1000
    e_old = np.array(fus.unit_residuals(bg, ba)[1])
    np.testing.assert_allclose(res.accel, e_old, atol=1e-12)
    # Unit 2's biases change (a power-cycled MPU keeps its slot but not its offsets).
    bg2, ba2 = bg.copy(), ba.copy()
    bg2[1] += math.radians(0.5)
    ba2[1] += (0.1, -0.2, 0.3)
    eg_new, ea_new = (np.array(x) for x in fus.unit_residuals(bg2, ba2))
    # Moving: a turn (every unit sees it through its own R_k) does not count.
    gm, am = static_samples(R, bg2 + np.einsum("nij,j->ni", R, (0, 0, 0.3)), ba2 + 1.0, 300,
                            rng, **noise)
    for g, a in zip(gm, am):
        res.add(g, a)
    assert not res.end_interval(False)  # no stand open: nothing changes
    np.testing.assert_allclose(res.accel, e_old, atol=1e-12)
    # A stand too short changes nothing; its cycles are dropped with it.
    gs, as_ = static_samples(R, bg2, ba2, 50, rng, **noise)
    stand(res, gs, as_)
    assert not res.end_interval(False)
    np.testing.assert_allclose(res.accel, e_old, atol=1e-12)
    # Three stands of 10 s, each closed by the first moving interval: the held value moves to
    # the new residual by the sample weights (held weight capped at the memory, 2000).
    want_g, want_a, w = np.array(res.gyro), e_old, 1000
    w4_before = None
    for _ in range(3):
        gs, as_ = static_samples(R, bg2, ba2, 1000, rng, **noise)
        stand(res, gs[:500], as_[:500])  # two intervals of one stand
        stand(res, gs[500:], as_[500:])
        w4_before = mean_fused(fus, res, gs[-10:], as_[-10:])
        assert res.end_interval(False)
        w = min(w, 2000)
        want_g = (w * want_g + 1000 * eg_new) / (w + 1000)
        want_a = (w * want_a + 1000 * ea_new) / (w + 1000)
        w += 1000
        np.testing.assert_allclose(res.gyro, want_g, atol=1e-12)
        np.testing.assert_allclose(res.accel, want_a, atol=1e-12)
        # The all-present fused solution does not move at an update.
        w4_after = mean_fused(fus, res, gs[-10:], as_[-10:])
        np.testing.assert_allclose(w4_after[0], w4_before[0], atol=1e-15)
        np.testing.assert_allclose(w4_after[1], w4_before[1], atol=1e-13)
    assert res.updates == 4
    # After 30 s of stands against a 20 s memory, (1/2)(2/3)(2/3) = 2/9 of the change is left,
    # and each further stand takes off a third of the rest.
    left = np.abs(np.array(res.accel) - ea_new).max() / np.abs(e_old - ea_new).max()
    assert left == pytest.approx(2 / 9, rel=1e-9)
