"""Instructions per 100 Hz cycle of the service's own work, counted by valgrind's callgrind:
the Pi budget (benchmarks/README.md), a figure that does not follow this shared machine's speed.

The service loop (``Service.run``: integrity monitor, fusion, strapdown, pose encoding,
status, bookkeeping; with ``--aiding`` the aided filter too) runs on *replayed* samples: the
bench's four ADIS16448 fakes are read once, through the real drivers, and their ``ImuSample``s
recorded (with ``--aiding`` also the emulated haulage encoder's odometer readings); the counted
run hands them back in order, so no chip emulation, bus traffic or simulator is in the count.
The writer discards frames (no UART thread). The counted run is a fresh process under
callgrind: ``--skip`` loop cycles after the alignment, then ``--cycles`` counted ones, each
cycle's read calling ``os.getppid()``, before which callgrind dumps its count
(``--dump-before=getppid``): one count per cycle, so the mean and the largest cycle (a filter
interval end) come from the same run, and start-up, imports, alignment and the monitor's
learning are outside them. String hashing is seeded (``PYTHONHASHSEED=0``). A plain run of the
same replay reports the process's peak resident set. benchmarks/README.md has the current
figures and how they map to the Pi 3B.

``--against DIR`` counts another checkout on the same recording (the recording is made with
this tree; ``ImuSample`` is the same class in both).

Usage: python3 benchmarks/bench_instructions.py [--aiding LIST] [--against DIR] [--skip N]
       [--cycles N] [--record FILE] [--replay FILE]
"""

from __future__ import annotations

import argparse
import os
import pickle
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from machine_info import checkout, describe

ROOT = Path(__file__).resolve().parents[1]
NAME = "bench_instructions"
ALIGN_S = 2.0
SCENARIO = ("undulation", "paper", 0)  # the default bench: integrity monitor on
# With --aiding: the aided bench (the filter needs the odometer and the face ends).
AIDED_SCENARIO = ("longwall-pass", "adis16448", 0)
# The aided default window: the end of the 60 s start stand (ZUPTs) and the first 6 s of the
# cut (NHC and odometer); the face-end fix comes early in the stand, before it.
AIDED_SKIP, AIDED_CYCLES = 5700, 900
# The Pi 3B core the count maps to: 1.2 GHz at an assumed IPC of 0.5 (benchmarks/README.md).
PI_INSTR_PER_S = 0.6e9


class NullWriter:
    """Frames out to nowhere (the service's Writer protocol)."""

    frames_dropped = 0

    def send(self, frame: bytes) -> bool:
        return True

    def flush(self, timeout_s: float | None = None) -> bool:
        return True

    def close(self, timeout_s: float = 2.0) -> None:
        pass


class ReplayOdometer:
    """The odometer's surface the service uses, handing back recorded readings in order."""

    def __init__(self, readings: list[Any]) -> None:
        self._readings = readings
        self._i = 0

    def read(self) -> Any:
        if self._i >= len(self._readings):
            raise SystemExit(f"{NAME}: the recording has only {len(self._readings)} "
                             "odometer readings")
        r = self._readings[self._i]
        self._i += 1
        return r

    def close(self) -> None:
        pass


class ReplayArray:
    """The unit array's surface the service uses, handing back recorded samples in order."""

    def __init__(self, specs: Any, samples: list[list[Any]]) -> None:
        from hal.array import Health, UnitStart

        self._specs = list(specs)
        self._samples = samples
        self._i = 0
        self.rotations = [s.rotation for s in self._specs]
        self.lever_arms_m = [s.lever_arm_m for s in self._specs]
        self.health = [Health.OK] * len(self._specs)
        self._starts = [UnitStart(s, True) for s in self._specs]
        self.mark_from: int | None = None  # reads after this index mark a cycle's start

    def start(self) -> list[Any]:
        return self._starts

    def read(self) -> list[Any]:
        if self._i >= len(self._samples):
            raise SystemExit(f"{NAME}: the recording has only {len(self._samples)} cycles")
        s = self._samples[self._i]
        self._i += 1
        if self.mark_from is not None and self._i > self.mark_from:
            os.getppid()  # the cycle marker: callgrind dumps its count here (--dump-before)
        return s


