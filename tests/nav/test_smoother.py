"""The RTS smoother: a linear-Gaussian toy against the batch least-squares solution (the
smoothed mean and covariance in closed form), the sequential-updates-with-feedback recording
against one combined update, and the recorder against what the Navigator computed."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_py.nav import eskf, smoother

N = eskf.N_STATES
GATE = 1e-12  # nothing in the toy is gated


def _spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    a = rng.standard_normal((n, n))
    return scale * (a @ a.T / n + 0.1 * np.eye(n))


def _toy(seed: int = 3, runs: int = 2, e_n: int = 18):
    """A random linear system of N states, two measurement groups per interval, run through
    a feedback filter made of ``eskf.propagate``/``eskf.update`` (the Navigator's steps)."""
    rng = np.random.default_rng(seed)
    phis = [np.eye(N) + 0.15 * rng.standard_normal((N, N)) / np.sqrt(N) for _ in range(e_n)]
    qs = [_spd(rng, N, 0.05) for _ in range(e_n)]
    hs = [(rng.standard_normal((3, N)), rng.standard_normal((2, N))) for _ in range(e_n)]
    var = (np.full(3, 0.2), np.full(2, 0.5))
    p0 = _spd(rng, N, 1.0)
    x0_hat = np.zeros((runs, N))
    truth = np.empty((runs, e_n, N))
    ys = []
    x = x0_hat + rng.multivariate_normal(np.zeros(N), p0, size=runs)
    for k in range(e_n):
        x = x @ phis[k].T + rng.multivariate_normal(np.zeros(N), qs[k], size=runs)
        truth[:, k] = x
        ys.append(tuple(x @ h.T + rng.standard_normal((runs, len(v))) * np.sqrt(v)
                        for h, v in zip(hs[k], var, strict=True)))
    # The forward feedback filter: nominal x̂, error state zero after every update.
    xh, cov = x0_hat.copy(), np.broadcast_to(p0, (runs, N, N)).copy()
    post, dxs, nominal, priors = [], [], [], []
    for k in range(e_n):
        xh = xh @ phis[k].T
        cov = eskf.propagate(cov, np.broadcast_to(phis[k], cov.shape),
                             np.broadcast_to(qs[k], cov.shape))
        priors.append((xh.copy(), cov.copy()))
        dsum = np.zeros((runs, N))
        for h, v, y in zip(hs[k], var, ys[k], strict=True):
            hh = np.broadcast_to(h, (runs,) + h.shape)
            u = eskf.update(cov, xh @ h.T - y, hh, v, np.ones(runs, bool), GATE)
            assert u.applied.all()
            xh, cov = xh - u.dx, u.cov
            dsum += u.dx
        post.append(cov.copy())
        dxs.append(dsum)
        nominal.append(xh.copy())
    return {"phis": phis, "qs": qs, "hs": hs, "var": var, "p0": p0, "x0_hat": x0_hat, "ys": ys,
            "post": post, "dxs": dxs, "nominal": np.stack(nominal, 1), "priors": priors,
            "truth": truth, "runs": runs}


def _batch(t: dict, run: int) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares over x_init, x_0 … x_{E−1} at once: (means (E,19), covariance
    of the stacked x_0 … x_{E−1})."""
    e_n = len(t["phis"])
    m = (e_n + 1) * N
    info = np.zeros((m, m))
    vec = np.zeros(m)

    def add(rows: np.ndarray, cols: slice | list, y: np.ndarray, w: np.ndarray) -> None:
        # residual y − A x with A placed at cols; information AᵀWA, AᵀWy
        a = np.zeros((len(y), m))
        a[:, cols] = rows
        info[:] += a.T @ w @ a
        vec[:] += a.T @ w @ y

    blk = lambda i: slice(i * N, (i + 1) * N)
    add(np.eye(N), blk(0), t["x0_hat"][run], np.linalg.inv(t["p0"]))
    for k in range(e_n):
        a = np.zeros((N, m))
        a[:, blk(k + 1)] = np.eye(N)
        a[:, blk(k)] = -t["phis"][k]
        w = np.linalg.inv(t["qs"][k])
        info += a.T @ w @ a
        for h, v, y in zip(t["hs"][k], t["var"], t["ys"][k], strict=True):
            add(h, blk(k + 1), y[run], np.diag(1.0 / v))
    cov = np.linalg.inv(info)
    mean = cov @ vec
    return mean[N:].reshape(e_n, N), cov[N:, N:]


def _rts(t: dict):
    r = t["runs"]
    return smoother.rts(
        len(t["post"]),
        lambda k: (np.broadcast_to(t["phis"][k], (r, N, N)),
                   np.broadcast_to(t["qs"][k], (r, N, N))),
        lambda k: t["post"][k],
        lambda k: t["dxs"][k],
    )


def test_rts_equals_batch_least_squares() -> None:
    t = _toy()
    corr, sig, cpos = _rts(t)
    smoothed = t["nominal"] - corr  # the forward nominal corrected by its smoothed error
    for run in range(t["runs"]):
        mean, cov = _batch(t, run)
        np.testing.assert_allclose(smoothed[run], mean, atol=1e-8 * np.abs(mean).max())
        sd = np.sqrt(np.diag(cov)).reshape(-1, N)
        np.testing.assert_allclose(sig[run], sd, rtol=1e-7)
        np.testing.assert_allclose(cpos[run, 4], cov[4 * N:4 * N + 3, 4 * N:4 * N + 3],
                                   rtol=1e-7, atol=1e-12)
    # The last interval's smoothed estimate is the forward one; earlier ones are not.
    assert np.all(corr[:, -1] == 0.0) and np.abs(corr[:, 0]).max() > 1e-3


def test_smoother_needs_the_feedback_of_each_interval() -> None:
    # Without the intervals' feedback the backward pass has nothing to carry back.
    t = _toy()
    t["dxs"] = [np.zeros_like(d) for d in t["dxs"]]
    corr, _, _ = _rts(t)
    assert np.all(corr == 0.0)
    mean, _ = _batch(t, 0)
    assert np.abs(t["nominal"][0, 0] - mean[0]).max() > 1e-2


def test_smoothed_sigma_never_exceeds_the_forward_sigma() -> None:
    t = _toy(seed=5)
    _, sig, _ = _rts(t)
    fwd = np.stack([eskf.sigma(p) for p in t["post"]], 1)
    assert np.all(sig <= fwd * (1 + 1e-9))
    assert np.all(sig[:, :-1].mean() < fwd[:, :-1].mean())


def test_sequential_updates_with_feedback_equal_one_combined_update() -> None:
    # What the recorder keeps per interval (the last covariance and the summed feedback) is
    # the outcome of one update with all of the interval's measurements stacked.
    t = _toy(seed=7, e_n=4)
    k = 2
    xh_prior, cov_prior = t["priors"][k]
    h = np.concatenate(t["hs"][k])
    y = np.concatenate(t["ys"][k], axis=1)
    var = np.concatenate(t["var"])
    r = t["runs"]
    u = eskf.update(cov_prior, xh_prior @ h.T - y, np.broadcast_to(h, (r,) + h.shape), var,
                    np.ones(r, bool), GATE)
    np.testing.assert_allclose(t["dxs"][k], u.dx, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(t["post"][k], u.cov, rtol=1e-8, atol=1e-12)


def test_packed_covariance_round_trip() -> None:
    p = _spd(np.random.default_rng(1), N, 2.0)[None]
    assert smoother.pack_sym(p).shape == (1, N * (N + 1) // 2)
    assert np.array_equal(smoother.unpack_sym(smoother.pack_sym(p)), p)


def test_no_interval_is_an_error() -> None:
    with pytest.raises(ValueError, match="no filter interval"):
        smoother.rts(0, None, None, None)  # type: ignore[arg-type]
