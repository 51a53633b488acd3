"""Parity space of a redundant IMU array (SPEC §3).

Each unit k measures, in its own axes, ``z_k = R_k x + c + b_k + e_k`` where ``x`` is the body
rate (or specific force), ``c`` the common-mode drift (identical in every unit's axes), ``b_k`` a
per-unit constant bias and ``e_k`` white noise of σ per axis. Stacked over n units:

- ``H = [R_k | I₃]`` (3n × 6), unknowns ``(x, c)``: the *common-free* parity space, rows of ``V``
  span the left null space of ``H`` (``V H = 0``, ``V Vᵀ = I``); 6 residuals for 4 units. Common-mode
  drift, however it wanders, never reaches these residuals.
- ``H' = [R_k]`` (3n × 3), unknown ``x`` only, with ``c`` absorbed into the learned baseline:
  the *held-common-mode* space, ``3n − 3`` residuals (9 for 4 units). Needed for isolation: with
  the paper layout each axis of the common-free space only compares the two units whose axis signs
  agree, so a fault on one axis of one unit cannot be told from the same fault on its partner.

Construction uses numpy; :meth:`SubsetParity.evaluate` is generated straight-line Python over
floats (the 100 Hz hot path) in factored form: ``P'z = z − H'(H'⁺z)`` and ``‖L d‖² = ‖M Σ_k d_k‖²``
(zeros skipped, ±1 without a multiplication), far fewer float operations than ``P'`` and ``L``
row by row.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from firmware_py.codegen import compile_function

_ZERO_TOL = 1e-12


def measurement_matrix(rotations: Sequence[np.ndarray], *, common_mode: bool = True) -> np.ndarray:
    """``H`` (3n × 6) = rows ``[R_k | I₃]``, or ``H'`` (3n × 3) = rows ``[R_k]``."""
    blocks = []
    for r in rotations:
        r = np.asarray(r, dtype=float).reshape(3, 3)
        blocks.append(np.hstack([r, np.eye(3)]) if common_mode else r)
    return np.vstack(blocks)


def parity_matrix(h: np.ndarray) -> np.ndarray:
    """Rows spanning the left null space of ``h``: ``V h = 0``, ``V Vᵀ = I`` (shape m × rows(h))."""
    u, s, _ = np.linalg.svd(h, full_matrices=True)
    rank = int(np.sum(s > max(h.shape) * np.finfo(float).eps * (s[0] if s.size else 1.0)))
    return u[:, rank:].T.copy()


def _orthonormal_rows(a: np.ndarray) -> np.ndarray:
    """Orthonormal rows spanning the row space of ``a``."""
    if a.size == 0:
        return a.reshape(0, a.shape[-1] if a.ndim == 2 else 0)
    _, s, vt = np.linalg.svd(a, full_matrices=False)
    rank = int(np.sum(s > 1e-9 * max(1.0, s[0])))
    return vt[:rank]


def _signed_sum(terms: Sequence[tuple[float, str]]) -> str:
    """``Σ c·name`` as source: ±1 as a bare ``+ name`` / ``- name`` (no multiplication), a negative
    coefficient as a subtraction, a positive term first so that no unary minus is needed."""
    terms = sorted(terms, key=lambda t: t[0] < 0)  # stable: positive terms first
    out = []
    for i, (c, n) in enumerate(terms):
        mag = abs(c)
        term = n if mag == 1.0 else f"{mag!r}*{n}"
        if i == 0:
            out.append(term if c > 0 else (f"-{n}" if mag == 1.0 else f"{c!r}*{n}"))
        else:
            out.append(f" + {term}" if c > 0 else f" - {term}")
    return "".join(out)


def _lin(coeffs: np.ndarray, names: Sequence[str]) -> str:
    """``Σ coeffs·names`` as source, zero terms skipped; when every term has the same magnitude it
    is multiplied once (``0.25*(z0 - z3 - z6 + z9)`` for the paper layout's ``H'⁺``)."""
    terms = [(float(c), n) for c, n in zip(coeffs, names) if abs(c) > _ZERO_TOL]
    if not terms:
        return "0.0"
    mags = {abs(c) for c, _ in terms}
    if len(terms) > 1 and len(mags) == 1:
        m = mags.pop()
        if m != 1.0:
            if all(c < 0 for c, _ in terms):
                m = -m
            return f"{m!r}*({_signed_sum([(c / m, n) for c, n in terms])})"
    return _signed_sum(terms)


