"""Helpers for tests of labeling, export, import, fine-tuning and evaluation: tiny synthetic
frames (no simulator needed) and finished "input stages" written straight to disk, so a stage
function can be called with a real StageContext.

Synthetic frames: a textured background with a few objects per frame (filled ellipses and
rectangles in a colour per category, plus grey distractors, category 0). Consecutive frames of an
episode see the same objects shifted by ``drift`` pixels, like a panning camera, so neighbouring
frames are near-duplicates (what a fine-tune on some frames should generalise to).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa

from curator.categories import CATEGORY_COLORS, NUM_CLASSES
from curator.pipeline.config import Settings
from curator.pipeline.context import InputStage, StageContext
from curator.pipeline.manifest import MANIFEST, Manifest, read_manifest
from curator.store.codecs import encode_depth, encode_ids, encode_rgb
from curator.store.schemas import get_table
from curator.store.tables import ShardWriter


def synthetic_episode(
    scene_id: str = "test-0000",
    episode_index: int = 0,
    frames: int = 6,
    height: int = 48,
    width: int = 64,
    objects: int = 4,
    drift: int = 2,
    seed: int = 0,
    distractors: int = 1,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(frames rows, instances rows) of one synthetic episode (schemas FRAMES and INSTANCES)."""
    rng = np.random.default_rng([seed, episode_index, 17])
    yy, xx = np.mgrid[0:height, 0:width]
    background = (90 + 25 * np.sin(xx / 3.0)[..., None] * np.array([0.6, 0.5, 0.4])
                  + rng.normal(0, 4, (height, width, 3))).clip(0, 255)
    shapes = []
    for i in range(objects + distractors):
        cat = int(rng.integers(1, NUM_CLASSES + 1)) if i < objects else 0
        shapes.append({
            "instance_id": i + 1 + 100 * episode_index,
            "category_id": cat,
            "kind": "target" if cat else "distractor",
            "cx": float(rng.uniform(0.15, 0.85) * width),
            "cy": float(rng.uniform(0.2, 0.8) * height),
            "rx": float(rng.uniform(0.08, 0.18) * width),
            "ry": float(rng.uniform(0.1, 0.25) * height),
            "ellipse": bool(rng.integers(0, 2)),
        })
    instances = [
        {"scene_id": scene_id, "instance_id": s["instance_id"], "category_id": s["category_id"], "kind": s["kind"],
         "box_min": [0.0, 0.0, 0.0], "box_max": [1.0, 1.0, 1.0]}
        for s in shapes
    ]
    rows = []
    for f in range(frames):
        ids = np.zeros((height, width), np.uint16)
        rgb = background.copy()
        for s in shapes:  # later shapes occlude earlier ones
            m = np.zeros((height, width), np.uint8)
            c = (int(round(s["cx"] + drift * f)), int(round(s["cy"])))
            if s["ellipse"]:
                cv2.ellipse(m, c, (int(s["rx"]), int(s["ry"])), 0, 0, 360, 1, -1)
            else:
                cv2.rectangle(m, (c[0] - int(s["rx"]), c[1] - int(s["ry"])), (c[0] + int(s["rx"]), c[1] + int(s["ry"])), 1, -1)
            m = m.astype(bool)
            colour = np.array(CATEGORY_COLORS[s["category_id"]] if s["category_id"] else (128, 128, 128), float)
            rgb[m] = colour * (0.85 + 0.15 * np.sin(yy[m] / 2.0))[:, None]
            ids[m] = s["instance_id"]
        rows.append(_frame_row(scene_id, episode_index, f, rgb.astype(np.uint8), ids))
    return rows, instances


