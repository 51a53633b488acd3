"""What the benchmarks share: the one-line description of the measuring machine every benchmark
prints with its figures, the machine's speed right now, and running another checkout's bench."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any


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


def run_bench(tree: Path, duration_s: float, script: str, *, wrapper: Sequence[str] = (),
              env: dict[str, str] | None = None) -> tuple[dict[str, Any], str]:
    """``shearer-ins bench --quiet --json --duration S`` of the checkout ``tree``, under
    ``wrapper`` (e.g. valgrind) if given: (its JSON, its stderr). A run that fails, or prints
    no JSON, ends the script with the bench's own last line (not a wrapper's ``==`` lines)."""
    proc = subprocess.run(
        [*wrapper, sys.executable, "-m", "firmware_py.cli", "bench", "--quiet", "--json",
         "--duration", str(duration_s)],
        cwd=tree, env={**os.environ, "PYTHONPATH": str(tree), **(env or {})},
        capture_output=True, text=True, check=False)
    own = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith("==")]
    if proc.returncode != 0:
        raise SystemExit(f"{script}: the bench failed in {tree}: "
                         f"{own[-1] if own else f'exit {proc.returncode}'}")
    try:
        result = json.loads(proc.stdout)
    except ValueError:
        raise SystemExit(f"{script}: the bench in {tree} printed no JSON") from None
    return result, proc.stderr
