"""The bench's fault-injection language and the per-fault report.

Grammar (one ``--fault`` option each)::

    UNIT:KIND[=VALUE[UNIT]]@START[-END]

``UNIT`` is the unit number (1-based), ``START``/``END`` seconds from the start of the run (no END:
to the end of the run). Kinds, and what they do to the unit:

==============  ===========================================  ==================================
kind            effect                                       value (default)
==============  ===========================================  ==================================
dead            no device (reads all 0xFF / 0x00)            none
wrong-id        another product answers                      none
io-error        every bus transaction raises ``OSError``     none
crc             bursts fail their CRC                        none
stuck           output registers frozen                      none
saturation      output pinned at the end of its range        none
bias-step       gyro bias step on every axis                 ``dps`` or ``rps`` (0.5 dps)
accel-step      accelerometer bias step on every axis        ``mg``, ``g`` or ``mps2`` (50 mg)
noise-burst     extra white noise, σ per axis                ``dps``/``rps`` gyro (1 dps) or
                                                             ``mg``/``g``/``mps2`` accel
==============  ===========================================  ==================================

A value without a unit takes the kind's default unit (dps for gyro kinds, mg for accel-step).

The haulage odometer (the emulated encoder, ``hal.fakes.encoder.faulted_distance``) takes
``odometer:KIND[=VALUE]@START[-END]``: ``stuck`` (the count freezes; from END it counts on),
``dead`` (no more edges), ``slip=P%`` (each increment short by P %, default 5 %), ``jump=Xm``
(X metres added at START, default 0.5 m).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

GRAMMAR = ("UNIT:KIND[=VALUE[UNIT]]@START[-END] or odometer:KIND[=VALUE]@START[-END], e.g. "
           "3:stuck@8, 2:dead@5-9, 4:bias-step=0.5dps@6, odometer:slip=5%@60-90")
ODOMETER_KINDS = ("stuck", "dead", "slip", "jump")

_G0 = 9.80665
_DEG = math.pi / 180.0

# kind -> (fake kind, takes a value, default value text)
_KINDS: dict[str, tuple[str, bool, str | None]] = {
    "dead": ("dead", False, None),
    "wrong-id": ("wrong-id", False, None),
    "io-error": ("io-error", False, None),
    "crc": ("crc", False, None),
    "stuck": ("stuck", False, None),
    "saturation": ("saturation", False, None),
    "bias-step": ("gyro-bias-step", True, "0.5dps"),
    "gyro-bias-step": ("gyro-bias-step", True, "0.5dps"),
    "accel-step": ("accel-bias-step", True, "50mg"),
    "accel-bias-step": ("accel-bias-step", True, "50mg"),
    "noise-burst": ("noise-burst", True, "1dps"),
}

# unit -> (sensor, factor to SI)
_UNITS: dict[str, tuple[str, float]] = {
    "dps": ("gyro", _DEG),
    "deg/s": ("gyro", _DEG),
    "rps": ("gyro", 1.0),
    "rad/s": ("gyro", 1.0),
    "mg": ("accel", 1e-3 * _G0),
    "g": ("accel", _G0),
    "mps2": ("accel", 1.0),
    "m/s2": ("accel", 1.0),
}

KINDS = tuple(_KINDS)

_SENSOR_OF_KIND = {"gyro-bias-step": "gyro", "accel-bias-step": "accel"}

_RE = re.compile(
    r"^(?P<unit>[^:]*):(?P<kind>[^=@]*)(?:=(?P<value>[^@]*))?@(?P<start>-?[^-]*)(?:-(?P<end>.*))?$"
)
_VALUE_RE = re.compile(r"^([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z/0-9]*)$")


@dataclass(frozen=True)
class FaultSpec:
    """One parsed ``--fault``. ``unit`` 1-based; ``value`` in SI (rad/s or m/s²) or ``None``;
    ``sensor`` ``"gyro"``/``"accel"`` for valued kinds, else ``None``."""

    spec: str
    unit: int
    kind: str
    start_s: float
    end_s: float | None
    value: float | None
    sensor: str | None = None

    @property
    def fake_kind(self) -> str:
        """The kind name the HAL fakes' ``add_fault`` takes."""
        return _KINDS[self.kind][0]

    @property
    def unit_index(self) -> int:
        return self.unit - 1


@dataclass(frozen=True)
class OdometerFaultSpec:
    """One parsed ``--fault odometer:...``: ``value`` the slip's fraction or the jump's metres."""

    spec: str
    kind: str
    start_s: float
    end_s: float | None
    value: float | None

    def encoder_fault(self) -> tuple[str, float, float | None, float | None]:
        """As ``hal.fakes.encoder.faulted_distance`` takes it."""
        return (self.kind, self.start_s, self.end_s, self.value)


def _bad(text: str, what: str) -> ValueError:
    return ValueError(f"fault spec {text!r}: {what}; expected {GRAMMAR}")


