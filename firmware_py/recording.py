"""Recordings of a shearer's units and odometer: the export format (docs/SIMULATION.md §5).

I/O only (numpy, json): ``simulate --export`` writes it, ``navigate`` reads it, and anyone can
feed their own data in it. A recording is a directory:

* ``meta.json``: ``rate_hz``; the start point ``lat_deg``, ``lon_deg``, ``h_m``; the initial
  heading from the survey ``heading_deg`` and its 1σ ``heading_sd_deg``; ``units``, one
  ``{"rotation": R_k (3x3, body → unit axes), "lever_arm_m": [x, y, z]}`` per unit;
  ``odometer_lever_arm_m`` (required with ``odometer.csv``); ``face_ends`` (optional, default
  none), each ``{"name", "chainage_m", "enu_m": [e, n, u], "sd_m"}``; ``web_enu_m`` (optional,
  default zeros). Any other key is kept in ``Recording.extra``.
* ``unit1.csv`` … ``unitN.csv``: header ``t_s,gx,gy,gz,ax,ay,az``; seconds, rad/s, m/s², the
  unit's own axes; the same strictly increasing times in every file, at ``rate_hz`` without
  gaps (no step longer than 1.5 intervals). A unit's missing sample is its time and six empty
  fields (``12.34,,,,,,``): the row stays, so the other units' samples of that instant count.
* ``odometer.csv`` (optional): header ``t_s,distance_m``; the cumulative signed distance, m.
* ``exclusions.csv`` (optional): header ``t_s,unit,event``; ``event`` ``excluded`` or
  ``readmitted``: unit (1-based) not fused from the sample at ``t_s`` on, or fused again (the
  service's monitor's ``unit-fault`` / ``unit-recovered`` events), or ``rejected``: its sample
  at exactly ``t_s`` not fused (written by ``telemetry-log export``).

``read`` refuses anything else with a ``RecordingError`` naming the file, the line and the
column or key.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from protocol.recording import (
    EXCLUSION_COLUMNS,
    EXCLUSION_EVENTS,
    FORMAT,
    ODOMETER_COLUMNS,
    UNIT_COLUMNS,
    dumps_meta,
    write_csv,
    write_exclusions,
)

# A step between samples longer than this many intervals at rate_hz is a gap (samples missing).
GAP_INTERVALS = 1.5
_KNOWN = {
    "format",
    "rate_hz",
    "lat_deg",
    "lon_deg",
    "h_m",
    "heading_deg",
    "heading_sd_deg",
    "units",
    "odometer_lever_arm_m",
    "face_ends",
    "web_enu_m",
}


class RecordingError(ValueError):
    """A recording that does not follow the format; the message names file, line and column."""


@dataclass(frozen=True)
class FaceEnd:
    """A face end: ``enu_m`` from the start point (E, N as ∫ v^n dt, U = h − h0), its 1σ
    ``sd_m`` per axis, and the odometer chainage at which the machine stands there."""

    name: str
    chainage_m: float
    enu_m: tuple[float, float, float]
    sd_m: float = 0.05  # a surveyed end's typical 1σ; 0 means exact


@dataclass(frozen=True)
class Exclusion:
    """Unit ``unit`` (0-based) not fused from the sample at ``t_s`` on (``event`` "excluded"),
    fused again when present from there on ("readmitted"), or its sample at exactly ``t_s`` not
    fused ("rejected")."""

    t_s: float
    unit: int
    event: str


@dataclass(frozen=True)
class Recording:
    """One recording in memory. Arrays: ``rotations`` (U,3,3), ``lever_arms_m`` (U,3),
    ``odometer_lever_arm_m`` (3,), ``t_s`` (N,), ``gyro_rps`` and ``accel_mps2`` (U,N,3) in unit
    axes, ``odometer_t_s`` and ``odometer_m`` (M,) or None. ``present`` (U,N) bool: which
    samples the unit files hold (None: every one; a missing one is NaN in ``gyro_rps`` and
    ``accel_mps2``); ``exclusions``: the service's exclusions of units, in time order."""

    rate_hz: float
    lat_deg: float
    lon_deg: float
    h_m: float
    heading_deg: float
    heading_sd_deg: float
    rotations: np.ndarray
    lever_arms_m: np.ndarray
    odometer_lever_arm_m: np.ndarray
    face_ends: tuple[FaceEnd, ...]
    web_enu_m: tuple[float, float, float]
    t_s: np.ndarray
    gyro_rps: np.ndarray
    accel_mps2: np.ndarray
    odometer_t_s: np.ndarray | None = None
    odometer_m: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    present: np.ndarray | None = None
    exclusions: tuple[Exclusion, ...] = ()

    @property
    def n_units(self) -> int:
        return int(self.rotations.shape[0])

    def fused_mask(self) -> np.ndarray:
        """(U,N) bool: the samples that are fused, those present of units not excluded at
        their time (what the service fused, for an exported session)."""
        n = len(self.t_s)
        mask = (np.ones((self.n_units, n), dtype=bool) if self.present is None
                else self.present.copy())
        out = np.zeros(self.n_units, dtype=bool)
        since = np.zeros(self.n_units, dtype=int)
        for e in self.exclusions:
            i = int(np.searchsorted(self.t_s, e.t_s, side="left"))
            if e.event == "rejected":
                mask[e.unit, i] = False  # read() checked that it is a sample's time
                continue
            if out[e.unit]:
                mask[e.unit, since[e.unit]:i] = False
            out[e.unit], since[e.unit] = e.event == "excluded", i
        for k in np.flatnonzero(out):
            mask[k, since[k]:] = False
        return mask


