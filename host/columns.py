"""The columns of the logger's files, derived from the protocol's message schemas.

Every field of a message's schema (protocol.messages.SCHEMAS) becomes one column per element, so
a field a newer schema adds flows into the CSV and Parquet files without code here; the table
below only gives known fields their names and units. ``t_ms`` is written as ``t_s``, and the
pose gets heading, pitch and roll (derived on the host) after its quaternion.

A type the protocol has several versions of (pose) gets a last column ``version``: the files
follow the current version's schema, and a row of an older version has NaN in the columns of
the fields it lacks (a service upgraded mid-part leaves one file with both).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

from host.attitude import heading_pitch_roll_deg
from protocol.messages import (
    MAX_UNITS,
    MESSAGE_CLASSES,
    MESSAGE_VERSIONS,
    SCHEMA_OF,
    SCHEMAS,
    TYPE_EVENT,
)

# Version of the files' layout (column naming, the derived columns), written into the Parquet
# metadata beside each message's schema version. Bump when a column changes meaning.
LAYOUT_VERSION = 2  # 2: pose sd_* and version columns (pose v2)

# field -> (column names, unit, or one unit per column)
_KNOWN: dict[str, tuple[tuple[str, ...], str | tuple[str, ...]]] = {
    "sd": (("sd_h_m", "sd_u_m", "sd_heading_deg"), ("m", "m", "deg")),
    "gyro_bias_rps": (("gyro_bias_rps",), "rad/s"),
    "accel_bias_mps2": (("accel_bias_mps2",), "m/s^2"),
    "odometer_scale": (("odometer_scale",), "1"),
    "gated": (("gated",), "count"),
    "code": (("code",), ""),
    "values": (("values",), ""),
    "seq": (("seq",), ""),
    "t_ms": (("t_s",), "s"),
    "q": (("q0", "q1", "q2", "q3"), "1"),
    "v_enu": (("v_e_mps", "v_n_mps", "v_u_mps"), "m/s"),
    "d_enu": (("d_e_m", "d_n_m", "d_u_m"), "m"),
    "flags": (("flags",), "bitmask"),
    "unit": (("unit",), "index"),
    "gyro_rps": (("gyro_x_rps", "gyro_y_rps", "gyro_z_rps"), "rad/s"),
    "accel_mps2": (("accel_x_mps2", "accel_y_mps2", "accel_z_mps2"), "m/s^2"),
    "temp_c": (("temp_c",), "degC"),
    "lat_deg": (("lat_deg",), "deg"),
    "lon_deg": (("lon_deg",), "deg"),
    "h_m": (("h_m",), "m"),
    "wall_time_s": (("wall_time_s",), "s"),
    "unit_health": (("unit_health",), "code"),
    "common_mode_gyro_rps": (("common_mode_gyro_rps",), "rad/s"),
    "common_mode_accel_mps2": (("common_mode_accel_mps2",), "m/s^2"),
    "period_ms_p50": (("period_ms_p50",), "ms"),
    "jitter_ms_p99": (("jitter_ms_p99",), "ms"),
    "jitter_ms_max": (("jitter_ms_max",), "ms"),
    "overruns": (("overruns",), "count"),
    "frames_dropped": (("frames_dropped",), "count"),
    "kind": (("kind",), ""),
    "text": (("text",), ""),
    "present": (("present",), "bitmask"),
    "odometer_count": (("odometer_count",), "count"),
    "counts": (tuple(f"u{k + 1}_{a}" for k in range(MAX_UNITS)
                     for a in ("gx", "gy", "gz", "ax", "ay", "az")), "LSB"),
}
HPR = (("heading_deg", "deg"), ("pitch_deg", "deg"), ("roll_deg", "deg"))
# float32 fields print with 9 significant digits: enough to round-trip any float32 exactly;
# float64 with 17.
# binary16 with 5, which identify it.
_FMT = {"f32": "%.9g", "f64": "%.17g", "u32": "%d", "u16": "%d", "u8": "%d", "f16[]": "%.5g",
        "i32": "%d", "i16": "%d"}
DTYPE = {"f32": "float32", "f64": "float64", "u32": "int64", "u16": "int64", "u8": "int64",
         "u8?": "int64", "str": "string", "u8[]": "list<uint8>", "f32[]": "list<float32>",
         "f16[]": "float16", "i32": "int64", "i16": "int64"}  # fmt: skip


@dataclass(frozen=True)
class Column:
    name: str
    # float16 (binary16 on the wire: float32 in Parquet, the CSV's 5 digits rounded back to
    # binary16) | float32 | float64 | int64 | string | list<uint8> | list<float32> ...
    dtype: str
    unit: str
    fmt: str = ""  # printf format in CSV


def _field_names(name: str, count: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    known = _KNOWN.get(name)
    if known is not None and (len(known[0]) == count or count == 1):
        names, unit = known
    else:
        names, unit = (name,) if count == 1 else tuple(f"{name}_{i}" for i in range(count)), ""
    return names, (unit,) * len(names) if isinstance(unit, str) else unit


def _versioned(mtype: int) -> bool:
    return sum(t == mtype for t, _v in MESSAGE_VERSIONS) > 1


def csv_columns(mtype: int) -> list[Column]:
    """CSV columns of a message type (pose, raw): host time, then every schema element (and
    ``version`` for a type with several versions)."""
    cols = [Column("host_time_s", "float64", "s", "%s")]
    for name, kind, count in SCHEMAS[mtype]:
        names, units = _field_names(name, count)
        if name == "t_ms":
            cols.append(Column("t_s", "float64", "s", "%.3f"))
        else:
            cols += [Column(n, DTYPE[kind], u, _FMT[kind]) for n, u in zip(names, units, strict=True)]
        if name == "q" and count == 4:
            cols += [Column(n, "float64", u, "%.4f") for n, u in HPR]
    if _versioned(mtype):
        cols.append(Column("version", "int64", "", "%d"))
    return cols


def json_columns(mtype: int) -> list[Column]:
    """Columns of a JSONL file's records (status, event): a vector stays one list column."""
    cols = [Column("host_time_s", "float64", "s")]
    if mtype == TYPE_EVENT:
        cols.append(Column("source", "string", ""))
    for name, kind, count in SCHEMAS[mtype]:
        unit = "ms" if name == "t_ms" else _field_names(name, 1)[1][0]
        dtype = DTYPE[kind] if count == 1 else f"list<{DTYPE[kind]}>"
        cols.append(Column(name, dtype, unit))
    return cols


