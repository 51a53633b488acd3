"""The heading a longwall pass without face-end fixes can keep, from the gyro figures alone.

    python3 benchmarks/heading_limit.py                       # longwall-pass, both presets
    python3 benchmarks/heading_limit.py --scenario longwall-shift --heading-sd 0.1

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
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from firmware_py.sim import errors as sim_errors
from firmware_py.sim import scenarios


def timeline(name: str, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(speed along the track, standing) per ``step_s`` of the scenario's reference."""
    truth = scenarios.build(name, rate_hz=10.0)
    k = max(1, round(step_s * truth.rate_hz))
    speed = np.linalg.norm(truth.v_enu, axis=1)[::k]
    sign = np.sign(np.gradient(truth.chainage_m))[::k]
    still = (speed < 1e-3) & (np.linalg.norm(truth.omega_nb_b, axis=1)[::k] < 1e-6)
    return sign * speed, still


def limit(preset: str, units: int, name: str, heading_sd_deg: float,
          step_s: float = 1.0) -> dict[str, float]:
    g = sim_errors.PRESETS[preset].gyro
    sig = g.instability_sigma / math.sqrt(units)
    arw = g.noise_density / math.sqrt(units)
    tau = g.instability_tau_s
    v, still = timeline(name, step_s)
    # states: y (m), ψ (rad), b, m (rad/s)
    p = np.diag([0.0, math.radians(heading_sd_deg) ** 2, math.radians(10.0) ** 2, sig**2])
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
    return {"heading_deg": math.degrees(math.sqrt(p[1, 1])), "max_heading_deg":
            math.degrees(worst[1]), "across_m": math.sqrt(p[0, 0]), "max_across_m": worst[0]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="longwall-pass")
    ap.add_argument("--preset", action="append", help="error preset (repeatable); default "
                    "adis16448 and mpu6050")
    ap.add_argument("--heading-sd", type=float, default=0.1, help="survey heading 1σ, ° (0.1)")
    args = ap.parse_args(argv)
    print(f"{args.scenario}, survey heading {args.heading_sd}° 1σ, no face-end fixes: "
          "1σ at the end (largest along the run)")
    print("| preset | units | heading ° | across-face m |")
    print("|---|---|---|---|")
    for preset in args.preset or ["adis16448", "mpu6050"]:
        for units in (4, 1):
            f = limit(preset, units, args.scenario, args.heading_sd)
            print(f"| {preset} | {units} | {f['heading_deg']:.2f} ({f['max_heading_deg']:.2f}) "
                  f"| {f['across_m']:.2f} ({f['max_across_m']:.2f}) |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
