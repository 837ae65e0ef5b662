"""Labeled frames for any detector family's fine-tune: the labels rows joined with the frames they
label, masks decoded from COCO RLE, in frame-key order."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from curator.detectors.rle import rle_to_mask
from curator.store.frames import FrameKey, iter_frames, key_of
from curator.store.tables import TableReader


@dataclass
class LabeledFrame:
    """One labeled frame: its frames-table row (``columns`` asked for), object masks and categories."""

    key: FrameKey
    row: Mapping[str, Any]
    masks: np.ndarray
    """(K, H, W) bool, in annotation order; (0, H, W) for a frame labeled empty."""
    categories: list[int]
    """K curator category ids."""


def labeled_frames(frames: TableReader, labels: Iterable[Mapping[str, Any]],
                   columns: Sequence[str] = ("width", "height", "rgb")) -> list[LabeledFrame]:
    """Labels rows + the frames table -> the labeled frames in key order (masks decoded from RLE).

    Raises ValueError when there are no labels or a labeled frame is not in ``frames``.
    """
    by_key: dict[FrameKey, list[Mapping[str, Any]]] = {}
    for r in labels:
        by_key.setdefault(key_of(r), []).append(r)
    if not by_key:
        raise ValueError("the labels input is empty: nothing to fine-tune on")
    columns = list(dict.fromkeys(["width", "height", *columns]))
    rows = {key_of(f): f for f in iter_frames(frames, set(by_key), columns=columns)}
    missing = set(by_key) - set(rows)
    if missing:
        raise ValueError(f"{len(missing)} labeled frame(s) are not in the frames input, e.g. {sorted(missing)[0]}")
    out = []
    for k in sorted(by_key):
        h, w = rows[k]["height"], rows[k]["width"]
        objs = sorted((r for r in by_key[k] if int(r["category_id"]) != 0), key=lambda r: r["annotation_index"])
        masks = np.stack([rle_to_mask(r["mask_rle"], h, w) for r in objs]) if objs else np.zeros((0, h, w), bool)
        out.append(LabeledFrame(k, rows[k], masks, [int(r["category_id"]) for r in objs]))
    return out


def training_data(labels: Iterable[Mapping[str, Any]], frames: int, objects: int, inputs: Iterable[str]) -> dict[str, Any]:
    """A fine-tuned model card's ``training_data``: where its labels came from, how many frames and
    objects it trained on, and the stage's inputs (any detector family's card)."""
    return {"labels_sources": sorted({r["label_source"] for r in labels}), "frames": frames, "objects": objects,
            "inputs": sorted(inputs)}
