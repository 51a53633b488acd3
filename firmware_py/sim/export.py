"""``simulate --export``: one Monte Carlo run as a recording (``firmware_py.recording``) + truth.

What the navigation gets is what a real installation would give it: the configured mounting
(not the true one when a unit is misaligned), the initial heading from a survey with its error,
the face ends surveyed with theirs, and the haulage drive's odometer through its error model.
``truth.csv`` holds the reference for checking.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from firmware_py import recording
from firmware_py.nav import earth
from firmware_py.sim import evaluate, odometer
from firmware_py.sim.scenarios import Trajectory

TRUTH_COLUMNS = (
    "t_s",
    "lat_deg",
    "lon_deg",
    "h_m",
    "v_e",
    "v_n",
    "v_u",
    "heading_deg",
    "pitch_deg",
    "roll_deg",
    "d_e",
    "d_n",
    "d_u",
    "g_m_s2",
    "chainage_m",
)
HEADING_SD_DEG = 0.1  # the survey's heading 1σ (issue 12)
FACE_END_SD_M = 0.05  # the face ends' survey 1σ per axis (AIDING.md: known to 5 cm)
_STREAM = 12  # the export's own random stream: the unit data do not change with it


def to_recording(
    mc: evaluate.MonteCarlo,
    odometer_model: odometer.OdometerModel,
    *,
    heading_sd_deg: float = HEADING_SD_DEG,
    face_end_sd_m: float = FACE_END_SD_M,
) -> recording.Recording:
    """The first run of ``mc`` as a recording. Random draws (survey heading, face ends,
    odometer) from the generator seeded ``(mc.seed, 12)``."""
    tr = mc.truth
    rng = np.random.default_rng((mc.seed, _STREAM))
    ang = tr.angles_deg()
    heading = float(np.mod(ang[0, 0] + heading_sd_deg * rng.standard_normal(), 360.0))
    ends = tuple(
        recording.FaceEnd(
            e.name,
            e.chainage_m,
            tuple(float(x) for x in np.asarray(e.enu_m) + face_end_sd_m * rng.standard_normal(3)),
            face_end_sd_m,
        )
        for e in tr.face_ends
    )
    odo = odometer.measure(tr, odometer_model, rng)
    extra: dict[str, object] = {
        "scenario": mc.scenario,
        "preset": mc.preset,
        "seed": mc.seed,
        "samples": tr.n,
        "duration_s": tr.duration_s,
        "static_lead_s": tr.static_lead_s,
        # The export's truth is the scenario's own: no rack wobble (``sim.rack``) in it.
        "odometer_model": {k: v for k, v in vars(odometer_model).items() if k != "lever_arm_m"}
        | {"wobble_sd": 0.0},
        "truth_initial": {
            "heading_deg": float(ang[0, 0]),
            "pitch_deg": float(ang[0, 1]),
            "roll_deg": float(ang[0, 2]),
            "v_enu": tr.v_enu[0].tolist(),
        },
        "gravity_model": earth.GRAVITY_MODEL,
        "frames": (
            "n = East-North-Up; body x right, y forward, z up; units[k].rotation rotates body "
            "axes into unit k's axes; lever arms are positions in body axes (m) from the body "
            "reference point"
        ),
        "angles": "3-1-2: C_b^n = Rz(heading) Rx(pitch) Ry(roll); heading in [0, 360)",
        "columns": {
            "truth.csv": "deg, m, m/s, deg, m, m/s^2 (g_m_s2: normal gravity), m (chainage)",
            "unitK.csv": "instantaneous rate rad/s, specific force m/s^2, unit axes, after errors",
            "odometer.csv": "cumulative signed distance of the rack contact point, m",
        },
    }
    if mc.true_rotations is not None:
        extra["true_units"] = [
            {"rotation": r.tolist(), "lever_arm_m": a.tolist()}
            for r, a in zip(mc.true_rotations, mc.true_lever_arms_m, strict=True)  # type: ignore[arg-type]
        ]
    return recording.Recording(
        rate_hz=tr.rate_hz,
        lat_deg=math.degrees(tr.lat_rad[0]),
        lon_deg=math.degrees(tr.lon_rad[0]),
        h_m=float(tr.h_m[0]),
        heading_deg=heading,
        heading_sd_deg=float(heading_sd_deg),
        rotations=mc.rotations,
        lever_arms_m=mc.lever_arms_m,
        odometer_lever_arm_m=np.asarray(odometer_model.lever_arm_m, dtype=float),
        face_ends=ends,
        web_enu_m=tr.web_enu_m,
        t_s=tr.t_s,
        gyro_rps=mc.first_gyro,
        accel_mps2=mc.first_accel,
        odometer_t_s=tr.t_s,
        odometer_m=odo,
        extra=extra,
    )


def truth_table(tr: Trajectory) -> np.ndarray:
    """(N, 15) the rows of truth.csv (``TRUTH_COLUMNS``)."""
    return np.column_stack(
        (
            tr.t_s,
            np.degrees(tr.lat_rad),
            np.degrees(tr.lon_rad),
            tr.h_m,
            tr.v_enu,
            tr.angles_deg(),
            tr.d_enu,
            tr.gravity_mps2(),
            tr.chainage_m,
        )
    )


def export(
    mc: evaluate.MonteCarlo,
    directory: str | Path,
    odometer_model: odometer.OdometerModel,
    *,
    heading_sd_deg: float = HEADING_SD_DEG,
    face_end_sd_m: float = FACE_END_SD_M,
) -> Path:
    """Write the recording of ``mc``'s first run and its truth.csv into ``directory``."""
    rec = to_recording(
        mc, odometer_model, heading_sd_deg=heading_sd_deg, face_end_sd_m=face_end_sd_m
    )
    out = recording.write(rec, directory)
    recording.write_csv(out / "truth.csv", TRUTH_COLUMNS, truth_table(mc.truth))
    return out
