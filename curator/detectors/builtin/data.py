"""Training data of the built-in detector: per-pixel targets from instance masks, the
``TrainingSet`` of images, depth, height and targets (catalog renders or labeled house frames) and
the ``TrainingBatch`` one step trains on.

Targets per pixel: ``semantic`` = category id (0 for background and for distractor objects),
``boundary`` = 1 on pixels of a target instance that lie within ``boundary_radius`` pixels of a
*different* target instance (the seams the boundary head learns, so touching objects split).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
import torch
from scipy import ndimage

from curator.categories import NUM_CLASSES
from curator.detectors.builtin.model import depth_to_tensor, images_to_tensor
from curator.geometry import height_above_floor

# -- targets -----------------------------------------------------------------------------------


def make_targets(
    instance_ids: np.ndarray, categories: Mapping[int, int], boundary_radius: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) instance ids + {instance id: category id 1..C} -> (semantic, boundary) uint8 maps.

    Instance ids missing from ``categories`` (distractors) and id 0 count as background. Category
    ids above C (extra pre-training classes, curator.sim.catalog.EXTRA_CLASSES) are kept in the
    semantic map; seams are drawn between instances of the C categories only, the ones inference
    groups into objects.
    """
    ids = np.asarray(instance_ids)
    lut_ids = np.array(sorted(categories), dtype=np.int64)
    target = np.isin(ids, lut_ids) & (ids != 0)
    semantic = np.zeros(ids.shape, np.uint8)
    if target.any():
        cats = np.array([categories[i] for i in lut_ids], np.uint8)
        semantic[target] = cats[np.searchsorted(lut_ids, ids[target])]
    # a target pixel is on a seam if a different target instance lies within the radius
    target &= semantic <= NUM_CLASSES
    size = 2 * boundary_radius + 1
    tid = np.where(target, ids, 0).astype(np.int64)
    big = int(tid.max()) + 1  # stands for "no target" in the minimum filter
    higher = ndimage.maximum_filter(tid, size=size, mode="nearest") != tid
    lower = ndimage.minimum_filter(np.where(target, tid, big), size=size, mode="nearest") != tid
    boundary = (target & (higher | lower)).astype(np.uint8)
    return semantic, boundary


SMALL_INSTANCE_AREA = 400
"""Target instances under this many pixels count as small (``small_instance_map``): at 160 x 120,
a 20 x 20 px object, 2 % of the frame. 60 % of the objects in the 640 test-house frames of
``curator bench detect`` are smaller, and they are most of what the detector misses."""


def small_instance_map(instance_ids: np.ndarray, categories: Mapping[int, int], max_area: int = SMALL_INSTANCE_AREA) -> np.ndarray:
    """(H, W) uint8: 1 on the pixels of target instances (ids in ``categories``, not 0) smaller than ``max_area`` pixels."""
    ids = np.asarray(instance_ids)
    present, areas = np.unique(ids, return_counts=True)
    small_ids = [i for i, a in zip(present.tolist(), areas.tolist()) if i != 0 and i in categories and a < max_area]
    return np.isin(ids, small_ids).astype(np.uint8)


def instance_ids_from_masks(masks: np.ndarray, height: int, width: int) -> np.ndarray:
    """(K, H, W) bool masks -> (H, W) int32 ids 1..K (later masks win where they overlap)."""
    ids = np.zeros((height, width), np.int32)
    for k, m in enumerate(np.asarray(masks, bool)):
        ids[m] = k + 1
    return ids


