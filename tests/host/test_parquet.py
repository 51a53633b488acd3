"""Parquet parts read back with pyarrow and DuckDB give the CSV / JSONL parts' rows (skipped
without the parquet extra; CI installs it through the test extra)."""

from __future__ import annotations

import json
import math
import random
from datetime import datetime

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
ds = pytest.importorskip("pyarrow.dataset")
duckdb = pytest.importorskip("duckdb")

from host.clock import VirtualClock
from host.rotation import Schedule
from host.session import (
    POSE_COLUMNS,
    SessionWriter,
    WriterOptions,
    iter_csv_chunks,
    list_parts,
)
from protocol import Event, Pose, Raw, RawArray, Status, encode
from tests.host.logger_harness import jsonl

T0 = 1797552000.0  # 2026-12-18T00:00Z: a half-hour boundary in every zone in use


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """Three half-hour parts with every message type, NaN and infinities included."""
    out = tmp_path_factory.mktemp("pq") / "s"
    clock = VirtualClock(T0)
    rng = random.Random(2)
    w = SessionWriter(out, WriterOptions(schedule=Schedule.parse("30m"), parquet=True),
                      clock=clock)  # fmt: skip
    w.ingest(encode(Event(0, 0, "start", None, "shearer-ins, \"quoted\"\nline")), clock.time())
    w.host_event("link-lost", "gone", clock.time())
    for k in range(900):
        q = [rng.gauss(0, 1) for _ in range(4)]
        v = (rng.gauss(0, 1), math.nan if k == 7 else 0.1, math.inf if k == 8 else 0.0)
        frames = [encode(Pose(k, 100 * k, tuple(q), v, (rng.uniform(-9, 9), 0.1 * k, 0.0), 0x31))]
        if k % 10 == 0:
            frames.append(encode(Status(k // 10, 100 * k, 34.2 + 1e-9 * k, 117.1, -500.0,
                                        clock.time(), (0, 1, 2, 3), (1e-5, 0.0, -1e-5),
                                        (0.01, 0.0, 0.0), 10.0, 0.2,
                                        math.inf if k == 20 else 0.9, 1, 0)))  # fmt: skip
        if k % 30 == 0:
            frames.append(encode(Raw(k // 30, 100 * k, k % 4, (0.1, 0, 0), (0, 0, 9.8), 30.0)))
        if k % 20 == 0:  # three units, one of them missing now and then
            frames.append(encode(RawArray(k // 20, 100 * k, 0b111 if k % 60 else 0b101, -k,
                                          tuple(range(-9, 9)))))
        w.ingest(b"".join(frames), clock.time())
        w.tick()
        clock.advance(6.0)  # 900 frames over 90 min: three parts
    w.close()
    return out


def _csv_rows(path):
    chunks = list(iter_csv_chunks(path, tuple(path.read_text().split("\n", 1)[0].split(","))))
    return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}


def _same(parquet_values, csv_values, arrow_type):
    a = np.asarray(parquet_values, dtype=float)
    b = np.asarray(csv_values, dtype=float)
    if pa.types.is_float32(arrow_type):  # the CSV's 9 digits name the float32 sent: round them back
        b = b.astype(np.float32).astype(float)
    return np.array_equal(a, b, equal_nan=True)


def test_parts_have_parquet_with_units_and_schema_version(session):
    parts = list_parts(session)
    assert len(parts) == 3
    for p in parts:
        for name in ("pose", "status", "events", "raw", "raw_array"):
            assert (p.path / f"{name}.parquet").exists(), (p.name, name)
        schema = pq.read_schema(p.path / "pose.parquet")
        meta = {k.decode(): v.decode() for k, v in schema.metadata.items()}
        assert meta["shearer-ins.message"] == "pose" and meta["shearer-ins.schema_version"] == "2"
        assert meta["shearer-ins.layout_version"] == "2"
        units = json.loads(meta["shearer-ins.units"])
        assert units["v_e_mps"] == "m/s" and units["heading_deg"] == "deg"
        assert units["sd_h_m"] == units["sd_u_m"] == "m" and units["sd_heading_deg"] == "deg"
        assert schema.field("sd_heading_deg").metadata[b"unit"] == b"deg"
        assert schema.field("d_n_m").metadata[b"unit"] == b"m"
        assert schema.field("q0").type == pa.float32() and schema.field("t_s").type == pa.float64()


def test_pose_and_raw_parquet_equal_the_csv_rows_with_pyarrow(session):
    for p in list_parts(session):
        for name in ("pose", "raw", "raw_array"):
            csv = _csv_rows(p.path / f"{name}.csv")
            table = pq.read_table(p.path / f"{name}.parquet")
            assert table.column_names == list(csv)
            assert table.num_rows == len(csv["seq"]) > 0
            for f in table.schema:
                assert _same(table.column(f.name).to_numpy(), csv[f.name], f.type), f.name


def test_status_and_events_parquet_equal_the_jsonl_records(session):
    for p in list_parts(session):
        for name in ("status", "events"):
            recs = jsonl(p.path / f"{name}.jsonl")
            rows = pq.read_table(p.path / f"{name}.parquet").to_pylist()
            assert len(rows) == len(recs)
            for row, rec in zip(rows, recs, strict=True):
                for k, v in rec.items():
                    want = float(v) if v in ("inf", "-inf") else v
                    if isinstance(want, list):
                        assert np.allclose(row[k], want, rtol=1e-7), k
                    elif isinstance(want, float):
                        assert row[k] == pytest.approx(want, rel=1e-7), k
                    else:
                        assert row[k] == want, k


def test_duckdb_and_a_pyarrow_dataset_query_the_date_partitioned_parts(session):
    glob = str(session / "date=*" / "part=*" / "pose.parquet")
    con = duckdb.connect()
    n, parts, dates = con.execute(
        f"SELECT count(*), count(DISTINCT part), min(date) FROM read_parquet('{glob}', "
        "hive_partitioning = true)"
    ).fetchone()
    csv_n = sum(len(_csv_rows(p.path / "pose.csv")["seq"]) for p in list_parts(session))
    day = datetime.fromtimestamp(T0).date()  # the host's local date names the partition
    assert (n, parts, str(dates)) == (csv_n, 3, day.isoformat())
    # Row for row the same as the CSV (DuckDB reads the float32 columns as FLOAT).
    rows = con.execute(
        f"SELECT {', '.join(POSE_COLUMNS)} FROM read_parquet('{glob}', hive_partitioning = true)"
        " ORDER BY seq"
    ).fetchnumpy()
    csv = {k: np.concatenate([_csv_rows(p.path / "pose.csv")[k] for p in list_parts(session)])
           for k in POSE_COLUMNS}  # fmt: skip
    schema = pq.read_schema(list_parts(session)[0].path / "pose.parquet")
    for k in POSE_COLUMNS:
        assert _same(rows[k], csv[k], schema.field(k).type), k
    files = sorted(str(p.path / "pose.parquet") for p in list_parts(session))
    dataset = ds.dataset(files, format="parquet", partitioning="hive",
                         partition_base_dir=str(session))  # fmt: skip
    t = dataset.to_table(columns=["seq", "part"], filter=ds.field("part") == 2)
    assert t.num_rows == len(_csv_rows(list_parts(session)[1].path / "pose.csv")["seq"])
