"""The final 3D semantic distribution map of an episode, for viewing (no Rerun here).

Read from the ``score`` stage's saved map when it has one (``maps/<scene>/episode-XXXXX.npz``,
:meth:`curator.mapping.SemanticVoxelMap.export_sparse`), else rebuilt by replaying the episode's
frames and detections the way the score stage does, with its params.

Replaying also gives a per-voxel disagreement: the sum over the episode of
``KL(m_t || M_{t-1})`` for each voxel seen before and now (the paper's r_d, before it is summed
over voxels), which is what the "disagreement" 3D view colours by.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path
import numpy as np
import torch

from curator.mapping import decode_masks, dense_from_instances
from curator.geometry import frame_pose
from curator.scoring.episode import FRAME_COLUMNS, ScoreSettings, make_map
from curator.measures import map_disagreement, with_background
from curator.store.codecs import decode_depth
from curator.viz.run_data import EpisodeData, RunStages

log = logging.getLogger("curator")

@dataclass
class MapView:
    """Observed voxels of one episode's final map and its top-down projections."""

    voxel_m: float
    corner: np.ndarray  # (3,) world xyz of voxel (0, 0, 0)'s lower corner
    voxel_index: np.ndarray  # (n, 3) int (ix, iy, iz)
    class_probs: np.ndarray  # (n, C) float32 category mass (background = 1 - sum)
    explored_2d: np.ndarray  # (L, W) bool
    obstacle_2d: np.ndarray  # (L, W) bool
    semantic_2d: np.ndarray  # (C, L, W) float32
    disagreement: np.ndarray | None  # (n,) float32 accumulated KL per voxel (nats), None if unknown
    source: str  # "file:<path>" or "replayed"

    @property
    def centres(self) -> np.ndarray:
        return (self.corner[None, :] + (self.voxel_index.astype(np.float32) + 0.5) * self.voxel_m).astype(np.float32)

    @property
    def argmax_class(self) -> np.ndarray:
        """(n,) class id over C+1 (0 = background)."""
        p = with_background(torch.from_numpy(self.class_probs.astype(np.float32)))
        return p.argmax(dim=-1).numpy().astype(np.uint16)

    def topdown_window(self, margin: int = 0) -> tuple[int, int, int, int]:
        """Cells ``[ix0, ix1) x [iy0, iy1)`` around the explored ones plus ``margin`` (the whole
        map when nothing is explored): what :func:`topdown_image` shows."""
        L, W = self.explored_2d.shape
        xs, ys = np.nonzero(self.explored_2d)
        if xs.size == 0:
            return 0, L, 0, W
        return (max(int(xs.min()) - margin, 0), min(int(xs.max()) + 1 + margin, L),
                max(int(ys.min()) - margin, 0), min(int(ys.max()) + 1 + margin, W))

    def world_to_pixel(self, xy: np.ndarray, margin: int = 0) -> np.ndarray:
        """(n, 2) world x, y -> (n, 2) pixel (col, row) of :func:`topdown_image` (north up)."""
        ix0, _, _, iy1 = self.topdown_window(margin)
        col = (xy[:, 0] - self.corner[0]) / self.voxel_m - ix0
        row = iy1 - (xy[:, 1] - self.corner[1]) / self.voxel_m
        return np.stack([col, row], axis=1).astype(np.float32)


def score_settings(stages: RunStages) -> ScoreSettings:
    """The score stage's map settings (its params), defaults where it has none."""
    params = stages.score.manifest.params if stages.score is not None else {}
    return ScoreSettings(**{k: v for k, v in params.items() if k in ScoreSettings.model_fields})


def find_map_file(stages: RunStages, scene_id: str, episode: int) -> Path | None:
    """The score stage's saved map of an episode (``maps/<scene>/episode-XXXXX.npz``, listed in
    its manifest's files); any listed ``.npz`` whose last number is the episode will do."""
    if stages.score is None:
        return None
    candidates = []
    for rel in stages.score.manifest.files:
        numbers = re.findall(r"\d+", Path(rel).stem)
        if rel.endswith(".npz") and numbers and int(numbers[-1]) == episode:
            candidates.append(rel)
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", scene_id)
    candidates.sort(key=lambda rel: safe not in Path(rel).parts)  # the episode's own scene first
    return stages.score.dir / candidates[0] if candidates else None