# --- writing --------------------------------------------------------------------------------


def meta_dict(rec: Recording) -> dict[str, Any]:
    """The ``meta.json`` object of a recording (the extra keys after the format's)."""
    meta: dict[str, Any] = {
        "format": FORMAT,
        "rate_hz": float(rec.rate_hz),
        "lat_deg": float(rec.lat_deg),
        "lon_deg": float(rec.lon_deg),
        "h_m": float(rec.h_m),
        "heading_deg": float(rec.heading_deg),
        "heading_sd_deg": float(rec.heading_sd_deg),
        "units": [
            {"rotation": np.asarray(r).tolist(), "lever_arm_m": np.asarray(a).tolist()}
            for r, a in zip(rec.rotations, rec.lever_arms_m, strict=True)
        ],
        "odometer_lever_arm_m": np.asarray(rec.odometer_lever_arm_m, dtype=float).tolist(),
        "face_ends": [
            {
                "name": e.name,
                "chainage_m": float(e.chainage_m),
                "enu_m": [float(x) for x in e.enu_m],
                "sd_m": float(e.sd_m),
            }
            for e in rec.face_ends
        ],
        "web_enu_m": [float(x) for x in rec.web_enu_m],
    }
    for key, value in rec.extra.items():
        if key not in meta:
            meta[key] = value
    return meta