def _frame_row(scene_id: str, episode: int, frame: int, rgb: np.ndarray, ids: np.ndarray) -> dict[str, Any]:
    h, w = ids.shape
    return {
        "source": "synthetic",
        "scene_id": scene_id,
        "episode_index": episode,
        "frame_index": frame,
        "timestamp": frame * 0.1,
        "pose_x": 0.0, "pose_y": 0.0, "pose_z": 1.0, "pose_yaw": 0.0,
        "pose_matrix": None,
        "fx": float(w), "fy": float(w), "cx": w / 2.0, "cy": h / 2.0,
        "width": w, "height": h,
        "rgb": encode_rgb(rgb),
        "rgb_format": "png",
        "depth": encode_depth(np.full((h, w), 2.0, np.float32)),
        "instance_ids": encode_ids(ids),
        "action": None,
    }


def synthetic_frames(episodes: int = 2, frames: int = 6, scene_id: str = "test-0000", seed: int = 0,
                     **kwargs: Any) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Several episodes of one scene: (frames rows, instances rows)."""
    all_frames, all_instances = [], []
    for e in range(episodes):
        fr, inst = synthetic_episode(scene_id, e, frames, seed=seed, **kwargs)
        all_frames += fr
        all_instances += inst
    return all_frames, all_instances


def write_stage(workdir: Path, name: str, stage_type: str, tables: Mapping[str, Sequence[dict] | pa.Table] = {},
                summary: Mapping[str, Any] | None = None, categories: Sequence[str] | None = None) -> InputStage:
    """A finished stage folder (shards + manifest) holding ``tables``, made with ``categories``
    (None: unrecorded, the paper's six); returns it as an input."""
    stage_dir = Path(workdir) / name
    stage_dir.mkdir(parents=True, exist_ok=True)
    info = {}
    for i, (table, rows) in enumerate(tables.items()):
        w = ShardWriter(stage_dir, get_table(table, None if categories is None else len(categories) + 1), i)
        w.write(rows)
        w.flush()
        info[table] = {"rows": sum(s.rows for s in w.shards), "shards": [s.__dict__ for s in w.shards]}
    m = Manifest(stage=name, type=stage_type, params={}, cache_key=name, input_keys={}, code_version="test",
                 curator_version="test", schema_versions={}, tables=info, files=[], summary=dict(summary or {}),
                 started_at="", finished_at="", seconds=0.0, categories=None if categories is None else list(categories))
    from dataclasses import asdict

    (stage_dir / MANIFEST).write_text(json.dumps(asdict(m)))
    return InputStage(name=name, dir=stage_dir, manifest=m)


def as_input(stage_dir: Path) -> InputStage:
    """A stage folder a stage function wrote (through :func:`run_stage_fn`) as an input of another."""
    m = read_manifest(stage_dir)
    if m is None:
        raise FileNotFoundError(f"{stage_dir} has no manifest")
    return InputStage(name=stage_dir.name, dir=stage_dir, manifest=m)


def run_stage_fn(workdir: Path, name: str, stage_type: str, params: Mapping[str, Any] | None = None,
                 inputs: Sequence[InputStage] = (), seed: int = 0, settings: Settings | None = None,
                 action: str = "run") -> tuple[dict, InputStage]:
    """Run one stage type through the engine's ``run_stage`` on inputs already in ``workdir``
    (from :func:`write_stage` or an earlier call), without a pipeline file. ``action='resume'``
    continues an interrupted attempt. Returns (summary, the finished stage as an input)."""
    from curator.pipeline.config import Pipeline, Stage, StageSpec
    from curator.pipeline.registry import get_stage_type
    from curator.pipeline.runner import PlanItem, run_stage

    st = get_stage_type(stage_type)
    spec = StageSpec(name=name, type=stage_type, params=dict(params or {}), inputs=[i.name for i in inputs])
    stage = Stage(spec=spec, type=st, params=st.params.model_validate(spec.params))
    pipeline = Pipeline(path=None, workdir=Path(workdir), seed=seed, settings=settings or Settings(device="cpu"),
                        stages=[stage])
    key = f"test-{name}"
    result = run_stage(PlanItem(stage, key, {i.name: i.manifest.cache_key for i in inputs}, action, "test"), pipeline)
    return result.summary, as_input(Path(workdir) / name)
