"""The recording format's files (docs/SIMULATION.md §5), written on both sides of the link: by
the service's recorder and ``simulate --export`` (``firmware_py.recording``, which also reads
them for ``navigate``) and by ``telemetry-log export`` (``host.export``). One writer, so the
two cannot drift apart."""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "shearer-ins recording 1"
UNIT_COLUMNS = ("t_s", "gx", "gy", "gz", "ax", "ay", "az")
ODOMETER_COLUMNS = ("t_s", "distance_m")
EXCLUSION_COLUMNS = ("t_s", "unit", "event")
EXCLUSION_EVENTS = ("excluded", "readmitted", "rejected")
_BLOCK = 100_000


def write_csv(path: Path, header: tuple[str, ...], data: np.ndarray,
              present: np.ndarray | None = None) -> None:
    """``%.17g`` round-trips every double exactly; one formatting call per block of rows.
    ``present`` (rows,) bool: a row not present is its time and empty fields (a missing
    sample)."""
    data = np.asarray(data, dtype=float)
    n, k = data.shape
    row = ",".join(["%.17g"] * k) + "\n"
    empty = "," * (k - 1) + "\n"
    with path.open("w", newline="") as fh:
        fh.write(",".join(header) + "\n")
        for i in range(0, n, _BLOCK):
            block = data[i : i + _BLOCK]
            if present is None or present[i : i + _BLOCK].all():
                fh.write((row * len(block)) % tuple(block.ravel().tolist()))
                continue
            for r, ok in zip(block.tolist(), present[i : i + _BLOCK].tolist(), strict=True):
                fh.write(row % tuple(r) if ok else f"{r[0]:.17g}{empty}")


def write_exclusions(path: Path, rows: Iterable[tuple[float, int, str]]) -> None:
    """``exclusions.csv``: (time s, unit 0-based, one of ``EXCLUSION_EVENTS``) per row."""
    with path.open("w", newline="") as fh:
        fh.write(",".join(EXCLUSION_COLUMNS) + "\n")
        for t_s, unit, event in rows:
            fh.write(f"{float(t_s)!r},{unit + 1},{event}\n")


# A list json.dumps spread over lines (never inside a string: those hold no raw newline).
_NUMBERS = re.compile(r"\[\n\s+([-+0-9.eE,\s]+?)\n\s*\]")


def dumps_meta(meta: dict[str, Any]) -> str:
    """``meta.json``'s text: indented JSON with each list of plain numbers on one line (a
    rotation is three rows)."""
    text = json.dumps(meta, indent=2)
    return _NUMBERS.sub(
        lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text
    ) + "\n"
