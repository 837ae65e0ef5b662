"""The per-batch function of the ``detect`` stage: frames rows in -> detections rows out.

Pure given the detector: the same frames and weights give the same rows, in frame order, each
frame's instances best first (``instance_index`` 0 = highest score). Runs in-process or inside a
distributed ``map_batches``.
"""

from __future__ import annotations

import math

from collections.abc import Mapping
from typing import Any

import numpy as np
import pyarrow as pa

from curator.geometry import frame_intrinsics, frame_pose, height_above_floor
from curator.detectors.interface import Detector, FrameDetections, predict_with_depth, takes_height
from curator.detectors.rle import masks_to_rles
from curator.store.codecs import decode_depth, decode_rgb
from curator.store.schemas import DETECTIONS

POSE_COLUMNS = ["pose_x", "pose_y", "pose_z", "pose_yaw", "pose_matrix", "fx", "fy", "cx", "cy"]
"""The columns of the frames table that a frame's height image is computed from."""
FRAME_COLUMNS = ["scene_id", "episode_index", "frame_index", "rgb", "depth", *POSE_COLUMNS]
"""The columns of the frames table that detection reads."""


def frame_height(row: Mapping[str, Any], depth: np.ndarray) -> np.ndarray:
    """(H, W) height above the floor of a frames row's pixels (NaN: no depth reading), from its
    decoded depth, camera pose and intrinsics (the world frame's z = 0 is the floor); all NaN for
    a frame without pose (NaN position) or intrinsics (fx = 0)."""
    h, w = depth.shape
    if not row.get("fx", 1.0) > 0 or not row.get("fy", 1.0) > 0 or math.isnan(row.get("pose_x", 0.0)):
        return np.full((h, w), np.nan, np.float32)
    return height_above_floor(depth, frame_intrinsics(row, w, h), frame_pose(row))


def detections_to_rows(keys: dict, detections: FrameDetections, model_id: str) -> list[dict]:
    """One frame's FrameDetections -> detections-table rows (masks as COCO RLE strings)."""
    rles = masks_to_rles(detections.masks)
    return [
        {
            **keys,
            "instance_index": i,
            "box": detections.boxes[i].tolist(),
            "mask_rle": rles[i],
            "score": float(detections.scores[i]),
            "label": int(detections.labels[i]),
            "probs": detections.probs[i].tolist(),
            "model_id": model_id,
        }
        for i in range(len(detections))
    ]


def predict_frames(
    detector: Detector,
    rgbs: list[np.ndarray],
    depths: list[np.ndarray | None] | None = None,
    batch_size: int | None = None,
    heights: list[np.ndarray | None] | None = None,
) -> list[FrameDetections]:
    """FrameDetections for each (H, W, 3) image, in order. Images of one size are predicted
    together, ``batch_size`` at a time (all at once when None); a batch gets depth (and height)
    only when every frame in it has a depth image of its own size (sources may mix sizes, or lack
    depth)."""
    out: list[FrameDetections | None] = [None] * len(rgbs)
    by_size: dict[tuple, list[int]] = {}
    for i, rgb in enumerate(rgbs):
        by_size.setdefault(rgb.shape, []).append(i)
    for idx in by_size.values():
        step = batch_size or len(idx)
        for start in range(0, len(idx), step):
            chunk = idx[start : start + step]
            with_depth = depths is not None and all(depths[i] is not None and depths[i].shape == rgbs[i].shape[:2] for i in chunk)
            depth = np.stack([depths[i] for i in chunk]) if with_depth else None
            height = np.stack([heights[i] for i in chunk]) if with_depth and heights is not None else None
            for i, det in zip(chunk, predict_with_depth(detector, np.stack([rgbs[i] for i in chunk]), depth, height)):
                out[i] = det
    return out  # type: ignore[return-value]


def detect_batch(detector: Detector, frames: pa.RecordBatch | pa.Table) -> pa.Table:
    """Frames rows (at least FRAME_COLUMNS) -> detections table (curator.store.schemas.DETECTIONS,
    its distributions as long as the detector's: C + 1 of the categories it was loaded for)."""
    data = frames.select(FRAME_COLUMNS).to_pydict()
    rgbs = [decode_rgb(b) for b in data["rgb"]]
    depths = [decode_depth(b, rgb.shape[:2]) for b, rgb in zip(data["depth"], rgbs)]
    heights = None
    if takes_height(detector):
        poses = [dict(zip(POSE_COLUMNS, values)) for values in zip(*(data[c] for c in POSE_COLUMNS))]
        heights = [frame_height(p, d) for p, d in zip(poses, depths)]
    results = predict_frames(detector, rgbs, depths, heights=heights)
    rows = []
    for i, det in enumerate(results):
        keys = {"scene_id": data["scene_id"][i], "episode_index": data["episode_index"][i], "frame_index": data["frame_index"][i]}
        rows.extend(detections_to_rows(keys, det, detector.model_id))
    classes = results[0].num_classes_with_bg if results else None
    return pa.Table.from_pylist(rows, schema=DETECTIONS.sized(classes).schema)