def parse_fault_spec(text: str, *, n_units: int | None = None
                     ) -> FaultSpec | OdometerFaultSpec:
    """Parse ``UNIT:KIND[=VALUE[UNIT]]@START[-END]`` (or ``odometer:...``). Raises
    ``ValueError`` (one line naming the wrong part and the grammar). ``n_units`` bounds the unit
    number when given."""
    raw = text
    text = text.strip()
    if text.lower().startswith("odometer:"):
        return _parse_odometer(raw, text)
    m = _RE.match(text)
    if not m:
        if ":" not in text:
            raise _bad(raw, "missing ':' after the unit number")
        if "@" not in text:
            raise _bad(raw, "missing '@START'")
        raise _bad(raw, "malformed")
    unit_s, kind, value_s, start_s, end_s = (m.group(g) for g in
                                             ("unit", "kind", "value", "start", "end"))
    try:
        unit = int(unit_s)
    except ValueError:
        raise _bad(raw, f"unit {unit_s!r} is not a number") from None
    if unit < 1 or (n_units is not None and unit > n_units):
        limit = f"1..{n_units}" if n_units is not None else ">= 1"
        raise _bad(raw, f"unit {unit} out of range ({limit})")
    kind = kind.strip().lower()
    if kind not in _KINDS:
        raise _bad(raw, f"unknown kind {kind!r} (kinds: {', '.join(k for k in _KINDS)})")
    fake_kind, takes_value, default = _KINDS[kind]
    start = _seconds(raw, "start", start_s)
    end = _seconds(raw, "end", end_s) if end_s is not None else None
    if end is not None and end <= start:
        raise _bad(raw, f"end {end:g} s is not after start {start:g} s")
    value: float | None = None
    sensor: str | None = None
    if value_s is not None and not takes_value:
        raise _bad(raw, f"kind {kind!r} takes no value")
    if takes_value:
        value, sensor = _value(raw, kind, fake_kind, value_s if value_s is not None else default)
    return FaultSpec(text, unit, kind, start, end, value, sensor)


def _parse_odometer(raw: str, text: str) -> OdometerFaultSpec:
    m = _RE.match(text)
    if not m:
        raise _bad(raw, "missing '@START'" if "@" not in text else "malformed")
    kind, value_s, start_s, end_s = (m.group(g) for g in ("kind", "value", "start", "end"))
    kind = kind.strip().lower()
    if kind not in ODOMETER_KINDS:
        raise _bad(raw, f"unknown odometer kind {kind!r} (kinds: {', '.join(ODOMETER_KINDS)})")
    start = _seconds(raw, "start", start_s)
    end = _seconds(raw, "end", end_s) if end_s is not None else None
    if end is not None and end <= start:
        raise _bad(raw, f"end {end:g} s is not after start {start:g} s")
    value: float | None = None
    if kind in ("stuck", "dead"):
        if value_s is not None:
            raise _bad(raw, f"odometer kind {kind!r} takes no value")
    elif kind == "slip":
        v = (value_s if value_s is not None else "5%").strip()
        if not v.endswith("%"):
            raise _bad(raw, f"slip value {v!r} must be a percentage, e.g. 5%")
        try:
            value = float(v[:-1]) / 100.0
        except ValueError:
            raise _bad(raw, f"slip value {v!r} is not a number of percent") from None
        if not 0.0 < value <= 1.0:
            raise _bad(raw, f"slip value {v!r} must be in (0, 100] %")
    else:
        v = (value_s if value_s is not None else "0.5m").strip()
        try:
            value = float(v.removesuffix("m"))
        except ValueError:
            raise _bad(raw, f"jump value {v!r} is not a number of metres") from None
        if not math.isfinite(value) or value == 0.0:
            raise _bad(raw, f"jump value {v!r} must be finite and not 0")
    return OdometerFaultSpec(text, kind, start, end, value)


def _seconds(raw: str, name: str, s: str) -> float:
    s = s.strip()
    s = s.removesuffix("s")
    try:
        v = float(s)
    except ValueError:
        raise _bad(raw, f"{name} time {s!r} is not a number of seconds") from None
    if not math.isfinite(v):
        raise _bad(raw, f"{name} time {v:g} s is not finite")
    if v < 0.0:
        raise _bad(raw, f"{name} time {v:g} s is negative")
    return v


def _value(raw: str, kind: str, fake_kind: str, s: str | None) -> tuple[float, str]:
    assert s is not None
    m = _VALUE_RE.match(s.strip())
    if not m:
        raise _bad(raw, f"value {s!r} is not a number with an optional unit")
    number = float(m.group(1))
    unit = m.group(2).lower()
    want = _SENSOR_OF_KIND.get(fake_kind)
    if not unit:
        unit = "mg" if want == "accel" else "dps"
    if unit not in _UNITS:
        raise _bad(raw, f"value unit {unit!r} unknown (units: {', '.join(_UNITS)})")
    sensor, factor = _UNITS[unit]
    if want is not None and sensor != want:
        article = "an" if want == "accel" else "a"
        raise _bad(raw, f"kind {kind!r} needs {article} {want} unit, got {unit!r}")
    if not math.isfinite(number):
        raise _bad(raw, f"value {number} is not finite")
    if kind == "noise-burst" and number <= 0.0:
        raise _bad(raw, "noise-burst σ must be > 0")
    return number * factor, sensor