def record(path: Path, cycles: int, aiding: tuple[str, ...] = ()) -> None:
    """Run the bench's configuration on the fakes for ``cycles`` loop cycles (after the
    alignment), recording every ``ImuArray.read()``; with ``aiding`` the aided bench
    (``AIDED_SCENARIO``, the haulage encoder emulated as ``shearer-ins bench --aiding`` does),
    recording every odometer reading too."""
    from firmware_py.bench import ENCODER_PINS, config_text, make_inputs
    from firmware_py.service.app import Service
    from firmware_py.service.config import load_config_text
    from firmware_py.sim.source import unit_source
    from hal.array import ImuArray
    from hal.clock import VirtualClock
    from hal.fakes import fakes_for

    scenario, errors, seed = AIDED_SCENARIO if aiding else SCENARIO
    inputs = make_inputs(scenario, errors, seed, align_s=ALIGN_S)
    kw: dict[str, Any] = {"aiding": aiding, "errors": errors} if aiding else {}
    text = config_text(inputs, "adis16448", align_s=ALIGN_S, port="/dev/null", realtime=False,
                       baud=115200, **kw)
    config = load_config_text(text, "replay.toml")
    clock = VirtualClock()
    t0_ns = clock.monotonic_ns()
    sources = {u.name: unit_source(d[:, :3], d[:, 3:], 100.0, t0_ns)
               for u, d in zip(config.units, inputs.unit_data, strict=True)}
    factory, _ = fakes_for(config.unit_specs(), lambda spec: sources[spec.name], clock)
    samples: list[list[Any]] = []
    readings: list[Any] = []

    class Recording(ImuArray):
        def read(self) -> list[Any]:
            out = super().read()
            samples.append(out)
            return out

    def build(specs: Any, fac: Any, clk: Any, **kw: Any) -> ImuArray:
        # The unchanged tree passed output_rate_hz, the older name of read_rate_hz.
        kw = {("read_rate_hz" if k == "output_rate_hz" else k): v for k, v in kw.items()}
        return Recording(specs, fac, clk, **kw)

    odometer = encoder = pins = None
    if aiding:
        from gpiozero.pins.mock import MockFactory

        from firmware_py.sim import odometer as sim_odometer
        from hal.fakes.encoder import FakeEncoder

        model = sim_odometer.get("default")
        reads = sim_odometer.measure(inputs.truth, model, np.random.default_rng(seed + 1))
        pins = MockFactory()
        inner = config.open_odometer(pin_factory=pins, clock=clock)
        encoder = FakeEncoder(pins, *ENCODER_PINS, inputs.truth.t_s, reads, model.m_per_count)

        class RecordingOdometer:
            def read(self) -> Any:
                out = inner.read()
                readings.append(out)
                return out

            def close(self) -> None:
                inner.close()

        odometer = RecordingOdometer()

    def stop() -> bool:
        if encoder is not None:  # the drive moves the encoder between the loop's reads
            encoder.advance_to((clock.monotonic_ns() - t0_ns) / 1e9)
        return False

    svc = Service(config, factory=factory, clock=clock, writer=NullWriter(), build_array=build,
                  **({"odometer": odometer} if aiding else {}))
    svc.start(stop)
    svc.run(stop, max_cycles=cycles)
    if odometer is not None:
        odometer.close()
        pins.close()
    if any(s is None for cycle in samples for s in cycle):
        raise SystemExit(f"{NAME}: a unit gave no sample while recording")
    with path.open("wb") as f:
        pickle.dump({"config": text, "samples": samples, "odometer": readings}, f)


