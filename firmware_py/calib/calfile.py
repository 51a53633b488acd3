"""The calibration file: TOML, one ``[[units]]`` table per unit, read by the service.

Per unit it holds the estimates (bias, scale, non-orthogonality, mounting) for people and the two
matrices the service applies, each unit's sample corrected into its *configured* (nominal) axes:

    accel = C_k · (f_raw − b_k)        C_k = R_nom,k · R_kᵀ · T_k⁻¹
    gyro  = G_k · (ω_raw − β_k)        G_k = R_nom,k · R_kᵀ

so the configured mountings stay what fusion uses, and a unit's mounting error, scale and
non-orthogonality are gone before fusion. ``serial``: the ADIS16448's SERIAL_NUM register
(0x58) as read at calibration; the MPU-6050/6500/9250 have no serial number (WHO_AM_I is the
same in every part), so for them it is absent and the unit is known by its configured name only:
label the units on the plate.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware_py.calib import CalibError, tomlw

FORMAT = 1
Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


@dataclass(frozen=True)
class UnitCorrection:
    name: str
    chip: str
    serial: int | None
    nominal_rotation: Mat3
    accel_bias: Vec3
    accel_matrix: Mat3  # C_k
    gyro_bias: Vec3
    gyro_matrix: Mat3  # G_k


@dataclass(frozen=True)
class CalibrationFile:
    path: str
    date: str
    positions: int
    units: tuple[UnitCorrection, ...]

    def by_name(self) -> dict[str, UnitCorrection]:
        return {u.name: u for u in self.units}

    def summary(self) -> str:
        parts = []
        for u in self.units:
            sn = f"serial 0x{u.serial:04X}" if u.serial is not None else "no serial"
            parts.append(f"{u.name} ({sn})")
        return (f"calibration {self.path} of {self.date}, {self.positions} positions: "
                + ", ".join(parts))


def _mat(m: Any) -> list[list[float]]:
    return [[float(x) for x in row] for row in m]


def document(cal: Any, names: list[str], chips: list[str], serials: list[int | None],
             date: str, session: str | None = None) -> dict:
    """The file's content for an ``calibrate.ArrayCalibration``."""
    units = []
    for u, name, chip, serial in zip(cal.units, names, chips, serials, strict=True):
        entry: dict[str, Any] = {"name": name, "chip": chip}
        if serial is not None:
            entry["serial"] = serial
        entry.update({
            "nominal_rotation": _mat(u.nominal_rotation),
            "accel_bias_mps2": [float(x) for x in u.accel_bias],
            "accel_bias_mg": [float(x) / 9.80665e-3 for x in u.accel_bias],
            "accel_scale": [float(x) for x in u.scale],
            "accel_scale_error_ppm": [(float(x) - 1.0) * 1e6 for x in u.scale],
            "accel_nonorthogonality_deg": [math.degrees(x) for x in u.nonorthogonality_rad],
            "accel_t": _mat(u.accel_t),
            "rotation": _mat(u.rotation),
            "mounting_correction_deg": u.mounting_correction_deg,
            "gyro_bias_rps": [float(x) for x in u.gyro_bias],
            "gyro_bias_dps": [math.degrees(x) for x in u.gyro_bias],
            "residual_mg_rms": u.residual_rms_mps2 / 9.80665e-3,
            "accel_matrix": _mat(u.accel_matrix()),
            "gyro_matrix": _mat(u.gyro_matrix()),
        })
        units.append(entry)
    head: dict[str, Any] = {
        "format": FORMAT,
        "date": date,
        "positions": cal.positions,
        "lat_deg": cal.lat_deg,
        "gravity_mps2": cal.gravity_mps2,
        "reference": "mean frame: the mountings' corrections average to none (the common "
                     "rotation of the plate is not observable from gravity)",
        "applied": "accel = accel_matrix * (raw - accel_bias_mps2); gyro = gyro_matrix * "
                   "(raw - gyro_bias_rps); into the configured unit axes",
    }
    if session:
        head["session"] = session
    return {"calibration": head, "units": units}


