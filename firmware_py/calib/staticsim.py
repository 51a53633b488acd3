"""Simulated static records for checking the characterisation and the calibration.

``static_outputs``: the ideal outputs of units on a plate at rest in a given attitude (earth
rate and the reaction to gravity, each unit through its mounting), the simulator's error preset
added by ``firmware_py.sim.errors``. ``theory_adev``: the closed-form Allan deviation of the
processes that preset simulates (white noise, Gauss–Markov instability, LSB rounding), the
independent number the characterisation is checked against.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_py.nav import attitude, earth
from firmware_py.sim import errors as sim_errors

LAT_DEG = 53.0  # a UK coalfield, the bench's default site
H_M = 0.0


def body_static(c_bn: np.ndarray, lat_deg: float = LAT_DEG, h_m: float = H_M
                ) -> tuple[np.ndarray, np.ndarray]:
    """(ω_ie in body axes, specific force in body axes) at rest with attitude C_b^n (ENU)."""
    lat = math.radians(lat_deg)
    w_n = np.asarray(earth.earth_rate_n(lat))
    f_n = np.array([0.0, 0.0, earth.gravity(lat, h_m)])
    return c_bn.T @ w_n, c_bn.T @ f_n


def c_bn_from_angles(heading_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    q = attitude.quat_from_angles(math.radians(heading_deg), math.radians(pitch_deg),
                                 math.radians(roll_deg))
    return np.asarray(attitude.dcm_from_quat(q))


def static_outputs(
    c_bn: np.ndarray, rotations: np.ndarray, n: int, lat_deg: float = LAT_DEG
) -> tuple[np.ndarray, np.ndarray]:
    """Ideal (gyro, accel) of U units, (U, n, 3), at rest; ``rotations[k]`` body → unit k."""
    w_b, f_b = body_static(c_bn, lat_deg)
    r = np.asarray(rotations, dtype=float)
    g = np.einsum("uij,j->ui", r, w_b)
    a = np.einsum("uij,j->ui", r, f_b)
    return (np.repeat(g[:, None, :], n, axis=1), np.repeat(a[:, None, :], n, axis=1))


def static_record(preset: str, duration_s: float, rate_hz: float = 100.0, units: int = 4,
                  seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A level plate at rest for ``duration_s`` with ``preset``'s errors: (gyro, accel) (U,N,3)."""
    n = round(duration_s * rate_hz)
    rot = np.broadcast_to(np.eye(3), (units, 3, 3))
    g, a = static_outputs(np.eye(3), rot, n)
    return sim_errors.apply(g, a, preset, np.random.default_rng(seed), rate_hz)