def replay(path: Path, cycles: int, marks_from: int | None = None) -> None:
    """The counted process: alignment and ``cycles`` loop cycles on the recording. From loop
    cycle ``marks_from`` on, each cycle's read marks its start for callgrind. Prints the loop
    cycles and, with the filter on, the loop cycles that end a filter interval."""
    from firmware_py.service.app import Service
    from firmware_py.service.config import load_config_text
    from hal.clock import VirtualClock

    rss0 = _status_kb("VmRSS")
    with path.open("rb") as f:
        rec = pickle.load(f)
    rss_rec = _status_kb("VmRSS") - rss0
    config = load_config_text(rec["config"], "replay.toml")
    array = ReplayArray(config.unit_specs(), rec["samples"])
    kw = {"odometer": ReplayOdometer(rec["odometer"])} if rec.get("odometer") else {}
    svc = Service(config, factory=None, clock=VirtualClock(), writer=NullWriter(),
                  build_array=lambda *a, **k: array, **kw)
    svc.start()
    if marks_from is not None:
        array.mark_from = array._i + marks_from
    nav = getattr(svc, "navigator", None)
    runner = getattr(svc, "_runner", None)  # an older tree kept the buffer's fill itself
    phase = runner.n if runner is not None else getattr(svc, "_buf_n", 0)
    svc.run(max_cycles=cycles)
    print(f"cycles {svc.cycles}")
    print(f"aiding {','.join(sorted(config.aiding.kinds)) or 'none'}")
    print(f"memory_kb {_status_kb('VmHWM')} {rss_rec}")
    if nav is not None:
        c = nav.samples_per_epoch
        print("interval_ends " + " ".join(
            str(k) for k in range(svc.cycles) if (phase + k + 1) % c == 0))


def _status_kb(key: str) -> int:
    """A ``/proc/self/status`` figure (kB): VmRSS now, VmHWM the peak resident set."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    return 0


def memory(tree: Path, rec: Path, cycles: int) -> tuple[int, int]:
    """(peak resident kB of a replay process of ``tree``, kB of it that is the recording)."""
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--child", str(rec), str(cycles)],
        cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)},
        capture_output=True, text=True, check=False)
    m = re.search(r"memory_kb (\d+) (-?\d+)", proc.stdout)
    if proc.returncode != 0 or m is None:
        raise SystemExit(f"{NAME}: the replay failed in {tree}: {proc.stderr.strip()[-300:]}")
    return int(m.group(1)), int(m.group(2))


def counted(tree: Path, rec: Path, skip: int, cycles: int, out_dir: Path
            ) -> tuple[dict[int, int], set[int], str]:
    """Loop cycle → its instructions for the ``cycles`` loop cycles after the first ``skip``,
    from one replay process of ``tree`` under callgrind (it dumps its count at each cycle's
    marker, the cycle's read), the loop cycles that end a filter interval and the aiding."""
    out = out_dir / "cg.out"
    for f in out_dir.glob("cg.out*"):
        f.unlink()
    # One cycle more than counted: the last part also holds the interpreter's exit.
    proc = subprocess.run(
        ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
         "--dump-before=getppid", "--dump-line=no", sys.executable,
         str(Path(__file__).resolve()), "--child", str(rec), str(skip + cycles + 1), str(skip)],
        cwd=tree, env={**os.environ, "PYTHONPATH": str(tree), "PYTHONHASHSEED": "0"},
        capture_output=True, text=True, check=False)
    c = re.search(r"cycles (\d+)", proc.stdout)
    if proc.returncode != 0 or c is None:
        own = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith("==")]
        raise SystemExit(f"{NAME}: the replay failed in {tree}: {own[-1] if own else '?'}")
    ends = re.search(r"interval_ends ([\d ]*)", proc.stdout)
    kinds = re.search(r"aiding (\S+)", proc.stdout)
    per: dict[int, int] = {}
    # cg.out.1 is all before the first marker; cg.out.(j + 1) the j-th marked cycle.
    for f in out_dir.glob("cg.out.*"):
        j = int(f.suffix[1:]) - 1
        t = re.search(r"^totals:\s+(\d+)", f.read_text(), re.MULTILINE)
        if 1 <= j <= cycles and t:
            per[skip + j - 1] = int(t.group(1))
    if len(per) != cycles:
        raise SystemExit(f"{NAME}: callgrind gave {len(per)} of {cycles} cycle counts")
    return (per, {int(x) for x in ends.group(1).split()} if ends else set(),
            kinds.group(1) if kinds else "none")


