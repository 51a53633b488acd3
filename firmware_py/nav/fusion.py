"""Differential fusion of N inertial units into one body-frame rate and specific force (SPEC §3).

Measurement model, unit k in its own axes (``R_k`` rotates body axes into unit k's axes, ``r_k``
is unit k's position from the body reference point, in body axes)::

    ω_k = R_k ω + ω_c + noise
    f_k = R_k (f + ω̇×r_k + ω×(ω×r_k)) + f_c + noise

``ω_c``, ``f_c`` are the deterministic (common-mode) drift, identical in every unit's own axes.

What is computed:

* All units present: ``ω`` and ``ω_c`` are the least-squares solution of the 3N equations
  ``H [ω; ω_c] = [ω_1; …; ω_N]`` with ``H = [R_k | I]`` stacked. Its normal equations give
  ``ω = (1/N) Σ R_kᵀ (ω_k − ω_c)`` and ``ω_c = (I − S Sᵀ)⁻¹ (m − S a)`` with ``S = (1/N) Σ R_k``,
  ``a = (1/N) Σ R_kᵀ ω_k``, ``m = (1/N) Σ ω_k``. For the paper's layout ``Σ R_k = 0`` exactly,
  so this is SPEC's ``ω̂ = ¼ Σ R_kᵀ ω_k`` and ``ω̂_c = ¼ Σ ω_k`` with no extra arithmetic; for a
  calibrated (slightly misaligned) layout the common mode still cancels exactly. The same holds
  for the specific force after removing each unit's lever-arm term ``R_k(ω̇×r_k + ω×(ω×r_k))``.
* The instantaneous ``ω_c``, ``f_c`` feed growing-memory estimates unless ``hold`` is set: the
  running mean of the first ``common_mode_tau_s`` seconds of observations, then a first-order
  low-pass with that time constant (gain ``max(1/n, 1 − e^(−T/τ))``). A plain low-pass started
  from one sample would still carry most of that sample's noise seconds later, just when a unit
  may drop out and the estimate is needed.
* A subset present: ``ω = (1/M) Σ_present R_kᵀ (ω_k − ω̂_c)`` with the *held* estimate, so the
  cancellation survives the loss of a unit; likewise the specific force.
* The specific force is referred to the reference point: ``− ω̇×r̄ − ω×(ω×r̄)`` with ``r̄`` the
  centroid of the units used (the terms are linear in r). ``ω̇`` is the backward difference of
  successive fused rates (zero on the first cycle and after ``reset``).

**Per-unit residuals** (``Fusion.unit_residuals``, held by ``UnitResiduals``): what the array
cannot fuse away is each unit's own error, the least-squares residual
``e_k = z_k − R_k x̂ − ĉ`` (unit axes; ``R_kᵀ e_k`` in body axes). The residuals of a solution
satisfy ``Hᵀe = 0``: ``Σ e_k = 0`` and ``Σ R_kᵀ e_k = 0``. Removing held residuals from the units
therefore changes neither the all-present ``x̂`` nor ``ĉ`` (the solution is linear in the data
and ``e`` lies in its null space), while a subset no longer loses the departed unit's share:
without them the fused vector jumps by ``−R_jᵀ e_j / (N − 1)`` when unit j drops (paper layout).

If all ``R_k`` are equal (for example N = 1) the common mode is unobservable: the estimates then
stay at their reset values (zero by default) and ``common_mode_observable`` is False.

``fuse`` uses Python floats only (100 Hz hot path). ``fuse_array`` and ``common_mode_array`` are
the numpy batch forms for simulation.

Raises: ``FusionError`` (a ``ValueError``) for a malformed layout, a wrong number of samples, or a
cycle with no unit present.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from firmware_py.nav.errors import FusionError
from hal.array import rotation_error

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

_I3: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def paper_layout(half_spacing_m: float = 0.05) -> tuple[tuple[Mat3, ...], tuple[Vec3, ...]]:
    """The paper's four units (SPEC §3 table) and lever arms symmetric about the reference point.

    Rotations: unit 1 identity, unit 2 180° about y, unit 3 180° about z, unit 4 180° about x
    (exact ±1 entries, so ``Σ R_k = 0`` holds exactly). Lever arms: the corners of a square of side
    ``2·half_spacing_m`` in the body x–y plane, unit 1 at (+s, +s), 2 at (+s, −s), 3 at (−s, +s),
    4 at (−s, −s). Centroid 0, and also ``Σ R_k r_k = 0`` (the static lever terms average out in
    sensor axes too).
    """
    s = float(half_spacing_m)
    rots: tuple[Mat3, ...] = (
        _I3,
        ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0)),
        ((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
        ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)),
    )
    arms: tuple[Vec3, ...] = ((s, s, 0.0), (s, -s, 0.0), (-s, s, 0.0), (-s, -s, 0.0))
    return rots, arms


def _check_layout(rotations: Sequence, lever_arms_m: Sequence) -> tuple[np.ndarray, np.ndarray]:
    try:
        rot = np.asarray(rotations, dtype=float)
        arm = np.asarray(lever_arms_m, dtype=float)
    except (TypeError, ValueError) as exc:
        raise FusionError(f"layout: rotations/lever arms are not numeric arrays ({exc})") from None
    if rot.ndim != 3 or rot.shape[1:] != (3, 3) or len(rot) < 1:
        raise FusionError(f"rotations: expected N 3x3 matrices, got shape {rot.shape}")
    if arm.shape != (len(rot), 3):
        raise FusionError(f"lever_arms_m: expected shape ({len(rot)}, 3), got {arm.shape}")
    for k, r in enumerate(rot):
        why = rotation_error(r.tolist(), 1e-6)
        if why:
            raise FusionError(f"rotations[{k}] is not a proper rotation: {why}")
    if not np.all(np.isfinite(arm)):
        raise FusionError("lever_arms_m: non-finite entry")
    return rot, arm


def _ls_matrices(rot: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(S = mean R_k, (I − S Sᵀ)⁻¹ or None when the common mode is unobservable)."""
    s = rot.mean(axis=0)
    m = np.eye(3) - s @ s.T
    if np.linalg.cond(m) > 1e10:
        return s, None
    return s, np.linalg.inv(m)


