"""The protocol's messages and their msgpack payloads (docs/PROTOCOL.md §3–§4).

A payload is one msgpack array: ``[type, schema_version, field, field, ...]`` with vectors
flattened into consecutive elements. The encoder always writes the fixed msgpack formats listed
in ``SCHEMAS`` (so every pose frame has the same length); the decoder accepts any msgpack
encoding of a value of the right kind, and ignores elements appended after the known fields
(that is how a schema grows compatibly; an incompatible change bumps the schema version).

Versions: each message class is one (type, version) layout (``MESSAGE_VERSIONS``); a new
version is a subclass with the new layout (``PoseV2`` of ``Pose``), so ``isinstance(m, Pose)``
holds for every pose, and the decoder keeps every older version it lists. Fields appended to a
version (``APPENDED``) are optional: a sender may stop before them (None), a receiver accepts
a payload that ends at any appended field.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import msgpack

from protocol.errors import EncodeError, ProtocolError

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

TYPE_POSE = 1
TYPE_STATUS = 2
TYPE_EVENT = 3
TYPE_RAW = 4
TYPE_RAW_ARRAY = 5

# --- pose flag bits (docs/PROTOCOL.md §4.1) ------------------------------------------------
ALIGNED = 0x0001  # initial alignment finished; attitude and position are valid
DEGRADED = 0x0002  # the array runs with fewer than four healthy units
OVERRUN = 0x0004  # this cycle (or one since the previous pose) missed its 10 ms deadline
ZUPT = 0x0008  # a zero-velocity update was applied in this cycle
UNIT_MASK_SHIFT = 4  # bits 4..7: bit 4+k set = unit k healthy
UNIT_MASK = 0x00F0
MAX_UNITS = 4
FLAGS_RESERVED = 0xFF00  # pose v1: sent as 0, ignored on receipt
# Pose v2 only: bits 8..11, which aiding acted in this cycle (the filter's ACT_* bits shifted
# by 8), bit 12, the filter's work of an interval ended in this cycle (the sd fields are new).
AIDING_SHIFT = 8
AIDED_ZUPT = 0x0100  # zero-velocity (and zero-rate) update
AIDED_NHC = 0x0200  # non-holonomic constraint
AIDED_ODOMETER = 0x0400  # odometer speed
AIDED_FIX = 0x0800  # face-end position fix
AIDING_MASK = 0x0F00
FILTER_EPOCH = 0x1000
FLAGS_RESERVED_V2 = 0xE000

# --- per-unit health codes in Status.unit_health --------------------------------------------
HEALTH_OK = 0
HEALTH_DEGRADED = 1  # answering, but a self-check or plausibility test is failing
HEALTH_FAULT = 2  # excluded from fusion
HEALTH_ABSENT = 3  # not answering on its bus

EVENT_KINDS = (
    "start", "stop", "unit-fault", "unit-recovered", "parity-alarm", "aligned", "config",
    "face-end-fix", "odometer-fault", "odometer-recovered",
)
# Event.code of an odometer-fault (why it was excluded) and of an odometer-recovered.
ODOMETER_FAULT_REASONS = ("no-counts", "counts-standing", "jump", "slip")
ODOMETER_RECOVERED_REASONS = ("probation",)
F16_MAX = 65504.0  # largest finite IEEE binary16; a larger sd is sent as +inf

U32_MAX = 0xFFFFFFFF
MAX_PAYLOAD = 1000  # bytes of msgpack; keeps every frame within framing.MAX_FRAME
MAX_TEXT = 900  # UTF-8 bytes of Event.text (the rest of the payload needs < 100 bytes)


def make_flags(
    *,
    aligned: bool = False,
    degraded: bool = False,
    overrun: bool = False,
    zupt: bool = False,
    units_healthy: int = 0,
) -> int:
    """Pose flags from their parts; ``units_healthy`` is a 4-bit mask, bit k = unit k healthy."""
    if not 0 <= units_healthy <= 0xF:
        raise EncodeError(f"units_healthy mask {units_healthy:#x} is not 4 bits")
    return (
        (ALIGNED if aligned else 0)
        | (DEGRADED if degraded else 0)
        | (OVERRUN if overrun else 0)
        | (ZUPT if zupt else 0)
        | (units_healthy << UNIT_MASK_SHIFT)
    )


def units_healthy(flags: int) -> int:
    """The 4-bit healthy-unit mask of pose flags (bit k = unit k healthy)."""
    return (flags & UNIT_MASK) >> UNIT_MASK_SHIFT


def unit_is_healthy(flags: int, unit: int) -> bool:
    return bool(flags >> (UNIT_MASK_SHIFT + unit) & 1)


def aiding_acted(flags: int) -> int:
    """The 4-bit mask of the aiding that acted in a pose v2 cycle (bit 0 ZUPT, 1 NHC,
    2 odometer, 3 face-end fix: the filter's ACT_* values)."""
    return (flags & AIDING_MASK) >> AIDING_SHIFT


def aiding_flags(acted: int, epoch: bool) -> int:
    """Pose v2 flag bits from the filter's ACT_* mask of the cycle and whether an interval
    ended in it. A ZUPT also sets the v1 ZUPT bit, so a reader of bit 3 sees it as before."""
    a = int(acted)
    if not 0 <= a <= 0xF:
        raise EncodeError(f"aiding mask {a:#x} is not 4 bits")
    return (a << AIDING_SHIFT) | (FILTER_EPOCH if epoch else 0) | (ZUPT if a & 1 else 0)


def pose_sd(sigma: Sequence[float]) -> tuple[float, float, float]:
    """(horizontal position m, height m, heading deg) from the filter's 1σ of every state (E N
    U position 0-2, velocity 3-5, attitude 6-8, heading 8 in rad; the states after those are
    the filter's own). Horizontal: √(σ_E² + σ_N²), the radial RMS error."""
    if len(sigma) < 9:
        raise EncodeError(f"sigma: expected at least the filter's 9 position, velocity and "
                          f"attitude 1-sigma values, got {len(sigma)}")
    e, n, u, h = float(sigma[0]), float(sigma[1]), float(sigma[2]), float(sigma[8])
    return math.sqrt(e * e + n * n), u, math.degrees(h)


@dataclass(frozen=True)
class Pose:
    """100 Hz navigation solution.

    seq: uint32, wraps. t_ms: uint32 ms since service start (wraps after 49.7 days).
    q: C_b^n attitude quaternion, scalar first. v_enu: m/s. d_enu: m from the start point.
    flags: ``ALIGNED | DEGRADED | OVERRUN | ZUPT | units_healthy << 4`` (uint16).
    """

    seq: int
    t_ms: int
    q: Quat
    v_enu: Vec3
    d_enu: Vec3
    flags: int = 0

    TYPE: ClassVar[int] = TYPE_POSE
    VERSION: ClassVar[int] = 1
    NAME: ClassVar[str] = "pose"


_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class PoseV2(Pose):
    """Pose version 2: pose v1 and the filter's 1σ, ``sd`` = (horizontal position m, height m,
    heading deg), sent as IEEE binary16 (3 significant digits; NaN: no estimate yet). Flags
    bits 8..11 say which aiding acted in the cycle, bit 12 that the filter's work of an interval
    ended in it (``aiding_acted``, ``FILTER_EPOCH``). ``from_filter`` builds it from the loop's
    values."""

    sd: tuple[float, float, float] = _NAN3

    VERSION: ClassVar[int] = 2

    @property
    def sd_h_m(self) -> float:
        return self.sd[0]

    @property
    def sd_u_m(self) -> float:
        return self.sd[1]

    @property
    def sd_heading_deg(self) -> float:
        return self.sd[2]

    @property
    def aiding(self) -> int:
        return aiding_acted(self.flags)

    @classmethod
    def from_filter(
        cls,
        seq: int,
        t_ms: int,
        q: Sequence[float],
        v_enu: Sequence[float],
        d_enu: Sequence[float],
        flags: int,
        sigma: Sequence[float],
        acted: int = 0,
        epoch: bool = False,
    ) -> PoseV2:
        """The 100 Hz loop's pose: ``flags`` from ``make_flags``, ``sigma`` the filter's 19 1σ
        (``Navigator.sigma()[0]``), ``acted`` the ACT_* bits of the interval that ended in this
        cycle (``EpochResult.acted[0]``; 0 when none did), ``epoch`` whether one did. The
        aiding, epoch and ZUPT bits of ``flags`` are replaced: the filter's say what acted."""
        f = (int(flags) & ~(AIDING_MASK | FILTER_EPOCH | ZUPT)) | aiding_flags(acted, epoch)
        return cls(int(seq), int(t_ms), tuple(q), tuple(v_enu), tuple(d_enu), f,  # type: ignore[arg-type]
                   pose_sd(sigma))  # fmt: skip


@dataclass(frozen=True)
class Status:
    """1 Hz health and absolute position.

    lat_deg, lon_deg, h_m, wall_time_s travel as float64: float32 has a 24-bit mantissa, i.e.
    ~1 m at 100° of latitude, and ~2 min of resolution on a Unix time.
    unit_health: one HEALTH_* code (uint8) per unit. common_mode_*: the differential array's
    common-mode drift estimate, in sensor axes. period/jitter: loop timing over the last second.
    overruns: cycles that missed their deadline since start. frames_dropped: frames the writer
    could not send (UART buffer full) since start.

    Appended (None: not sent, a service without the filter or an older one): the filter's
    estimates of the fused gyro bias (constant + in-run part, body axes, rad/s) and accelerometer
    bias (body, m/s²), of the odometer scale-factor error (dimensionless: speed = counted speed
    / (1 + s)), and the measurements its gate rejected since start (zupt, nhc, odometer, fixes).
    """

    seq: int
    t_ms: int
    lat_deg: float
    lon_deg: float
    h_m: float
    wall_time_s: float
    unit_health: tuple[int, ...]
    common_mode_gyro_rps: Vec3
    common_mode_accel_mps2: Vec3
    period_ms_p50: float
    jitter_ms_p99: float
    jitter_ms_max: float
    overruns: int
    frames_dropped: int
    gyro_bias_rps: Vec3 | None = None
    accel_bias_mps2: Vec3 | None = None
    odometer_scale: float | None = None
    gated: tuple[int, int, int, int] | None = None

    TYPE: ClassVar[int] = TYPE_STATUS
    VERSION: ClassVar[int] = 1
    NAME: ClassVar[str] = "status"


@dataclass(frozen=True)
class Event:
    """Something happened: ``kind`` is one of EVENT_KINDS (encode refuses others; receivers accept
    any string), ``unit``
    the unit it concerns or None, ``text`` a human-readable detail (≤ MAX_TEXT UTF-8 bytes).

    Appended (None: not sent): ``code``, a machine-readable word the kind defines (the face
    end's name, the odometer fault's reason), and ``values``, numbers it defines (≤ 15; a
    face-end fix: its innovation E N U in m). ``face_end_fix_event`` and ``odometer_event``
    build them."""

    seq: int
    t_ms: int
    kind: str
    unit: int | None
    text: str
    code: str | None = None
    values: tuple[float, ...] | None = None

    TYPE: ClassVar[int] = TYPE_EVENT
    VERSION: ClassVar[int] = 1
    NAME: ClassVar[str] = "event"


@dataclass(frozen=True)
class Raw:
    """One unit's sample in its own sensor axes, for raw logging at reduced rates."""

    seq: int
    t_ms: int
    unit: int
    gyro_rps: Vec3
    accel_mps2: Vec3
    temp_c: float

    TYPE: ClassVar[int] = TYPE_RAW
    VERSION: ClassVar[int] = 1
    NAME: ClassVar[str] = "raw"


@dataclass(frozen=True)
class RawArray:
    """One loop cycle of the whole array as the chips gave it (docs/PROTOCOL.md §4.5): each
    unit's raw register counts and the odometer's count, for re-navigation after the pass.

    ``present``: bit k set, unit k's counts are its sample of this cycle (clear: no sample,
    its counts are sent as 0). ``odometer_count``: the odometer's signed count since the
    service started (0 without one; int32). ``counts``: six int16 per unit, gx gy gz ax ay az
    in the unit's own axes, units 0…n−1 (n = ``len(counts) // 6``, 1…8). The scale factors
    that turn them into the service's samples come once per session in the configuration
    event (``session_config_events``); ``rebuild_sample`` applies them.
    """

    seq: int
    t_ms: int
    present: int
    odometer_count: int
    counts: tuple[int, ...]

    TYPE: ClassVar[int] = TYPE_RAW_ARRAY
    VERSION: ClassVar[int] = 1
    NAME: ClassVar[str] = "raw_array"

    @property
    def n_units(self) -> int:
        return len(self.counts) // 6

    def unit_counts(self, k: int) -> tuple[int, ...] | None:
        """Unit k's six counts, or None when its sample is missing this cycle."""
        if not self.present >> k & 1:
            return None
        return self.counts[6 * k : 6 * k + 6]


RAW_ARRAY_MAX_UNITS = 8  # the present mask's bits
# The payload: fixarray(3), type, version, bin8 (0xC4, length) of seq u32, t_ms u32, present u8,
# odometer_count i32, then 6 int16 per unit; all big-endian.
_RAW_ARRAY_HEAD = struct.Struct(">IIBi")
_RAW_ARRAY_PREFIX = bytes((0x93, TYPE_RAW_ARRAY, 1, 0xC4))
_I32 = (-(1 << 31), (1 << 31) - 1)


def _pack_raw_array(m: RawArray) -> bytes:
    n = len(m.counts)
    if n == 0 or n % 6 or n // 6 > RAW_ARRAY_MAX_UNITS:
        raise EncodeError(f"counts: {n} values, expected 6 per unit for 1..{RAW_ARRAY_MAX_UNITS}"
                          " units")
    units = n // 6
    _check_int("seq", m.seq, U32_MAX)
    _check_int("t_ms", m.t_ms, U32_MAX)
    _check_int("present", m.present, (1 << units) - 1)
    c = m.odometer_count
    if isinstance(c, bool) or not isinstance(c, int) or not _I32[0] <= c <= _I32[1]:
        raise EncodeError(f"odometer_count: {c!r} is not an int32")
    try:
        body = _RAW_ARRAY_HEAD.pack(m.seq, m.t_ms, m.present, c) + struct.pack(
            f">{n}h", *m.counts)
    except struct.error:
        bad = next((i for i, x in enumerate(m.counts)
                    if isinstance(x, bool) or not isinstance(x, int) or not -32768 <= x <= 32767),
                   0)  # fmt: skip
        raise EncodeError(f"counts[{bad}]: {m.counts[bad]!r} is not an int16") from None
    return _RAW_ARRAY_PREFIX + bytes((len(body),)) + body


def _unpack_raw_array(version: int, obj: list[object]) -> RawArray:
    if len(obj) < 3:
        raise PayloadError(f"{len(obj)} elements, at least 3 expected")
    body = obj[2]
    if type(body) is not bytes:
        raise PayloadError(f"bin expected, got {type(body).__name__}")
    n = len(body) - _RAW_ARRAY_HEAD.size
    if n <= 0 or n % 12 or n // 12 > RAW_ARRAY_MAX_UNITS:
        raise PayloadError(f"raw_array: {len(body)} bytes of counts and header, expected "
                           f"{_RAW_ARRAY_HEAD.size} + 12 per unit")
    seq, t_ms, present, odo = _RAW_ARRAY_HEAD.unpack_from(body)
    if present >> (n // 12):
        raise PayloadError(f"raw_array: present mask {present:#x} names a unit beyond {n // 12}")
    counts = struct.unpack_from(f">{n // 2}h", body, _RAW_ARRAY_HEAD.size)
    return RawArray(seq, t_ms, present, odo, counts)


def rebuild_sample(counts: Sequence[int], gyro_scale: Sequence[float],
                   accel_scale: Sequence[float]) -> tuple[Vec3, Vec3]:
    """A unit's (gyro rad/s, accel m/s²) from its six counts and its per-axis scale factors:
    the drivers' own product ``count * scale``, so the result is the service's sample bit for
    bit (a numpy rebuild, int64 counts times float64 scales, gives the same bits)."""
    g, a = gyro_scale, accel_scale
    return ((counts[0] * g[0], counts[1] * g[1], counts[2] * g[2]),
            (counts[3] * a[0], counts[4] * a[1], counts[5] * a[2]))


# --- the session's configuration document, in ``config`` events (§4.3.1) --------------------

SESSION_FORMAT = "shearer-ins session 1"
SESSION_CHUNK = 800  # characters of the document per event (ASCII JSON, within MAX_TEXT)
_SESSION_CODE = "session"


class SessionConfigError(ProtocolError, ValueError):
    """The chunks of a session's configuration document are incomplete or not its JSON."""


def session_config_events(seq: int, t_ms: int, doc: dict[str, Any]) -> list[Event]:
    """The session's configuration document (a JSON object; floats round-trip exactly) as
    ``config`` events with ``code`` ``session k/n`` and a chunk of the JSON as ``text``;
    ``seq`` is the first event's sequence number."""
    text = json.dumps({"format": SESSION_FORMAT, **doc}, separators=(",", ":"),
                      allow_nan=False)  # fmt: skip
    chunks = [text[i : i + SESSION_CHUNK] for i in range(0, len(text), SESSION_CHUNK)]
    n = len(chunks)
    return [Event((seq + i) & U32_MAX, t_ms, "config", None, c, f"{_SESSION_CODE} {i + 1}/{n}", ())
            for i, c in enumerate(chunks)]  # fmt: skip


def session_chunk_index(code: str | None) -> tuple[int, int] | None:
    """(k, n) of a ``config`` event's code ``session k/n``, None for any other event code."""
    if not isinstance(code, str) or not code.startswith(_SESSION_CODE + " "):
        return None
    k, _, n = code[len(_SESSION_CODE) + 1 :].partition("/")
    if not (k.isdigit() and n.isdigit()) or not 1 <= int(k) <= int(n):
        return None
    return int(k), int(n)


def join_session_config(chunks: Sequence[tuple[str | None, str]]) -> dict[str, Any]:
    """The document from its events' (code, text) in the order received. Raises
    SessionConfigError naming the missing chunk or the JSON's fault."""
    got: dict[int, str] = {}
    total = None
    for code, text in chunks:
        kn = session_chunk_index(code)
        if kn is None:
            continue
        k, n = kn
        if total is not None and n != total:
            raise SessionConfigError(f"configuration chunks of {total} and of {n} mixed")
        total = n
        got[k] = text
    if total is None:
        raise SessionConfigError("no configuration document (no config event with code session k/n)")
    missing = [k for k in range(1, total + 1) if k not in got]
    if missing:
        raise SessionConfigError(f"configuration chunk {missing[0]} of {total} missing")
    try:
        doc = json.loads("".join(got[k] for k in range(1, total + 1)))
    except json.JSONDecodeError as exc:
        raise SessionConfigError(f"configuration document: not JSON ({exc.msg} at {exc.pos})") from None
    if not isinstance(doc, dict) or doc.get("format") != SESSION_FORMAT:
        raise SessionConfigError(f"configuration document: format is not {SESSION_FORMAT!r}")
    return doc


def face_end_fix_event(
    seq: int, t_ms: int, end: str, innovation_enu_m: Sequence[float], chainage_m: float
) -> Event:
    """A face-end fix was applied: ``end`` the face end's configured name, the innovation
    (predicted − surveyed position, E N U, m) and the odometer chainage it was recognised at."""
    e, n, u = (float(x) for x in innovation_enu_m)
    text = (f"{end}: innovation E {e:+.3f} N {n:+.3f} U {u:+.3f} m at chainage "
            f"{float(chainage_m):.2f} m")  # fmt: skip
    return Event(seq, t_ms, "face-end-fix", None, text, end, (e, n, u))


def odometer_event(seq: int, t_ms: int, excluded: bool, reason: str, detail: str = "") -> Event:
    """The odometer was excluded from aiding (``reason`` one of ODOMETER_FAULT_REASONS) or
    readmitted (one of ODOMETER_RECOVERED_REASONS); ``detail`` for the text."""
    kind, allowed = (("odometer-fault", ODOMETER_FAULT_REASONS) if excluded
                     else ("odometer-recovered", ODOMETER_RECOVERED_REASONS))  # fmt: skip
    if reason not in allowed:
        raise EncodeError(f"{kind} reason {reason!r} is not one of {', '.join(allowed)}")
    verb = "excluded from aiding" if excluded else "readmitted to aiding"
    return Event(seq, t_ms, kind, None, f"odometer {verb}: {reason}" + (f"; {detail}" if detail else ""),
                 reason, ())  # fmt: skip


Message = Pose | Status | Event | Raw | RawArray
# Every (type, version) the decoder reads; MESSAGE_CLASSES holds each type's current version.
MESSAGE_VERSIONS: dict[tuple[int, int], type] = {
    (c.TYPE, c.VERSION): c for c in (Pose, PoseV2, Status, Event, Raw, RawArray)
}
MESSAGE_CLASSES: dict[int, type] = {c.TYPE: c for c in (PoseV2, Status, Event, Raw, RawArray)}
TYPE_NAMES: dict[int, str] = {c.TYPE: c.NAME for c in (Pose, Status, Event, Raw, RawArray)}

# Field kinds and the msgpack format the encoder writes for each:
#   u8 0xCC, u16 0xCD, u32 0xCE (big-endian), f32 0xCA, f64 0xCB, str str8 0xD9 / str16 0xDA,
#   u8? u8 or nil 0xC0, u8[] fixarray 0x90|n of u8, f32[] fixarray 0x90|n of f32,
#   f16[] bin8 0xC4 2n + n IEEE binary16 (count n, fixed).
# A field of a list kind (…[]) is one element; any other field is ``count`` elements.
_POSE_V1_SCHEMA: tuple[tuple[str, str, int], ...] = (
    ("seq", "u32", 1),
    ("t_ms", "u32", 1),
    ("q", "f32", 4),
    ("v_enu", "f32", 3),
    ("d_enu", "f32", 3),
    ("flags", "u16", 1),
)
SCHEMA_OF: dict[type, tuple[tuple[str, str, int], ...]] = {
    Pose: _POSE_V1_SCHEMA,
    PoseV2: _POSE_V1_SCHEMA + (("sd", "f16[]", 3),),
    Status: (
        ("seq", "u32", 1),
        ("t_ms", "u32", 1),
        ("lat_deg", "f64", 1),
        ("lon_deg", "f64", 1),
        ("h_m", "f64", 1),
        ("wall_time_s", "f64", 1),
        ("unit_health", "u8[]", 1),
        ("common_mode_gyro_rps", "f32", 3),
        ("common_mode_accel_mps2", "f32", 3),
        ("period_ms_p50", "f32", 1),
        ("jitter_ms_p99", "f32", 1),
        ("jitter_ms_max", "f32", 1),
        ("overruns", "u32", 1),
        ("frames_dropped", "u32", 1),
        ("gyro_bias_rps", "f32", 3),
        ("accel_bias_mps2", "f32", 3),
        ("odometer_scale", "f32", 1),
        ("gated", "u32", 4),
    ),
    Event: (
        ("seq", "u32", 1),
        ("t_ms", "u32", 1),
        ("kind", "str", 1),
        ("unit", "u8?", 1),
        ("text", "str", 1),
        ("code", "str", 1),
        ("values", "f32[]", 1),
    ),
    Raw: (
        ("seq", "u32", 1),
        ("t_ms", "u32", 1),
        ("unit", "u8", 1),
        ("gyro_rps", "f32", 3),
        ("accel_mps2", "f32", 3),
        ("temp_c", "f32", 1),
    ),
    # Packed into one bin on the wire (§4.5); the schema names its columns in the logger's
    # files: counts as 6 per unit for MAX_UNITS units.
    RawArray: (
        ("seq", "u32", 1),
        ("t_ms", "u32", 1),
        ("present", "u8", 1),
        ("odometer_count", "i32", 1),
        ("counts", "i16", 6 * MAX_UNITS),
    ),
}
# The first field appended to a version without bumping it: it and the fields after it may be
# absent on the wire (None in the message); a sender omits them from the first None on.
APPENDED: dict[type, str] = {Status: "gyro_bias_rps", Event: "code"}
# Each type's current schema (the columns of the logger's files follow it).
SCHEMAS: dict[int, tuple[tuple[str, str, int], ...]] = {
    t: SCHEMA_OF[c] for t, c in MESSAGE_CLASSES.items()
}


def _n_elements(schema: tuple[tuple[str, str, int], ...]) -> int:
    return 2 + sum(1 if kind.endswith("[]") else c for _, kind, c in schema)


def _required(cls: type) -> int:
    """Fields every payload of ``cls`` holds (those before its appended ones)."""
    schema = SCHEMA_OF[cls]
    first = APPENDED.get(cls)
    return next((i for i, f in enumerate(schema) if f[0] == first), len(schema))


N_ELEMENTS: dict[type, int] = {c: _n_elements(s) for c, s in SCHEMA_OF.items()}
_N_REQUIRED: dict[type, int] = {c: _required(c) for c in SCHEMA_OF}

# --- encoding ---------------------------------------------------------------------------------

# The pose v1 payload, fixed at 66 bytes: fixarray(15), type, version, then 0xCE u32 ×2,
# 0xCA f32 ×10, 0xCD u16.
POSE_STRUCT = struct.Struct(">BBB" + "BI" * 2 + "Bf" * 10 + "BH")
POSE_PAYLOAD_LEN = POSE_STRUCT.size
_POSE_MARKERS = (0xCE, 0xCE) + (0xCA,) * 10 + (0xCD,)
_POSE_HEAD = (0x9F, TYPE_POSE, 1)
_POSE_HEAD_BYTES = bytes(_POSE_HEAD)
_POSE_MARKER_BYTES = bytes(_POSE_MARKERS)
_POSE_VALUES = struct.Struct(">3x" + "xI" * 2 + "xf" * 10 + "xH")  # the same layout, values only
# The pose v2 payload, fixed at 76 bytes: array16(16), type, version, the v1 fields, then the
# sd as bin8 of 3 binary16: 0xC4 0x06 + 6 bytes.
POSE_V2_STRUCT = struct.Struct(">BHBB" + "BI" * 2 + "Bf" * 10 + "BH" + "BB" + "3e")
POSE_V2_PAYLOAD_LEN = POSE_V2_STRUCT.size
_POSE_V2_HEAD_BYTES = bytes((0xDC, 0x00, 0x10, TYPE_POSE, 2))
_POSE_V2_VALUES = struct.Struct(">5x" + "xI" * 2 + "xf" * 10 + "xH" + "2x" + "3e")
_POSE_V2_BIN = b"\xc4\x06"
_new = object.__new__


def _pack_pose(m: Pose) -> bytes:
    q, v, d = m.q, m.v_enu, m.d_enu
    return POSE_STRUCT.pack(
        0x9F, TYPE_POSE, 1,
        0xCE, m.seq, 0xCE, m.t_ms,
        0xCA, q[0], 0xCA, q[1], 0xCA, q[2], 0xCA, q[3],
        0xCA, v[0], 0xCA, v[1], 0xCA, v[2],
        0xCA, d[0], 0xCA, d[1], 0xCA, d[2],
        0xCD, m.flags,
    )  # fmt: skip


def _f16(name: str, x: object) -> float:
    """An sd for binary16: finite values above F16_MAX become +inf (struct would refuse them)."""
    f = _check_real(name, x)
    if f < 0.0:
        raise EncodeError(f"{name}: {f!r} is negative (a standard deviation)")
    return math.inf if f > F16_MAX else f


def _pack_pose_v2(m: PoseV2) -> bytes:
    q, v, d, sd = m.q, m.v_enu, m.d_enu, m.sd
    return POSE_V2_STRUCT.pack(
        0xDC, 16, TYPE_POSE, 2,
        0xCE, m.seq, 0xCE, m.t_ms,
        0xCA, q[0], 0xCA, q[1], 0xCA, q[2], 0xCA, q[3],
        0xCA, v[0], 0xCA, v[1], 0xCA, v[2],
        0xCA, d[0], 0xCA, d[1], 0xCA, d[2],
        0xCD, m.flags,
        0xC4, 6, _f16("sd[0]", sd[0]), _f16("sd[1]", sd[1]), _f16("sd[2]", sd[2]),
    )  # fmt: skip


_U8 = struct.Struct(">BB")
_U16 = struct.Struct(">BH")
_U32 = struct.Struct(">BI")
_F32 = struct.Struct(">Bf")
_F64 = struct.Struct(">Bd")


def _check_real(name: str, x: object) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise EncodeError(f"{name}: expected a number, got {type(x).__name__}")
    return float(x)


def _check_int(name: str, x: object, hi: int) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x <= hi:
        raise EncodeError(f"{name}: {x!r} is not an integer in 0..{hi}")
    return x


def _items(name: str, x: object, most: int) -> list[object]:
    try:
        items = list(x)  # type: ignore[call-overload]
    except TypeError:
        raise EncodeError(f"{name}: expected a list, got {type(x).__name__}") from None
    if len(items) > most:
        raise EncodeError(f"{name}: {len(items)} entries, at most {most}")
    return items


def _pack_value(name: str, kind: str, x: object, out: list[bytes]) -> None:
    if kind == "u32":
        out.append(_U32.pack(0xCE, _check_int(name, x, U32_MAX)))
    elif kind == "u16":
        out.append(_U16.pack(0xCD, _check_int(name, x, 0xFFFF)))
    elif kind == "u8":
        out.append(_U8.pack(0xCC, _check_int(name, x, 0xFF)))
    elif kind == "u8?":
        out.append(b"\xc0" if x is None else _U8.pack(0xCC, _check_int(name, x, 0xFF)))
    elif kind == "f32":
        f = _check_real(name, x)
        if math.isfinite(f) and abs(f) > 3.4028234663852886e38:
            raise EncodeError(f"{name}: {f!r} overflows float32")
        out.append(_F32.pack(0xCA, f))
    elif kind == "f64":
        out.append(_F64.pack(0xCB, _check_real(name, x)))
    elif kind == "str":
        if not isinstance(x, str):
            raise EncodeError(f"{name}: expected str, got {type(x).__name__}")
        b = x.encode("utf-8")
        if len(b) > MAX_TEXT:
            raise EncodeError(f"{name}: {len(b)} UTF-8 bytes, at most {MAX_TEXT}")
        out.append(b"\xd9" + bytes([len(b)]) if len(b) < 256 else struct.pack(">BH", 0xDA, len(b)))
        out.append(b)
    elif kind == "u8[]":
        items = _items(name, x, 15)
        out.append(bytes([0x90 | len(items)]))
        for i, v in enumerate(items):
            out.append(_U8.pack(0xCC, _check_int(f"{name}[{i}]", v, 0xFF)))
    elif kind == "f32[]":
        items = _items(name, x, 15)
        out.append(bytes([0x90 | len(items)]))
        for i, v in enumerate(items):
            _pack_value(f"{name}[{i}]", "f32", v, out)
    else:  # pragma: no cover - the schema table is fixed
        raise AssertionError(kind)


def pack_payload(msg: Message) -> bytes:
    """The msgpack payload of ``msg``. Raises EncodeError naming the field that does not fit."""
    tm = type(msg)
    if isinstance(msg, RawArray) and tm is RawArray:
        return _pack_raw_array(msg)
    # Exact types (isinstance only narrows for the type checker): a subclass takes the
    # checking path.
    if isinstance(msg, Pose) and tm in (Pose, PoseV2) and (
        len(msg.q) == 4 and len(msg.v_enu) == 3 and len(msg.d_enu) == 3
    ):
        try:
            if not isinstance(msg, PoseV2):
                return _pack_pose(msg)
            if len(msg.sd) == 3:
                return _pack_pose_v2(msg)
        except (struct.error, OverflowError, TypeError, IndexError):
            pass  # fall through to the checking path for a message that names the field
    schema = SCHEMA_OF.get(tm)
    if schema is None:
        raise EncodeError(f"not a protocol message: {tm.__name__}")
    if isinstance(msg, Event) and tm is Event and msg.kind not in EVENT_KINDS:
        # Receivers accept any kind (newer senders); this sender only sends the ones it defines.
        raise EncodeError(f"kind: {msg.kind!r} is not one of {', '.join(EVENT_KINDS)}")
    # Appended fields are sent up to the last one given; one left None before it cannot be.
    given = len(schema)
    while given > _N_REQUIRED[tm] and getattr(msg, schema[given - 1][0]) is None:
        given -= 1
    for name, _kind, _count in schema[_N_REQUIRED[tm] : given]:
        if getattr(msg, name) is None:
            raise EncodeError(f"{name}: None, but a field appended after it is given")
    schema = schema[:given]
    n = _n_elements(schema)
    out = [bytes([0x90 | n]) if n <= 15 else struct.pack(">BH", 0xDC, n)]
    out.append(bytes([msg.TYPE, msg.VERSION]))
    for name, kind, count in schema:
        value = getattr(msg, name)
        if count == 1 and not kind.endswith("[]"):
            _pack_value(name, kind, value, out)
            continue
        try:
            items = tuple(value)
        except TypeError:
            raise EncodeError(f"{name}: expected {count} numbers") from None
        if kind == "f16[]":
            if len(items) != count:
                raise EncodeError(f"{name}: expected {count} numbers, got {len(items)}")
            vals = [_f16(f"{name}[{i}]", x) for i, x in enumerate(items)]
            out.append(bytes((0xC4, 2 * count)) + struct.pack(f">{count}e", *vals))
        elif kind.endswith("[]"):
            _pack_value(name, kind, items, out)
        else:
            if len(items) != count:
                raise EncodeError(f"{name}: expected {count} numbers, got {len(items)}")
            for i, x in enumerate(items):
                _pack_value(f"{name}[{i}]", kind, x, out)
    payload = b"".join(out)
    if len(payload) > MAX_PAYLOAD:
        raise EncodeError(f"{msg.NAME} payload is {len(payload)} bytes, at most {MAX_PAYLOAD}")
    return payload


# --- decoding ---------------------------------------------------------------------------------


class PayloadError(ProtocolError, ValueError):
    """A payload passed its CRC but is not a message this decoder can use."""

    counter = "malformed"


class UnknownTypeError(PayloadError):
    counter = "unknown_type"


class NewerVersionError(PayloadError):
    counter = "newer_version"


def unpack_pose_fast(payload: bytes | bytearray) -> Pose | None:
    """The fixed pose layouts the encoder writes (v1 66 bytes, v2 76 bytes), or None if
    ``payload`` is in neither."""
    n = len(payload)
    if n == POSE_PAYLOAD_LEN:
        # The 13 format bytes sit every 5 bytes from offset 3: one slice checks them all.
        if payload[:3] != _POSE_HEAD_BYTES or payload[3:64:5] != _POSE_MARKER_BYTES:
            return None
        v = _POSE_VALUES.unpack(payload)
        # The frozen dataclass __init__ costs one object.__setattr__ call per field; filling
        # the instance dict directly builds the same object in a third of the time.
        m = _new(Pose)
    elif n == POSE_V2_PAYLOAD_LEN:
        if (
            payload[:5] != _POSE_V2_HEAD_BYTES
            or payload[5:66:5] != _POSE_MARKER_BYTES
            or payload[68:70] != _POSE_V2_BIN
        ):
            return None
        v = _POSE_V2_VALUES.unpack(payload)
        m = _new(PoseV2)
        m.__dict__["sd"] = v[13:16]
    else:
        return None
    d = m.__dict__
    d["seq"] = v[0]
    d["t_ms"] = v[1]
    d["q"] = v[2:6]
    d["v_enu"] = v[6:9]
    d["d_enu"] = v[9:12]
    d["flags"] = v[12]
    return m


def _take(kind: str, x: object) -> object:
    """Validate one decoded element; raises PayloadError."""
    tx = type(x)
    if kind == "f32" or kind == "f64":
        if tx is float:
            return x
        if tx is int:
            return float(x)  # type: ignore[arg-type]
    elif kind == "u32" or kind == "u16" or kind == "u8":
        hi = U32_MAX if kind == "u32" else 0xFFFF if kind == "u16" else 0xFF
        if tx is int and 0 <= x <= hi:  # type: ignore[operator]
            return x
    elif kind == "u8?":
        if x is None or (tx is int and 0 <= x <= 0xFF):  # type: ignore[operator]
            return x
    elif kind == "str":
        if tx is str:
            return x
    elif kind == "u8[]" and tx is list and len(x) <= 15:  # type: ignore[arg-type]
        return tuple(_take("u8", e) for e in x)  # type: ignore[attr-defined]
    elif kind == "f32[]" and tx is list and len(x) <= 15:  # type: ignore[arg-type]
        return tuple(_take("f32", e) for e in x)  # type: ignore[attr-defined]
    raise PayloadError(f"{kind} expected, got {tx.__name__}")


def _take_f16(x: object, count: int) -> tuple[float, ...]:
    if type(x) is not bytes or len(x) != 2 * count:  # type: ignore[arg-type]
        raise PayloadError(f"bin of {2 * count} bytes (binary16 ×{count}) expected")
    return struct.unpack(f">{count}e", x)  # type: ignore[arg-type]


def unpack_payload(payload: bytes | bytearray) -> Message:
    """Decode one payload (CRC already checked). Raises PayloadError (or its subclasses
    UnknownTypeError, NewerVersionError) for anything that is not a usable message."""
    fast = unpack_pose_fast(payload)
    if fast is not None:
        return fast
    try:
        obj = msgpack.unpackb(payload, raw=False, use_list=True, strict_map_key=False)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types on bad input
        raise PayloadError(f"not msgpack: {exc}") from None
    if type(obj) is not list or len(obj) < 2 or type(obj[0]) is not int or type(obj[1]) is not int:
        raise PayloadError("not an array starting [type, version]")
    mtype, version = obj[0], obj[1]
    current = MESSAGE_CLASSES.get(mtype)
    if current is None:
        raise UnknownTypeError(f"unknown message type {mtype}")
    if version > current.VERSION:  # type: ignore[attr-defined]
        raise NewerVersionError(f"{current.NAME} schema version {version}")  # type: ignore[attr-defined]
    cls = MESSAGE_VERSIONS.get((mtype, version))
    if cls is None:
        raise PayloadError(f"{current.NAME} schema version {version}")  # type: ignore[attr-defined]
    if cls is RawArray:
        return _unpack_raw_array(version, obj)
    schema = SCHEMA_OF[cls]
    need = _n_elements(schema[: _N_REQUIRED[cls]])
    if len(obj) < need:
        raise PayloadError(f"{len(obj)} elements, at least {need} expected")
    values: list[object] = []
    i = 2
    n = len(obj)
    for k, (_name, kind, count) in enumerate(schema):
        width = 1 if kind.endswith("[]") else count
        if i + width > n:
            if k >= _N_REQUIRED[cls] and i == n:
                break  # the sender stopped before this appended field: None from here on
            raise PayloadError(f"{n} elements: field {_name} cut off")
        if kind == "f16[]":
            values.append(_take_f16(obj[i], count))
        elif width == 1:
            values.append(_take(kind, obj[i]))
        else:
            values.append(tuple(_take(kind, x) for x in obj[i : i + count]))
        i += width
    return cls(*values)  # type: ignore[no-any-return]


def field_names(cls: type) -> list[str]:
    return [f.name for f in fields(cls)]
