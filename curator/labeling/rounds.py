"""Which labels a fine-tune trains on: every round's labels together (a frame labeled twice is an
error that names both inputs), and map labels of unsure 3D objects left out.

Stacked (the finetune stage's ``stack``): human labels first, their propagation to other views
second, map labels last, each only on frames the ones before it left unlabeled; a frame labeled
by two inputs of the same kind stays an error. A map label then never contradicts a person: a
map object a human labeled is, in every view where it is visible, propagated there first."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

MACHINE_SOURCES = {"propagated": 1, "map": 2}
"""Precedence of a label source when stacked: human and simulator labels 0, then these."""


def precedence(rows: Sequence[Mapping[str, Any]]) -> int:
    """An input's rank when stacked: its least trusted label source (a mixed input ranks as its machine part)."""
    return max((MACHINE_SOURCES.get(r["label_source"], 0) for r in rows), default=0)


def merge_rounds(by_input: Mapping[str, Sequence[Mapping[str, Any]]], stage_name: str, stacked: bool = False) -> list[dict]:
    """The rows of every labels input, in input order; ValueError naming the frame and both inputs
    when two inputs label one frame, unless ``stacked`` and one ranks before the other (the
    module docstring): the frame then keeps the first one's labels."""
    rank = {name: precedence(rows) if stacked else 0 for name, rows in by_input.items()}
    owner: dict[tuple, str] = {}
    for name in sorted(by_input, key=lambda n: rank[n]):  # stable: input order within a rank
        frames = dict.fromkeys((r["scene_id"], r["episode_index"], r["frame_index"]) for r in by_input[name])
        for key in frames:  # row order, so the clash named first does not depend on hashing
            if key in owner and rank[owner[key]] == rank[name]:
                raise ValueError(
                    f"stage {stage_name!r}: frame {key} is labeled by both {owner[key]!r} and {name!r}; keep one of "
                    "them (select with the earlier round among its inputs never picks a labeled frame again)"
                )
            owner.setdefault(key, name)
    return [dict(r) for name, rows in by_input.items() for r in rows
            if owner[(r["scene_id"], r["episode_index"], r["frame_index"])] == name]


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


def label_counts(labels: Sequence[Mapping[str, Any]], names: Sequence[str] | None = None) -> dict[str, Any]:
    """What a fine-tune's labels hold: objects per category (every category, 0 included), the
    frames labeled empty (only the "labeled, empty" marker row, category 0), and the frames each
    label source labeled (people or the simulator, propagation, the map: what each step added).
    ``names``: the run's categories in id order (default: the paper's six)."""
    from collections import Counter

    from curator.categories import CATEGORIES

    names = CATEGORIES if names is None else names

    per_frame: dict[tuple, int] = {}
    counts: Counter = Counter()
    source_of: dict[tuple, str] = {}
    for r in labels:
        key = (r["scene_id"], r["episode_index"], r["frame_index"])
        source_of.setdefault(key, r["label_source"])
        objects = int(r["category_id"] > 0)
        per_frame[key] = per_frame.get(key, 0) + objects
        if objects:
            counts[int(r["category_id"])] += 1
    return {"objects_per_class": {name: counts.get(i + 1, 0) for i, name in enumerate(names)},
            "empty_frames": sum(n == 0 for n in per_frame.values()),
            "frames_by_source": dict(sorted(Counter(source_of.values()).items()))}