def load_map_file(path: Path) -> MapView:
    """A map saved by :meth:`SemanticVoxelMap.export_sparse` (``np.savez``)."""
    with np.load(path) as z:
        keys = set(z.files)
        need = {"voxel_index", "class_probs", "corner", "voxel_m", "explored_2d", "obstacle_2d", "semantic_2d"}
        if not need <= keys:
            raise ValueError(f"{path}: not a saved voxel map (missing {sorted(need - keys)})")
        dis = next((z[k] for k in ("disagreement", "voxel_disagreement", "disagreement_sum") if k in keys), None)
        return MapView(
            voxel_m=float(z["voxel_m"]), corner=z["corner"].astype(np.float32), voxel_index=z["voxel_index"].astype(np.int32),
            class_probs=z["class_probs"].astype(np.float32), explored_2d=z["explored_2d"].astype(bool),
            obstacle_2d=z["obstacle_2d"].astype(bool), semantic_2d=z["semantic_2d"].astype(np.float32),
            disagreement=None if dis is None else dis.astype(np.float32), source=f"file:{path}",
        )


@torch.no_grad()
def replay_map(data: EpisodeData, settings: ScoreSettings | None = None) -> MapView:
    """Rebuild an episode's map the way the score stage does, summing KL per voxel on the way.

    Same steps as :func:`curator.scoring.episode.score_episode` (map reset on the first pose,
    detections painted with the detector score winning overlaps); before each
    :meth:`~curator.mapping.SemanticVoxelMap.update` the frame's per-voxel mean distribution
    ``m_t`` is compared with the map so far, and ``KL(m_t || M_{t-1})`` is added to each voxel
    seen before and now (what update() sums over voxels into the frame's disagreement).
    """
    rows = data.frames.select(FRAME_COLUMNS).to_pylist()
    if not rows:
        raise ValueError("episode has no frames")
    vmap = make_map(settings or ScoreSettings(), num_classes=data.categories.num_classes)
    first = frame_pose(rows[0])
    vmap.reset(origins_xy=torch.tensor([[first[0, 3], first[1, 3]]]))
    C = vmap.num_classes
    kl_sum = torch.zeros(vmap.grid.num_voxels, dtype=torch.float32)
    flat_classes = vmap.classes(0).reshape(-1, C)
    flat_explored = vmap.explored(0).reshape(-1)
    for r in rows:
        h, w = int(r["height"]), int(r["width"])
        K = (r["fx"], r["fy"], r["cx"], r["cy"])
        depth = torch.from_numpy(decode_depth(r["depth"], (h, w)))[None]
        dets = sorted(data.detections.get(r["frame_index"], []), key=lambda d: d.instance_index)
        masks = decode_masks([d.mask_rle for d in dets], h, w)
        probs = torch.from_numpy(np.stack([d.probs for d in dets]) if dets else np.zeros((0, C + 1), np.float32))
        dense = dense_from_instances(masks, probs, h, w, scores=torch.tensor([d.score for d in dets]))[None]
        pose = torch.from_numpy(frame_pose(r)).float()[None]
        voxel_rows, inside = vmap.voxel_rows(depth, pose, K)
        keep = inside.reshape(-1)
        if bool(keep.any()):
            p = dense[0, 1:].reshape(C, h * w).T[keep]
            voxels, inverse = torch.unique(voxel_rows[keep].to(torch.int64), return_inverse=True)
            counts = torch.bincount(inverse, minlength=voxels.numel()).to(torch.float32)
            m_t = torch.zeros(voxels.numel(), C).index_add_(0, inverse, p) / counts[:, None]
            seen = flat_explored[voxels]
            if bool(seen.any()):
                kl = map_disagreement(m_t[seen], flat_classes[voxels[seen]].to(torch.float32), vmap.kl_eps).clamp_min(0.0)
                kl_sum.index_add_(0, voxels[seen], kl)
        vmap.update(depth, dense, pose, K)
    exported = vmap.export_sparse(0)
    explored = vmap.explored(0).reshape(-1)
    return MapView(
        voxel_m=float(exported["voxel_m"]), corner=exported["corner"].astype(np.float32),
        voxel_index=exported["voxel_index"].astype(np.int32), class_probs=exported["class_probs"].astype(np.float32),
        explored_2d=exported["explored_2d"], obstacle_2d=exported["obstacle_2d"],
        semantic_2d=exported["semantic_2d"].astype(np.float32), disagreement=kl_sum[explored].numpy(), source="replayed",
    )


