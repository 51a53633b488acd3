"""Parquet copies of a closed part's files (the ``parquet`` extra: pyarrow).

``pose.parquet`` / ``raw.parquet`` / ``raw_array.parquet`` hold the CSV's columns (read with the session's chunked reader,
a killed logger's cut-off last row left out), float32 where the wire carries float32
(so a value is the exact bits sent; the binary16 sd columns as float32 of the binary16 sent),
``status.parquet`` / ``events.parquet`` the JSONL records
(vectors as list columns). Each file's schema metadata names the message, its schema version, the
logger's layout version and every column's unit (also on each field as ``unit``). Files are
streamed in and out in bounded memory and appear atomically (written aside, then renamed).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from host.columns import LAYOUT_VERSION, Column, csv_columns, json_columns, message_version
from protocol import TYPE_EVENT, TYPE_POSE, TYPE_RAW, TYPE_RAW_ARRAY, TYPE_STATUS

ROW_GROUP_ROWS = 65_536  # ~3 MB of pose columns: bounded memory, still large groups
_JSON_BATCH = 20_000
_NUMPY = {"float32": "float32", "float64": "float64", "int64": "int64", "float16": "float16"}
_TYPES = {"float16": pa.float32(), "float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(),
          "string": pa.string(), "uint8": pa.uint8()}  # fmt: skip


def _arrow_type(dtype: str) -> pa.DataType:
    if dtype.startswith("list<"):
        return pa.list_(_TYPES[dtype[5:-1]])
    return _TYPES[dtype]


def schema_for(mtype: int, cols: list[Column], name: str, part: str) -> pa.Schema:
    fields = [pa.field(c.name, _arrow_type(c.dtype), metadata={"unit": c.unit}) for c in cols]
    meta = {
        "shearer-ins.message": name,
        "shearer-ins.schema_version": str(message_version(mtype)),
        "shearer-ins.layout_version": str(LAYOUT_VERSION),
        "shearer-ins.units": json.dumps({c.name: c.unit for c in cols}),
        "shearer-ins.part": part,
    }
    return pa.schema(fields, metadata=meta)


def _write(path: Path, schema: pa.Schema, batches: Iterator[pa.RecordBatch]) -> None:
    """Row groups of ROW_GROUP_ROWS from ``batches``, written aside, fsynced, renamed."""
    tmp = path.with_name("." + path.name + ".tmp")
    pending: list[pa.RecordBatch] = []
    rows = 0
    with pq.ParquetWriter(tmp, schema, compression="zstd") as w:
        for b in batches:
            pending.append(b)
            rows += b.num_rows
            if rows >= ROW_GROUP_ROWS:
                w.write_table(pa.Table.from_batches(pending, schema))
                pending, rows = [], 0
        if pending or not rows:
            w.write_table(pa.Table.from_batches(pending, schema))
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _csv_batches(path: Path, cols: list[Column], schema: pa.Schema) -> Iterator[pa.RecordBatch]:
    # The session's own chunked reader (numpy), the same rows summary sees. A float32 column's
    # 9 digits parsed as float64 and rounded to float32 give back the bits sent.
    from host.session import iter_csv_chunks

    names = tuple(c.name for c in cols)
    for chunk in iter_csv_chunks(path, names):
        # binary16 values (the sd) are rounded back to binary16 and stored as float32: the bits sent.
        arrays = [pa.array(chunk[c.name].astype(_NUMPY[c.dtype], copy=False).astype(
            "float32" if c.dtype == "float16" else _NUMPY[c.dtype], copy=False)) for c in cols]
        yield pa.RecordBatch.from_arrays(arrays, schema=schema)


def _json_value(x: Any) -> Any:
    if x == "inf":
        return float("inf")
    if x == "-inf":
        return float("-inf")
    if isinstance(x, list):
        return [_json_value(e) for e in x]
    return x


def _jsonl_batches(path: Path, schema: pa.Schema) -> Iterator[pa.RecordBatch]:
    names = schema.names
    batch: list[dict[str, Any]] = []
    with open(path) as f:
        for line in f:
            if not line.endswith("\n") or not line.strip():
                continue  # a killed logger's cut-off last line
            rec = json.loads(line)
            batch.append({k: _json_value(rec.get(k)) for k in names})
            if len(batch) >= _JSON_BATCH:
                yield pa.RecordBatch.from_pylist(batch, schema=schema)
                batch = []
    if batch:
        yield pa.RecordBatch.from_pylist(batch, schema=schema)


def convert_part(part_dir: Path) -> list[Path]:
    """Write the Parquet files of one part folder from its CSV / JSONL files; returns them.
    ``pose.parquet`` is written last: its presence says the part's conversion is complete."""
    part_dir = Path(part_dir)
    part = f"{part_dir.parent.name}/{part_dir.name}"
    done = []
    for mtype, src in ((TYPE_STATUS, "status.jsonl"), (TYPE_EVENT, "events.jsonl"),
                       (TYPE_RAW, "raw.csv"), (TYPE_RAW_ARRAY, "raw_array.csv"),
                       (TYPE_POSE, "pose.csv")):  # fmt: skip
        path = part_dir / src
        if not path.exists():
            continue
        name = src.split(".")[0]
        dst = part_dir / f"{name}.parquet"
        if src.endswith(".csv"):
            cols = csv_columns(mtype)
            schema = schema_for(mtype, cols, name, part)
            _write(dst, schema, _csv_batches(path, cols, schema))
        else:
            # Host records in events carry no seq/t_ms/unit: null in those columns.
            schema = schema_for(mtype, json_columns(mtype), name, part)
            _write(dst, schema, _jsonl_batches(path, schema))
        done.append(dst)
    return done
