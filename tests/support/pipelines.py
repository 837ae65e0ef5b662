"""Helpers for tests: run a pipeline given as a dict in a temporary folder, read its tables."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow as pa
import yaml

from curator.pipeline.config import Pipeline, load_pipeline
from curator.pipeline.manifest import Manifest, read_manifest, write_manifest
from curator.pipeline.runner import StageResult, plan, run_pipeline as _run
from curator.store.schemas import TableSchema
from curator.store.tables import ShardWriter, TableReader


def write_pipeline(spec: dict[str, Any], path: Path) -> Path:
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def load_dict(spec: dict[str, Any], tmp_path: Path, overrides: list[str] | None = None, to: str | None = None) -> Pipeline:
    """Write and load ``spec``; with ``to``, outside files are checked only for the stages it needs (as `--to`)."""
    spec = dict(spec)
    spec.setdefault("workdir", str(tmp_path / "work"))
    return load_pipeline(write_pipeline(spec, tmp_path / "pipeline.yaml"), overrides or [], to=[to] if to else ())


def run_pipeline(spec: dict[str, Any], tmp_path: Path, overrides: list[str] | None = None, **plan_args: Any) -> list[StageResult]:
    """Validate and run ``spec`` (workdir defaults to tmp_path/work); raise if a stage failed."""
    pipeline = load_dict(spec, tmp_path, overrides, to=plan_args.get("to_stage"))
    results = _run(pipeline, plan(pipeline, **plan_args))
    failed = [r for r in results if r.status == "failed"]
    if failed:
        raise RuntimeError(failed[0].error)
    return results


def read_table(workdir: Path, stage: str, table: str) -> pa.Table:
    """A finished stage's table, read through the validating reader."""
    m = read_manifest(Path(workdir) / stage)
    if m is None:
        raise FileNotFoundError(f"stage {stage!r} has no manifest in {workdir}")
    return TableReader(Path(workdir) / stage, m.table_schema(table), m.shard_files(table)).read()


def write_table_stage(workdir: Path, name: str, stage_type: str, table: TableSchema, rows: list[dict[str, Any]]) -> Path:
    """A finished stage folder holding one table of ``rows`` (for testing stages that read it)."""
    d = Path(workdir) / name
    w = ShardWriter(d, table, 0)
    w.write(rows)
    w.flush()
    write_manifest(d, Manifest(stage=name, type=stage_type, params={}, cache_key=name, input_keys={}, code_version="1",
                               curator_version="test", schema_versions={table.name: table.version},
                               tables={table.name: {"rows": len(rows), "shards": [s.__dict__ for s in w.shards]}},
                               files=[], summary={}, started_at="", finished_at="", seconds=0))
    return d
