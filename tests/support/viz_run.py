"""A tiny synthetic run (collect, detect, score, select stage folders) for tests and docs.

It is written straight through the store (ShardWriter + a manifest per stage), not by running
the real stages, so the viewer code can be tested on its own: a square room with two objects,
a camera that turns and walks, exact depth, ground-truth instance ids, detections that mix up
the classes a little, scores from the score stage's own function and a threshold selection.
"""

from __future__ import annotations

import io
import math
from dataclasses import asdict
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curator.categories import CATEGORY_COLORS, CATEGORY_IDS, NUM_CLASSES_WITH_BG
from curator.geometry import camera_to_world, intrinsics_from_hfov
from curator.mapping.paint import encode_mask
from curator.pipeline.manifest import Manifest, write_manifest
from curator.scoring.episode import ScoreSettings, make_map, score_episode
from curator.store.codecs import encode_depth, encode_ids, encode_rgb
from curator.store.schemas import DETECTIONS, FRAMES, get_table
from curator.store.tables import ShardWriter

ROOM_HALF_M = 3.0
CEILING_M = 2.5
CAMERA_HEIGHT_M = 1.0
MAP_PARAMS = {"voxel_m": 0.1, "map_size_m": 8.0, "map_height_m": 3.0}
"""The synthetic score stage's map params (a small map: the room is 6 m wide)."""
# (instance id, category, box min, box max) of the room's objects.
OBJECTS = (
    (1, "chair", (1.6, -0.4, 0.0), (2.2, 0.2, 0.9)),
    (2, "tv", (-0.5, 2.8, 0.8), (0.5, 3.0, 1.5)),
)


