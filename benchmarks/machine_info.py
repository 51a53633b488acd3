"""The one-line description of the measuring machine every benchmark prints with its figures."""

from __future__ import annotations

import contextlib
import os
import platform
import statistics
import sys
import time
from pathlib import Path


def describe() -> str:
    """Architecture, cores, CPU model, Python, numpy and the load average right now."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    try:
        import numpy

        np_version = numpy.__version__
    except ImportError:
        np_version = "absent"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores, {cpu}; "
            f"Python {platform.python_version()}, numpy {np_version}; load average {load:.2f}")


def _reference_work(n: int) -> float:
    x, y, z = 0.1, 0.2, 0.3
    for _ in range(n):
        x, y, z = 0.5 * (y * z - x) + 0.1, 0.5 * (z * x - y) + 0.2, 0.5 * (x * y - z) + 0.3
    return x + y + z


def reference_ms(repeats: int = 7) -> float:
    """Median ms of a fixed pure-Python float loop (20 000 iterations of 15 float operations):
    this machine's speed right now. Its speed drifts by up to 2x over minutes, so a figure is
    only comparable with others measured at a similar reference time."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _reference_work(20_000)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def checkout(path: Path, script: str) -> Path:
    """``path`` resolved, if it holds a shearer-ins checkout; else a one-line error, exit 2.
    (Without one there, ``-m firmware_py.cli`` would silently run an installed copy.)"""
    tree = path.resolve()
    if not (tree / "firmware_py" / "cli.py").is_file():
        print(f"{script}: {path} is not a shearer-ins checkout (no firmware_py/cli.py)",
              file=sys.stderr)
        raise SystemExit(2)
    return tree
