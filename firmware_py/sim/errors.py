"""Sensor error models applied to ideal unit outputs (SPEC §3, §5; HARDWARE.md §4).

For each unit k and each sensor (gyro, accelerometer), in the unit's own axes:

    y_k(t) = Q( (1 + s_k) ⊙ (I + N_k) x_k(t) + d + b_k + m_k(t) + n_k(t) )

``d`` deterministic drift, identical in every unit's own axes (what the differential layout
cancels); ``b_k`` per-unit constant (turn-on) bias, drawn once per run; ``m_k`` bias
instability, a first-order Gauss–Markov process started in its stationary distribution;
``n_k`` white noise from a density (rad/s/√Hz = rad/√s angle random walk, m/s²/√Hz = m/s/√s
velocity random walk), per-sample σ = density·√rate; ``s_k`` per-unit scale-factor error per axis;
``N_k`` per-unit axis misalignment (zero diagonal; its six off-diagonal elements, radians, tilt
each sensing axis off the unit's nominal axis: part a rotation of the triad, part
non-orthogonality); ``Q`` clipping to the full-scale range and rounding to the chip's LSB.

Datasheet tolerances quoted as ±limits (MPU-6050 zero-rate offset ±20 °/s, scale ±3 %) are
taken as 3σ of the unit-to-unit spread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from firmware_py.sim import SimError

G0_MPS2 = 9.80665  # standard gravity: the datasheets' "g"
DEG = math.pi / 180.0
DPH = DEG / 3600.0  # °/h in rad/s
MG = 1e-3 * G0_MPS2
UG = 1e-6 * G0_MPS2

Vec3 = tuple[float, float, float]
_ZERO: Vec3 = (0.0, 0.0, 0.0)


class PresetError(SimError, ValueError):
    """Unknown error preset or bad error-model input."""


@dataclass(frozen=True)
class SensorModel:
    """Error figures of one sensor (gyro: rad/s units; accelerometer: m/s² units), per axis."""

    drift: Vec3 = _ZERO  # deterministic, same in every unit's own axes
    bias_sigma: Vec3 = _ZERO  # per-unit constant bias, 1σ
    instability_sigma: float = 0.0  # Gauss–Markov bias instability, 1σ
    instability_tau_s: float = 100.0
    noise_density: float = 0.0  # white noise, per √Hz
    scale_sigma: float = 0.0  # per-unit scale-factor error, 1σ (fraction)
    misalignment_sigma: float = 0.0  # per-unit off-diagonal axis misalignment, 1σ (rad)
    lsb: float | None = None  # quantisation step
    full_scale: float | None = None  # clip at ± this


@dataclass(frozen=True)
class ErrorPreset:
    name: str
    description: str
    gyro: SensorModel = field(default_factory=SensorModel)
    accel: SensorModel = field(default_factory=SensorModel)


# Deterministic drift of the ``paper`` preset, fitted (``firmware_py.sim.fit``) so that the
# original (unit 1 alone) column on ``undulation`` lands on the paper's (SPEC §6); see
# docs/SIMULATION.md. Everything else in that preset comes from the MPU-6050 figures.
# Gyro ≈ (−128, −125, +131) °/h, accelerometer ≈ (+0.70, −0.45, −0.03) mg.
PAPER_GYRO_DRIFT_RPS: Vec3 = (-6.207425e-4, -6.070955e-4, 6.332132e-4)
PAPER_ACCEL_DRIFT_MPS2: Vec3 = (6.850802e-3, -4.399683e-3, -3.359522e-4)

_MPU_GYRO_NOISE = 0.005 * DEG  # 0.005 °/s/√Hz [PS6050]
_MPU_ACCEL_NOISE = 400.0 * UG  # 400 µg/√Hz [PS6050]
_MPU_GYRO_INSTABILITY = 4.3 * DPH  # Allan bias instability, one measurement (HARDWARE.md §4)

PRESETS: dict[str, ErrorPreset] = {
    "none": ErrorPreset("none", "ideal sensors: no errors, no quantisation"),
    "paper": ErrorPreset(
        "paper",
        "the paper's assumption: common deterministic drift (fitted) + MPU-6050 random drift",
        gyro=SensorModel(
            drift=PAPER_GYRO_DRIFT_RPS,
            instability_sigma=_MPU_GYRO_INSTABILITY,
            instability_tau_s=100.0,
            noise_density=_MPU_GYRO_NOISE,
        ),
        accel=SensorModel(drift=PAPER_ACCEL_DRIFT_MPS2, noise_density=_MPU_ACCEL_NOISE),
    ),
    "mpu6050": ErrorPreset(
        "mpu6050",
        "MPU-6050 datasheet (±250 °/s, ±2 g): turn-on biases, noise, scale, LSB quantisation",
        gyro=SensorModel(
            bias_sigma=(20.0 / 3 * DEG,) * 3,
            instability_sigma=_MPU_GYRO_INSTABILITY,
            instability_tau_s=100.0,
            noise_density=_MPU_GYRO_NOISE,
            scale_sigma=0.03 / 3,
            lsb=DEG / 131.0,
            full_scale=250.0 * DEG,
        ),
        accel=SensorModel(
            bias_sigma=(50.0 / 3 * MG, 50.0 / 3 * MG, 80.0 / 3 * MG),
            noise_density=_MPU_ACCEL_NOISE,
            scale_sigma=0.03 / 3,
            lsb=G0_MPS2 / 16384.0,
            full_scale=2.0 * G0_MPS2,
        ),
    ),
    "adis16448": ErrorPreset(
        "adis16448",
        "ADIS16448 (±1000 °/s, ±18 g): RotorS turn-on biases, datasheet ARW/VRW and stability",
        gyro=SensorModel(
            bias_sigma=(0.5 * DEG,) * 3,  # RotorS turn-on σ [ROTORS]
            instability_sigma=14.5 * DPH,
            instability_tau_s=1000.0,
            noise_density=0.66 * DEG / 60.0,  # ARW 0.66 °/√h
            scale_sigma=0.0,  # factory calibrated; tolerance not in HARDWARE.md
            lsb=0.04 * DEG,
            full_scale=1000.0 * DEG,
        ),
        accel=SensorModel(
            bias_sigma=(20.0 * MG,) * 3,  # RotorS turn-on σ [ROTORS]
            instability_sigma=0.25 * MG,  # UNCONFIRMED in HARDWARE.md
            instability_tau_s=300.0,
            noise_density=0.11 / 60.0,  # VRW 0.11 m/s/√h
            scale_sigma=0.0,
            lsb=G0_MPS2 / 1200.0,
            full_scale=18.0 * G0_MPS2,
        ),
    ),
}
# The adis16448 preset with per-unit scale-factor and axis-misalignment errors, to exercise the
# multi-position calibration (firmware_py.calib). The magnitudes (0.3 % and 0.1°, 1σ) are
# UNCONFIRMED: HARDWARE.md gives no scale or alignment tolerance for the factory-calibrated part.
PRESETS["adis16448-uncal"] = ErrorPreset(
    "adis16448-uncal",
    "adis16448 plus per-unit scale-factor (0.3 %) and axis-misalignment (0.1°) errors, 1σ",
    gyro=replace(PRESETS["adis16448"].gyro, scale_sigma=0.003, misalignment_sigma=0.1 * DEG),
    accel=replace(PRESETS["adis16448"].accel, scale_sigma=0.003, misalignment_sigma=0.1 * DEG),
)


def list_presets() -> dict[str, str]:
    """Preset name → one-line description."""
    return {k: v.description for k, v in PRESETS.items()}


def get_preset(name: str) -> ErrorPreset:
    try:
        return PRESETS[name]
    except KeyError:
        raise PresetError(
            f"unknown error preset {name!r} (choose from: {', '.join(PRESETS)})"
        ) from None


def gauss_markov(
    rng: np.random.Generator,
    shape: tuple[int, ...],
    n: int,
    sigma: float,
    tau_s: float,
    dt_s: float,
) -> np.ndarray:
    """First-order Gauss–Markov samples, (shape[0], n, *shape[1:]), stationary from the start.

    x_{j+1} = φ x_j + σ√(1−φ²) w_j, φ = exp(−dt/τ). Solved in blocks by a scaled cumulative sum
    (φ^−B stays finite for B·dt/τ ≤ 50).
    """
    phi = math.exp(-dt_s / tau_s)
    c = sigma * math.sqrt(max(0.0, 1.0 - phi * phi))
    lead = shape[0]
    rest = shape[1:]
    x = rng.standard_normal((lead, *rest)) * sigma
    out = rng.standard_normal((lead, n, *rest))
    out *= c  # the innovations e_j, then (in place, blocks of at most 50·τ) the process
    block = max(1, int(50.0 * tau_s / dt_s))
    bshape = (1, -1) + (1,) * len(rest)
    for start in range(0, n, block):
        stop = min(n, start + block)
        j = np.arange(stop - start, dtype=float)
        pw = (phi**j).reshape(bshape)  # φ^j
        # x_j (j from 0 in block, x_0 = φ·x_prev + e_0): x_j = φ^(j+1) x_prev + Σ_{i≤j} φ^(j−i) e_i
        e = out[:, start:stop]
        e /= pw
        np.cumsum(e, axis=1, out=e)
        e *= pw
        e += (phi * pw) * x[:, None]
        x = out[:, stop - 1]
    return out


@dataclass(frozen=True)
class UnitConstants:
    """The per-unit constants one run drew for one sensor: what a calibration should find."""

    scale: np.ndarray  # (U, 3): 1 + s_k
    bias: np.ndarray  # (U, 3): b_k (the common drift d not included)
    misalignment: np.ndarray  # (U, 3, 3): I + N_k

    def matrix(self) -> np.ndarray:
        """(U, 3, 3): the whole linear map of each unit, diag(1 + s_k)·(I + N_k)."""
        return self.scale[:, :, None] * self.misalignment


def _apply_one(
    x: np.ndarray, m: SensorModel, rng: np.random.Generator, rate_hz: float, quantise: bool,
    consts: UnitConstants | None = None,
) -> tuple[np.ndarray, UnitConstants]:
    units, n, _ = x.shape
    if consts is None:
        scale = 1.0 + m.scale_sigma * rng.standard_normal((units, 1, 3))
        bias = np.asarray(m.bias_sigma) * rng.standard_normal((units, 1, 3))
        mis = np.broadcast_to(np.eye(3), (units, 3, 3)).copy()
        if m.misalignment_sigma > 0.0:  # drawn only then: runs without it keep their stream
            off = ~np.eye(3, dtype=bool)
            mis[:, off] += m.misalignment_sigma * rng.standard_normal((units, 6))
        turn = m.misalignment_sigma > 0.0
    else:
        if consts.scale.shape != (units, 3):
            raise PresetError(f"constants for {len(consts.scale)} units, data has {units}")
        scale = consts.scale[:, None, :]
        bias = consts.bias[:, None, :]
        mis = consts.misalignment
        turn = bool(np.any(mis != np.eye(3)))
    if turn:
        x = np.einsum("uij,unj->uni", mis, x)
    y = x * scale  # the terms added in place, in the order of the model
    y += np.asarray(m.drift)
    y += bias
    if m.instability_sigma > 0.0:
        y += gauss_markov(
            rng, (units, 3), n, m.instability_sigma, m.instability_tau_s, 1.0 / rate_hz
        )
    if m.noise_density > 0.0:
        w = rng.standard_normal(x.shape)
        w *= m.noise_density * math.sqrt(rate_hz)
        y += w
        del w
    if quantise:
        if m.full_scale is not None:
            np.clip(y, -m.full_scale, m.full_scale, out=y)
        if m.lsb is not None:
            y /= m.lsb
            np.round(y, out=y)
            y *= m.lsb
    consts = UnitConstants(scale[:, 0, :].copy(), bias[:, 0, :].copy(), mis)
    return y, consts


def apply(
    gyro: np.ndarray,
    accel: np.ndarray,
    preset: str | ErrorPreset,
    rng: np.random.Generator,
    rate_hz: float,
    quantise: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Add a preset's errors to ideal outputs (U units, N samples, 3 axes), unit axes.

    Returns new (gyro rad/s, accel m/s²) arrays of the same shape. ``quantise=False`` leaves the
    clipping and LSB rounding to whoever consumes the data (the register-level fakes do their
    own). Raises ``PresetError`` for an unknown preset name or mismatched shapes.
    """
    g_out, a_out, _, _ = apply_detailed(gyro, accel, preset, rng, rate_hz, quantise)
    return g_out, a_out


