"""Helpers for tests of the report stages (report, compare_exploration, label_efficiency,
audit_uncertainty): the commit an input stage's manifest names, and a stage's cache key as the
planner computes it (it reruns a stage whose key changed)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from curator.pipeline.config import Pipeline, Settings, Stage, StageSpec
from curator.pipeline.manifest import MANIFEST, cache_key
from curator.pipeline.registry import get_stage_type


def set_commit(stage_dir: Path, commit: str) -> None:
    """Make a finished stage's manifest say it ran at ``commit``."""
    path = Path(stage_dir) / MANIFEST
    data = json.loads(path.read_text())
    path.write_text(json.dumps({**data, "commit": commit}))


def stage_key(stage_type: str, params: dict[str, Any], inputs: list[str], workdir: Path) -> str:
    """The cache key of a stage of ``stage_type`` with ``params`` over fixed input digests."""
    st = get_stage_type(stage_type)
    spec = StageSpec(name="report_under_test", type=stage_type, params=params, inputs=inputs)
    stage = Stage(spec=spec, type=st, params=st.params.model_validate(params))
    pipeline = Pipeline(path=None, workdir=Path(workdir), seed=0, settings=Settings(device="cpu"), stages=[stage])
    return cache_key(stage, {name: f"digest-of-{name}" for name in inputs}, pipeline)