def _quad(w: np.ndarray, names: Sequence[str]) -> str:
    """``sᵀ W s`` as source for symmetric ``W`` (``s`` the ``names``): ``Σ_i s_i (Σ_{j≥i} c_ij s_j)``
    with ``c_ii = W_ii``, ``c_ij = 2 W_ij``, zeros skipped, a magnitude shared by every
    coefficient multiplied once (``0.25*(s0*s0 + s1*s1 + s2*s2)`` for the paper layout)."""
    k = len(names)
    c = np.triu(w + w.T - np.diag(np.diag(w)))
    c[np.abs(c) <= _ZERO_TOL * max(1.0, float(np.abs(c).max(initial=0.0)))] = 0.0
    nz = [float(x) for x in c[c != 0.0]]
    if not nz:
        return "0.0"
    mags = {abs(x) for x in nz}
    m = mags.pop() if len(mags) == 1 and len(nz) > 1 else 1.0
    rows = []
    for i in range(k):
        inner = [(float(c[i, j]) / m, names[j]) for j in range(i, k) if c[i, j] != 0.0]
        if len(inner) == 1:
            rows.append((inner[0][0], f"{names[i]}*{inner[0][1]}"))
        elif inner:
            rows.append((1.0, f"{names[i]}*({_signed_sum(inner)})"))
    expr = _signed_sum(rows)
    return expr if m == 1.0 else f"{m!r}*({expr})"


@dataclass(frozen=True)
class SubsetParity:
    """Parity quantities for one subset of units (indices into the full array).

    ``p_held`` (3n × 3n): projector onto the held-common-mode residual space (``I − H'H'⁺``).
    ``v_free`` (m × 3n): the common-free parity matrix ``V`` of ``H = [R_k | I₃]``.
    ``l_common`` (3n−3−m × 3n): orthonormal rows spanning what the held space adds to the free one
    (the common-mode directions); ``‖V d‖² = ‖d‖² − ‖L d‖²`` for ``d`` in the held space.
    ``glr_weights``: per unit of the subset, ``(P'_kk)⁺`` (3 × 3, row-major floats) for the GLR.
    ``isolable``: the unit signatures in the held space are pairwise distinguishable.
    ``h_held`` (3n × 3) and ``h_held_pinv`` (3 × 3n): ``H'`` and ``H'⁺``, ``p_held = I − H'H'⁺``.
    ``m_common`` (3 × 3): ``M = (GᵀG)^-½`` on its range, ``G = P'(1 ⊗ I₃)``; ``L = M (1 ⊗ I₃)ᵀ P'``,
    so ``L d = M Σ_k d_k`` for ``d`` in the held space (what the evaluator computes).
    """

    units: tuple[int, ...]
    p_held: np.ndarray
    v_free: np.ndarray
    l_common: np.ndarray
    glr_weights: tuple[tuple[float, ...], ...]
    isolable: bool
    evaluate: Callable[[Sequence[float], Sequence[float]], tuple]
    h_held: np.ndarray
    h_held_pinv: np.ndarray
    m_common: np.ndarray

    @property
    def dof_free(self) -> int:
        return int(self.v_free.shape[0])

    @property
    def dof_held(self) -> int:
        return 3 * len(self.units) - 3

    def glr(self, d: Sequence[float]) -> list[float]:
        """GLR statistic (un-normalised by σ²) of each subset unit: ``d_kᵀ (P'_kk)⁺ d_k``."""
        out = []
        for j, w in enumerate(self.glr_weights):
            a, b, c = d[3 * j], d[3 * j + 1], d[3 * j + 2]
            out.append(
                a * (w[0] * a + w[1] * b + w[2] * c)
                + b * (w[3] * a + w[4] * b + w[5] * c)
                + c * (w[6] * a + w[7] * b + w[8] * c)
            )
        return out


