"""What a longwall pass without face-end fixes can keep of its heading: a bound from the gyro
figures alone, independent of the navigator (``benchmarks/heading_limit.py`` prints it).

Heading is not observable between fixes: every stop measures the gyro bias (ZARU), nothing
measures heading, so the best any filter can do is carry the heading the survey gave through
the bias changes between stops. This is that bound, computed without any of the navigator's
code: a four-state linear Kalman filter, 1 s steps, on the scenario's own timeline (standing
where the reference moves less than 1 mm/s and turns less than 1e-6 rad/s):

    ψ̇ = −(b + m) + w_arw,   ḃ = 0,   ṁ = −m/τ + w,   ẏ = v ψ

with ``b`` the turn-on bias (measured at the start stand), ``m`` the in-run Gauss–Markov part
(σ and τ of the preset, fused over U independent units: σ/√U), the angle random walk of the
preset /√U, ``y`` the across-face offset the heading error turns the along-face speed ``v``
into (a perfect NHC and odometer), and at each standing second a ZARU measurement of ``b + m``
with the angle random walk's variance over that second. The figures are the 1σ at the end of
the run and the largest along it; a consistent navigator reports at least these without fixes.
Gyrocompassing is left out: at a stand a heading error δψ shows in the horizontal gyros as
Ω cos L · δψ (0.4 °/h for 2° at 34°), far inside their own in-run bias changes between stops
(several °/h), so the stands tell nothing of a heading error of degrees.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_py.sim import errors as sim_errors
from firmware_py.sim import scenarios


def timeline(name: str, step_s: float, static_lead_s: float = 0.0
             ) -> tuple[np.ndarray, np.ndarray]:
    """(speed along the track, standing) per ``step_s`` of the scenario's reference."""
    truth = scenarios.build(name, rate_hz=10.0, static_lead_s=static_lead_s)
    k = max(1, round(step_s * truth.rate_hz))
    speed = np.linalg.norm(truth.v_enu, axis=1)[::k]
    sign = np.sign(np.gradient(truth.chainage_m))[::k]
    still = (speed < 1e-3) & (np.linalg.norm(truth.omega_nb_b, axis=1)[::k] < 1e-6)
    return sign * speed, still


def heading_bound(preset: str, units: int, name: str, heading_sd_deg: float,
                  step_s: float = 1.0, static_lead_s: float = 0.0) -> dict[str, float]:
    """The bound (1σ at the end and the largest along the run) for ``units`` fused units of
    ``preset`` on scenario ``name``: keys heading_deg, max_heading_deg, across_m, max_across_m."""
    g = sim_errors.PRESETS[preset].gyro
    v, still = timeline(name, step_s, static_lead_s)
    return bound_from_timeline(v, still, g.instability_sigma / math.sqrt(units),
                               g.instability_tau_s, g.noise_density / math.sqrt(units),
                               math.radians(heading_sd_deg), step_s)


def bound_from_timeline(v: np.ndarray, still: np.ndarray, sig: float, tau: float, arw: float,
                        heading_sd_rad: float, step_s: float,
                        turn_on_sd: float = math.radians(10.0)) -> dict[str, float]:
    """The module's filter over a timeline: ``v`` (K,) along-track speed and ``still`` (K,) per
    ``step_s``; ``sig`` (rad/s), ``tau`` (s) of the in-run bias, ``arw`` (rad/s/√Hz),
    ``turn_on_sd`` (rad/s) of the turn-on bias (any MEMS part's is far above its in-run σ)."""
    # states: y (m), ψ (rad), b, m (rad/s); m starts stationary
    p = np.diag([0.0, heading_sd_rad**2, turn_on_sd**2, sig**2])
    phi_m = math.exp(-step_s / tau)
    q = np.diag([0.0, arw**2 * step_s, 0.0, sig**2 * (1.0 - phi_m**2)])
    h = np.array([[0.0, 0.0, 1.0, 1.0]])
    r = arw**2 / step_s
    worst = np.zeros(2)
    for vk, sk in zip(v, still, strict=True):
        f = np.array([[1.0, vk * step_s, 0.0, 0.0],
                      [0.0, 1.0, -step_s, -step_s],
                      [0.0, 0.0, 1.0, 0.0],
                      [0.0, 0.0, 0.0, phi_m]])
        p = f @ p @ f.T + q
        if sk:
            s = float((h @ p @ h.T)[0, 0]) + r
            k = p @ h.T / s
            p = p - k @ h @ p
        worst = np.maximum(worst, np.sqrt([p[0, 0], p[1, 1]]))
    return {"heading_deg": math.degrees(math.sqrt(p[1, 1])),
            "max_heading_deg": math.degrees(float(worst[1])),
            "across_m": math.sqrt(p[0, 0]), "max_across_m": float(worst[0])}