def write_export(directory: str | Path, gyro: np.ndarray, accel: np.ndarray, rate_hz: float,
                 meta: dict | None = None) -> Path:
    """``meta.json`` and ``unit1.csv``.. in the ``shearer-ins simulate --export`` layout."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    n = gyro.shape[1]
    m = {"rate_hz": rate_hz, "samples": n, "duration_s": n / rate_hz}
    m.update(meta or {})
    (out / "meta.json").write_text(json.dumps(m, indent=2) + "\n")
    t = np.arange(n) / rate_hz
    for k in range(gyro.shape[0]):
        data = np.column_stack((t, gyro[k], accel[k]))
        np.savetxt(out / f"unit{k + 1}.csv", data, fmt="%.17g", delimiter=",",
                   header="t_s,gx,gy,gz,ax,ay,az", comments="")
    return out


def theory_avar(taus: np.ndarray, model: sim_errors.SensorModel, rate_hz: float,
                quantised: bool = True) -> np.ndarray:
    """Allan variance of the model's random processes at ``taus`` (closed forms).

    White noise of density q (and, quantised, LSB rounding, white at lsb²/12 per sample):
    q²/τ. First-order Gauss–Markov of variance σ² and correlation time T:
    (2σ²T²/τ²)·(τ/T − 3/2 + 2e^(−τ/T) − e^(−2τ/T)/2)  (e.g. IEEE Std 952 Annex C).
    """
    tau = np.asarray(taus, dtype=float)
    q2 = model.noise_density**2
    if quantised and model.lsb is not None:
        q2 = q2 + model.lsb**2 / 12.0 / rate_hz
    av = q2 / tau
    if model.instability_sigma > 0.0:
        s2, tc = model.instability_sigma**2, model.instability_tau_s
        x = tau / tc
        av = av + 2.0 * s2 / x**2 * (x - 1.5 + 2.0 * np.exp(-x) - 0.5 * np.exp(-2.0 * x))
    return av


def theory_figures(model: sim_errors.SensorModel, rate_hz: float) -> dict[str, float]:
    """IEEE 952 figures of the simulated process's own Allan curve: N at τ=1 s on the −½ line
    (the white part alone), B = min σ / 0.664 (the minimum found on a fine grid)."""
    from firmware_py.calib.characterise import BI_FACTOR, floor_index

    taus = np.logspace(-2, 6, 4001)
    ad = np.sqrt(theory_avar(taus, model, rate_hz))
    q2 = model.noise_density**2 + (model.lsb**2 / 12.0 / rate_hz if model.lsb else 0.0)
    i = floor_index(ad)
    return {"N": math.sqrt(q2), "B": float(ad[i] / BI_FACTOR), "tau_min_s": float(taus[i])}


def small_rotation(rotvec_rad: np.ndarray) -> np.ndarray:
    """The rotation matrix of a rotation vector (Rodrigues)."""
    v = np.asarray(rotvec_rad, dtype=float)
    th = float(np.linalg.norm(v))
    if th == 0.0:
        return np.eye(3)
    k = v / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * kx + (1 - math.cos(th)) * kx @ kx


def c_bn_with_up(up_b: np.ndarray, heading_rad: float) -> np.ndarray:
    """A C_b^n whose navigation up axis is the body direction ``up_b``, turned by a heading."""
    z = np.asarray(up_b, dtype=float) / np.linalg.norm(up_b)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c_nb = np.vstack((x, y, z))  # rows: E, N, U in body axes
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ c_nb  # C_b^n


@dataclass
class MultiPositionSim:
    positions: list  # calibrate.Position
    gyro: object  # sim_errors.UnitConstants
    accel: object
    true_rotations: np.ndarray
    nominal_rotations: np.ndarray
    lat_deg: float
    # The bias each unit really had over the session: outputs minus the drawn linear map of
    # the ideal inputs, averaged (the constant bias plus the instability's mean, and noise).
    gyro_session_bias: np.ndarray
    accel_session_bias: np.ndarray


def multiposition(preset: str | sim_errors.ErrorPreset, ups: np.ndarray, seconds: float,
                  nominal_rotations: np.ndarray, true_rotations: np.ndarray,
                  rate_hz: float = 100.0, seed: int | list[int] = 0,
                  lat_deg: float = LAT_DEG, quantise: bool = True,
                  constants: tuple | None = None) -> MultiPositionSim:
    """A calibration session: the plate still ``seconds`` at each body-up direction (random
    heading), one continuous record through the preset (so every position shares the units'
    constants and the bias instability runs on), reduced to per-position means.
    ``constants``: the units' (gyro, accel) ``UnitConstants`` when they are units an earlier
    simulation drew (``errors.apply_detailed``), else drawn here."""
    from firmware_py.calib.calibrate import Position

    rng = np.random.default_rng(seed)
    n = round(seconds * rate_hz)
    gs, as_ = [], []
    for up in ups:
        c_bn = c_bn_with_up(up, rng.uniform(0.0, 2.0 * math.pi))
        g, a = static_outputs(c_bn, true_rotations, n, lat_deg)
        gs.append(g)
        as_.append(a)
    g_all, a_all = np.concatenate(gs, axis=1), np.concatenate(as_, axis=1)
    g_out, a_out, gc, ac = sim_errors.apply_detailed(g_all, a_all, preset, rng, rate_hz,
                                                       quantise, constants)
    positions = []
    for i in range(len(ups)):
        sl = slice(i * n, (i + 1) * n)
        positions.append(Position(g_out[:, sl].mean(axis=1), a_out[:, sl].mean(axis=1),
                                  g_out[:, sl].std(axis=1), a_out[:, sl].std(axis=1), n))
    def session_bias(out: np.ndarray, ideal: np.ndarray, c: sim_errors.UnitConstants):
        return (out - np.einsum("uij,unj->uni", c.matrix(), ideal)).mean(axis=1)

    return MultiPositionSim(positions, gc, ac, np.asarray(true_rotations),
                            np.asarray(nominal_rotations), lat_deg,
                            session_bias(g_out, g_all, gc), session_bias(a_out, a_all, ac))