def episode_map(stages: RunStages, data: EpisodeData, replay_disagreement: bool = True) -> MapView | None:
    """The score stage's saved map when there is one, else a replay (None without frames, and for
    an episode without depth, pose or intrinsics, which has no 3D map).

    A saved map without per-voxel disagreement gets it from a replay when
    ``replay_disagreement`` is set (the replayed classes equal the saved ones).
    """
    from curator.scoring.episode import missing_map_inputs

    if data.frames.num_rows == 0:
        return None
    if missing_map_inputs(data.frames) is not None:
        return None
    path = find_map_file(stages, data.info.scene_id, data.info.episode)
    if path is not None:
        try:
            saved = load_map_file(path)
        except (OSError, ValueError) as e:
            log.warning("cannot read %s (%s); rebuilding the map from frames and detections", path, e)
        else:
            if saved.disagreement is not None or not replay_disagreement:
                return saved
            replayed = replay_map(data, score_settings(stages))
            if replayed.voxel_index.shape == saved.voxel_index.shape and (replayed.voxel_index == saved.voxel_index).all():
                saved.disagreement = replayed.disagreement
                saved.source += " (+ replayed disagreement)"
                return saved
            log.warning("%s differs from a replay of the episode; showing the replay", path)
            return replayed
    return replay_map(data, score_settings(stages))


TOPDOWN_UNEXPLORED = (40, 40, 40)
TOPDOWN_FREE = (235, 235, 235)
TOPDOWN_OBSTACLE = (120, 120, 120)
TOPDOWN_MIN_PROB = 0.3
"""A cell shows its category colour when the category's max-pooled probability is at least this."""
TOPDOWN_MARGIN_CELLS = 10
"""Unexplored cells kept around the explored ones (the rest of the map is cropped away)."""


def topdown_image(m: MapView, colors: tuple[tuple[int, int, int], ...], margin: int = TOPDOWN_MARGIN_CELLS) -> np.ndarray:
    """``(rows, cols, 3)`` uint8 top-down map, north up (row 0 = largest y), east right, cropped
    to :meth:`MapView.topdown_window` (use :meth:`MapView.world_to_pixel` with the same margin).

    Unexplored dark, free light, obstacles grey, and cells whose best category reaches
    :data:`TOPDOWN_MIN_PROB` in that category's colour.
    """
    L, W = m.explored_2d.shape
    img = np.empty((L, W, 3), np.uint8)
    img[:] = TOPDOWN_UNEXPLORED
    img[m.explored_2d] = TOPDOWN_FREE
    img[m.obstacle_2d] = TOPDOWN_OBSTACLE
    best = m.semantic_2d.max(axis=0)
    cls = m.semantic_2d.argmax(axis=0) + 1
    sem = best >= TOPDOWN_MIN_PROB
    img[sem] = np.asarray(colors, np.uint8)[cls[sem]]
    ix0, ix1, iy0, iy1 = m.topdown_window(margin)
    # (ix, iy) -> (row, col) = (iy1 - 1 - iy, ix - ix0)
    return np.ascontiguousarray(img[ix0:ix1, iy0:iy1].transpose(1, 0, 2)[::-1])
