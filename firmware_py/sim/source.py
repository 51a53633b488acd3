"""Motion sources for the register-level fakes: clock time → (rate, specific force) of one unit.

The contract (docs/ARCHITECTURE.md): ``Callable[[int], tuple[Vec3, Vec3]]``, clock time in ns →
(rate rad/s, specific force m/s²) in that unit's own axes. Here the unit's sampled outputs (ideal
from ``inverse.unit_outputs`` or with ``errors.apply(..., quantise=False)``) are interpolated
linearly between samples; before the first sample the first is held, after the last the last
(every scenario ends at rest). Pure Python floats per call: the fakes call this inside the cycle.

A source also has ``batch(t_ns)``: the same function over an int64 array of K times, returning
a (6, K) float64 array (rate x, y, z, then specific force x, y, z) with the same floats a call
per time returns (the same IEEE operations on the same operands). A fake with no faults uses it to compute its
output registers for many sample instants at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from firmware_py.sim import SimError

Vec3 = tuple[float, float, float]
MotionSource = Callable[[int], tuple[Vec3, Vec3]]


class SourceError(SimError, ValueError):
    """Sample arrays of the wrong shape or a non-positive rate."""


def unit_source(
    gyro_rps: np.ndarray, accel_mps2: np.ndarray, rate_hz: float, t0_ns: int = 0
) -> MotionSource:
    """One unit's motion source from (N,3) samples at ``rate_hz``, sample 0 at clock ``t0_ns``."""
    g = np.asarray(gyro_rps, dtype=float)
    a = np.asarray(accel_mps2, dtype=float)
    if g.ndim != 2 or g.shape[1] != 3 or a.shape != g.shape or len(g) < 1:
        raise SourceError(f"gyro/accel must both be (N, 3), got {g.shape} and {a.shape}")
    if not rate_hz > 0.0:
        raise SourceError(f"rate_hz must be > 0, got {rate_hz}")
    # One (N,6) float64 array, read per call through a flat memoryview (no copy): 48 bytes a
    # sample instead of ~250 for nested lists (a 20-minute run of four units stays a few tens
    # of MB). Indexing it yields Python floats directly, ~2.5x faster than numpy row maths +
    # tolist; p + f·(q − p) per element is the same IEEE arithmetic, so the values are identical.
    rows = np.ascontiguousarray(np.hstack((g, a)))
    flat = memoryview(rows.reshape(-1))
    last = len(rows) - 1
    j_last = 6 * last
    per_ns = rate_hz * 1e-9
    floor = math.floor

    def source(t_ns: int) -> tuple[Vec3, Vec3]:
        x = (t_ns - t0_ns) * per_ns
        if x <= 0.0 or x >= last:
            j = 0 if x <= 0.0 else j_last
            p0, p1, p2, p3, p4, p5 = flat[j : j + 6]
            return (p0, p1, p2), (p3, p4, p5)
        i = floor(x)
        f = x - i
        j = 6 * i
        p0, p1, p2, p3, p4, p5, q0, q1, q2, q3, q4, q5 = flat[j : j + 12]
        return (
            (p0 + f * (q0 - p0), p1 + f * (q1 - p1), p2 + f * (q2 - p2)),
            (p3 + f * (q3 - p3), p4 + f * (q4 - p4), p5 + f * (q5 - p5)),
        )

    def batch(t_ns: np.ndarray) -> np.ndarray:
        x = (np.asarray(t_ns, dtype=np.int64) - t0_ns) * per_ns
        inside = (x > 0.0) & (x < last)
        i = np.floor(np.where(inside, x, 0.0))
        f = x - i
        k = i.astype(np.intp)
        # Channel-major (6, K): each channel's arithmetic runs over contiguous memory.
        p = rows.take(k, axis=0).T.copy()
        q = rows.take(np.minimum(k + 1, last), axis=0).T.copy()
        with np.errstate(invalid="ignore", over="ignore"):  # as floats do, silently
            q -= p
            q *= f
            q += p  # p + f·(q − p), as a call computes it
        if not inside.all():
            q[:, x <= 0.0] = rows[0][:, None]
            q[:, x >= last] = rows[last][:, None]
        return q

    source.batch = batch  # type: ignore[attr-defined]
    return source


def unit_sources(
    gyro_rps: np.ndarray, accel_mps2: np.ndarray, rate_hz: float, t0_ns: int = 0
) -> list[MotionSource]:
    """Motion sources for every unit of (U,N,3) arrays (as ``inverse.unit_outputs`` returns)."""
    g = np.asarray(gyro_rps, dtype=float)
    a = np.asarray(accel_mps2, dtype=float)
    if g.ndim != 3 or a.shape != g.shape:
        raise SourceError(f"gyro/accel must both be (units, N, 3), got {g.shape} and {a.shape}")
    return [unit_source(g[k], a[k], rate_hz, t0_ns) for k in range(g.shape[0])]
