"""Oracle labels: the simulator's ground truth stands in for a human annotator.

Per frame (see :func:`oracle_frame_labels`): decode the frame's instance-id image; each id is one
object; its category comes from the scene's ``instances`` table (category 0 = distractor, not a
target: dropped); objects with fewer visible pixels than ``min_area`` are dropped (a sliver at the
image edge or behind a door is no object an annotator would draw); mask -> COCO RLE, box and area
from the mask. A frame left with no object gets one row with category 0 and an empty mask, which
is how the ``labels`` table says "labeled, empty".
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import pyarrow as pa

from curator.categories import CATEGORIES
from curator.store.frames import key_of
from curator.detectors.rle import box_from_mask, mask_to_rle
from curator.store.codecs import decode_ids

ORACLE_SOURCE = "simulator"


class OracleError(ValueError):
    """Frames the oracle cannot label (no ground truth, or ids the instances table lacks)."""


def instance_categories(instances: pa.Table) -> dict[tuple[str, int], int]:
    """{(scene_id, instance_id): category_id} from an ``instances`` table."""
    scenes = instances.column("scene_id").to_pylist()
    ids = instances.column("instance_id").to_pylist()
    cats = instances.column("category_id").to_pylist()
    return {(s, int(i)): int(c) for s, i, c in zip(scenes, ids, cats)}


def empty_label_row(key, height: int, width: int, source: str) -> dict[str, Any]:
    """The single row that marks a frame as labeled with no object."""
    return {
        "scene_id": key.scene_id,
        "episode_index": key.episode_index,
        "frame_index": key.frame_index,
        "annotation_index": 0,
        "category_id": 0,
        "box": [0.0, 0.0, 0.0, 0.0],
        "mask_rle": mask_to_rle(np.zeros((height, width), bool)),
        "area": 0.0,
        "label_source": source,
    }


def label_rows(key, masks: Iterable[np.ndarray], category_ids: Iterable[int], height: int, width: int,
               source: str) -> list[dict[str, Any]]:
    """Rows of the ``labels`` table for one frame's objects (the empty marker when there is none)."""
    rows = []
    for mask, cat in zip(masks, category_ids):
        rows.append(
            {
                "scene_id": key.scene_id,
                "episode_index": key.episode_index,
                "frame_index": key.frame_index,
                "annotation_index": len(rows),
                "category_id": int(cat),
                "box": box_from_mask(mask).tolist(),
                "mask_rle": mask_to_rle(mask),
                "area": float(mask.sum()),
                "label_source": source,
            }
        )
    return rows or [empty_label_row(key, height, width, source)]


def oracle_frame_labels(frame: Mapping[str, Any], categories: Mapping[tuple[str, int], int],
                        min_area: int = 25) -> list[dict[str, Any]]:
    """One frame row (key columns + ``instance_ids``) -> its ``labels`` rows, ordered by instance id."""
    key = key_of(frame)
    if frame.get("instance_ids") is None:
        raise OracleError(
            f"frame {tuple(key)} has no ground-truth instance ids (source {frame.get('source', '?')!r}); "
            "the simulator oracle cannot label it: export the frames (export stage) for annotators and "
            "import their COCO file (import stage)"
        )
    ids = decode_ids(frame["instance_ids"])
    h, w = ids.shape
    present, areas = np.unique(ids, return_counts=True)
    masks, cats = [], []
    for inst, area in zip(present.tolist(), areas.tolist()):
        if inst == 0:
            continue
        cat = categories.get((key.scene_id, inst))
        if cat is None:
            raise OracleError(
                f"frame {tuple(key)}: instance id {inst} is not in the instances table of scene {key.scene_id!r}; "
                "give the label stage the collect stage that rendered these frames"
            )
        if cat == 0 or area < min_area:
            continue
        masks.append(ids == inst)
        cats.append(cat)
    return label_rows(key, masks, cats, h, w, ORACLE_SOURCE)


def oracle_labels(frames: pa.Table | pa.RecordBatch, categories: Mapping[tuple[str, int], int],
                  min_area: int = 25) -> list[dict[str, Any]]:
    """Per-batch pure function: frame rows in -> ``labels`` rows out."""
    rows: list[dict[str, Any]] = []
    for frame in frames.to_pylist():
        rows.extend(oracle_frame_labels(frame, categories, min_area))
    return rows


def object_counts(frame: Mapping[str, Any], categories: Mapping[tuple[str, int], int], min_area: int = 25) -> np.ndarray:
    """(C,) objects per category that ``oracle_frame_labels`` would label in one frame (same rules)."""
    key = key_of(frame)
    out = np.zeros(len(CATEGORIES), np.int64)
    if frame.get("instance_ids") is None:
        return out
    present, areas = np.unique(decode_ids(frame["instance_ids"]), return_counts=True)
    for inst, area in zip(present.tolist(), areas.tolist()):
        cat = categories.get((key.scene_id, inst), 0) if inst else 0
        if cat and area >= min_area:
            out[cat - 1] += 1
    return out


def objects_seen(frames: Iterable[Mapping[str, Any]], categories: Mapping[tuple[str, int], int],
                 min_area: int = 25) -> dict[tuple[str, int], int]:
    """{(scene_id, episode_index): distinct target objects seen}: an object counts once per episode,
    in the first frame where ``oracle_frame_labels`` would label it (at least ``min_area`` pixels)."""
    seen: dict[tuple[str, int], set[int]] = {}
    for frame in frames:
        key = key_of(frame)
        mine = seen.setdefault((key.scene_id, key.episode_index), set())
        if frame.get("instance_ids") is None:
            continue
        present, areas = np.unique(decode_ids(frame["instance_ids"]), return_counts=True)
        mine.update(int(i) for i, a in zip(present.tolist(), areas.tolist())
                    if i and a >= min_area and categories.get((key.scene_id, int(i)), 0))
    return {k: len(v) for k, v in seen.items()}
