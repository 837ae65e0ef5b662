"""Score one episode: replay its frames in order through the 3D map and measure every frame.

This is the ``score`` stage's real work, as pure functions of table rows: one episode's
``frames`` rows and ``detections`` rows in, ``scores`` rows out (plus the final map, for
inspection). The online policy uses the same pieces (:func:`object_measures`,
:func:`curator.mapping.dense_from_instances`, :class:`curator.mapping.SemanticVoxelMap`).
"""

from __future__ import annotations


from collections import defaultdict
from typing import Any

import numpy as np
import pyarrow as pa
import torch
from pydantic import BaseModel, ConfigDict, Field

from curator.categories import NUM_CLASSES
from curator.geometry import frame_intrinsics, frame_pose
from curator.mapping import DEFAULT_LAMBDA, MAP_SIZE_M, VOXEL_M, SemanticVoxelMap, StepMeasures, decode_masks, dense_from_instances
from curator.measures import (
    aggregate,
    category_probs,
    entropy,
    least_confidence,
    margin_uncertainty,
    second_max,
)
from curator.mapping.places import NO_PLACE, object_places
from curator.store.codecs import decode_depth

FRAME_COLUMNS = [
    "scene_id", "episode_index", "frame_index", "pose_x", "pose_y", "pose_z", "pose_yaw", "pose_matrix",
    "fx", "fy", "cx", "cy", "width", "height", "depth",
]  # fmt: skip
DETECTION_COLUMNS = ["scene_id", "episode_index", "frame_index", "instance_index", "mask_rle", "score", "probs"]
DRIVER_TOL = 1e-6
"""Objects within this of u_max are all listed as drivers."""


class ScoreSettings(BaseModel):
    """Map and threshold settings of a scoring run; the ``score`` stage's params embed them, so
    each is declared, bounded and described here only."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    voxel_m: float = Field(VOXEL_M, gt=0, description="Voxel edge in metres (24 x 24 x 3 m at 0.10 m: 45 MB per map).")
    map_size_m: float = Field(MAP_SIZE_M, gt=0, description="Map extent in x and y, metres, centred on the episode's first pose.")
    map_height_m: float = Field(3.0, gt=0, description="Map extent in z from the floor, metres.")
    ema_lambda: float = Field(
        DEFAULT_LAMBDA, ge=0, lt=1, description="EMA weight on the old map: M_t = l*M_{t-1} + (1-l)*m_t (paper: 0.3)."
    )
    max_depth_m: float = Field(10.0, gt=0, description="Depth readings beyond this are ignored.")
    u_threshold: float = Field(0.1, ge=0, le=1, description="delta: objects with u > delta count in u_count (paper: 0.1).")
    entropy_threshold: float = Field(0.4, ge=0, description="Objects with entropy (nats) above this count in entropy_count (paper: 0.4).")


def object_measures(probs: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-object measures of ``(N, C+1)`` distributions (see curator.measures for which
    entries each one reads): u, entropy (nats), margin uncertainty, least confidence, each ``(N,)``."""
    cats = category_probs(probs)
    return {
        "u": second_max(cats),
        "entropy": entropy(probs),
        "margin": margin_uncertainty(cats),
        "least_confidence": least_confidence(probs),
    }


def frame_row(
    key: tuple[str, int, int],
    instance_index: list[int],
    probs: torch.Tensor,
    step: dict[str, float],
    settings: ScoreSettings,
    places: list[int] | None = None,
) -> dict[str, Any]:
    """One ``scores`` row from a frame's objects, their places (curator.mapping.places; none
    known when not given) and the frame's map measures.

    A frame with no objects has n_objects = 0, 0.0 for every object measure and no drivers.
    """
    obj = object_measures(probs) if len(instance_index) else {k: torch.zeros(0) for k in ("u", "entropy", "margin", "least_confidence")}
    u_max, u_mean, u_count = aggregate(obj["u"], settings.u_threshold)
    h_max, h_mean, h_count = aggregate(obj["entropy"], settings.entropy_threshold)
    u = obj["u"].tolist()
    drivers = [i for i, ui in zip(instance_index, u) if ui >= u_max - DRIVER_TOL]
    places = places if places is not None else [NO_PLACE] * len(u)
    uncertain = sorted((j for j in range(len(u)) if u[j] > settings.u_threshold), key=lambda j: (-u[j], j))
    labels = (probs[:, 1:].argmax(dim=1) + 1).tolist() if len(instance_index) else []
    return {
        "scene_id": key[0],
        "episode_index": key[1],
        "frame_index": key[2],
        "n_objects": len(instance_index),
        "u_max": u_max,
        "u_mean": u_mean,
        "u_count": u_count,
        "entropy_max": h_max,
        "entropy_mean": h_mean,
        "entropy_count": h_count,
        "margin_max": aggregate(obj["margin"], 0.0)[0],
        "least_confidence_max": aggregate(obj["least_confidence"], 0.0)[0],
        "disagreement": step["disagreement"],
        "coverage_gain_m2": step["coverage_gain_m2"],
        "label_inconsistency": step["inconsistency_gain"],
        "drivers": drivers,
        "places": [places[j] for j in uncertain],
        "places_u": [u[j] for j in uncertain],
        "places_label": [labels[j] for j in uncertain],
    }


