"""Which labels a fine-tune trains on: every round's labels together (a frame labeled twice is an
error that names both inputs), and map labels of unsure 3D objects left out."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any


def merge_rounds(by_input: Mapping[str, Sequence[Mapping[str, Any]]], stage_name: str) -> list[dict]:
    """The rows of every labels input, in input order; ValueError naming the frame and both inputs
    when two inputs label one frame."""
    owner: dict[tuple, str] = {}
    for name, rows in by_input.items():
        for key in {(r["scene_id"], r["episode_index"], r["frame_index"]) for r in rows}:
            if key in owner:
                raise ValueError(
                    f"stage {stage_name!r}: frame {key} is labeled by both {owner[key]!r} and {name!r}; keep one of "
                    "them (select with the earlier round among its inputs never picks a labeled frame again)"
                )
            owner[key] = name
    return [dict(r) for rows in by_input.values() for r in rows]


def drop_unconfident(labels: Sequence[Mapping[str, Any]], map_objects: Sequence[Mapping[str, Any]] | None,
                     floor: float | None, stage_name: str) -> list[dict]:
    """``labels`` without the map labels (label_source 'map') of 3D objects whose confidence in
    ``map_objects`` (a pseudo_label stage's table; None: no such input) is under ``floor``."""
    if floor is None:
        return list(labels)
    if map_objects is None:
        raise ValueError(f"stage {stage_name!r}, params.min_confidence: no input has map labels (a pseudo_label "
                         "stage); remove min_confidence or add one")
    low = {(r["scene_id"], r["episode_index"], r["object_id"]) for r in map_objects if r["confidence"] < floor}
    kept = [r for r in labels if r["label_source"] != "map"
            or (r["scene_id"], r["episode_index"], r["annotation_index"]) not in low]
    if not kept:
        raise ValueError(f"stage {stage_name!r}, params.min_confidence: {floor} leaves no label; lower it")
    return kept
