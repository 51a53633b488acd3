"""Protocol and host timings: encode cost, decoder throughput, replay of a 1-hour capture.

    python3 benchmarks/bench_protocol.py [--frames 360000] [--repeat 5]

Prints medians of CPU time (process_time) and the machine; asserts nothing. The capture is generated in a temporary folder
and deleted afterwards.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from machine_info import describe

from host.session import load_pose, summarize
from host.telemetry_log import main as telemetry_log
from protocol import FILTER_EPOCH, Decoder, Pose, PoseV2, Status, encode, make_flags


def shearer_poses(n: int, seed: int = 1, version: int = 2) -> list[Pose]:
    """A plausible hour: 6 m/min along the face, slow heading and pitch changes, float noise."""
    rng = random.Random(seed)
    out = []
    for k in range(n):
        t = k / 100.0
        h = math.radians(30 + 2 * math.sin(t / 300))
        p = math.radians(3 * math.sin(t / 500))
        half = (h / 2, p / 2)
        q = (math.cos(half[0]) * math.cos(half[1]), math.cos(half[0]) * math.sin(half[1]),
             math.sin(half[0]) * math.sin(half[1]), math.sin(half[0]) * math.cos(half[1]))  # fmt: skip
        v = (0.1 * math.sin(h) + rng.gauss(0, 1e-3), 0.1 * math.cos(h), rng.gauss(0, 1e-3))
        d = (0.1 * t * math.sin(h), 0.1 * t * math.cos(h), 0.01 * math.sin(t / 100))
        flags = make_flags(aligned=k > 500, units_healthy=0xF)
        if version == 1:
            out.append(Pose(k, 10 * k, q, v, d, flags))
        else:  # a 2 Hz filter: NHC and odometer act every 50th cycle, the σ grows slowly
            epoch = FILTER_EPOCH | 0x0600 if k % 50 == 49 else 0
            out.append(PoseV2(k, 10 * k, q, v, d, flags | epoch, (0.05 + 1e-4 * t, 0.02, 0.1)))
    return out


def status(k: int, version: int = 2) -> Status:
    extra = {} if version == 1 else {
        "gyro_bias_rps": (1e-5, -2e-5, 3e-6), "accel_bias_mps2": (1e-3, 0.0, -2e-3),
        "odometer_scale": 0.004, "gated": (0, k, 1, 0)}  # fmt: skip
    return Status(k, 1000 * k, 34.2 + 1e-7 * k, 117.1, 30.0, 1.75e9 + k, (0, 0, 0, 0),
                  (1e-5, -2e-5, 3e-6), (1e-3, 2e-3, -1e-3), 10.0, 0.08, 0.6, 0, 0,
                  **extra)  # fmt: skip


def median_time(fn, repeat: int) -> float:
    """Median CPU time of this process per call: on a shared machine wall time mostly measures
    the neighbours (the wall-clock median is printed to stderr beside it)."""
    cpu, wall = [], []
    for _ in range(repeat):
        c, w = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
    print(f"    (wall {statistics.median(wall):.3f} s, cpu {statistics.median(cpu):.3f} s)",
          file=sys.stderr)  # fmt: skip
    return statistics.median(cpu)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=360_000, help="pose frames in the capture")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--pose-version", type=int, choices=(1, 2), default=2,
                    help="pose (and status) layout of the capture (default 2, the current)")
    args = ap.parse_args()
    print(f"machine: {describe()}")
    ver = args.pose_version

    poses = shearer_poses(args.frames, version=ver)
    sample = poses[:20000]
    t = median_time(lambda: [encode(p) for p in sample], args.repeat)
    print(f"encode(Pose v{ver}): {1e6 * t / len(sample):.2f} µs per frame (median of {args.repeat})")
    if ver == 2:
        sigma = [0.03, 0.04, 0.02] + [0.01] * 5 + [0.002] + [1e-5] * 10
        t = median_time(lambda: [encode(PoseV2.from_filter(p.seq, p.t_ms, p.q, p.v_enu, p.d_enu,
                                                           p.flags, sigma, 6, True))
                                 for p in sample], args.repeat)  # fmt: skip
        print(f"encode(PoseV2.from_filter(...)) (the loop's call, from the filter's σ): "
              f"{1e6 * t / len(sample):.2f} µs per frame")  # fmt: skip
    st = [status(k, ver) for k in range(2000)]
    t = median_time(lambda: [encode(s) for s in st], args.repeat)
    print(f"encode(Status): {1e6 * t / len(st):.2f} µs per frame")

    t0 = time.perf_counter()
    chunks = []
    for k, p in enumerate(poses):
        chunks.append(encode(p))
        if k % 100 == 99:
            chunks.append(encode(status(k // 100, ver)))
    capture = b"\0" + b"".join(chunks)
    n_frames = len(chunks)
    print(f"capture: {n_frames} frames ({args.frames} pose + {n_frames - args.frames} status), "
          f"{len(capture)} bytes, built in {time.perf_counter() - t0:.1f} s")  # fmt: skip

    def decode_all() -> None:
        d = Decoder()
        assert len(d.feed(capture)) == n_frames

    t = median_time(decode_all, args.repeat)
    print(f"Decoder.feed, whole capture at once: {n_frames / t:,.0f} frames/s "
          f"({len(capture) / t / 1e6:.1f} MB/s; all {n_frames} messages stay alive, so the "
          "garbage collector's passes are part of this figure)")  # fmt: skip

    def decode_chunked(size: int) -> None:
        d = Decoder()
        n = 0
        for i in range(0, len(capture), size):
            n += len(d.feed(capture[i : i + size]))
        assert n == n_frames

    for size in (64, 4096, 16384):
        t = median_time(lambda size=size: decode_chunked(size), args.repeat)
        print(f"Decoder.feed, {size}-byte reads: {n_frames / t:,.0f} frames/s")

    with tempfile.TemporaryDirectory() as tmp:
        cap = Path(tmp) / "capture.bin"
        cap.write_bytes(capture)
        times = []
        for r in range(min(args.repeat, 3)):
            out = Path(tmp) / f"replay{r}"
            t = time.process_time()
            with contextlib.redirect_stdout(io.StringIO()):
                rc = telemetry_log(["replay", str(cap), "--out", str(out)])
            times.append(time.process_time() - t)
            assert rc == 0
        t = statistics.median(times)
        hours = args.frames / 100 / 3600
        print(f"telemetry-log replay of {hours:.2f} h ({args.frames} pose frames): {t:.2f} s "
              f"median of {len(times)} (incl. summary), {n_frames / t:,.0f} frames/s")  # fmt: skip
        t = median_time(lambda: load_pose(Path(tmp) / "replay0"), 3)
        print(f"load_pose of that session: {t:.2f} s")
        t = median_time(lambda: summarize(Path(tmp) / "replay0"), 3)
        print(f"summarize of that session: {t:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
