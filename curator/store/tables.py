"""Sharded Parquet tables with declared Arrow schemas.

Layout of one table inside a stage folder::

    <stage>/<table>/part-00000-000.parquet   # unit 0, first shard
    <stage>/<table>/part-00000-001.parquet   # unit 0, rolled over by size
    <stage>/<table>/part-00001-000.parquet   # unit 1 ...

Shards are written to a temporary name, fsynced, then renamed, so a reader never sees a
half-written file. Readers validate each shard's columns against the declared schema and stream
shard by shard, so memory stays flat however large the table.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from curator.store.schemas import TableSchema

DEFAULT_SHARD_BYTES = 128 * 1024 * 1024
TMP_PREFIX = ".tmp-"


class SchemaMismatchError(ValueError):
    """A shard whose columns do not match the table's declared schema."""


class SchemaVersionError(SchemaMismatchError):
    """A shard written with another version of the table schema."""


@dataclass(frozen=True)
class ShardInfo:
    file: str  # path relative to the stage folder
    rows: int
    bytes: int


def fsync_dir(path: Path) -> None:
    """Make a rename inside ``path`` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that wants a file name (torch.save,
    safetensors, savefig); on success it is fsynced and renamed onto ``path``, so the previous file
    stays whole until the new one is; on an error it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(TMP_PREFIX + path.name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file, fsync and rename."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def to_table(rows: pa.Table | pa.RecordBatch | Sequence[dict[str, Any]], table: TableSchema) -> pa.Table:
    """Rows in any accepted form -> a pa.Table with exactly the declared schema."""
    schema = table.schema
    if isinstance(rows, pa.RecordBatch):
        rows = pa.Table.from_batches([rows])
    if isinstance(rows, pa.Table):
        missing = [n for n in schema.names if n not in rows.column_names]
        if missing:
            raise SchemaMismatchError(f"table {table.name!r}: rows lack column(s) {missing}")
        try:
            return rows.select(schema.names).cast(schema)
        except (pa.ArrowInvalid, pa.ArrowTypeError, ValueError) as e:
            raise SchemaMismatchError(f"table {table.name!r}: rows do not fit the schema: {e}") from e
    try:
        return pa.Table.from_pylist(list(rows), schema=schema)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, KeyError) as e:
        raise SchemaMismatchError(f"table {table.name!r}: rows do not fit the schema: {e}") from e


class ShardWriter:
    """Writes one unit's rows of one table as size-capped shards, each committed atomically."""

    def __init__(self, stage_dir: Path, table: TableSchema, unit_pos: int, max_bytes: int = DEFAULT_SHARD_BYTES):
        self.stage_dir = stage_dir
        self.table = table
        self.unit_pos = unit_pos
        self.max_bytes = max_bytes
        self._pending: list[pa.Table] = []
        self._pending_bytes = 0
        self.shards: list[ShardInfo] = []

    def write(self, rows: pa.Table | pa.RecordBatch | Sequence[dict[str, Any]]) -> None:
        t = to_table(rows, self.table)
        if t.num_rows == 0:
            return
        self._pending.append(t)
        self._pending_bytes += t.nbytes
        if self._pending_bytes >= self.max_bytes:
            self.flush()

    def flush(self) -> None:
        """Write buffered rows as one shard (tmp -> fsync -> rename)."""
        if not self._pending:
            return
        data = pa.concat_tables(self._pending)
        self._pending, self._pending_bytes = [], 0
        rel = f"{self.table.name}/part-{self.unit_pos:05d}-{len(self.shards):03d}.parquet"
        path = self.stage_dir / rel
        # Dictionary-encode only strings: image bytes never repeat in real data.
        strings = [fl.name for fl in data.schema if pa.types.is_string(fl.type)]
        with atomic_path(path) as tmp:
            pq.write_table(data, tmp, compression="zstd", use_dictionary=strings)
        self.shards.append(ShardInfo(file=rel, rows=data.num_rows, bytes=path.stat().st_size))