def build_subset(rotations: Sequence[np.ndarray], units: Sequence[int]) -> SubsetParity:
    """Precompute the parity spaces of ``units`` (≥ 2) and compile the hot-path evaluator.

    The evaluator ``evaluate(z, b) -> (d, ss_held, ss_free)`` takes the full array's stacked
    measurements ``z`` (3N floats, unit-major) and this subset's baseline ``b`` (3n floats, a
    vector in the held space) and returns ``d = P'(z_S) − b`` (3n floats), ``‖d‖²`` and the
    common-free part ``‖V d‖²``. The last is computed as ``‖d‖² − ‖M Σ_k d_k‖²``, which is
    ``‖V d‖²`` because ``d`` is in the held space: a baseline with a component outside it (not
    one made of residuals ``d`` or by ``p_held``) would not give ``‖V d‖²``.
    """
    units = tuple(units)
    rs = [np.asarray(rotations[k], dtype=float).reshape(3, 3) for k in units]
    n = len(units)
    h_held = measurement_matrix(rs, common_mode=False)
    h_held[np.abs(h_held) < _ZERO_TOL] = 0.0
    h_free = measurement_matrix(rs, common_mode=True)
    # H'⁺ = (H'ᵀH')⁻¹H'ᵀ (H'ᵀH' = n I for rotations, so well conditioned and, for ±1 layouts,
    # exactly H'ᵀ/n); the evaluator forms P'z as z − H'(H'⁺z), p_held is the same product.
    gram = h_held.T @ h_held
    if np.linalg.cond(gram) > 1e6:
        raise ValueError(f"units {units}: rotations do not determine the body vector "
                         f"(H'ᵀH' condition {np.linalg.cond(gram):.3g})")
    h_pinv = np.linalg.solve(gram, h_held.T)
    h_pinv[np.abs(h_pinv) < _ZERO_TOL] = 0.0
    p_held = np.eye(3 * n) - h_held @ h_pinv
    p_held[np.abs(p_held) < _ZERO_TOL] = 0.0
    v_free = parity_matrix(h_free)
    v_held = parity_matrix(h_held)
    # Common-mode directions inside the held space: G = P'(1 ⊗ I₃). With L = (GᵀG)^-½ Gᵀ (on the
    # range of GᵀG), LᵀL projects onto range(G); this symmetric choice keeps L sparse for the
    # paper layout (GᵀG = 4 I there).
    stack = np.vstack([np.eye(3)] * n)  # 1 ⊗ I₃
    g = p_held @ stack
    lam, q = np.linalg.eigh(g.T @ g)
    keep = lam > 1e-9 * max(1.0, float(lam.max()))
    m_common = (q[:, keep] / np.sqrt(lam[keep])) @ q[:, keep].T
    m_common[np.abs(m_common) < _ZERO_TOL] = 0.0
    l_common = m_common @ g.T
    l_common[np.abs(l_common) < _ZERO_TOL] = 0.0
    # The evaluator relies on L = M (1⊗I₃)ᵀ P' and P'² = P' (so L d = M Σ_k d_k for d in range P',
    # 9 additions instead of L's rows over all of d); check both rather than assume them.
    err_l = float(np.abs(l_common - m_common @ stack.T @ p_held).max())
    err_p = float(np.abs(p_held @ p_held - p_held).max())
    if err_l > 1e-9 or err_p > 1e-9:
        raise ValueError(f"units {units}: parity identities fail (L: {err_l:.3g}, "
                         f"P'² − P': {err_p:.3g})")
    weights = tuple(
        tuple(float(x) for x in np.linalg.pinv(p_held[3 * j:3 * j + 3, 3 * j:3 * j + 3]).ravel())
        for j in range(n)
    )
    isolable = True
    for i, j in itertools.combinations(range(n), 2):
        a = _orthonormal_rows(v_held[:, 3 * i:3 * i + 3].T)
        b = _orthonormal_rows(v_held[:, 3 * j:3 * j + 3].T)
        if a.shape[0] and b.shape[0] and np.linalg.svd(a @ b.T, compute_uv=False)[0] > 1 - 1e-6:
            isolable = False
    evaluate = _compile(units, h_held, h_pinv, m_common)
    return SubsetParity(units, p_held, v_free, l_common, weights, isolable, evaluate,
                        h_held=h_held, h_held_pinv=h_pinv, m_common=m_common)