def parse_fault_specs(texts: Sequence[str], *, n_units: int | None = None
                      ) -> list[FaultSpec | OdometerFaultSpec]:
    return [parse_fault_spec(t, n_units=n_units) for t in texts]


def fault_report(
    specs: Sequence[FaultSpec],
    events: Sequence[tuple[float, str, int, str]],
    rate_hz: float,
    run_end_s: float,
    *,
    grace_s: float = 1.0,
) -> list[dict[str, object]]:
    """Per fault, in the order given: ``{"spec", "unit", "kind", "detected",
    "detection_delay_cycles", "unit_excluded", "recovered"}``.

    ``events``: ``(t_s, kind, unit_index, text)`` with ``unit_index`` 0-based as the monitor
    emits them. A fault counts as detected by the first ``unit-fault`` (or, unisolable,
    ``parity-alarm``) event in ``[start_s, (end_s or run_end_s) + grace_s]``; an event on the
    fault's own unit is preferred over one on another unit. ``detection_delay_cycles`` =
    ``round((t_event − start_s)·rate_hz)`` (0: the cycle the fault began). ``unit_excluded`` is
    1-based or ``None``; ``recovered``: a ``unit-recovered`` event for that unit follows before
    ``run_end_s``.
    """
    out: list[dict[str, object]] = []
    half = 0.5 / rate_hz
    for sp in specs:
        stop = (sp.end_s if sp.end_s is not None else run_end_s) + grace_s
        window = [e for e in events
                  if e[1] in ("unit-fault", "parity-alarm") and sp.start_s - half <= e[0] <= stop]
        own = [e for e in window if e[1] == "unit-fault" and e[2] == sp.unit_index]
        other_units = {o.unit_index for o in specs if o is not sp}
        foreign = [e for e in window if e[1] == "unit-fault" and e[2] not in other_units]
        alarms = [e for e in window if e[1] == "parity-alarm"]
        candidates = own or foreign or alarms
        hit = candidates[0] if candidates else None
        recovered = False
        excluded: int | None = None
        delay: int | None = None
        if hit is not None:
            delay = max(0, round((hit[0] - sp.start_s) * rate_hz))
            if hit[1] == "unit-fault":
                excluded = hit[2] + 1
                recovered = any(e[1] == "unit-recovered" and e[2] == hit[2]
                                and hit[0] < e[0] <= run_end_s + half for e in events)
        out.append({
            "spec": sp.spec,
            "unit": sp.unit,
            "kind": sp.kind,
            "detected": hit is not None,
            "detection_delay_cycles": delay,
            "unit_excluded": excluded,
            "recovered": recovered,
        })
    return out


def odometer_fault_report(
    specs: Sequence[OdometerFaultSpec],
    events: Sequence[tuple[float, str, int, str]],
    rate_hz: float,
    run_end_s: float,
    *,
    grace_s: float = 1.0,
) -> list[dict[str, object]]:
    """Per odometer fault: ``{"spec", "kind", "detected", "detection_delay_s", "reason",
    "recovered", "recovered_after_end_s", "t_excluded_s", "t_readmitted_s"}`` from the ``odometer-fault`` / ``odometer-recovered``
    events (``(t_s, kind, unit, text)``; the reason is the text's word after the colon). A fault
    counts as detected by the first ``odometer-fault`` in ``[start_s, (end_s or run_end_s) +
    grace_s]``; recovered by an ``odometer-recovered`` after that, its delay counted from
    ``end_s``."""
    out: list[dict[str, object]] = []
    half = 0.5 / rate_hz
    for sp in specs:
        stop = (sp.end_s if sp.end_s is not None else run_end_s) + grace_s
        hits = [e for e in events if e[1] == "odometer-fault" and sp.start_s - half <= e[0] <= stop]
        hit = hits[0] if hits else None
        back = None
        if hit is not None:
            backs = [e for e in events if e[1] == "odometer-recovered" and e[0] > hit[0]]
            back = backs[0] if backs else None
        reason = None
        if hit is not None:
            reason = hit[3].split(":", 1)[1].split(";")[0].strip() if ":" in hit[3] else hit[3]
        out.append({
            "spec": sp.spec,
            "kind": sp.kind,
            "detected": hit is not None,
            "detection_delay_s": None if hit is None else max(0.0, hit[0] - sp.start_s),
            "reason": reason,
            "recovered": back is not None,
            "recovered_after_end_s": (None if back is None or sp.end_s is None
                                      else back[0] - sp.end_s),
            "t_excluded_s": None if hit is None else hit[0],
            "t_readmitted_s": None if back is None else back[0],
        })
    return out
