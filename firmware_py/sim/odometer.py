"""The haulage drive's odometer: what its encoder counts along a reference trajectory.

The drive's pinion runs on the conveyor's rack at the contact point ``l`` (body axes, from the
body reference point). That point moves at ``v_b + ω_nb^b × l`` in body axes, and the encoder
sees only the forward (body y) part; with no sideways slip ``v_b = (0, v, 0)``, so the true
distance of the contact point is

    s(t) = chainage(t) + ∫ (ω_nb^b × l)_y dt = chainage(t) + ∫ (ω_z l_x − ω_x l_z) dt.

The reading adds a scale error ``s_f`` (pinion wear, rack pitch: the drive reads (1 + s_f)× the
true distance), an over-read while cutting ``m(t)`` (slip under cutting load, a first-order
Gauss–Markov process of 1σ ``slip_sd`` and correlation time ``slip_tau_s``), and noise
``noise_sd`` on the position that is a function of the travelled distance (rack pitch and
backlash: bounded, not a random walk; it holds while the machine stands, so a standstill reads
no counts, and it never stalls a moving count), and it is quantised to whole counts:

    count(t) = ⌊(∫ (1 + s_f + m·cutting) ds + n(t)) / m_per_count⌋,   reading = count·m_per_count.

Figures for ``default`` (AIDING.md: scale 1–3 % from slip and wear; the covariance analysis
there assumes 1 % scale): 1 % scale, 0.5 % slip wandering over a minute, 1 mm counts, 2 mm
noise, the contact point 0.5 m to the goaf side, 2 m ahead and 0.8 m below the reference point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_py.sim import SimError
from firmware_py.sim import errors as sim_errors
from firmware_py.sim.scenarios import Trajectory

Vec3 = tuple[float, float, float]


NOISE_STEP_M = 0.05  # travel between independent values of the position noise


class OdometerError(SimError, ValueError):
    """Unknown odometer preset or impossible odometer parameters."""


@dataclass(frozen=True)
class OdometerModel:
    """Error figures of the haulage drive's odometer (see the module docstring)."""

    scale_error: float = 0.01  # fraction: the drive reads (1 + s)× the true distance
    slip_sd: float = 0.005  # 1σ of the extra fractional over-read while cutting
    slip_tau_s: float = 60.0  # its correlation time
    noise_sd: float = 0.002  # m, on the position, varying along the travel (module doc)
    m_per_count: float = 0.001  # m per encoder count
    lever_arm_m: Vec3 = (-0.5, 2.0, -0.8)  # rack contact point, body axes
    # The same rack's wobble: the NHC's contact point off the rack's line, lateral and
    # vertical, m 1σ per axis (``sim.rack``; the guide shoes' clearance, a few mm).
    wobble_sd: float = 0.003
    name: str = "custom"

    def check(self) -> OdometerModel:
        if not (math.isfinite(self.scale_error) and self.scale_error > -1.0):
            raise OdometerError(f"scale_error must be > -1, got {self.scale_error}")
        if not (self.slip_sd >= 0.0 and math.isfinite(self.slip_sd)):
            raise OdometerError(f"slip_sd must be ≥ 0, got {self.slip_sd}")
        if not self.slip_tau_s > 0.0:
            raise OdometerError(f"slip_tau_s must be > 0, got {self.slip_tau_s}")
        if not (self.noise_sd >= 0.0 and math.isfinite(self.noise_sd)):
            raise OdometerError(f"noise_sd must be ≥ 0, got {self.noise_sd}")
        if not (self.wobble_sd >= 0.0 and math.isfinite(self.wobble_sd)):
            raise OdometerError(f"wobble_sd must be ≥ 0, got {self.wobble_sd}")
        if not (self.m_per_count > 0.0 and math.isfinite(self.m_per_count)):
            raise OdometerError(f"m_per_count must be > 0, got {self.m_per_count}")
        if len(self.lever_arm_m) != 3 or not all(math.isfinite(x) for x in self.lever_arm_m):
            raise OdometerError(f"lever_arm_m must be 3 finite numbers, got {self.lever_arm_m}")
        return self


PRESETS: dict[str, OdometerModel] = {
    "ideal": OdometerModel(
        name="ideal",
        scale_error=0.0,
        slip_sd=0.0,
        noise_sd=0.0,
        wobble_sd=0.0,
        m_per_count=1e-6,
        lever_arm_m=(0.0, 0.0, 0.0),
    ),
    "default": OdometerModel(name="default"),
}


def get(name: str) -> OdometerModel:
    try:
        return PRESETS[name]
    except KeyError:
        raise OdometerError(
            f"unknown odometer {name!r} (choose from: {', '.join(PRESETS)})"
        ) from None


def true_distance(truth: Trajectory, lever_arm_m: Vec3) -> np.ndarray:
    """(N,) the signed distance the rack contact point has run along body y, m (0 at start).

    The lever term is integrated by the trapezoidal rule on the samples (its rate is smooth: the
    error is ~dt²/12 of its second derivative, far below a count).
    """
    lx, _, lz = (float(x) for x in lever_arm_m)
    w = truth.omega_nb_b
    rate = w[:, 2] * lx - w[:, 0] * lz
    s = truth.chainage_m.copy()
    if lx or lz:
        dt = np.diff(truth.t_s)
        s[1:] += np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt)
    return s


def measure(truth: Trajectory, model: OdometerModel, rng: np.random.Generator) -> np.ndarray:
    """(N,) cumulative signed distance read at ``truth.t_s``, m (= whole counts × m_per_count)."""
    m = model.check()
    s = true_distance(truth, m.lever_arm_m)
    ds = np.diff(s)
    gain = np.full(ds.shape, 1.0 + m.scale_error)
    if m.slip_sd > 0.0:
        dt = 1.0 / truth.rate_hz
        slip = sim_errors.gauss_markov(rng, (1,), truth.n - 1, m.slip_sd, m.slip_tau_s, dt)[0]
        gain += slip * truth.cutting[1:]
    read = np.zeros(truth.n)
    read[1:] = np.cumsum(gain * ds)
    if m.noise_sd > 0.0:
        # A function of where the pinion is on the rack, not of time: random knots every
        # NOISE_STEP_M of travel, linear between. So it holds still while the machine stands,
        # and a moving machine's count never stalls or runs backwards by chance (the slope is
        # ≈ noise_sd / NOISE_STEP_M ≪ 1), as a real rack's pitch and backlash error behaves.
        travel = np.concatenate(([0.0], np.cumsum(np.abs(ds))))
        knots = m.noise_sd * rng.standard_normal(int(travel[-1] / NOISE_STEP_M) + 2)
        knots[0] = 0.0
        read += np.interp(travel, NOISE_STEP_M * np.arange(len(knots)), knots)
    # The small offset keeps a reading exactly on a count boundary from flickering by rounding.
    return np.floor(read / m.m_per_count + 1e-9) * m.m_per_count