def _depth_or_none(depth: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """A sample's depth as float16 metres, or all "no reading" when it has none."""
    return np.zeros(shape, np.float16) if depth is None else np.asarray(depth, np.float16)


def _height_or_none(height: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """A sample's height above the floor as float16 metres, or all unknown (NaN)."""
    return np.full(shape, np.nan, np.float16) if height is None else np.asarray(height, np.float16)


def sample_height(sample) -> np.ndarray | None:
    """Height above the floor of a sample's pixels, from its depth, ``pose_matrix`` and
    ``intrinsics`` (CatalogSample, HouseFrame); None when it lacks one of them."""
    depth, pose, K = (getattr(sample, k, None) for k in ("depth", "pose_matrix", "intrinsics"))
    if depth is None or pose is None or K is None:
        return None
    return height_above_floor(np.asarray(depth, np.float32), K, pose)


TRAINING_ARRAYS = ("images", "semantic", "boundary", "depth", "height", "small")
"""The per-image arrays of a TrainingSet, in its fields' order."""


@dataclass
class TrainingSet:
    """Images, depth and dense targets held in memory (160x120: ~120 kB per image)."""

    images: np.ndarray
    """(N, H, W, 3) uint8 RGB."""
    semantic: np.ndarray
    """(N, H, W) uint8 category ids (0 = background)."""
    boundary: np.ndarray
    """(N, H, W) uint8 seam targets."""
    depth: np.ndarray | None = None
    """(N, H, W) float16 depth in metres (0 = no reading); None: RGB-only images."""
    height: np.ndarray | None = None
    """(N, H, W) float16 height above the floor in metres (NaN = unknown); None: unknown."""
    small: np.ndarray | None = None
    """(N, H, W) uint8 1 on pixels of small target instances (``small_instance_map``), which the
    loss weighs more (LossConfig.small_instance_weight); None: none marked."""

    def __post_init__(self) -> None:
        if self.depth is None:
            self.depth = np.zeros(self.semantic.shape, np.float16)
        if self.height is None:
            self.height = np.full(self.semantic.shape, np.nan, np.float16)
        if self.small is None:
            self.small = np.zeros(self.semantic.shape, np.uint8)
        self.depth = np.asarray(self.depth, np.float16)
        self.height = np.asarray(self.height, np.float16)

    def __len__(self) -> int:
        return len(self.images)

    @classmethod
    def from_samples(cls, samples: Iterable, boundary_radius: int = 1) -> TrainingSet:
        """From objects with ``rgb``, ``instance_ids``, ``categories`` and optionally ``depth``,
        ``pose_matrix`` and ``intrinsics`` (CatalogSample, HouseFrame); a sample without depth
        gets "no reading" everywhere, one without a pose an unknown height."""
        images, semantic, boundary, depth, height, small = [], [], [], [], [], []
        for s in samples:
            sem, bnd = make_targets(s.instance_ids, s.categories, boundary_radius)
            images.append(np.asarray(s.rgb, np.uint8))
            semantic.append(sem)
            boundary.append(bnd)
            depth.append(_depth_or_none(getattr(s, "depth", None), sem.shape))
            height.append(_height_or_none(sample_height(s), sem.shape))
            small.append(small_instance_map(s.instance_ids, {i: c for i, c in s.categories.items() if c <= NUM_CLASSES}))
        if not images:
            raise ValueError("no training samples")
        return cls(np.stack(images), np.stack(semantic), np.stack(boundary), np.stack(depth), np.stack(height), np.stack(small))

    @classmethod
    def from_catalog(
        cls, count: int, seed: int, width: int, height: int, split: str = "train", boundary_radius: int = 1,
        context: float = 0.5, homes: float = 0.0, extra_classes: bool = False,
    ) -> TrainingSet:
        """``count`` catalog images (curator.sim.catalog.catalog_samples: fixed by seed, split and
        index), the pre-training data; ``context`` / ``homes`` are the lifestyle / home-photo shares;
        ``extra_classes``: the other furniture labeled too, as classes above C."""
        from curator.sim.catalog import catalog_samples

        samples = catalog_samples(count, seed, width=width, height=height, split=split, context=context, homes=homes,
                                  extra_classes=extra_classes)
        return cls.from_samples(samples, boundary_radius=boundary_radius)

    @classmethod
    def from_masks(
        cls,
        rgbs: Iterable[np.ndarray],
        masks: Iterable[np.ndarray],
        category_ids: Iterable[Iterable[int]],
        boundary_radius: int = 1,
        depths: Iterable[np.ndarray | None] | None = None,
        heights: Iterable[np.ndarray | None] | None = None,
    ) -> TrainingSet:
        """From labeled frames: per frame an RGB image, (K, H, W) masks, K category ids 1..C and
        optionally a depth image (metres; None or a missing list: no reading) and a height image
        (metres above the floor; None or a missing list: unknown)."""
        images, semantic, boundary, depth, height, small = [], [], [], [], [], []
        rgbs = list(rgbs)
        depths = [None] * len(rgbs) if depths is None else list(depths)
        heights = [None] * len(rgbs) if heights is None else list(heights)
        for rgb, m, cats, d, hgt in zip(rgbs, masks, category_ids, depths, heights):
            h, w = rgb.shape[:2]
            m = np.asarray(m, bool).reshape(-1, h, w)
            ids = instance_ids_from_masks(m, h, w)
            by_id = {k + 1: int(c) for k, c in enumerate(cats)}
            sem, bnd = make_targets(ids, by_id, boundary_radius)
            images.append(np.asarray(rgb, np.uint8))
            semantic.append(sem)
            boundary.append(bnd)
            depth.append(_depth_or_none(d, (h, w)))
            height.append(_height_or_none(hgt, (h, w)))
            small.append(small_instance_map(ids, by_id))
        if not images:
            raise ValueError("no labeled frames")
        return cls(np.stack(images), np.stack(semantic), np.stack(boundary), np.stack(depth), np.stack(height), np.stack(small))

    def concat(self, other: TrainingSet) -> TrainingSet:
        """Both sets' images in one (e.g. labeled frames + replayed pre-training images)."""
        return TrainingSet(*(np.concatenate([getattr(self, f), getattr(other, f)]) for f in TRAINING_ARRAYS))

    def batch(self, indices: np.ndarray, device: torch.device | str = "cpu") -> TrainingBatch:
        return TrainingBatch(
            images=images_to_tensor(self.images[indices], device),
            semantic=torch.as_tensor(self.semantic[indices]).to(device).long(),
            boundary=torch.as_tensor(self.boundary[indices]).to(device).float(),
            depth=depth_to_tensor(self.depth[indices], device),
            height=depth_to_tensor(self.height[indices], device),
            small=torch.as_tensor(self.small[indices]).to(device).bool(),
        )


@dataclass
class TrainingBatch:
    """One minibatch on the training device."""

    images: torch.Tensor
    """(B, 3, H, W) float RGB in [0, 1]."""
    semantic: torch.Tensor
    """(B, H, W) int64 category ids."""
    boundary: torch.Tensor
    """(B, H, W) float 0/1 seam targets."""
    depth: torch.Tensor | None = None
    """(B, H, W) float depth in metres (0 = no reading)."""
    height: torch.Tensor | None = None
    """(B, H, W) float height above the floor in metres (NaN = unknown)."""
    small: torch.Tensor | None = None
    """(B, H, W) bool: pixels of small target instances (weighed more by the loss); None: none."""