def write(path: str | Path, doc: dict) -> Path:
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text("# shearer-ins calibrate: per-unit corrections (docs/CALIBRATION.md)\n"
                   + tomlw.dumps(doc), encoding="utf-8")
    tmp.replace(p)
    return p


def _fail(path: str, key: str, problem: str) -> CalibError:
    return CalibError(f"{path}: {key}: {problem}")


def _vec(path: str, key: str, v: Any) -> Vec3:
    if not isinstance(v, list) or len(v) != 3 or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
            for x in v):
        raise _fail(path, key, f"expected 3 finite numbers, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def _m3(path: str, key: str, v: Any) -> Mat3:
    if not isinstance(v, list) or len(v) != 3:
        raise _fail(path, key, "expected a 3x3 matrix")
    rows = [_vec(path, f"{key}[{i}]", r) for i, r in enumerate(v)]
    return (rows[0], rows[1], rows[2])


def load(path: str | Path) -> CalibrationFile:
    """Read a calibration file. Raises ``CalibError`` (one line naming the file and key)."""
    p = str(path)
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibError(f"{p}: no such calibration file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibError(f"{p}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibError(f"{p}: not valid TOML: {exc}") from None
    return parse(data, p)


def parse(data: dict, p: str) -> CalibrationFile:
    """A calibration file's content (``load``'s TOML, or ``document``'s dict) checked; ``p``
    names it in the errors."""
    head = data.get("calibration")
    if not isinstance(head, dict):
        raise _fail(p, "calibration", "missing table (not a calibration file?)")
    if head.get("format") != FORMAT:
        raise _fail(p, "calibration.format", f"{head.get('format')!r}, this version reads "
                                              f"{FORMAT}")
    units_raw = data.get("units")
    if not isinstance(units_raw, list) or not units_raw:
        raise _fail(p, "units", "no [[units]] tables")
    units = []
    for i, u in enumerate(units_raw):
        key = f"units[{i}]"
        if not isinstance(u, dict) or not isinstance(u.get("name"), str):
            raise _fail(p, f"{key}.name", "missing")
        serial = u.get("serial")
        if serial is not None and (isinstance(serial, bool) or not isinstance(serial, int)):
            raise _fail(p, f"{key}.serial", f"expected an integer, got {serial!r}")
        for k in ("nominal_rotation", "accel_bias_mps2", "accel_matrix", "gyro_bias_rps",
                  "gyro_matrix"):
            if k not in u:
                raise _fail(p, f"{key}.{k}", "missing")
        units.append(UnitCorrection(
            name=u["name"], chip=str(u.get("chip", "")), serial=serial,
            nominal_rotation=_m3(p, f"{key}.nominal_rotation", u["nominal_rotation"]),
            accel_bias=_vec(p, f"{key}.accel_bias_mps2", u["accel_bias_mps2"]),
            accel_matrix=_m3(p, f"{key}.accel_matrix", u["accel_matrix"]),
            gyro_bias=_vec(p, f"{key}.gyro_bias_rps", u["gyro_bias_rps"]),
            gyro_matrix=_m3(p, f"{key}.gyro_matrix", u["gyro_matrix"]),
        ))
    return CalibrationFile(p, str(head.get("date", "")), int(head.get("positions", 0)),
                           tuple(units))


def check_against(cal: CalibrationFile, units: Any, tol: float = 1e-6) -> None:
    """Every configured unit (``name``, ``rotation``) has a correction made for that same
    nominal mounting; raises ``CalibError`` naming the first mismatch."""
    by = cal.by_name()
    for u in units:
        c = by.get(u.name)
        if c is None:
            raise CalibError(f"{cal.path}: no correction for unit {u.name!r} "
                             f"(the file has {', '.join(by)})")
        worst = max(abs(a - b) for ra, rb in zip(c.nominal_rotation, u.rotation)
                    for a, b in zip(ra, rb))
        if worst > tol:
            raise CalibError(f"{cal.path}: unit {u.name!r}: calibrated for another mounting "
                             f"(nominal_rotation differs from the configured rotation by "
                             f"{worst:.3g}): calibrate again")
