"""The haulage encoder on the bench: gpiozero ``MockFactory`` pins driven edge by edge.

``QuadraturePins`` drives the A/B input pins of a mock factory through the quadrature sequence
a real encoder makes (one count = one full cycle = four edges, as ``RotaryEncoder`` counts);
``FakeEncoder`` moves them to follow a cumulative-distance time series (e.g. the simulator's
odometer model) as virtual time advances, and optionally drives the "haulage running" input.
The pins are the very objects ``hal.odometer.open_encoder`` gets from the same factory, so the
odometer under test runs gpiozero's own edge handling.

Pin levels: the encoder inputs idle high (pull-ups, outputs open-collector). Forward (``+1``
step of ``RotaryEncoder``) is A falling first: phases 0 (A high, B high) → 1 (A low) → 2 (B
low) → 3 (A high) → 0 (B high).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from typing import Any

__all__ = ["ENCODER_FAULTS", "FakeEncoder", "QuadraturePins", "faulted_distance"]

# Encoder faults: kind → whether it takes a value (``faulted_distance``).
ENCODER_FAULTS = {"stuck": False, "dead": False, "slip": True, "jump": True}

# Phase k → (A high, B high).
_LEVELS = ((True, True), (False, True), (False, False), (True, False))


class QuadraturePins:
    """The two encoder pins of ``factory`` (a gpiozero MockFactory), driven one edge at a time.

    Open the encoder (``open_encoder(..., pin_factory=factory)``) first: gpiozero sets the
    pins' pulls (and so their idle level) when it claims them.
    """

    def __init__(self, factory: Any, pin_a: int, pin_b: int) -> None:
        self.a = factory.pin(pin_a)
        self.b = factory.pin(pin_b)
        self.edges = 0  # signed edges driven (forward positive)
        self._phase = 0
        self._set(0)

    def _set(self, phase: int) -> None:
        a, b = _LEVELS[phase]
        for pin, high in ((self.a, a), (self.b, b)):
            if high:
                pin.drive_high()
            else:
                pin.drive_low()

    def edge(self, forward: bool = True) -> None:
        """One edge: the pin that changes between this phase and the next (or previous)."""
        old = self._phase
        self._phase = (old + (1 if forward else -1)) % 4
        self.edges += 1 if forward else -1
        a, b = _LEVELS[self._phase]
        if a != _LEVELS[old][0]:
            (self.a.drive_high if a else self.a.drive_low)()
        else:
            (self.b.drive_high if b else self.b.drive_low)()

    def steps(self, n: int) -> None:
        """``n`` full cycles (counts), four edges each, forward if n > 0."""
        for _ in range(4 * abs(n)):
            self.edge(n > 0)


def faulted_distance(t_s: Sequence[float], distance_m: Sequence[float],
                     faults: Sequence[tuple[str, float, float | None, float | None]]
                     ) -> list[float]:
    """The distance series an encoder with ``faults`` reports, each ``(kind, start_s, end_s or
    None, value)`` applied in turn:

    - ``stuck``: the count freezes at its value before ``start_s``; from ``end_s`` it counts
      again from there (the travel while stuck is lost);
    - ``dead``: no edges from ``start_s`` (the count as ``stuck``; ``FakeEncoder`` also lets
      the lines go to their pulled-up idle level);
    - ``slip``: each increment from ``start_s`` to ``end_s`` short by the fraction ``value``;
    - ``jump``: ``value`` metres added at ``start_s``.
    """
    out = [float(x) for x in distance_m]
    for kind, t1, t2, value in faults:
        if kind not in ENCODER_FAULTS:
            raise ValueError(f"fake encoder: unknown fault {kind!r}")
        i1 = bisect.bisect_left(t_s, t1)
        i2 = len(out) if t2 is None else bisect.bisect_left(t_s, t2)
        if i1 >= len(out):
            continue
        base = out[i1 - 1] if i1 > 0 else out[0]
        lost = 0.0
        for i in range(i1, len(out)):
            if kind == "jump":
                out[i] += float(value or 0.0)
                continue
            if i < i2:
                if kind == "slip":
                    lost = float(value or 0.0) * (out[i] - base)
                else:
                    # The held count itself: out[i] − (out[i] − base) differs from base by
                    # an ulp, which reads as counts from a dead encoder.
                    lost = out[i] - base
                    out[i] = base
                    continue
            out[i] -= lost
    return out


class FakeEncoder:
    """Follows ``distance_m`` (cumulative signed distance at the times ``t_s``, plain arrays).

    ``advance_to(t)`` drives every edge from the present count to the count of the last sample
    at or before ``t``: ``steps = direction × ⌊d / m_per_count⌋`` (the inverse of
    ``EncoderOdometer``'s mapping). ``running``: per-sample booleans for the running input on
    ``running_pin`` (driven to its active level; ``running_active_high`` as configured).
    ``faults``: ``(kind, start_s, end_s, value)`` applied to the series (``faulted_distance``).
    A dead encoder makes no more edges: its lines hold, which on A/B alone looks the same as a
    stuck one (quadrature lines carry no health signal), so the HAL cannot report it; the
    navigator's odometer test finds both.
    """

    def __init__(self, factory: Any, pin_a: int, pin_b: int, t_s: Sequence[float],
                 distance_m: Sequence[float], m_per_count: float, direction: int = 1,
                 running_pin: int | None = None, running: Sequence[bool] | None = None,
                 running_active_high: bool = True,
                 faults: Sequence[tuple[str, float, float | None, float | None]] = ()) -> None:
        self.t_s = [float(x) for x in t_s]
        self.distance_m = [float(x) for x in distance_m]
        if len(self.t_s) != len(self.distance_m) or not self.t_s:
            raise ValueError(f"fake encoder: {len(self.t_s)} times and "
                             f"{len(self.distance_m)} distances (need as many, ≥ 1)")
        if any(b < a for a, b in zip(self.t_s, self.t_s[1:])):
            raise ValueError("fake encoder: times must not decrease")
        if not (m_per_count > 0.0 and math.isfinite(m_per_count)):
            raise ValueError(f"fake encoder: m_per_count must be > 0, got {m_per_count!r}")
        if direction not in (1, -1):
            raise ValueError(f"fake encoder: direction must be 1 or -1, got {direction!r}")
        if (running is None) != (running_pin is None):
            raise ValueError("fake encoder: give running_pin and running together")
        if running is not None and len(running) != len(self.t_s):
            raise ValueError(f"fake encoder: {len(running)} running flags for "
                             f"{len(self.t_s)} times")
        if faults:
            self.distance_m = faulted_distance(self.t_s, self.distance_m, faults)
        self.m_per_count = float(m_per_count)
        self.direction = direction
        self.pins = QuadraturePins(factory, pin_a, pin_b)
        self._running = None if running is None else [bool(x) for x in running]
        self._run_pin = None if running_pin is None else factory.pin(running_pin)
        self._active_high = running_active_high
        self._steps = 0
        self.advance_to(self.t_s[0])

    def steps_at(self, i: int) -> int:
        """``RotaryEncoder`` steps for sample ``i`` (the small offset: a reading exactly on a
        count boundary must not flicker by rounding)."""
        return self.direction * math.floor(self.distance_m[i] / self.m_per_count + 1e-9)

    def advance_to(self, t_s: float) -> None:
        i = bisect.bisect_right(self.t_s, t_s) - 1
        if i < 0:
            return
        target = self.steps_at(i)
        if target != self._steps:
            self.pins.steps(target - self._steps)
            self._steps = target
        if self._run_pin is not None and self._running is not None:
            level = self._running[i] == self._active_high
            (self._run_pin.drive_high if level else self._run_pin.drive_low)()
