"""Labels made by the 3D semantic distribution map: confident voxels -> 3D objects -> per-frame masks.

After an episode has been replayed through the map (curator.scoring.episode), a voxel whose fused
class distribution gives one category at least ``min_prob`` is confident. Confident voxels of one
category that touch (26-connectivity, ``scipy.ndimage.label``) form one 3D object; objects with
fewer than ``min_voxels`` voxels are dropped as noise. A frame's label of an object is the set of
its pixels whose depth back-projects into one of the object's voxels (the map's own
``voxel_rows``): each pixel sees only its first surface, so an occluded part of an object is
never labeled in that frame (the depth test). This is SEAL's idea (label the frames of objects
the map fuses with confidence) on curator's map.

The same lifting spreads a human label: the voxels a labeled mask back-projects into are the
object, and every other frame's pixels landing in those voxels get its category
(:func:`propagation_grid`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from curator.detectors.rle import box_from_mask, mask_to_rle

NO_OBJECT = 0


@dataclass(frozen=True)
class MapObject:
    """One 3D object of the map."""

    object_id: int
    """1.. within its episode (0 means no object)."""
    category_id: int
    voxels: int
    confidence: float
    """Mean over its voxels of the fused probability of its category."""


def map_objects(classes: np.ndarray, explored: np.ndarray, min_prob: float, min_voxels: int) -> tuple[np.ndarray, list[MapObject]]:
    """``(L, W, H, C)`` fused category probabilities + ``(L, W, H)`` explored mask -> the
    ``(L, W, H)`` int32 object grid (0: none) and its objects.

    Only the box around the confident voxels is labeled (a house fills a fraction of the map)."""
    classes = np.asarray(classes, np.float32)
    top = classes.max(axis=-1)
    confident = np.asarray(explored, bool) & (top >= min_prob)
    grid = np.zeros(confident.shape, np.int32)
    objects: list[MapObject] = []
    if not confident.any():
        return grid, objects
    box = tuple(slice(int(i.min()), int(i.max()) + 1) for i in np.nonzero(confident))
    best, top, confident = classes[box].argmax(axis=-1), top[box], confident[box]
    sub = np.zeros(confident.shape, np.int32)
    structure = np.ones((3, 3, 3), bool)
    for k in range(classes.shape[-1]):
        components, n = ndimage.label(confident & (best == k), structure=structure)
        if n == 0:
            continue
        sizes = np.bincount(components.ravel(), minlength=n + 1)
        means = ndimage.mean(top, labels=components, index=np.arange(1, n + 1))
        remap = np.zeros(n + 1, np.int32)
        for comp in np.flatnonzero(sizes[1:] >= min_voxels) + 1:
            objects.append(MapObject(len(objects) + 1, k + 1, int(sizes[comp]), float(means[comp - 1])))
            remap[comp] = objects[-1].object_id
        sub = np.where(components > 0, remap[components], sub)
    grid[box] = sub
    return grid, objects


def pixel_objects(object_of_row: np.ndarray, rows: np.ndarray, height: int, width: int) -> np.ndarray:
    """``(H, W)`` object id of every pixel of a frame, from its flat voxel rows (the map's
    ``voxel_rows``; pixels without a voxel point at the last, object-less row)."""
    return object_of_row[np.asarray(rows)].reshape(height, width)


def object_of_rows(grid: np.ndarray) -> np.ndarray:
    """The object grid as one entry per map storage row, plus the trash row (no object)."""
    return np.concatenate([grid.ravel(), np.zeros(1, grid.dtype)])


def frame_label_rows(key: Sequence, ids: np.ndarray, objects: dict[int, MapObject], min_area: int,
                     source: str = "map") -> list[dict]:
    """``labels`` rows of one frame from its pixel object ids: one per object with at least
    ``min_area`` pixels, ``annotation_index`` = the object's id (its row in ``map_objects``)."""
    scene_id, episode_index, frame_index = key
    present, areas = np.unique(ids, return_counts=True)
    rows = []
    for obj, area in zip(present.tolist(), areas.tolist()):
        if obj == NO_OBJECT or area < min_area or obj not in objects:
            continue
        mask = ids == obj
        rows.append({
            "scene_id": scene_id, "episode_index": int(episode_index), "frame_index": int(frame_index),
            "annotation_index": int(obj), "category_id": objects[obj].category_id,
            "box": [float(v) for v in box_from_mask(mask)], "mask_rle": mask_to_rle(mask), "area": float(area),
            "label_source": source,
        })
    return rows