def _t(m: np.ndarray) -> Mat3:
    return tuple(tuple(float(x) for x in row) for row in m)  # type: ignore[return-value]


def _lever(w: Vec3, wdot: Vec3, r: Sequence[float]) -> Vec3:
    """The lever-arm term of position ``r``: ω̇×r + ω×(ω×r) = ω̇×r + ω(ω·r) − r|ω|²."""
    wx, wy, wz = w
    dx, dy, dz = wdot
    rx, ry, rz = r
    wr = wx * rx + wy * ry + wz * rz
    ww = wx * wx + wy * wy + wz * wz
    return (
        dy * rz - dz * ry + wx * wr - rx * ww,
        dz * rx - dx * rz + wy * wr - ry * ww,
        dx * ry - dy * rx + wz * wr - rz * ww,
    )


class Fusion:
    """Streaming differential fusion; one ``fuse`` call per cycle (see the module docstring)."""

    def __init__(
        self,
        rotations: Sequence[Sequence[Sequence[float]]],
        lever_arms_m: Sequence[Sequence[float]],
        *,
        common_mode_tau_s: float = 60.0,
        rate_hz: float = 100.0,
    ) -> None:
        rot, arm = _check_layout(rotations, lever_arms_m)
        if not common_mode_tau_s > 0 or not rate_hz > 0:
            raise FusionError(
                f"common_mode_tau_s ({common_mode_tau_s} s) and rate_hz ({rate_hz} Hz) must be > 0"
            )
        self._n = len(rot)
        self._rot_np = rot
        self._rot = tuple(_t(r) for r in rot)
        self._arm = tuple((float(a[0]), float(a[1]), float(a[2])) for a in arm)
        s, minv = _ls_matrices(rot)
        self._s_zero = not np.any(s)
        self._s = _t(s)
        self._minv = None if minv is None else _t(minv)
        self._centroid = tuple(float(x) for x in arm.mean(axis=0))
        self._rate_hz = float(rate_hz)
        self._alpha = 1.0 - math.exp(-1.0 / (common_mode_tau_s * rate_hz))
        self._n_full = math.ceil(1.0 / self._alpha)  # from here on 1/n < alpha
        self._cg: Vec3 = (0.0, 0.0, 0.0)
        self._ca: Vec3 = (0.0, 0.0, 0.0)
        self._cg_n = 0  # observations in each estimate (growing-memory gain 1/n)
        self._ca_n = 0
        self._w_prev: Vec3 | None = None
        self._wdot: Vec3 = (0.0, 0.0, 0.0)
        self.hold = False

    # -- properties ----------------------------------------------------------------------------
    @property
    def n_units(self) -> int:
        return self._n

    @property
    def common_mode_observable(self) -> bool:
        return self._minv is not None

    @property
    def common_mode_gyro_rps(self) -> Vec3:
        """Current estimate of ω_c in sensor axes (rad/s)."""
        return self._cg

    @property
    def common_mode_accel_mps2(self) -> Vec3:
        """Current estimate of f_c in sensor axes (m/s²)."""
        return self._ca

    def reset_common_mode(self, gyro: Sequence[float], accel: Sequence[float]) -> None:
        """Set the common-mode estimates (e.g. from a calibration); later observations refine
        them with the low-pass gain, as if a full time constant had been observed."""
        self._cg = (float(gyro[0]), float(gyro[1]), float(gyro[2]))
        self._ca = (float(accel[0]), float(accel[1]), float(accel[2]))
        self._cg_n = self._ca_n = self._n_full

    def reset(self) -> None:
        """Forget the previous fused rate (ω̇ restarts at zero); the estimates are kept."""
        self._w_prev = None

    # -- the cycle -----------------------------------------------------------------------------
    def _combine(
        self, meas: Sequence[Vec3 | None], held: Vec3, lever: list[Vec3] | None
    ) -> tuple[Vec3, Vec3 | None, bool]:
        """(body vector, instantaneous common mode or None, all present) for one sensor kind.

        ``lever`` (accelerometers only): the body-axes lever term of each unit; when given, each
        used unit's measurement is corrected by it (``z_k − R_k l_k``) before the solution.
        """
        n = self._n
        if len(meas) != n:
            raise FusionError(f"expected {n} samples (one per unit, None = excluded), got {len(meas)}")
        ax = ay = az = 0.0  # Σ R_kᵀ z_k
        mx = my = mz = 0.0  # Σ z_k (lever-corrected)
        used = 0
        cx, cy, cz = held
        all_present = True
        for k in range(n):
            z = meas[k]
            if z is None:
                all_present = False
                continue
            used += 1
            (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._rot[k]
            zx, zy, zz = z
            mx += zx
            my += zy
            mz += zz
            if lever is not None:
                lx, ly, lz = lever[k]
                # z_k − R_k l_k: in sensor axes for the common mode, and R_kᵀ R_k l_k = l_k.
                mx -= r00 * lx + r01 * ly + r02 * lz
                my -= r10 * lx + r11 * ly + r12 * lz
                mz -= r20 * lx + r21 * ly + r22 * lz
                ax -= lx
                ay -= ly
                az -= lz
            ax += r00 * zx + r10 * zy + r20 * zz
            ay += r01 * zx + r11 * zy + r21 * zz
            az += r02 * zx + r12 * zy + r22 * zz
        if used == 0:
            raise FusionError("no unit present this cycle: cannot fuse")
        inv = 1.0 / used
        if all_present and self._minv is not None:
            ax *= inv
            ay *= inv
            az *= inv
            mx *= inv
            my *= inv
            mz *= inv
            if self._s_zero:
                # Paper layout: S = 0, so ω = a and ω_c = m exactly (SPEC §3).
                return (ax, ay, az), (mx, my, mz), True
            (s00, s01, s02), (s10, s11, s12), (s20, s21, s22) = self._s
            ux = mx - (s00 * ax + s01 * ay + s02 * az)
            uy = my - (s10 * ax + s11 * ay + s12 * az)
            uz = mz - (s20 * ax + s21 * ay + s22 * az)
            (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = self._minv
            cx = m00 * ux + m01 * uy + m02 * uz
            cy = m10 * ux + m11 * uy + m12 * uz
            cz = m20 * ux + m21 * uy + m22 * uz
            # ω = a − Sᵀ ω_c
            return (
                (
                    ax - (s00 * cx + s10 * cy + s20 * cz),
                    ay - (s01 * cx + s11 * cy + s21 * cz),
                    az - (s02 * cx + s12 * cy + s22 * cz),
                ),
                (cx, cy, cz),
                True,
            )
        # Subset (or unobservable layout): remove the held estimate from each unit, then average:
        # (1/M) Σ R_kᵀ (z_k − c) = (1/M) Σ R_kᵀ z_k − (1/M) (Σ R_kᵀ) c.
        if cx or cy or cz:
            for k in range(n):
                if meas[k] is None:
                    continue
                (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._rot[k]
                ax -= r00 * cx + r10 * cy + r20 * cz
                ay -= r01 * cx + r11 * cy + r21 * cz
                az -= r02 * cx + r12 * cy + r22 * cz
        return (ax * inv, ay * inv, az * inv), None, all_present

    def fuse(
        self, gyro: Sequence[Vec3 | None], accel: Sequence[Vec3 | None]
    ) -> tuple[Vec3, Vec3]:
        """One cycle: per-unit rate (rad/s) and specific force (m/s²) in unit axes, None = excluded.

        Returns (gyro_b_rps, accel_b_mps2) at the body reference point.
        """
        w, cg, _ = self._combine(gyro, self._cg, None)
        wx, wy, wz = w
        if self._w_prev is None:
            dx = dy = dz = 0.0
        else:
            px, py, pz = self._w_prev
            rate = self._rate_hz
            dx, dy, dz = (wx - px) * rate, (wy - py) * rate, (wz - pz) * rate
        self._w_prev = w
        wd = self._wdot = (dx, dy, dz)
        all_acc = all(a is not None for a in accel) if len(accel) == self._n else True
        update_acc = all_acc and not self.hold and self._minv is not None
        levers = ([_lever(w, wd, r) for r in self._arm] if (update_acc or not self._s_zero)
                  else None)
        f, ca, all_present = self._combine(accel, self._ca, levers)
        if levers is None:
            # Not corrected per unit: refer to the reference point with the lever term at the
            # centroid of the units used (the terms are linear in r).
            if all_present:
                cen = self._centroid
            else:
                used = [self._arm[k] for k in range(self._n) if accel[k] is not None]
                m = 1.0 / len(used)
                cen = (
                    sum(r[0] for r in used) * m,
                    sum(r[1] for r in used) * m,
                    sum(r[2] for r in used) * m,
                )
            if cen[0] or cen[1] or cen[2]:
                lx, ly, lz = _lever(w, wd, cen)
                f = (f[0] - lx, f[1] - ly, f[2] - lz)

        if not self.hold:
            if cg is not None:
                self._cg_n += 1
                self._cg = self._track(self._cg, self._cg_n, cg)
            if ca is not None and levers is not None:
                self._ca_n += 1
                self._ca = self._track(self._ca, self._ca_n, ca)
        return w, f

    def _track(self, c: Vec3, n: int, x: Vec3) -> Vec3:
        """The growing-memory estimate ``c`` after its ``n``-th observation ``x``."""
        alpha = self._alpha if n >= self._n_full else 1.0 / n
        return (c[0] + alpha * (x[0] - c[0]), c[1] + alpha * (x[1] - c[1]),
                c[2] + alpha * (x[2] - c[2]))

    def parity_residuals(
        self, gyro: Sequence[Vec3], accel: Sequence[Vec3]
    ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Per-unit residual norms ``|z_k − R_k x̂ − ĉ|`` of the all-present least squares.

        (gyro rad/s, accel m/s²), one per unit; call after ``fuse`` of the same samples (the
        accelerometer lever terms use that cycle's ω and ω̇). With 3N equations and 6 unknowns
        the residuals vanish for a consistent array; a unit with an error b of its own shows up
        in the residuals (b/2 in that unit for the paper layout). For the paper layout a single
        axis fault is seen equally in the two units sharing that axis's sign, so the residuals
        detect it but name two candidates; faults on two or more axes isolate the unit.
        """
        if any(z is None for z in gyro) or any(z is None for z in accel):
            raise FusionError("parity_residuals: needs every unit's samples (no None)")
        if self._minv is None:
            raise FusionError("parity_residuals: common mode unobservable for this layout")
        w, cg, _ = self._combine(gyro, self._cg, None)
        levers = [_lever(w, self._wdot, r) for r in self._arm]
        f, ca, _ = self._combine(accel, self._ca, levers)
        assert cg is not None and ca is not None

        def norms(meas: Sequence[Vec3], x: Vec3, c: Vec3, lev: list[Vec3] | None) -> tuple[float, ...]:
            out = []
            for k, z in enumerate(meas):
                (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._rot[k]
                bx, by, bz = x
                if lev is not None:
                    bx, by, bz = bx + lev[k][0], by + lev[k][1], bz + lev[k][2]
                ex = z[0] - (r00 * bx + r01 * by + r02 * bz) - c[0]
                ey = z[1] - (r10 * bx + r11 * by + r12 * bz) - c[1]
                ez = z[2] - (r20 * bx + r21 * by + r22 * bz) - c[2]
                out.append(math.sqrt(ex * ex + ey * ey + ez * ez))
            return tuple(out)

        return norms(gyro, w, cg, None), norms(accel, f, ca, levers)

    def unit_residuals(
        self, gyro: Sequence[Sequence[float]], accel: Sequence[Sequence[float]]
    ) -> tuple[tuple[Vec3, ...], tuple[Vec3, ...]]:
        """Each unit's least-squares residual ``e_k = z_k − R_k x̂ − ĉ`` (unit axes) of the
        all-present solution of the given per-unit vectors: (gyro, accel), one per unit.

        Meant for a stand's mean samples: at rest the lever-arm terms vanish, so none are
        removed. ``Σ e_k = 0`` and ``Σ R_kᵀ e_k = 0`` (module docstring). For an unobservable
        layout the residual is taken against the plain mean with no common mode.
        """
        return self._residuals(gyro), self._residuals(accel)

    def _residuals(self, z_in: Sequence[Sequence[float]]) -> tuple[Vec3, ...]:
        z = np.asarray(z_in, dtype=float)
        if z.shape != (self._n, 3) or not np.all(np.isfinite(z)):
            raise FusionError(f"unit_residuals: expected {self._n} finite 3-vectors, got "
                              f"shape {z.shape}")
        rot = self._rot_np
        a = np.einsum("nji,nj->i", rot, z) / self._n
        c = np.zeros(3)
        x = a
        if self._minv is not None:
            s = np.asarray(self._s)
            c = np.asarray(self._minv) @ (z.mean(axis=0) - s @ a)
            x = a - s.T @ c
        e = z - np.einsum("nij,j->ni", rot, x) - c
        return tuple((float(v[0]), float(v[1]), float(v[2])) for v in e)


class UnitResiduals:
    """Each unit's gyro and accelerometer residual, estimated at stands and held (unit axes),
    removed from every unit's sample before fusion (``remove``).

    Why: a unit's turn-on bias ``b_k`` splits exactly into three parts, ``b_k = R_k b̄ + c +
    e_k``: the fused array's bias ``b̄`` (what the fused solution sees: removed once at start-up
    against the Earth rate and normal gravity, then the aided filter's bias state), the common
    mode ``c`` (``Fusion``'s held estimate) and the residual ``e_k`` held here. The residuals
    never reach the all-present fused output, but when unit j drops out the others' mean moves
    by ``−R_jᵀ e_j / (N − 1)``: for MPU-6050s (turn-on biases of degrees per second and tens
    of mg per unit) tens of degrees of heading and tens of metres in a minute. With the
    residuals removed the three left agree with the four. Individual accelerometer biases are
    not observable from the array alone (``c`` and ``e_k`` are; ``b̄`` cannot be told from the
    specific force itself); the residual is exactly the part a dropout needs. The same form
    serves the gyros: at rest each unit's whole gyro bias against the Earth rate is observable,
    but its ``b̄`` part belongs to the fused solution (the aided filter re-estimates it at every
    stop), so only ``e_k`` is re-estimated here and neither the filter's fused-bias state nor
    ``c`` is disturbed.

    Per stand only cycles with every unit usable count (the residual is that of the
    all-present solution; ``add`` ignores the others); a stand with fewer than ``min_samples``
    such cycles changes nothing. Stands, not motion: at rest the lever-arm terms vanish and
    every unit sees the same Earth rate and gravity, so what a misaligned unit contributes
    (its mounting error × rate or force) is the static part the array will see again at the
    next stand, not a turn's. The stand's estimate is blended with the held one in proportion
    to the samples behind each, the held weight capped at ``memory`` samples: a short stand
    does not replace a long alignment, and a bias that has changed is followed within a few
    stands. Any blend of residuals is again a residual (``Hᵀe = 0`` is linear), so an update
    moves neither the all-present fused output nor ``c``: the solution stays continuous. A unit
    that is out keeps its held residual and uses it when it is readmitted, until the next stand
    with every unit in.
    """

    # The service's figures: a stand shorter than MIN_STAND_S (cycles with every unit in)
    # changes nothing; the held estimate weighs at most MEMORY_S of stand time.
    MIN_STAND_S = 1.0
    MEMORY_S = 60.0

    @classmethod
    def at_rate(cls, fusion: Fusion, rate_hz: float) -> UnitResiduals:
        """With the service's stand figures at ``rate_hz`` (the service and ``navigate``)."""
        return cls(fusion, min_samples=max(1, round(cls.MIN_STAND_S * rate_hz)),
                   memory=max(1, round(cls.MEMORY_S * rate_hz)))

    def __init__(self, fusion: Fusion, *, min_samples: int, memory: int) -> None:
        if min_samples < 1 or memory < 1:
            raise FusionError(f"UnitResiduals: min_samples ({min_samples}) and memory "
                              f"({memory}) must be ≥ 1")
        self._fusion = fusion
        self._n = fusion.n_units
        self.min_samples = int(min_samples)
        self.memory = int(memory)
        zero: Vec3 = (0.0, 0.0, 0.0)
        self.gyro: tuple[Vec3, ...] = (zero,) * self._n  # held e_k, rad/s, unit axes
        self.accel: tuple[Vec3, ...] = (zero,) * self._n  # m/s²
        self.weight = 0  # samples behind the held values (capped at memory when blended)
        self.updates = 0
        self._pend = [0.0] * (6 * self._n)  # the current interval's sums: g then a, per unit
        self._pend_n = 0
        self._stand = [0.0] * (6 * self._n)  # the current stand's
        self._stand_n = 0

    def add(self, gyro: Sequence[Vec3 | None], accel: Sequence[Vec3 | None]) -> None:
        """One cycle's samples (unit axes, before ``remove``; None = unit excluded) into the
        current interval; a cycle without every unit does not count."""
        if None in gyro or None in accel:
            return
        p = self._pend
        i = 0
        for g, a in zip(gyro, accel):
            p[i] += g[0]  # type: ignore[index]
            p[i + 1] += g[1]  # type: ignore[index]
            p[i + 2] += g[2]  # type: ignore[index]
            p[i + 3] += a[0]  # type: ignore[index]
            p[i + 4] += a[1]  # type: ignore[index]
            p[i + 5] += a[2]  # type: ignore[index]
            i += 6
        self._pend_n += 1

    def end_interval(self, standing: bool) -> bool:
        """The interval since the last call was (not) part of a stand: its cycles join the
        stand, or a stand that just ended updates the held residuals. Returns whether it did."""
        if standing:
            self._stand = [s + p for s, p in zip(self._stand, self._pend)]
            self._stand_n += self._pend_n
        self._pend = [0.0] * len(self._pend)
        self._pend_n = 0
        return False if standing else self.end_stand()

    def end_alignment(self) -> bool:
        """The alignment's cycles close as the first stand (the service and ``navigate``).
        Returns whether it had enough of them to give residuals."""
        self.end_interval(True)
        return self.end_stand()

    def end_stand(self) -> bool:
        """Close the current stand: blend its residuals into the held ones (class docstring)
        if it has ``min_samples`` cycles. Returns whether the held values changed."""
        n, sums = self._stand_n, self._stand
        self._stand = [0.0] * len(sums)
        self._stand_n = 0
        if n < self.min_samples:
            return False
        m = [x / n for x in sums]
        g = [m[6 * k: 6 * k + 3] for k in range(self._n)]
        a = [m[6 * k + 3: 6 * k + 6] for k in range(self._n)]
        eg, ea = self._fusion.unit_residuals(g, a)
        w = min(self.weight, self.memory)
        self.gyro = _blend(self.gyro, eg, w, n)
        self.accel = _blend(self.accel, ea, w, n)
        self.weight = w + n
        self.updates += 1
        return True

    def fuse(self, gyro: Sequence[Vec3 | None], accel: Sequence[Vec3 | None], *,
             stand: bool) -> tuple[Vec3, Vec3]:
        """One cycle of the array as the service fuses it (and ``navigate`` after it): the
        samples (unit axes, None = not used) into the current interval when ``stand``, each
        unit's held residual removed, the common mode held while any unit is out, then
        ``Fusion.fuse``. Raises FusionError when no unit is given."""
        if stand:
            self.add(gyro, accel)
        g, a = self.remove(gyro, accel)
        fusion = self._fusion
        fusion.hold = None in g
        return fusion.fuse(g, a)

    def remove(self, gyro: Sequence[Vec3 | None], accel: Sequence[Vec3 | None]
               ) -> tuple[list[Vec3 | None], list[Vec3 | None]]:
        """The samples with each unit's held residuals removed (None stays None)."""
        go: list[Vec3 | None] = []
        ao: list[Vec3 | None] = []
        for z, a, eg, ea in zip(gyro, accel, self.gyro, self.accel):
            go.append(None if z is None else (z[0] - eg[0], z[1] - eg[1], z[2] - eg[2]))
            ao.append(None if a is None else (a[0] - ea[0], a[1] - ea[1], a[2] - ea[2]))
        return go, ao


def _blend(held: tuple[Vec3, ...], new: tuple[Vec3, ...], w: int, n: int) -> tuple[Vec3, ...]:
    t = 1.0 / (w + n)
    return tuple(((w * h[0] + n * e[0]) * t, (w * h[1] + n * e[1]) * t, (w * h[2] + n * e[2]) * t)
                 for h, e in zip(held, new))


# ---------------------------------------------------------------------------------------------
# numpy batch forms. Shapes: per-unit data (N, K, 3), results (K, 3).


def _check_data(gyro: np.ndarray, accel: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    g = np.asarray(gyro, dtype=float)
    a = np.asarray(accel, dtype=float)
    if g.ndim != 3 or g.shape[0] != n or g.shape[2] != 3 or a.shape != g.shape:
        raise FusionError(
            f"gyro/accel: expected shape ({n}, K, 3) each, got {g.shape} and {a.shape}"
        )
    return g, a


def _lever_array(w: np.ndarray, wdot: np.ndarray, r: np.ndarray) -> np.ndarray:
    return np.cross(wdot, r) + np.cross(w, np.cross(w, r))


def _wdot(w: np.ndarray, rate_hz: float) -> np.ndarray:
    wd = np.zeros_like(w)
    wd[1:] = (w[1:] - w[:-1]) * rate_hz  # backward difference, as Fusion.fuse
    return wd


def _ls_array(
    z: np.ndarray, rot: np.ndarray, s: np.ndarray, minv: np.ndarray, corr: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """All-present least squares → (body (K,3), common mode (K,3)). corr: (N,K,3) body-axes lever."""
    a = np.einsum("nji,nkj->ki", rot, z) / len(rot)
    if corr is None:
        m = z.mean(axis=0)
    else:
        # z_k − R_k l_k, and R_kᵀ R_k l_k = l_k
        m = (z - np.einsum("nij,nkj->nki", rot, corr)).mean(axis=0)
        a = a - corr.mean(axis=0)
    if not s.any():
        # Paper layout: S = 0 and (I − S Sᵀ)⁻¹ = I, so ω = a and ω_c = m exactly, as in
        # ``Fusion._combine`` (and no matrix products: BLAS threads on an (N, 3) @ (3, 3)
        # only contend).
        return a, m
    c = (m - a @ s.T) @ minv.T
    return a - c @ s, c


def fuse_array(
    gyro: np.ndarray,
    accel: np.ndarray,
    rotations: Sequence,
    lever_arms_m: Sequence,
    rate_hz: float,
    units: Sequence[int] | None = None,
    common_mode: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Batch fusion → (gyro_b (K,3) rad/s, accel_b (K,3) m/s²) at the body reference point.

    ``units=None`` (or every unit) is the all-present least-squares fusion of ``Fusion.fuse``.
    A subset removes ``common_mode = (ω_c, f_c)`` (each (3,) or (K,3), sensor axes; zero if None)
    from each unit, then averages; ``units=[0]`` with no common mode is the single-unit
    ("original") solution ``R_0ᵀ ω_0`` with its lever arm removed.
    """
    rot, arm = _check_layout(rotations, lever_arms_m)
    g, a = _check_data(gyro, accel, len(rot))
    n = len(rot)
    idx = list(range(n)) if units is None else sorted({int(u) for u in units})
    if not idx or idx[0] < 0 or idx[-1] >= n:
        raise FusionError(f"units: expected a non-empty subset of 0..{n - 1}, got {units!r}")
    s, minv = _ls_matrices(rot)
    if len(idx) == n and minv is not None:
        w, _ = _ls_array(g, rot, s, minv, None)
        wd = _wdot(w, rate_hz)
        corr = np.stack([_lever_array(w, wd, r) for r in arm])
        f, _ = _ls_array(a, rot, s, minv, corr)
        return w, f
    cg, ca = (0.0, 0.0) if common_mode is None else common_mode
    rs = rot[idx]
    w = np.einsum("nji,nkj->ki", rs, g[idx] - np.asarray(cg, dtype=float)) / len(idx)
    wd = _wdot(w, rate_hz)
    f = np.einsum("nji,nkj->ki", rs, a[idx] - np.asarray(ca, dtype=float)) / len(idx)
    f = f - _lever_array(w, wd, arm[idx].mean(axis=0))
    return w, f


def common_mode_array(
    gyro: np.ndarray,
    accel: np.ndarray,
    rotations: Sequence,
    lever_arms_m: Sequence,
    rate_hz: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Instantaneous least-squares common-mode drift (ω_c (K,3), f_c (K,3)), all units present.

    Average it over a healthy stretch to get what ``Fusion`` would hold for a later subset.
    """
    rot, arm = _check_layout(rotations, lever_arms_m)
    g, a = _check_data(gyro, accel, len(rot))
    s, minv = _ls_matrices(rot)
    if minv is None:
        raise FusionError("common mode unobservable: all mounting rotations are equal")
    w, cg = _ls_array(g, rot, s, minv, None)
    wd = _wdot(w, rate_hz)
    corr = np.stack([_lever_array(w, wd, r) for r in arm])
    _, ca = _ls_array(a, rot, s, minv, corr)
    return cg, ca