def make_map(settings: ScoreSettings, device: torch.device | str = "cpu", num_classes: int = NUM_CLASSES) -> SemanticVoxelMap:
    """A single-environment map for replaying episodes (reset per episode), one channel per category."""
    return SemanticVoxelMap(
        1,
        num_classes=num_classes,
        size_m=settings.map_size_m,
        height_m=settings.map_height_m,
        voxel_m=settings.voxel_m,
        device=device,
        ema_lambda=settings.ema_lambda,
        max_depth_m=settings.max_depth_m,
    )


MAP_INPUT_COLUMNS = ["depth", "pose_x", "fx", "fy"]
"""The frames columns that say whether a frame can enter the 3D map."""


def map_input_flags(frames: pa.Table | pa.RecordBatch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame of ``frames`` (with MAP_INPUT_COLUMNS): no depth (an empty image), no pose (a
    NaN position), no intrinsics (fx or fy 0), the convention of sources without them
    (curator.sources.lerobot). Computed in Arrow: no image bytes reach Python."""
    import pyarrow.compute as pc

    no_depth = pc.equal(pc.binary_length(frames.column("depth")), 0).to_numpy(zero_copy_only=False)
    no_pose = np.isnan(frames.column("pose_x").to_numpy(zero_copy_only=False))
    no_k = (frames.column("fx").to_numpy(zero_copy_only=False) <= 0) | (frames.column("fy").to_numpy(zero_copy_only=False) <= 0)
    return no_depth, no_pose, no_k


def missing_map_inputs(frames: pa.Table | pa.RecordBatch) -> str | None:
    """Why one episode's frames cannot build the 3D map ('no depth', 'no pose', 'no intrinsics'),
    None when they can (or there are none)."""
    no_depth, no_pose, no_k = map_input_flags(frames)
    return map_gap(bool(len(no_depth)) and bool(no_depth.all()), bool(no_pose.any()), bool(no_k.any()))


def map_gap(no_depth: bool, no_pose: bool, no_intrinsics: bool) -> str | None:
    """The first missing map input of an episode, by name (None: nothing missing)."""
    for missing, name in ((no_depth, "no depth"), (no_pose, "no pose"), (no_intrinsics, "no intrinsics")):
        if missing:
            return name
    return None


NO_MAP_STEP = {"disagreement": 0.0, "coverage_gain_m2": 0.0, "inconsistency_gain": 0.0}
"""The map measures of a frame scored without a map."""


def fuse_frame(row: dict[str, Any], dets: list[dict[str, Any]], probs: torch.Tensor, depth: np.ndarray,
               vmap: SemanticVoxelMap) -> tuple[np.ndarray, StepMeasures]:
    """Paint one frame's detections per pixel (higher score wins overlaps) and fuse them into
    ``vmap``; returns the decoded masks and the step's map measures."""
    h, w = row["height"], row["width"]
    masks = decode_masks([d["mask_rle"] for d in dets], h, w)
    scores = torch.tensor([d["score"] for d in dets], dtype=torch.float32)
    dense = dense_from_instances(masks, probs, h, w, scores=scores)
    step = vmap.update(torch.from_numpy(depth)[None], dense[None], torch.from_numpy(frame_pose(row)).float()[None],
                       (row["fx"], row["fy"], row["cx"], row["cy"]))
    return masks, step


def score_episode(
    frames: pa.Table, detections: pa.Table, settings: ScoreSettings, vmap: SemanticVoxelMap
) -> list[dict[str, Any]]:
    """Replay one episode's frames in ``frame_index`` order through ``vmap``; one row per frame.

    The map is reset first and centred on the first frame's position (the paper starts the agent
    at the map centre). Detections are painted per pixel with
    :func:`curator.mapping.dense_from_instances` (higher detector score wins overlaps). An
    episode without depth, pose or intrinsics (:func:`missing_map_inputs`) is scored per frame
    (u, entropy, margin, least confidence) without the map: its map measures are 0 and its
    objects have no place.
    """
    mapped = missing_map_inputs(frames) is None
    rows = sorted(frames.select(FRAME_COLUMNS).to_pylist(), key=lambda r: r["frame_index"])
    by_frame: dict[int, list[dict[str, Any]]] = defaultdict(list)
    for det in detections.select(DETECTION_COLUMNS).to_pylist():
        by_frame[det["frame_index"]].append(det)
    out: list[dict[str, Any]] = []
    if not rows:
        return out
    if mapped:
        first = frame_pose(rows[0])
        vmap.reset(origins_xy=torch.tensor([[first[0, 3], first[1, 3]]]))
    for row in rows:
        h, w = row["height"], row["width"]
        dets = sorted(by_frame.get(row["frame_index"], []), key=lambda d: d["instance_index"])
        probs = torch.tensor([d["probs"] for d in dets], dtype=torch.float32).reshape(len(dets), vmap.num_classes + 1)
        key = (row["scene_id"], row["episode_index"], row["frame_index"])
        instance_index = [d["instance_index"] for d in dets]
        if not mapped:
            out.append(frame_row(key, instance_index, probs, NO_MAP_STEP, settings))
            continue
        depth = decode_depth(row["depth"], (h, w))
        if depth.shape != (h, w):
            raise ValueError(
                f"frame {row['scene_id']}/{row['episode_index']}/{row['frame_index']}: depth is {depth.shape}, "
                f"frame says {h}x{w}"
            )
        masks, step = fuse_frame(row, dets, probs, depth, vmap)
        places = object_places(masks, depth, frame_intrinsics(row), frame_pose(row))
        out.append(frame_row(key, instance_index, probs, step.to_dict(0), settings, places))
    return out