def apply_detailed(
    gyro: np.ndarray,
    accel: np.ndarray,
    preset: str | ErrorPreset,
    rng: np.random.Generator,
    rate_hz: float,
    quantise: bool = True,
    constants: tuple[UnitConstants, UnitConstants] | None = None,
) -> tuple[np.ndarray, np.ndarray, UnitConstants, UnitConstants]:
    """``apply``, also returning the per-unit constants drawn (gyro's, then accel's).

    ``constants`` (gyro's, accel's): the same units again (another record of the units an
    earlier call drew); only the time-varying errors are drawn then."""
    p = get_preset(preset) if isinstance(preset, str) else preset
    g = np.asarray(gyro, dtype=float)
    a = np.asarray(accel, dtype=float)
    if g.ndim != 3 or g.shape[-1] != 3 or a.shape != g.shape:
        raise PresetError(f"gyro and accel must both be (units, N, 3); got {g.shape} and {a.shape}")
    if not rate_hz > 0.0:
        raise PresetError(f"rate_hz must be > 0, got {rate_hz}")
    gc, ac = (None, None) if constants is None else constants
    g_out, g_consts = _apply_one(g, p.gyro, rng, rate_hz, quantise, gc)
    a_out, a_consts = _apply_one(a, p.accel, rng, rate_hz, quantise, ac)
    return g_out, a_out, g_consts, a_consts