def propagation_grid(shape: tuple[int, int, int], labeled: Sequence[tuple[np.ndarray, int]], num_categories: int = 6,
                     min_share: float = 0.5) -> tuple[np.ndarray, list[MapObject]]:
    """Human labels lifted into the map: per labeled object the flat voxel rows of its mask's
    pixels (valid ones only) and its category -> an object grid like :func:`map_objects`'s.

    Each voxel votes with its labeled pixels per category; it joins the category that holds at
    least ``min_share`` of them (a box's background does not spread), and touching voxels of one
    category are one object, so the same couch labeled in three frames is one object, not three.
    ``confidence`` is the mean vote share."""
    votes = np.zeros((int(np.prod(shape)), num_categories), np.float32)
    for rows, category in labeled:
        np.add.at(votes[:, category - 1], np.asarray(rows, np.int64), 1.0)
    total = votes.sum(axis=1, keepdims=True)
    shares = np.divide(votes, total, out=np.zeros_like(votes), where=total > 0)
    return map_objects(shares.reshape(*shape, num_categories), (total[:, 0] > 0).reshape(shape), min_share, 1)


@dataclass
class Quality:
    """Map labels against ground truth at IoU >= 0.5 with the same category, per category id."""

    true_positive: dict[int, int]
    false_positive: dict[int, int]
    false_negative: dict[int, int]

    @classmethod
    def empty(cls) -> Quality:
        return cls({}, {}, {})

    def add(self, predicted: Sequence[tuple[int, np.ndarray]], truth: Sequence[tuple[int, np.ndarray]]) -> None:
        """One frame: (category, mask) of its map labels and of its ground truth, matched greedily by IoU."""
        used: set[int] = set()
        for cat, mask in predicted:
            best, best_iou = None, 0.5
            for j, (tcat, tmask) in enumerate(truth):
                if j in used or tcat != cat:
                    continue
                inter = np.logical_and(mask, tmask).sum()
                iou = inter / max(np.logical_or(mask, tmask).sum(), 1)
                if iou >= best_iou:
                    best, best_iou = j, iou
            bucket = self.true_positive if best is not None else self.false_positive
            bucket[cat] = bucket.get(cat, 0) + 1
            if best is not None:
                used.add(best)
        for j, (tcat, _) in enumerate(truth):
            if j not in used:
                self.false_negative[tcat] = self.false_negative.get(tcat, 0) + 1

    def merge(self, other: Quality) -> None:
        for mine, theirs in ((self.true_positive, other.true_positive), (self.false_positive, other.false_positive),
                             (self.false_negative, other.false_negative)):
            for k, v in theirs.items():
                mine[k] = mine.get(k, 0) + v

    def table(self, names: Sequence[str]) -> dict[str, dict[str, float | int | None]]:
        """Per category name (and 'all'): labels, precision, recall (None where undefined)."""
        out = {}
        cats = sorted(set(self.true_positive) | set(self.false_positive) | set(self.false_negative))
        for key, selected in [*((names[c - 1], [c]) for c in cats), ("all", cats)]:
            tp = sum(self.true_positive.get(c, 0) for c in selected)
            fp = sum(self.false_positive.get(c, 0) for c in selected)
            fn = sum(self.false_negative.get(c, 0) for c in selected)
            out[key] = {"labels": tp + fp, "truth": tp + fn,
                        "precision": round(tp / (tp + fp), 4) if tp + fp else None,
                        "recall": round(tp / (tp + fn), 4) if tp + fn else None}
        return out
