"""Sharded tables: atomic shards, size rollover, streaming reads, schema mismatch errors, codecs."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from curator.store import codecs
from curator.store.schemas import TableSchema
from curator.store.tables import SchemaMismatchError, SchemaVersionError, ShardWriter, TableReader
from support.example_stages import ROWS


def _rows(n, start=0):
    return [{"index": i, "value": float(i) / 2, "text": "x" * 100} for i in range(start, start + n)]


def test_rollover_by_size_and_streaming(tmp_path):
    w = ShardWriter(tmp_path, ROWS, unit_pos=0, max_bytes=4000)
    for k in range(10):
        w.write(_rows(20, 20 * k))
    w.flush()
    assert len(w.shards) > 1
    assert sum(s.rows for s in w.shards) == 200
    assert not list(tmp_path.rglob(".tmp-*"))
    r = TableReader(tmp_path, ROWS, [s.file for s in w.shards])
    batches = list(r.iter_batches(batch_size=16))
    assert max(b.num_rows for b in batches) <= 16
    assert r.read().column("index").to_pylist() == list(range(200))
    assert r.num_rows == 200


def test_rows_that_do_not_fit_are_rejected(tmp_path):
    w = ShardWriter(tmp_path, ROWS, unit_pos=0)
    with pytest.raises(SchemaMismatchError, match="rows"):
        w.write([{"index": "a", "value": 1.0, "text": "t"}])


def test_reader_names_table_shard_and_column(tmp_path):
    (tmp_path / "rows").mkdir()
    bad = pa.table({"index": pa.array([1], pa.int64()), "value": pa.array(["oops"]), "text": pa.array(["t"])})
    pq.write_table(bad, tmp_path / "rows" / "part-00000-000.parquet")
    with pytest.raises(SchemaMismatchError) as e:
        TableReader(tmp_path, ROWS).read()
    msg = str(e.value)
    assert "'rows'" in msg and "part-00000-000.parquet" in msg and "'value'" in msg and "double" in msg
    missing = pa.table({"index": pa.array([1], pa.int64()), "text": pa.array(["t"])})
    pq.write_table(missing, tmp_path / "rows" / "part-00000-000.parquet")
    with pytest.raises(SchemaMismatchError, match="missing column 'value'"):
        list(TableReader(tmp_path, ROWS).iter_batches())


def test_reader_rejects_other_schema_version(tmp_path):
    v2 = TableSchema("rows", 2, ROWS.schema.with_metadata({"curator.table": "rows", "curator.version": "2"}), "")
    w = ShardWriter(tmp_path, v2, unit_pos=0)
    w.write(_rows(3))
    w.flush()
    with pytest.raises(SchemaVersionError, match="version 2.*--force"):
        TableReader(tmp_path, ROWS).read()


def test_codecs_roundtrip():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)
    assert np.array_equal(codecs.decode_rgb(codecs.encode_rgb(rgb, "png")), rgb)
    gx, gy = np.meshgrid(np.arange(16) * 15, np.arange(12) * 20)
    smooth = np.dstack([gx, gy, np.full((12, 16), 90)]).astype(np.uint8)
    assert np.abs(codecs.decode_rgb(codecs.encode_rgb(smooth, "jpeg")).astype(int) - smooth).mean() < 8
    depth = rng.uniform(0.5, 5.0, (12, 16)).astype(np.float32)
    depth[0, 0] = np.nan
    depth[0, 1] = 0
    back = codecs.decode_depth(codecs.encode_depth(depth))
    assert back[0, 0] == 0 and back[0, 1] == 0
    assert np.abs(back[1:] - depth[1:]).max() <= 0.0005 + 1e-6
    ids = rng.integers(0, 60000, (12, 16))
    assert np.array_equal(codecs.decode_ids(codecs.encode_ids(ids)), ids)
    with pytest.raises(codecs.CodecError):
        codecs.decode_rgb(b"not an image")


def test_atomic_path_keeps_the_old_file_when_the_writer_fails(tmp_path):
    from curator.store.tables import atomic_path

    target = tmp_path / "model.bin"
    target.write_bytes(b"old")
    with pytest.raises(OSError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise OSError("disk full")
    assert target.read_bytes() == b"old" and not list(tmp_path.glob(".tmp-*"))
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new" and not list(tmp_path.glob(".tmp-*"))
