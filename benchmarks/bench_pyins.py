"""Our aided filter against pyins's ``run_feedback_filter`` on the same 100 Hz steps.

    python3 benchmarks/bench_pyins.py [--minutes 10] [--repeat 3]

pyins (PyPI ``python-ins``, which brings numba) is not a dependency of shearer-ins: without it
this says so and exits 0. Both filters get the same data: one simulated run of the first
``--minutes`` of ``longwall-pass`` (60 s stand, then cutting at 0.15 m/s), four ADIS16448
units (preset ``adis16448``) fused by ``fusion.fuse_array``, and the ``default`` odometer.

- ours: ``navigate.navigate`` (what ``shearer-ins navigate`` runs: fusion, alignment over the
  first 10 s, then ``nav.aided.Navigator`` with one run), aiding zupt,nhc,odometer at 2 Hz;
- pyins: the same fused samples turned into its axes (NED; body forward, right, down),
  ``strapdown.compute_increments_from_imu``, then ``filters.run_feedback_filter`` from the true
  start, its sensor models (bias, noise, bias walk) from the same preset figures as ours,
  covariance propagated every 0.5 s, and one
  ``measurements.BodyVelocity`` a filter interval (2 Hz): the odometer's speed along the
  forward axis and zero across and down (NHC; it is a ZUPT while the odometer reads nothing).

Printed: the machine, the median of ``--repeat`` wall times of each (pyins's numba code is
compiled by a first, untimed call on a short stretch), µs per 100 Hz step, and each solution's
final horizontal error against the truth (a check that both ran sensibly, not a comparison of
accuracy: the filters' models differ).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from machine_info import describe

from firmware_py import navigate as nav_cli
from firmware_py import recording
from firmware_py.nav import earth, fusion
from firmware_py.sim import aided as sim_aided
from firmware_py.sim import errors as sim_errors
from firmware_py.sim import inverse, scenarios
from firmware_py.sim import odometer as sim_odometer

RATE = 100.0
EPOCH_S = 0.5
KINDS = frozenset({"zupt", "nhc", "odometer"})


def _data(minutes: float, seed: int):
    truth = scenarios.build("longwall-pass", rate_hz=RATE)
    n = min(truth.n, round(minutes * 60.0 * RATE) + 1)
    rot, arm = fusion.paper_layout()
    ideal_g, ideal_a = inverse.unit_outputs(truth, rot, arm)
    rng = np.random.default_rng(seed)
    g, a = sim_errors.apply(ideal_g[:, :n], ideal_a[:, :n], "adis16448", rng, RATE)
    odo_model = sim_odometer.get("default")
    odo = sim_odometer.measure(truth, odo_model, rng)[:n]
    rec = recording.Recording(
        rate_hz=RATE, lat_deg=math.degrees(truth.lat_rad[0]),
        lon_deg=math.degrees(truth.lon_rad[0]), h_m=float(truth.h_m[0]),
        heading_deg=float(truth.angles_deg()[0, 0]), heading_sd_deg=0.1,
        rotations=np.asarray(rot), lever_arms_m=np.asarray(arm),
        odometer_lever_arm_m=np.asarray(odo_model.lever_arm_m), face_ends=(),
        web_enu_m=(0.0, 0.0, 0.0), t_s=truth.t_s[:n], gyro_rps=g, accel_mps2=a,
        odometer_t_s=truth.t_s[:n], odometer_m=odo,
    )
    return truth, rec, n


def _ours(rec: recording.Recording) -> np.ndarray:
    odo_sd = math.sqrt(2.0 * 0.002**2 + 0.001**2 / 6.0) / EPOCH_S
    return nav_cli.navigate(rec, KINDS, "adis16448", 10.0, sim_aided.NHC_SD_MPS, odo_sd, 0.01)


def _pyins_inputs(truth: scenarios.Trajectory, rec: recording.Recording, n: int):
    import pandas as pd
    from pyins import measurements, sim, strapdown

    wb, fb = fusion.fuse_array(rec.gyro_rps, rec.accel_mps2, rec.rotations.tolist(),
                               rec.lever_arms_m.tolist(), RATE)
    # Our body axes are right, forward, up; pyins's forward, right, down.
    frd = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    t = rec.t_s
    imu = pd.DataFrame(np.hstack((wb @ frd.T, fb @ frd.T)), index=t,
                       columns=sim.GYRO_COLS + sim.ACCEL_COLS)
    inc = strapdown.compute_increments_from_imu(imu, "rate")
    ang = truth.angles_deg()[0]
    pva = pd.Series({"lat": math.degrees(truth.lat_rad[0]), "lon": math.degrees(truth.lon_rad[0]),
                     "alt": float(truth.h_m[0]), "VN": 0.0, "VE": 0.0, "VD": 0.0,
                     "roll": ang[2], "pitch": ang[1], "heading": (-ang[0]) % 360.0},
                    name=t[0])
    step = round(EPOCH_S * RATE)
    idx = np.arange(step, n, step)
    speed = (rec.odometer_m[idx] - rec.odometer_m[idx - step]) / EPOCH_S
    vel = pd.DataFrame({"VX": speed, "VY": 0.0, "VZ": 0.0}, index=t[idx])
    return pva, inc, [measurements.BodyVelocity(vel, 0.01)]


def _pyins(pva, inc, meas):
    from pyins import filters, inertial_sensor

    # The preset's figures for four fused units (σ/2), as our filter_params takes them.
    p = sim_errors.get_preset("adis16448")
    gyro = inertial_sensor.EstimationModel(
        bias_sd=p.gyro.bias_sigma[0] / 2.0, noise=p.gyro.noise_density / 2.0,
        bias_walk=p.gyro.instability_sigma * math.sqrt(2.0 / p.gyro.instability_tau_s) / 2.0)
    accel = inertial_sensor.EstimationModel(
        bias_sd=p.accel.bias_sigma[0] / 2.0, noise=p.accel.noise_density / 2.0,
        bias_walk=p.accel.instability_sigma * math.sqrt(2.0 / p.accel.instability_tau_s) / 2.0)
    return filters.run_feedback_filter(pva, 1.0, 0.1, 0.1, 0.2, inc, gyro_model=gyro,
                                       accel_model=accel, measurements=meas,
                                       time_step=EPOCH_S)


def _horizontal_m(truth: scenarios.Trajectory, i: int, lat_deg: float, lon_deg: float) -> float:
    rm, rn = earth.radii(float(truth.lat_rad[i]))
    dn = math.radians(lat_deg - math.degrees(truth.lat_rad[i])) * rm
    de = math.radians(lon_deg - math.degrees(truth.lon_rad[i])) * rn * math.cos(truth.lat_rad[i])
    return math.hypot(de, dn)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    try:
        import pyins  # noqa: F401
    except ImportError:
        print("bench_pyins: pyins (PyPI python-ins) is not installed: skipped")
        return 0
    print(describe())
    truth, rec, n = _data(args.minutes, args.seed)
    steps = n - 1
    print(f"longwall-pass, first {steps / RATE:.0f} s: {steps} steps at 100 Hz, one run, "
          f"four adis16448 units fused")

    t_ours = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        rows = _ours(rec)
        t_ours.append(time.perf_counter() - t0)
    e = round(rows[-1, 0] * RATE)
    ours_h = float(np.hypot(*(rows[-1, 7:9] - truth.d_enu[e, :2])))

    pva, inc, meas = _pyins_inputs(truth, rec, n)
    _pyins(pva, inc.iloc[: round(20 * RATE)], meas)  # numba compiles here, untimed
    t_py = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = _pyins(pva, inc, meas)
        t_py.append(time.perf_counter() - t0)
    last = res.trajectory.iloc[-1]
    j = round(float(res.trajectory.index[-1]) * RATE)
    py_h = _horizontal_m(truth, j, float(last["lat"]), float(last["lon"]))

    for name, ts, h in (("ours: navigate, zupt,nhc,odometer", t_ours, ours_h),
                        ("pyins run_feedback_filter, BodyVelocity 2 Hz", t_py, py_h)):
        med = statistics.median(ts)
        print(f"{name:<46} {med:7.2f} s wall (median of {len(ts)}), "
              f"{med / steps * 1e6:6.1f} µs per step; final horizontal error {h:.2f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