def validate_shard_schema(found: pa.Schema, table: TableSchema, shard: str) -> None:
    """Raise a SchemaMismatchError naming table, shard and column if ``found`` differs."""
    meta = found.metadata or {}
    version = meta.get(b"curator.version")
    if version is not None and int(version) != table.version:
        raise SchemaVersionError(
            f"table {table.name!r}, shard {shard}: written with schema version {int(version)}, "
            f"this curator reads version {table.version}; rerun the stage that wrote it "
            f"(curator run ... --force STAGE) to rewrite it in the current format"
        )
    for field in table.schema:
        idx = found.get_field_index(field.name)
        if idx < 0:
            raise SchemaMismatchError(f"table {table.name!r}, shard {shard}: missing column {field.name!r}")
        got = found.field(idx).type
        if not got.equals(field.type):
            raise SchemaMismatchError(
                f"table {table.name!r}, shard {shard}: column {field.name!r} has type {got}, expected {field.type}"
            )


class TableReader:
    """Reads a sharded table, validating each shard and streaming batch by batch."""

    def __init__(self, stage_dir: Path, table: TableSchema, shard_files: Sequence[str] | None = None):
        self.stage_dir = Path(stage_dir)
        self.table = table
        if shard_files is None:
            shard_files = sorted(
                str(p.relative_to(self.stage_dir)) for p in (self.stage_dir / table.name).glob("part-*.parquet")
            )
        self.shard_files = list(shard_files)

    def _open(self, rel: str) -> pq.ParquetFile:
        path = self.stage_dir / rel
        try:
            pf = pq.ParquetFile(path)
        except (OSError, pa.ArrowInvalid) as e:
            raise SchemaMismatchError(f"table {self.table.name!r}, shard {path}: unreadable Parquet file: {e}") from e
        validate_shard_schema(pf.schema_arrow, self.table, str(path))
        return pf

    @property
    def num_rows(self) -> int:
        return sum(pq.ParquetFile(self.stage_dir / rel).metadata.num_rows for rel in self.shard_files)

    def iter_batches(self, columns: Sequence[str] | None = None, batch_size: int = 1024) -> Iterator[pa.RecordBatch]:
        """Stream record batches shard by shard (memory stays flat)."""
        cols = list(columns) if columns is not None else self.table.schema.names
        for rel in self.shard_files:
            pf = self._open(rel)
            yield from pf.iter_batches(batch_size=batch_size, columns=cols)

    def read(self, columns: Sequence[str] | None = None, filter_expr: Any = None) -> pa.Table:
        """The whole table (or some columns) in memory, in shard order."""
        cols = list(columns) if columns is not None else self.table.schema.names
        schema = pa.schema([self.table.schema.field(c) for c in cols])
        parts = [self._open(rel).read(columns=cols) for rel in self.shard_files]
        if not parts:
            return schema.empty_table()
        t = pa.concat_tables(parts)
        return t.filter(filter_expr) if filter_expr is not None else t

    def to_pandas(self, columns: Sequence[str] | None = None):
        return self.read(columns).to_pandas()


    def slices_by(self, columns: Sequence[str]) -> dict[tuple, RowSlice]:
        """One :class:`RowSlice` per distinct value of ``columns`` (e.g. scene_id, episode_index),
        in order of first appearance; reads only those columns, shard by shard."""
        files: dict[tuple, list[str]] = {}
        for rel in self.shard_files:
            data = self._open(rel).read(columns=list(columns)).to_pydict()
            for key in dict.fromkeys(zip(*(data[c] for c in columns))):
                files.setdefault(key, []).append(rel)
        return {key: RowSlice(TableReader(self.stage_dir, self.table, fs), tuple(columns), key) for key, fs in files.items()}


@dataclass(frozen=True)
class RowSlice:
    """The rows of a table whose ``columns`` equal ``values``, and the only shards holding any:
    what one unit of work (an episode) reads, small enough to send to another process."""

    reader: TableReader
    columns: tuple[str, ...]
    values: tuple

    def read(self, columns: Sequence[str] | None = None) -> pa.Table:
        """The slice's rows (in shard order), with ``columns`` or all."""
        import pyarrow.compute as pc

        cols = list(columns) if columns is not None else self.reader.table.schema.names
        extra = [c for c in self.columns if c not in cols]
        t = self.reader.read(cols + extra)
        mask = None
        for c, v in zip(self.columns, self.values):
            m = pc.equal(t[c], v)
            mask = m if mask is None else pc.and_(mask, m)
        return t.filter(mask).select(cols)