def _residual_lines(units: tuple[int, ...], h_held: np.ndarray, h_pinv: np.ndarray,
                    m_common: np.ndarray) -> list[str]:
    """The arithmetic shared by the evaluator and the tracking step (so both give the same
    floats): ``d``, ``ss``, ``sf`` from ``z{i}`` and ``b{i}``, in factored form (SPEC §3):

    - ``d = z_S − H' x̂ − b`` with ``x̂ = H'⁺ z_S`` (3 short sums), not ``P' z_S`` row by row;
    - ``‖L d‖² = sᵀ M² s`` with ``s = Σ_k d_k``: ``L d = M (1⊗I₃)ᵀ P' d = M Σ_k d_k`` because
      ``d`` is in range P' (``b`` is), so ``P' d = d``.
    """
    n3 = 3 * len(units)
    zn = [f"z{3 * k + a}" for k in units for a in range(3)]
    lines = [f"    x{j} = {_lin(h_pinv[j], zn)}" for j in range(3)]
    for i in range(n3):
        terms = [(-float(c), f"x{j}") for j, c in enumerate(h_held[i]) if c != 0.0]
        rhs = _signed_sum([(1.0, zn[i]), *terms]) if terms else zn[i]
        lines.append(f"    d{i} = {rhs} - b{i}")
    lines.append(f"    ss = {' + '.join(f'd{i}*d{i}' for i in range(n3))}")
    quad = _quad(m_common @ m_common, [f"s{a}" for a in range(3)])
    if quad == "0.0":
        lines.append("    sf = ss")
    else:
        for a in range(3):
            if f"s{a}" in quad:  # an axis with no common-mode direction (pairs) is not summed
                lines.append(f"    s{a} = {' + '.join(f'd{3 * j + a}' for j in range(len(units)))}")
        lines.append(f"    sf = ss - ({quad})")
    return lines


def _compile(units: tuple[int, ...], h_held: np.ndarray, h_pinv: np.ndarray,
             m_common: np.ndarray) -> Callable:
    n3 = 3 * len(units)
    lines = ["def evaluate(z, b):"]
    lines.append("    " + _unpack(units))
    lines.append(f"    ({', '.join(f'b{i}' for i in range(n3))},) = b")
    lines.extend(_residual_lines(units, h_held, h_pinv, m_common))
    lines.append(f"    return ({', '.join(f'd{i}' for i in range(n3))},), ss, "
                 "(sf if sf > 0.0 else 0.0)")
    return compile_function("\n".join(lines), "evaluate", "<parity-evaluate>")


def compile_tracking_step(sp: SubsetParity) -> Callable:
    """``step(v_1, …, v_n, b, alpha) -> (d, ss_held, ss_free, b + alpha·d)`` for the subset
    ``sp``: :attr:`SubsetParity.evaluate` taking the subset's units' 3-vectors as separate
    arguments (no stacked list to build) and also returning the tracked baseline (a list), with
    the same expressions as the evaluator, so the same floats."""
    units = sp.units
    n3 = 3 * len(units)
    dn = [f"d{i}" for i in range(n3)]
    vn = [f"v{k}" for k in units]
    lines = [f"def step({', '.join(vn)}, b, al):"]
    for k in units:
        lines.append(f"    z{3 * k}, z{3 * k + 1}, z{3 * k + 2} = v{k}")
    lines.append(f"    ({', '.join(f'b{i}' for i in range(n3))},) = b")
    lines.extend(_residual_lines(units, sp.h_held, sp.h_held_pinv, sp.m_common))
    tracked = ", ".join(f"b{i} + al * d{i}" for i in range(n3))
    lines.append(f"    return ({', '.join(dn)},), ss, (sf if sf > 0.0 else 0.0), [{tracked}]")
    return compile_function("\n".join(lines), "step", "<parity-step>")


def _unpack(units: tuple[int, ...]) -> str:
    return "; ".join(f"z{3 * k + a} = z[{3 * k + a}]" for k in units for a in range(3))


def all_subsets(rotations: Sequence[np.ndarray]) -> dict[tuple[int, ...], SubsetParity]:
    """Parity of every subset of ≥ 2 units (16 − 5 = 11 for four units)."""
    n = len(rotations)
    out = {}
    for size in range(n, 1, -1):
        for s in itertools.combinations(range(n), size):
            out[s] = build_subset(rotations, s)
    return out