def csv_row_writer(mtype: int, cls: type | None = None) -> Callable[[Any, str], str]:
    """A function (message, host time text) -> one CSV row of the type's columns, its parts
    chosen from the schema once, the row one %-format. ``cls``: an older version of the type
    (default the current): the columns of the fields it lacks are NaN."""
    cls = cls or MESSAGE_CLASSES[mtype]
    has = {name for name, _k, _c in SCHEMA_OF[cls]}
    parts: list[Callable[[Any], tuple]] = []
    for name, kind, count in SCHEMAS[mtype]:
        if name not in has:
            assert DTYPE[kind].startswith("float"), name  # NaN needs a float column
            parts.append(partial(_constant, (float("nan"),) * count))
        elif name == "t_ms":
            parts.append(_time_s)
        elif count == 1:
            parts.append(partial(_field, name))
        elif kind == "i16":
            # Raw array counts: the units the sender has, then 0 (its present bit clear).
            parts.append(partial(_padded, name, count))
        else:
            parts.append(partial(_fields, name))
        if name == "q" and count == 4:
            parts.append(_hpr)
    tail = (int(cls.VERSION),) if _versioned(mtype) else ()  # type: ignore[attr-defined]
    fmt = ",".join(c.fmt for c in csv_columns(mtype)) + "\n"

    def row(m: Any, ht: str) -> str:
        values: list[Any] = [ht]
        for part in parts:
            values += part(m)
        return fmt % (*values, *tail)

    return row


def _constant(values: tuple, m: Any) -> tuple:
    return values


def _time_s(m: Any) -> tuple:
    return (m.t_ms / 1000.0,)


def _field(name: str, m: Any) -> tuple:
    return (getattr(m, name),)


def _fields(name: str, m: Any) -> tuple:
    return tuple(getattr(m, name))


def _padded(name: str, count: int, m: Any) -> tuple:
    values = getattr(m, name)
    return (*values, *(0,) * (count - len(values)))


def _hpr(m: Any) -> tuple:
    return tuple(heading_pitch_roll_deg(m.q))


def message_version(mtype: int) -> int:
    return int(MESSAGE_CLASSES[mtype].VERSION)  # type: ignore[attr-defined]