def _render(T: np.ndarray, K, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ray casting of the room: (rgb uint8, depth metres, instance ids)."""
    u = np.arange(width) + 0.5
    v = np.arange(height) + 0.5
    uu, vv = np.meshgrid(u, v)
    rays_cam = np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu)], axis=-1)
    d = rays_cam @ T[:3, :3].T  # world direction per pixel, z-depth 1 along the optical axis
    o = T[:3, 3]
    t_best = np.full((height, width), np.inf)
    surface = np.zeros((height, width), np.int32)  # 0 wall, 1 floor, 2 ceiling, 10+k object k
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, planes in ((0, (-ROOM_HALF_M, ROOM_HALF_M)), (1, (-ROOM_HALF_M, ROOM_HALF_M)), (2, (0.0, CEILING_M))):
            for plane in planes:
                t = (plane - o[axis]) / d[..., axis]
                hit = (t > 0) & (t < t_best)
                t_best = np.where(hit, t, t_best)
                kind = 0 if axis < 2 else (1 if plane == 0.0 else 2)
                surface = np.where(hit, kind, surface)
        for inst, _, lo, hi in OBJECTS:
            lo, hi = np.array(lo), np.array(hi)
            t0, t1 = (lo - o) / d, (hi - o) / d
            near = np.minimum(t0, t1).max(axis=-1)
            far = np.maximum(t0, t1).min(axis=-1)
            hit = (near <= far) & (near > 0) & (near < t_best)
            t_best = np.where(hit, near, t_best)
            surface = np.where(hit, 10 + inst, surface)
    depth = np.where(np.isfinite(t_best), t_best, 0.0).astype(np.float32)  # z-depth: rays have unit z
    ids = np.where(surface >= 10, surface - 10, 0).astype(np.int32)
    palette = {0: (170, 170, 160), 1: (120, 90, 60), 2: (230, 230, 230)}
    for inst, cat, _, _ in OBJECTS:
        palette[10 + inst] = CATEGORY_COLORS[CATEGORY_IDS[cat]]
    rgb = np.zeros((height, width, 3), np.uint8)
    for k, c in palette.items():
        rgb[surface == k] = c
    shade = (0.75 + 0.25 * np.clip(1.0 - depth / 8.0, 0, 1))[..., None]
    return (rgb * shade).astype(np.uint8), depth, ids


def _probs(true_cat: int, confusion: float, rng: np.random.Generator) -> np.ndarray:
    p = rng.dirichlet(np.full(NUM_CLASSES_WITH_BG, 0.3)) * confusion
    p[true_cat] += 1.0 - confusion
    return (p / p.sum()).astype(np.float32)


def _write_stage(workdir: Path, name: str, stage_type: str, tables: dict[str, list[dict]], params: dict, inputs: dict[str, str],
                 files: dict[str, bytes] | None = None) -> None:
    stage_dir = workdir / name
    stage_dir.mkdir(parents=True, exist_ok=True)
    info: dict[str, dict[str, Any]] = {}
    for table, rows in tables.items():
        w = ShardWriter(stage_dir, get_table(table), 0)
        w.write(rows)
        w.flush()
        info[table] = {"rows": len(rows), "shards": [asdict(s) for s in w.shards]}
    for rel, data in (files or {}).items():
        (stage_dir / rel).parent.mkdir(parents=True, exist_ok=True)
        (stage_dir / rel).write_bytes(data)
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    write_manifest(stage_dir, Manifest(
        stage=name, type=stage_type, params=params, cache_key=f"synthetic-{name}", input_keys=inputs,
        code_version="1", curator_version="test", schema_versions={t: get_table(t).version for t in tables},
        tables=info, files=sorted(files or {}), summary={}, started_at=now, finished_at=now, seconds=0.0,
    ))


def write_synthetic_run(workdir: Path, episodes: int = 2, frames: int = 12, width: int = 64, height: int = 48,
                        threshold: float = 0.25, seed: int = 0, save_maps: bool = False,
                        index_per_scene: bool = False) -> Path:
    """Write collect/detect/score/select stage folders under ``workdir``; returns ``workdir``.

    Scores come from :func:`curator.scoring.episode.score_episode` (the score stage's own
    function); with ``save_maps`` each episode's final map is saved as the score stage saves it.
    Selection: every frame whose ``u_max`` exceeds ``threshold``, ranked by ``u_max`` over the
    whole run (rank 0 = highest), rule ``"u_max>THRESHOLD"`` (as the select stage writes it).
    Episode ``e`` is in scene ``e % 2``; its ``episode_index`` is ``e``, or ``e // 2`` with
    ``index_per_scene`` (so two scenes share each index, as per-scene numbering would).
    """
    workdir = Path(workdir)
    rng = np.random.default_rng(seed)
    K = intrinsics_from_hfov(width, height, 90.0)
    frame_rows, det_rows, score_rows, sel_rows = [], [], [], []
    keys = [(f"scene-{e % 2:03d}", e // 2 if index_per_scene else e) for e in range(episodes)]
    for n, (scene, ep) in enumerate(keys):
        for f in range(frames):
            s = f / max(frames - 1, 1)
            x, y = -1.5 + 2.0 * s, -1.0 + 0.5 * n + math.sin(3 * s)
            yaw = -0.6 + 2.2 * s + 0.3 * n
            T = camera_to_world(x, y, yaw, CAMERA_HEIGHT_M, pitch=-0.2)
            rgb, depth, ids = _render(T, K, width, height)
            frame_rows.append({
                "source": "synthetic", "scene_id": scene, "episode_index": ep, "frame_index": f, "timestamp": 0.5 * f,
                "pose_x": x, "pose_y": y, "pose_z": CAMERA_HEIGHT_M, "pose_yaw": yaw, "pose_matrix": T.reshape(-1).tolist(),
                "fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": width, "height": height,
                "rgb": encode_rgb(rgb), "rgb_format": "png", "depth": encode_depth(depth), "instance_ids": encode_ids(ids),
                "action": "move_forward",
            })
            for k, (inst, cat, _, _) in enumerate(o for o in OBJECTS if (ids == o[0]).sum() >= 6):
                mask = ids == inst
                vs, us = np.nonzero(mask)
                p = _probs(CATEGORY_IDS[cat], 0.2 + 0.6 * rng.random(), rng)
                det_rows.append({
                    "scene_id": scene, "episode_index": ep, "frame_index": f, "instance_index": k,
                    "box": [float(us.min()), float(vs.min()), float(us.max() + 1), float(vs.max() + 1)],
                    "mask_rle": encode_mask(mask), "score": float(p[1:].max()), "label": int(np.argmax(p[1:]) + 1),
                    "probs": p.tolist(), "model_id": "synthetic",
                })
    # Scores (and maps) by the score stage's own per-episode function.
    frames_t = pa.Table.from_pylist(frame_rows, schema=FRAMES.schema)
    dets_t = pa.Table.from_pylist(det_rows, schema=DETECTIONS.schema)
    settings = ScoreSettings(**MAP_PARAMS, u_threshold=threshold)
    vmap = make_map(settings)
    maps: dict[str, bytes] = {}
    for scene, ep in keys:
        sel_f = frames_t.filter(pc.and_(pc.equal(frames_t["scene_id"], scene), pc.equal(frames_t["episode_index"], ep)))
        sel_d = dets_t.filter(pc.and_(pc.equal(dets_t["scene_id"], scene), pc.equal(dets_t["episode_index"], ep)))
        score_rows += score_episode(sel_f, sel_d, settings, vmap)
        if save_maps:
            buf = io.BytesIO()
            np.savez_compressed(buf, **vmap.export_sparse(0))
            maps[f"maps/{scene}/episode-{ep:05d}.npz"] = buf.getvalue()
    chosen = sorted((r for r in score_rows if r["u_max"] > threshold), key=lambda r: -r["u_max"])
    for rank, r in enumerate(chosen):  # like the select stage: rule text, one ranking over the run
        sel_rows.append({"scene_id": r["scene_id"], "episode_index": r["episode_index"], "frame_index": r["frame_index"],
                         "rule": f"u_max>{threshold:g}", "score": r["u_max"], "rank": rank})
    instance_rows = [
        {"scene_id": f"scene-{s:03d}", "instance_id": inst, "category_id": CATEGORY_IDS[cat], "kind": cat,
         "box_min": list(lo), "box_max": list(hi)}
        for s in range(min(episodes, 2)) for inst, cat, lo, hi in OBJECTS
    ]
    _write_stage(workdir, "collect", "collect", {"frames": frame_rows, "instances": instance_rows}, {"episodes": episodes}, {})
    _write_stage(workdir, "detect", "detect", {"detections": det_rows}, {}, {"collect": "synthetic-collect"})
    _write_stage(workdir, "score", "score", {"scores": score_rows}, {**MAP_PARAMS, "save_maps": save_maps},
                 {"collect": "synthetic-collect", "detect": "synthetic-detect"}, files=maps)
    _write_stage(workdir, "select", "select", {"selections": sel_rows}, {"rules": ["u"], "u_threshold": threshold},
                 {"score": "synthetic-score"})
    return workdir