def write(rec: Recording, directory: str | Path) -> Path:
    """Write ``rec`` into ``directory`` (created if needed): meta.json, unitK.csv, odometer.csv."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    (out / "meta.json").write_text(dumps_meta(meta_dict(rec)))
    for k in range(rec.n_units):
        data = np.column_stack((rec.t_s, rec.gyro_rps[k], rec.accel_mps2[k]))
        write_csv(out / f"unit{k + 1}.csv", UNIT_COLUMNS, data,
                  None if rec.present is None else rec.present[k])
    if rec.exclusions:
        write_exclusions(out / "exclusions.csv",
                         ((e.t_s, e.unit, e.event) for e in rec.exclusions))
    if rec.odometer_m is not None:
        assert rec.odometer_t_s is not None
        data = np.column_stack((rec.odometer_t_s, rec.odometer_m))
        write_csv(out / "odometer.csv", ODOMETER_COLUMNS, data)
    return out


# --- reading --------------------------------------------------------------------------------


def _bad(where: str, msg: str) -> RecordingError:
    return RecordingError(f"{where}: {msg}")


def _bad_line(name: str, line: int, msg: str) -> RecordingError:
    return RecordingError(f"{name} line {line}: {msg}")


def _number(
    obj: dict, key: str, *, label: str | None = None, positive: bool = False, nonneg: bool = False
) -> float:
    name = label or key
    if key not in obj:
        raise _bad("meta.json", f"missing key {name!r}")
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _bad("meta.json", f"{name} {v!r} is not a finite number")
    if positive and not v > 0:
        raise _bad("meta.json", f"{name} {v!r} must be > 0")
    if nonneg and not v >= 0:
        raise _bad("meta.json", f"{name} {v!r} must be ≥ 0")
    return float(v)


def _array(value: object, shape: tuple[int, ...], key: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != shape or isinstance(value, (str, bytes)):
        want = "x".join(str(s) for s in shape)
        raise _bad("meta.json", f"{key} must be {want} numbers, got {json.dumps(value)[:60]}")
    if not np.all(np.isfinite(a)):
        raise _bad("meta.json", f"{key} has a value that is not finite")
    return a


def _read_meta(directory: Path) -> dict:
    path = directory / "meta.json"
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise _bad(str(directory), "no meta.json") from None
    except OSError as exc:
        raise _bad("meta.json", exc.strerror or str(exc)) from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise _bad("meta.json", f"line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    if not isinstance(meta, dict):
        raise _bad("meta.json", "must hold one JSON object")
    return meta


def _read_csv(path: Path, columns: tuple[str, ...]) -> np.ndarray:
    """(rows, len(columns)) finite floats; a fast parse, then, on any trouble, the line-by-line
    check that names what is wrong."""
    return _read_table(path, columns, False)[0]


def _read_table(path: Path, columns: tuple[str, ...], allow_missing: bool
                ) -> tuple[np.ndarray, np.ndarray | None]:
    """``_read_csv``; with ``allow_missing`` a row may be its first column and empty fields
    (a missing sample: NaN there), and the rows' mask of missing ones is returned too (None:
    none missing)."""
    name = path.name
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise _bad(name, "missing") from None
    except OSError as exc:
        raise _bad(name, exc.strerror or str(exc)) from None
    first, _, body = raw.partition(b"\n")
    header = first.decode("utf-8", "replace").strip().lstrip("\ufeff")
    if header != ",".join(columns):
        raise _bad_line(name, 1, f"header {header[:80]!r}, expected {','.join(columns)!r}")
    n_lines = body.count(b"\n") + (0 if body.endswith(b"\n") or not body else 1)
    data = None
    missing = None
    empty = b"," * (len(columns) - 2)  # after the first column and its comma
    if allow_missing and b",," in body:
        lines = body.split(b"\n")[:n_lines]
        miss = [ln.rstrip(b"\r").partition(b",")[2] == empty for ln in lines]
        if any(miss):
            missing = np.array(miss)
            fill = b",nan" * (len(columns) - 1)
            source: Any = [ln.partition(b",")[0] + fill if m else ln
                           for ln, m in zip(lines, miss)]
    if n_lines:
        try:
            if missing is None:
                data = np.loadtxt(path, delimiter=",", skiprows=1, comments=None, ndmin=2,
                                  dtype=float)
            else:
                data = np.loadtxt(source, delimiter=",", comments=None, ndmin=2, dtype=float)
        except ValueError:
            data = None
        if data is not None and data.shape != (n_lines, len(columns)):
            data = None  # blank lines or a ragged row: let the check say where
    if data is None:
        if not n_lines:
            raise _bad(name, "no data rows after the header")
        _locate(name, body, columns, allow_missing)
        raise _bad(name, "could not be parsed")  # _locate found nothing: should not happen
    bad = ~np.isfinite(data)
    if missing is not None:
        bad[missing, 1:] = False
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise _bad_line(name, i + 2, f"{columns[j]} {_token(body, i, j)!r} is not finite")
    return data, missing


def _token(body: bytes, row: int, col: int) -> str:
    line = body.split(b"\n", row + 1)[row]
    return line.decode("utf-8", "replace").strip().split(",")[col].strip()


def _locate(name: str, body: bytes, columns: tuple[str, ...], allow_missing: bool = False
            ) -> None:
    lines = body.decode("utf-8", "replace").split("\n")
    if lines and not lines[-1].strip():
        lines.pop()  # the newline after the last row
    for i, line in enumerate(lines):
        if not line.strip():
            raise _bad_line(name, i + 2, "empty")
        fields = line.strip().split(",")
        if len(fields) != len(columns):
            raise _bad_line(name, i + 2, f"{len(fields)} columns, expected {len(columns)}")
        if allow_missing and not any(fields[1:]):
            fields = fields[:1]  # a missing sample: its time only
        for col, tok in zip(columns, fields, strict=False):
            try:
                v = float(tok)
            except ValueError:
                raise _bad_line(name, i + 2, f"{col} {tok.strip()!r} is not a number") from None
            if not math.isfinite(v):
                raise _bad_line(name, i + 2, f"{col} {tok.strip()!r} is not finite")


def _times(name: str, t: np.ndarray) -> None:
    dt = np.diff(t)
    if dt.size and not np.all(dt > 0):
        i = int(np.flatnonzero(~(dt > 0))[0])
        raise _bad_line(
            name,
            i + 3,
            f"t_s {float(t[i + 1])!r} does not increase (line {i + 2}: {float(t[i])!r})",
        )


def _face_ends(meta: dict) -> tuple[FaceEnd, ...]:
    raw = meta.get("face_ends", [])
    if not isinstance(raw, list):
        raise _bad("meta.json", "face_ends must be a list")
    ends = []
    for i, e in enumerate(raw):
        key = f"face_ends[{i}]"
        if not isinstance(e, dict):
            raise _bad("meta.json", f"{key} must be an object")
        for k in ("name", "chainage_m", "enu_m", "sd_m"):
            if k not in e:
                raise _bad("meta.json", f"{key} has no {k!r}")
        if not isinstance(e["name"], str) or not e["name"]:
            raise _bad("meta.json", f"{key}.name must be a non-empty string")
        chain = _number(e, "chainage_m", label=f"{key}.chainage_m")
        sd = _number(e, "sd_m", label=f"{key}.sd_m", nonneg=True)
        enu = _array(e["enu_m"], (3,), f"{key}.enu_m")
        ends.append(FaceEnd(e["name"], chain, (float(enu[0]), float(enu[1]), float(enu[2])), sd))
    return tuple(ends)


def face_geometry(meta: dict) -> tuple[tuple[FaceEnd, ...], np.ndarray]:
    """The checked ``face_ends`` and ``web_enu_m`` (3,) of a meta.json object (``profile`` reads
    them without the unit files); ``RecordingError`` names the key."""
    return _face_ends(meta), _array(meta.get("web_enu_m", [0.0, 0.0, 0.0]), (3,), "web_enu_m")


def read(directory: str | Path) -> Recording:
    """Read and check a recording directory; ``RecordingError`` names what is wrong and where."""
    d = Path(directory)
    if not d.is_dir():
        raise RecordingError(f"{d}: not a directory")
    meta = _read_meta(d)
    if meta.get("format", FORMAT) != FORMAT:
        raise _bad("meta.json", f"format {meta['format']!r}, expected {FORMAT!r}")
    rate = _number(meta, "rate_hz", positive=True)
    lat = _number(meta, "lat_deg")
    if not -90.0 <= lat <= 90.0:
        raise _bad("meta.json", f"lat_deg {lat!r} outside ±90")
    lon = _number(meta, "lon_deg")
    h = _number(meta, "h_m")
    heading = _number(meta, "heading_deg")
    heading_sd = _number(meta, "heading_sd_deg", nonneg=True)
    units = meta.get("units")
    if not isinstance(units, list) or not units:
        raise _bad("meta.json", "units must be a non-empty list of {rotation, lever_arm_m}")
    rots, arms = [], []
    for k, u in enumerate(units):
        key = f"units[{k}]"
        if not isinstance(u, dict) or "rotation" not in u or "lever_arm_m" not in u:
            raise _bad("meta.json", f"{key} must be an object with rotation and lever_arm_m")
        r = _array(u["rotation"], (3, 3), f"{key}.rotation")
        off = float(np.abs(r @ r.T - np.eye(3)).max())
        if off > 1e-6 or np.linalg.det(r) < 0:
            raise _bad(
                "meta.json",
                f"{key}.rotation is not a rotation (|R·Rᵀ − I| = {off:.2g}, "
                f"det {np.linalg.det(r):.3g})",
            )
        rots.append(r)
        arms.append(_array(u["lever_arm_m"], (3,), f"{key}.lever_arm_m"))
    face_ends, web = face_geometry(meta)

    t_s = None
    gyro, accel, present = [], [], []
    for k in range(len(units)):
        name = f"unit{k + 1}.csv"
        data, missing = _read_table(d / name, UNIT_COLUMNS, True)
        present.append(None if missing is None else ~missing)
        if t_s is None:
            t_s = data[:, 0].copy()
            _times(name, t_s)
        elif len(data) != len(t_s):
            raise _bad(name, f"{len(data)} rows, unit1.csv has {len(t_s)}")
        elif not np.array_equal(data[:, 0], t_s):
            i = int(np.flatnonzero(data[:, 0] != t_s)[0])
            raise _bad_line(
                name, i + 2, f"t_s {float(data[i, 0])!r}, unit1.csv has {float(t_s[i])!r}"
            )
        gyro.append(data[:, 1:4])
        accel.append(data[:, 4:7])
    extra_unit = d / f"unit{len(units) + 1}.csv"
    if extra_unit.exists():
        raise _bad(extra_unit.name, f"present, but meta.json units lists {len(units)} units")
    assert t_s is not None
    if len(t_s) > 1:
        dt = np.diff(t_s)
        med = float(np.median(dt))
        if abs(med * rate - 1.0) > 0.01:
            raise _bad(
                "meta.json",
                f"rate_hz {rate:g} but unit1.csv's median interval is {med:.6g} s "
                f"({1.0 / med:.4g} Hz)",
            )
        gap = np.flatnonzero(dt * rate > GAP_INTERVALS)
        if gap.size:
            i = int(gap[0])
            raise _bad_line(
                "unit1.csv", i + 3,
                f"t_s {float(t_s[i + 1])!r} follows {float(t_s[i])!r}: a gap of "
                f"{float(dt[i]):.6g} s (about {round(float(dt[i]) * rate) - 1} samples missing"
                f"{f'; {gap.size - 1} more gap(s) after it' if gap.size > 1 else ''}); the samples "
                "must follow each other at rate_hz (an export's gaps.csv lists its gaps)",
            )

    odo_t = odo_m = None
    odo_arm = np.zeros(3)
    odo_path = d / "odometer.csv"
    if odo_path.exists():
        if "odometer_lever_arm_m" not in meta:
            raise _bad("meta.json", "missing key 'odometer_lever_arm_m' (odometer.csv present)")
        odo_arm = _array(meta["odometer_lever_arm_m"], (3,), "odometer_lever_arm_m")
        data = _read_csv(odo_path, ODOMETER_COLUMNS)
        _times("odometer.csv", data[:, 0])
        odo_t, odo_m = data[:, 0].copy(), data[:, 1].copy()
    elif "odometer_lever_arm_m" in meta:
        odo_arm = _array(meta["odometer_lever_arm_m"], (3,), "odometer_lever_arm_m")

    exclusions = _read_exclusions(d / "exclusions.csv", len(units), t_s)
    if any(p is not None for p in present):
        mask = np.stack([np.ones(len(t_s), dtype=bool) if p is None else p for p in present])
    else:
        mask = None
    extra = {k: v for k, v in meta.items() if k not in _KNOWN}
    return Recording(
        rate_hz=rate,
        lat_deg=lat,
        lon_deg=lon,
        h_m=h,
        heading_deg=heading,
        heading_sd_deg=heading_sd,
        rotations=np.stack(rots),
        lever_arms_m=np.stack(arms),
        odometer_lever_arm_m=odo_arm,
        face_ends=face_ends,
        web_enu_m=(float(web[0]), float(web[1]), float(web[2])),
        t_s=t_s,
        gyro_rps=np.stack(gyro),
        accel_mps2=np.stack(accel),
        odometer_t_s=odo_t,
        odometer_m=odo_m,
        extra=extra,
        present=mask,
        exclusions=exclusions,
    )


def _read_exclusions(path: Path, n_units: int, t_s: np.ndarray) -> tuple[Exclusion, ...]:
    """exclusions.csv (optional): ``t_s,unit,event`` rows in time order; a ``rejected`` one at
    a sample's time."""
    if not path.exists():
        return ()
    name = path.name
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").split("\n")
    except OSError as exc:
        raise _bad(name, exc.strerror or str(exc)) from None
    header = lines[0].strip().lstrip("\ufeff")
    if header != ",".join(EXCLUSION_COLUMNS):
        raise _bad_line(name, 1, f"header {header[:80]!r}, expected "
                        f"{','.join(EXCLUSION_COLUMNS)!r}")
    if lines and not lines[-1].strip():
        lines.pop()
    out: list[Exclusion] = []
    for i, line in enumerate(lines[1:], start=2):
        fields = line.strip().split(",")
        if not line.strip():
            raise _bad_line(name, i, "empty")
        if len(fields) != len(EXCLUSION_COLUMNS):
            raise _bad_line(name, i, f"{len(fields)} columns, expected {len(EXCLUSION_COLUMNS)}")
        tok_t, tok_u, tok_e = (f.strip() for f in fields)
        try:
            t = float(tok_t)
        except ValueError:
            raise _bad_line(name, i, f"t_s {tok_t!r} is not a number") from None
        if not math.isfinite(t):
            raise _bad_line(name, i, f"t_s {tok_t!r} is not finite")
        if out and t < out[-1].t_s:
            raise _bad_line(name, i, f"t_s {t!r} before the previous row's {out[-1].t_s!r}")
        if not tok_u.isdigit() or not 1 <= int(tok_u) <= n_units:
            raise _bad_line(name, i, f"unit {tok_u!r} is not one of 1..{n_units} (meta.json "
                            "units)")
        if tok_e not in EXCLUSION_EVENTS:
            raise _bad_line(name, i, f"event {tok_e!r}, expected one of "
                            f"{', '.join(EXCLUSION_EVENTS)}")
        if tok_e == "rejected":
            j = int(np.searchsorted(t_s, t))
            if j >= len(t_s) or t_s[j] != t:
                raise _bad_line(name, i, f"t_s {t!r} of a rejected sample is not a time of "
                                "unit1.csv")
        out.append(Exclusion(t, int(tok_u) - 1, tok_e))
    return tuple(out)