def report(name: str, per: dict[int, int], ends: set[int], what: str) -> None:
    """The mean, and the median and largest cycle, ordinary and interval-end cycles apart."""
    def line(label: str, vals: list[int]) -> str:
        return (f"  {label}: median {np.median(vals) / 1e3:.0f} k, largest {max(vals) / 1e3:.0f} k"
                f" ({len(vals)} cycles)")

    mean = sum(per.values()) / len(per)
    print(f"{name}: {mean / 1e3:.1f} k instructions per cycle, mean of loop cycles "
          f"{min(per)}–{max(per)} ({what}; integrity monitor on)")
    worst = max(per, key=per.__getitem__)
    print(f"{name}: the largest "
          f"{per[worst] / 1e3:.0f} k instructions (loop cycle {worst}"
          f"{', a filter interval end' if worst in ends else ''}), "
          f"≈ {per[worst] / PI_INSTR_PER_S * 1e3:.1f} ms on a Pi 3B core")
    plain = [v for k, v in per.items() if k not in ends]
    print(line("cycles within a filter interval" if ends else "every cycle", plain))
    if ends:
        print(line("filter interval ends", [v for k, v in per.items() if k in ends]))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        replay(Path(argv[1]), int(argv[2]), int(argv[3]) if len(argv) > 3 else None)
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--against", type=Path, metavar="DIR", help="another checkout to count too")
    p.add_argument("--aiding", default="none", metavar="LIST",
                   help="the aided filter's kinds, e.g. zupt,nhc,odometer,fixes: records "
                        f"{AIDED_SCENARIO[0]} with the {AIDED_SCENARIO[1]} preset and the "
                        "emulated encoder (default none: the default bench)")
    p.add_argument("--skip", type=int, metavar="N",
                   help=f"loop cycles before the counted ones (default 300; {AIDED_SKIP} with "
                        "--aiding)")
    p.add_argument("--cycles", type=int, metavar="N",
                   help=f"loop cycles counted (default 900; {AIDED_CYCLES} with --aiding)")
    p.add_argument("--record", type=Path, metavar="FILE", help="keep the recording here")
    p.add_argument("--replay", type=Path, metavar="FILE", help="use this recording")
    a = p.parse_args(argv)
    from firmware_py.nav.aided import parse_kinds
    from firmware_py.nav.errors import NavInputError

    try:
        aiding = tuple(sorted(parse_kinds(a.aiding)))
    except NavInputError as exc:
        print(f"{NAME}: --aiding: {exc}", file=sys.stderr)
        return 2
    skip = a.skip if a.skip is not None else (AIDED_SKIP if aiding else 300)
    cycles = a.cycles if a.cycles is not None else (AIDED_CYCLES if aiding else 900)
    if shutil.which("valgrind") is None:
        print(f"{NAME}: valgrind not found (Debian: apt install valgrind)", file=sys.stderr)
        return 2
    if skip < 0 or cycles < 1:
        print(f"{NAME}: need --skip ≥ 0 and --cycles ≥ 1", file=sys.stderr)
        return 2
    trees = {"this": ROOT}
    if a.against:
        trees["against"] = checkout(a.against, NAME)
    print(f"machine: {describe()}")
    with tempfile.TemporaryDirectory() as tmp:
        rec = a.replay
        if rec is None:
            rec = a.record or Path(tmp) / "replay.pickle"
            record(rec, skip + cycles + 1, aiding)
        for name, tree in trees.items():
            per, ends, kinds = counted(tree, rec, skip, cycles, Path(tmp))
            report(name, per, ends, f"aiding {kinds}")
            hwm, rec_kb = memory(tree, rec, skip + cycles)
            print(f"{name}: peak resident set (VmHWM) of the replay process {hwm / 1024:.0f} MB, "
                  f"of which the recording {rec_kb / 1024:.0f} MB: the service "
                  f"≈ {(hwm - rec_kb) / 1024:.0f} MB (interpreter, numpy, the loop)", flush=True)
    return 0


if __name__ == "__main__":
    sys.path.append(str(ROOT))  # the recording's tree: PYTHONPATH's if set, else this one
    raise SystemExit(main())
