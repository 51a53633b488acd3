"""Backward Rauch–Tung–Striebel smoother for the feedback error-state filter (docs/AIDING.md §7).

The forward filter (``nav.aided.Navigator``) zeroes its error state after every update by
feeding the estimate into the nominal state, so the smoother works on the errors of the
*forward nominal state after feedback*, x⁺_k, in the filter's convention (estimate minus
truth, ``nav.eskf``). Per filter interval k the ``Recorder`` keeps

* the inputs of ``eskf.transition`` (the propagated nominal: Ĉ, fⁿ, v, latitude, height, the
  odometer's and the NHC's residuals' rows of F and whether they restarted) and the
  attitude's wander (``aided.tilt_turn_noise``), from which Φ_k and Q_k are computed again
  here, exactly as the filter did;
* the posterior covariance P⁺_k after all of the interval's updates (upper triangle);
* the interval's feedback Δ_k, the sum of the corrections its sequential updates fed back.
  With feedback between them, sequential updates equal one combined update whose estimate is
  Δ_k (each later update is predicted from the state the earlier ones corrected), so
  x⁺_k = x⁻_k corrected by Δ_k, and the error of x⁻_k is that of x⁺_k plus Δ_k;
* x⁺_k itself (position, velocity, attitude, biases, odometer scale, slip and residual, the
  NHC residuals, chainage).

Backward, from the last interval (where the smoothed estimate is the forward one, δx_s = 0):

    P⁻_{k+1} = Φ_{k+1} P⁺_k Φ_{k+1}ᵀ + Q_{k+1}          (the filter's own prior)
    C_k      = P⁺_k Φ_{k+1}ᵀ (P⁻_{k+1})⁻¹
    δx_s,k   = C_k (δx_s,{k+1} + Δ_{k+1})                  (the forward estimate at k is 0)
    P_s,k    = (I − C_k Φ_{k+1}) P⁺_k (I − C_k Φ_{k+1})ᵀ + C_k (Q_{k+1} + P_s,{k+1}) C_kᵀ

(the last is P⁺ + C (P_s − P⁻) Cᵀ written as a sum of positive semi-definite terms). The
smoothed state is x⁺_k corrected by δx_s,k with the filter's own feedback (``aided.feed_back``).
Pure numpy, batched over R runs like the filter.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from firmware_py.nav import aided, eskf

N = eskf.N_STATES
_TRIU = np.triu_indices(N)
# The nominal state's arrays, in the order stored, and their widths.
NOMINAL = (("q", 4), ("v", 3), ("d", 3), ("lat", 1), ("lon", 1), ("h", 1), ("bg", 3),
           ("mg", 3), ("ba", 3), ("scale", 1), ("slip", 1), ("odo_x", 1), ("nhc_x", 2),
           ("chainage_m", 1))


def pack_sym(cov: np.ndarray) -> np.ndarray:
    """(..., N, N) symmetric → (..., N(N+1)/2), its upper triangle."""
    return cov[..., _TRIU[0], _TRIU[1]]


def unpack_sym(packed: np.ndarray) -> np.ndarray:
    """(..., N(N+1)/2) → (..., N, N), the inverse of ``pack_sym``."""
    out = np.empty(packed.shape[:-1] + (N, N))
    out[..., _TRIU[0], _TRIU[1]] = packed
    out[..., _TRIU[1], _TRIU[0]] = packed
    return out


class Recorder:
    """What the smoother needs of each filter interval of a ``Navigator`` (module doc).

    Set ``navigator.recorder = Recorder(navigator)`` before the first interval; the navigator
    then calls ``prior``, ``feedback`` and ``posterior`` every interval. About 3.3 kB (420
    numbers) per run and interval (a 62-minute pass at 2 Hz: 25 MB per run).
    """

    def __init__(self, nav: aided.Navigator) -> None:
        self.r = nav.r
        self.params = nav.params
        self.epoch_s = nav.epoch_s
        self.odo_var = nav._odo_var
        self.nhc_var = nav._nhc_var
        self.t_s: list[float] = []
        self._trans: list[np.ndarray] = []
        self._cov: list[np.ndarray] = []
        self._dx: list[np.ndarray] = []
        self._nom: list[np.ndarray] = []
        self._dx_now = np.zeros((self.r, N))
        self._reset: list[np.ndarray] = []
        self._reset_now = np.broadcast_to(np.eye(3), (self.r, 3, 3)).copy()
        self._v_reset: list[np.ndarray] = []
        self._v_reset_now = self._reset_now.copy()

    def prior(self, c_bn: np.ndarray, f_n: np.ndarray, v: np.ndarray, lat: np.ndarray,
              h: np.ndarray, odo_row: np.ndarray | None = None,
              odo_rebase: np.ndarray | None = None, turn: np.ndarray | None = None,
              nhc_rows: np.ndarray | None = None, nhc_rebase: np.ndarray | None = None) -> None:
        """The interval's ``eskf.transition`` inputs and the attitude error's wander variance
        ``turn`` (``aided.tilt_turn_noise``); starts the interval's feedback sum."""
        row = np.zeros((self.r, N)) if odo_row is None else odo_row
        reb = np.zeros(self.r) if odo_rebase is None else odo_rebase.astype(float)
        trn = np.zeros((self.r, 2)) if turn is None else turn
        rows = np.zeros((self.r, 2 * N)) if nhc_rows is None else nhc_rows.reshape(self.r, -1)
        nreb = np.zeros(self.r) if nhc_rebase is None else nhc_rebase.astype(float)
        self._trans.append(np.concatenate(
            (c_bn.reshape(self.r, 9), f_n, v, lat[:, None], h[:, None], row, reb[:, None],
             trn, rows, nreb[:, None]), axis=1))
        self._dx_now = np.zeros((self.r, N))
        self._reset_now = np.broadcast_to(np.eye(3), (self.r, 3, 3)).copy()
        self._v_reset_now = self._reset_now.copy()

    def feedback(self, dx: np.ndarray, bias_rot: np.ndarray, vel_rot: np.ndarray) -> None:
        """One update's feedback ``dx`` and the rotations it gave the accelerometer bias
        error (``aided.bias_reset_rotation``) and the velocity error
        (``aided.velocity_reset_rotation``)."""
        self._dx_now = self._dx_now + dx
        self._reset_now = bias_rot @ self._reset_now
        self._v_reset_now = vel_rot @ self._v_reset_now

    def posterior(self, nav: aided.Navigator) -> None:
        """The interval's end: P⁺, the summed feedback and the nominal state after it."""
        self.t_s.append(nav.t_s)
        self._cov.append(pack_sym(nav.cov))
        self._dx.append(self._dx_now)
        self._reset.append(self._reset_now.reshape(self.r, 9))
        self._v_reset.append(self._v_reset_now.reshape(self.r, 9))
        self._nom.append(np.concatenate(
            [np.asarray(getattr(nav, k), dtype=float).reshape(self.r, w) for k, w in NOMINAL],
            axis=1))

    def __len__(self) -> int:
        return len(self._cov)

    def transition(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(Φ_k, Q_k), (R,N,N) each, as the filter computed them for interval k, followed by
        the interval's reset G (``aided.bias_reset_rotation`` and ``aided.velocity_reset_rotation``,
        a linear change of the error's coordinates): (GΦ, GQGᵀ), so that the prior is in
        the posterior's coordinates."""
        x = self._trans[k]
        j = 20 + 3 * N  # after the attitude's wander and the NHC rows
        phi, qd = eskf.transition(x[:, 0:9].reshape(self.r, 3, 3), x[:, 9:12], x[:, 12:15],
                                  x[:, 15], x[:, 16], self.epoch_s, self.params,
                                  x[:, 17:17 + N], x[:, 17 + N] > 0.5, self.odo_var,
                                  x[:, 20 + N:j].reshape(self.r, 2, N), x[:, j] > 0.5,
                                  self.nhc_var)
        qd[:, eskf.BA, eskf.BA] += aided.tilt_turn_noise(
            x[:, 18 + N:20 + N], x[:, 0:9].reshape(self.r, 3, 3), self.params.level_bias_sd)
        g = np.broadcast_to(np.eye(N), phi.shape).copy()
        g[:, eskf.BA, eskf.BA] = self._reset[k].reshape(self.r, 3, 3)
        g[:, eskf.VEL, eskf.VEL] = self._v_reset[k].reshape(self.r, 3, 3)
        return g @ phi, g @ qd @ g.transpose(0, 2, 1)

    def posterior_cov(self, k: int) -> np.ndarray:
        return unpack_sym(self._cov[k])

    def feedback_sum(self, k: int) -> np.ndarray:
        return self._dx[k]

    def nominal(self) -> dict[str, np.ndarray]:
        """The forward nominal states after feedback: name → (R, E[, width])."""
        allnom = np.stack(self._nom, axis=1)  # (R, E, 31)
        out, i = {}, 0
        for k, w in NOMINAL:
            out[k] = allnom[..., i] if w == 1 else allnom[..., i:i + w]
            i += w
        return out


@dataclass(frozen=True)
class Smoothed:
    """The smoothed solution at every recorded interval end: ``t_s`` (E,); per run (R, E, …)
    the nominal arrays of ``NOMINAL`` (smoothed; ``chainage_m`` is the forward odometer's),
    ``correction`` δx_s (the forward state's smoothed error, N), ``sigma`` the smoothed 1σ of
    every error state (N; the velocity's of δv = v̂ − v) and ``cov_pos`` the smoothed
    position covariance (3×3)."""

    t_s: np.ndarray
    state: dict[str, np.ndarray]
    correction: np.ndarray
    sigma: np.ndarray
    cov_pos: np.ndarray


def rts(
    n_intervals: int,
    transition: Callable[[int], tuple[np.ndarray, np.ndarray]],
    posterior_cov: Callable[[int], np.ndarray],
    feedback_sum: Callable[[int], np.ndarray],
    progress: Callable[[int, int], None] | None = None,
    reported: Callable[[int, np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The backward pass (module doc) of any feedback filter of n states over R runs.

    ``transition(k)`` → (Φ_k, Q_k) (R,n,n) of the propagation into interval k;
    ``posterior_cov(k)`` → P⁺_k (R,n,n); ``feedback_sum(k)`` → Δ_k (R,n). Returns
    (δx_s (R,E,n), smoothed 1σ (R,E,n), smoothed covariance of the first three states
    (R,E,3,3)). ``progress(done, total)`` is called at every tenth of the intervals.
    ``reported(k, P)``: the covariance whose 1σ is returned, from interval k's smoothed one
    (default P itself).
    """
    def sd(k: int, p: np.ndarray) -> np.ndarray:
        return eskf.sigma(p if reported is None else reported(k, p))

    e_n = n_intervals
    if e_n < 1:
        raise ValueError("smoother: no filter interval recorded")
    p_s = posterior_cov(e_n - 1)
    r, n = p_s.shape[0], p_s.shape[-1]
    corr = np.zeros((r, e_n, n))
    sig = np.zeros((r, e_n, n))
    cpos = np.zeros((r, e_n, 3, 3))
    ds = np.zeros((r, n))
    sig[:, -1] = sd(e_n - 1, p_s)
    cpos[:, -1] = p_s[:, 0:3, 0:3]
    eye = np.eye(n)
    tenths = {round(e_n * j / 10) for j in range(1, 10)}
    for k in range(e_n - 2, -1, -1):
        phi, qd = transition(k + 1)
        p_post = posterior_cov(k)
        p_pri = eskf.propagate(p_post, phi, qd)
        # C = P⁺ Φᵀ (P⁻)⁻¹, from (P⁻) Cᵀ = Φ P⁺, solved on the states' own scales: they span
        # 12 orders of magnitude (gyro bias against position). A state without any
        # uncertainty (an ideal sensor's) has a zero row in both; its column of C is zero.
        d = np.diagonal(p_pri, axis1=1, axis2=2)
        known = d <= 0.0
        s = np.sqrt(np.where(known, 1.0, d))
        a = p_pri / (s[:, :, None] * s[:, None, :]) + known[:, :, None] * eye
        b = np.where(known[:, :, None], 0.0, (phi @ p_post) / s[:, :, None])
        # The pseudo-inverse: the bias reset (nav.aided) turns an ideal sensor's exactly known
        # bias components into barely known ones perfectly correlated with the rest (a
        # singular a); a direction without variance gets no gain.
        c = ((np.linalg.pinv(a, rcond=1e-12, hermitian=True) @ b) / s[:, :, None]).transpose(0, 2, 1)
        ds = np.einsum("rij,rj->ri", c, ds + feedback_sum(k + 1))
        icf = eye - c @ phi
        p_s = icf @ p_post @ icf.transpose(0, 2, 1) + c @ (qd + p_s) @ c.transpose(0, 2, 1)
        p_s = 0.5 * (p_s + p_s.transpose(0, 2, 1))
        corr[:, k] = ds
        sig[:, k] = sd(k, p_s)
        cpos[:, k] = p_s[:, 0:3, 0:3]
        if progress is not None and e_n - 1 - k in tenths:
            progress(e_n - 1 - k, e_n)
    if progress is not None:
        progress(e_n, e_n)
    return corr, sig, cpos


def smooth(rec: Recorder, progress: Callable[[int, int], None] | None = None) -> Smoothed:
    """The smoothed solution of everything ``rec`` holds (``rts``, then the feedback of the
    smoothed errors into the forward nominal states)."""
    nom = rec.nominal()
    # The velocity σ of δv = v̂ − v, as the filter reports it (``Navigator.sigma``).
    corr, sig, cpos = rts(len(rec), rec.transition, rec.posterior_cov, rec.feedback_sum,
                          progress, lambda k, p: eskf.delta_v_cov(p, nom["v"][:, k]))
    state = dict(nom)
    state.update(aided.feed_back({k: nom[k] for k in aided.NOMINAL_KEYS}, corr))
    return Smoothed(np.asarray(rec.t_s), state, corr, sig, cpos)
