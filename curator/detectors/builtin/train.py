"""Training the built-in detector: targets, augmentation, loss, one training step, the fit loop.

Used by the ``pretrain`` stage (catalog images) and by fine-tuning (labeled house frames):

    data = TrainingSet.from_samples(catalog_samples(...))        # or TrainingSet.from_masks(...)
    net = DenseDetectorNet()
    result = fit(net, data, TrainConfig(epochs=8), checkpoint_path=stage_dir / "checkpoint.pt")

or, for a custom loop, ``train_step(net, optimizer, batch)`` on a ``TrainingBatch``.

Targets per pixel: ``semantic`` = category id (0 for background and for distractor objects),
``boundary`` = 1 on pixels of a target instance that lie within ``boundary_radius`` pixels of a
*different* target instance (the seams the boundary head learns, so touching objects split).
Everything is deterministic given the seed: the epoch's order and each step's augmentation are
drawn from (seed, step), so a run resumed from a checkpoint continues exactly where it stopped.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage

from curator.categories import NUM_CLASSES
from curator.device import autocast, resolve_precision
from curator.geometry import height_above_floor
from curator.detectors.builtin.model import DenseDetectorNet, DenseOutput, depth_to_tensor, images_to_tensor
from curator.store.tables import atomic_path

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


# -- augmentation ------------------------------------------------------------------------------


@dataclass(frozen=True)
class AugmentConfig:
    """Random photometric and geometric changes applied per image (off: ``enabled=False``)."""

    enabled: bool = True
    mosaic: float = 0.6
    """Probability that an image is replaced by a mosaic of smaller images of the batch: smaller
    objects, more of them and more varied background, as in a house view."""
    mosaic3: float = 0.4
    """Probability that a batch's mosaics are 3x3 rather than 2x2."""
    flip: bool = True
    """Horizontal flip with probability 1/2."""
    scale: tuple[float, float] = (0.5, 1.4)
    """Zoom factor range, log-uniform (> 1 zooms in; < 1 zooms out, the border reflected)."""
    shift: float = 0.15
    """Largest translation, as a fraction of the image size."""
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.4
    channel_gain: float = 0.08
    """Per-channel multiplicative jitter (white balance)."""
    channel_shuffle: float = 0.0
    """Probability of permuting the RGB channels (colour is a weak cue across domains)."""
    grayscale: float = 0.0
    """Probability of turning the image grey."""
    noise: float = 0.02
    """Std of additive Gaussian pixel noise (image in [0, 1])."""
    erase: float = 0.3
    """Probability that an image gets 1-3 random rectangles of flat colour, stripes or checks,
    labelled background: occluders and object-free structure the catalog backdrops lack."""
    depth_dropout: float = 0.1
    """Probability that an image's depth is removed (all "no reading"), so the network still
    detects on RGB alone (a photo, a recording without depth)."""
    height_dropout: float = 0.1
    """Probability that an image with depth loses its height (all unknown), so the network still
    detects from RGB-D without a camera pose."""


AUGMENT_LEVELS = ("light", "full", "off")
LIGHT_AUGMENT = {"mosaic": 0.0, "erase": 0.0, "scale": (0.8, 1.25), "shift": 0.1}
"""What the 'light' level changes in AugmentConfig: no mosaics of shrunk images, no painted
occluders, milder zoom and shifts; flips, colour jitter and noise stay. Fine-tuning uses it (its
frames already are house views), and so does pre-training: on a catalog of mostly home photos the
previous RGB network scored AP50 15.4 on 640 `test`-house frames with it against 11.2 with the
full level (curator.stages.pretrain)."""


def augment_config(level: str) -> AugmentConfig:
    """AugmentConfig of a level: 'light' (LIGHT_AUGMENT), 'full' (every default) or 'off'."""
    if level == "full":
        return AugmentConfig()
    if level == "light":
        return replace(AugmentConfig(), **LIGHT_AUGMENT)
    if level == "off":
        return AugmentConfig(enabled=False)
    raise ValueError(f"unknown augmentation level {level!r}; known: {', '.join(AUGMENT_LEVELS)}")


def mosaic(
    img: torch.Tensor, sem: torch.Tensor, bnd: torch.Tensor, depth: torch.Tensor, height: torch.Tensor, n: int = 2,
    small_map: torch.Tensor | None = None,
) -> tuple[torch.Tensor, ...]:
    """n x n mosaics of 1/n-size images: output i tiles inputs i, i+1, ..., i+n*n-1 (mod batch).

    Returns the mosaics of (image, semantic, boundary, depth, height), and of ``small_map`` (the
    small-instance map, tiled like the semantic map) when given; a shrunk view keeps its depths
    and heights (its objects look smaller, as in a wider view)."""
    h, w = img.shape[-2:]
    th, tw = h // n, w // n
    small = F.interpolate(img, size=(th, tw), mode="bilinear", align_corners=False, antialias=True)
    small_sem = F.interpolate(sem[:, None].float(), size=(th, tw), mode="nearest")[:, 0]
    small_bnd = F.adaptive_max_pool2d(bnd[:, None], (th, tw))[:, 0]  # keep thin seams

    def tile(x: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        for k in range(n * n):
            ys, xs = (k // n) * th, (k % n) * tw
            out[..., ys : ys + th, xs : xs + tw] = x.roll(-k, dims=0)
        return out

    m_img = tile(small, img.clone())  # sizes not divisible by n keep a strip of the original
    m_sem = tile(small_sem, torch.zeros_like(sem, dtype=torch.float32)).long()
    m_bnd = tile(small_bnd, torch.zeros_like(bnd))
    shrunk = F.interpolate(torch.stack([depth, height], 1), size=(th, tw), mode="nearest")
    out = (m_img, m_sem, m_bnd, tile(shrunk[:, 0], depth.clone()), tile(shrunk[:, 1], height.clone()))
    if small_map is None:
        return out
    shrunk_map = F.interpolate(small_map[:, None].float(), size=(th, tw), mode="nearest")[:, 0]
    return (*out, tile(shrunk_map, torch.zeros_like(small_map, dtype=torch.float32)).to(small_map.dtype))


def random_erase(
    img: torch.Tensor, sem: torch.Tensor, bnd: torch.Tensor, depth: torch.Tensor, height: torch.Tensor, p: float,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """With probability ``p`` per image, paint 1-3 rectangles (flat, striped or checked) as background
    (a flat occluder: its depth is one value nearer than the median of what it covers, its height
    unknown)."""
    b, _, h, w = img.shape
    img, sem, bnd, depth, height = img.clone(), sem.clone(), bnd.clone(), depth.clone(), height.clone()
    r = torch.rand(b, 3, 9, generator=generator).tolist()  # all random numbers drawn up front
    yy = torch.arange(h, device=img.device).view(h, 1)
    xx = torch.arange(w, device=img.device).view(1, w)
    for i in range(b):
        if r[i][0][0] >= p:
            continue
        for k in range(1 + int(r[i][0][1] * 3)):
            u = r[i][k]
            rh, rw = int(h * (0.1 + 0.4 * u[2])), int(w * (0.1 + 0.4 * u[3]))
            y0, x0 = int((h - rh) * u[4]), int((w - rw) * u[5])
            colour = torch.tensor([u[6], u[7], u[8]], device=img.device).view(3, 1, 1)
            patch = colour.expand(3, rh, rw).clone()
            period = 2 + int(u[4] * 10)
            kind = int(u[1] * 3)  # 0 flat, 1 stripes, 2 checks
            if kind:
                ys, xs = yy[y0 : y0 + rh] // period, xx[:, x0 : x0 + rw] // period
                on = (xs % 2 == 0) if kind == 1 else ((ys + xs) % 2 == 0)
                patch = torch.where(on.expand(rh, rw), patch, patch * 0.6)
            img[i, :, y0 : y0 + rh, x0 : x0 + rw] = patch
            sem[i, y0 : y0 + rh, x0 : x0 + rw] = 0
            bnd[i, y0 : y0 + rh, x0 : x0 + rw] = 0
            covered = depth[i, y0 : y0 + rh, x0 : x0 + rw]
            depth[i, y0 : y0 + rh, x0 : x0 + rw] = torch.where(covered > 0, covered.median() * (0.5 + 0.4 * u[6]), covered)
            height[i, y0 : y0 + rh, x0 : x0 + rw] = float("nan")
    return img, sem, bnd, depth, height


def augment(batch: TrainingBatch, config: AugmentConfig, generator: torch.Generator) -> TrainingBatch:
    """Same random geometric warp for image and targets; photometric jitter for the image only."""
    if not config.enabled:
        return batch
    img, sem, bnd = batch.images, batch.semantic, batch.boundary
    depth = batch.depth if batch.depth is not None else torch.zeros_like(bnd)
    height = batch.height if batch.height is not None else torch.full_like(bnd, float("nan"))
    small = batch.small.long() if batch.small is not None else torch.zeros_like(sem)
    b, device = img.shape[0], img.device

    def uniform(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return (torch.rand(*(shape or (b,)), generator=generator) * (hi - lo) + lo).to(device)

    # mosaic: image i becomes the next n*n images of the batch at 1/n size (n = 2 or 3 per batch)
    if config.mosaic > 0 and b > 1:
        use = uniform(0, 1) < config.mosaic
        n = 2 + int(torch.rand((), generator=generator) < config.mosaic3)
        if use.any():
            m_img, m_sem, m_bnd, m_depth, m_height, m_small = mosaic(img, sem, bnd, depth, height, n, small)
            img = torch.where(use.view(b, 1, 1, 1), m_img, img)
            small = torch.where(use.view(b, 1, 1), m_small, small)
            sem = torch.where(use.view(b, 1, 1), m_sem, sem)
            bnd = torch.where(use.view(b, 1, 1), m_bnd, bnd)
            depth = torch.where(use.view(b, 1, 1), m_depth, depth)
            height = torch.where(use.view(b, 1, 1), m_height, height)

    # geometric: one affine warp per image (zoom, shift, flip); nearest for targets
    zoom = torch.exp(uniform(math.log(config.scale[0]), math.log(config.scale[1])))
    flip = torch.where(uniform(0, 1) < 0.5, -1.0, 1.0) if config.flip else torch.ones(b, device=device)
    theta = torch.zeros(b, 2, 3, device=device)
    theta[:, 0, 0] = flip / zoom
    theta[:, 1, 1] = 1.0 / zoom
    theta[:, 0, 2] = uniform(-config.shift, config.shift) * 2
    theta[:, 1, 2] = uniform(-config.shift, config.shift) * 2
    grid = F.affine_grid(theta, list(img.shape), align_corners=False)
    # outside the frame both image and targets are mirrored, so labels stay consistent
    img = F.grid_sample(img, grid, mode="bilinear", padding_mode="reflection", align_corners=False)
    # depth and height warp like the targets (nearest: no blend across an object's silhouette);
    # zooming in by z brings the scene z times nearer, so depth is divided by the zoom (heights
    # above the floor stay)
    targets = torch.stack([sem.float(), bnd, depth, height, small.float()], 1)
    targets = F.grid_sample(targets, grid, mode="nearest", padding_mode="reflection", align_corners=False)
    sem, bnd, depth, height = targets[:, 0].long(), targets[:, 1], targets[:, 2] / zoom.view(b, 1, 1), targets[:, 3]
    small = targets[:, 4] > 0

    # random erasing: patterned rectangles that occlude objects and count as background
    if config.erase > 0:
        img, sem, bnd, depth, height = random_erase(img, sem, bnd, depth, height, config.erase, generator)

    # depth dropout: some images without depth (nor height), so RGB alone still works; height
    # dropout: some with depth but no camera pose
    if config.depth_dropout > 0:
        keep = (uniform(0, 1) >= config.depth_dropout).to(depth.dtype)
        depth = depth * keep.view(b, 1, 1)
        height = torch.where(keep.view(b, 1, 1) > 0, height, float("nan"))
    if config.height_dropout > 0:
        height = torch.where((uniform(0, 1) >= config.height_dropout).view(b, 1, 1), height, float("nan"))

    # photometric: brightness, contrast, saturation, white balance, noise
    img = img * uniform(1 - config.brightness, 1 + config.brightness).view(b, 1, 1, 1)
    mean = img.mean(dim=(1, 2, 3), keepdim=True)
    img = (img - mean) * uniform(1 - config.contrast, 1 + config.contrast).view(b, 1, 1, 1) + mean
    gray = img.mean(dim=1, keepdim=True)
    img = (img - gray) * uniform(1 - config.saturation, 1 + config.saturation).view(b, 1, 1, 1) + gray
    img = img * uniform(1 - config.channel_gain, 1 + config.channel_gain, b, 3).view(b, 3, 1, 1)
    if config.channel_shuffle > 0:
        perm = torch.argsort(torch.rand(b, 3, generator=generator), dim=1).to(device)
        shuffled = img.gather(1, perm.view(b, 3, 1, 1).expand_as(img))
        img = torch.where((uniform(0, 1) < config.channel_shuffle).view(b, 1, 1, 1), shuffled, img)
    if config.grayscale > 0:
        grey = img.mean(dim=1, keepdim=True).expand_as(img)
        img = torch.where((uniform(0, 1) < config.grayscale).view(b, 1, 1, 1), grey, img)
    if config.noise > 0:
        img = img + torch.randn(img.shape, generator=generator).to(device) * config.noise
    return TrainingBatch(images=img.clamp(0, 1), semantic=sem, boundary=bnd, depth=depth, height=height, small=small)


# -- loss and one step -------------------------------------------------------------------------


@dataclass(frozen=True)
class LossConfig:
    boundary_weight: float = 1.0
    """Weight of the boundary BCE relative to the class cross-entropy."""
    boundary_pos_weight: float = 4.0
    """BCE positive weight: seams are rare pixels."""
    background_weight: float = 0.3
    """Cross-entropy weight of background pixels (categories weigh 1): objects are ~10% of the
    pixels, and small ones are otherwise cheaper to miss than to learn (0.3 vs 1.0 raised
    in-domain house AP50 from 7.6 to 12.2 in a short run)."""
    small_instance_weight: float = 3.0
    """Cross-entropy weight of the pixels of small target instances (TrainingSet.small, under
    SMALL_INSTANCE_AREA px), on top of their class's: Panoptic-DeepLab's remedy for small objects
    (it weighs them 3x). Most of what the detector misses are small objects painted background;
    3x raised in-domain house AP50 after 10 epochs from 15.65 to 19.9, after 60 from 41.5 to 47.5
    (640 test-house frames, 2-core AMD EPYC, fp32). 1 = no extra weight."""


IGNORE_ID = 255
"""Semantic target of a pixel whose class nobody knows (see :func:`ignore_far_background`): it
adds nothing to either loss term. It survives the augmentations (nearest warps and tiling);
painted occluders set their pixels to background, which they are."""


def ignore_far_background(semantic: np.ndarray, margin: int) -> np.ndarray:
    """(N, H, W) targets with every background pixel farther than ``margin`` px from a labeled
    object set to :data:`IGNORE_ID`.

    Labels from the 3D map (and propagated ones) mark the objects the map is sure of, not every
    object in view: trained as background, the rest of the frame teaches the detector that the
    objects the map missed (most of them: map labels recall 0.24) are background. A ring of
    ``margin`` pixels around each labeled object stays background, so its outline is still learned.
    """
    from scipy.ndimage import binary_dilation

    out = semantic.copy()
    for i in range(len(out)):
        objects = (out[i] > 0) & (out[i] != IGNORE_ID)
        near = binary_dilation(objects, iterations=margin) if margin > 0 and objects.any() else objects
        out[i][(out[i] == 0) & ~near] = IGNORE_ID
    return out


def dense_loss(output: DenseOutput, batch: TrainingBatch, config: LossConfig = LossConfig()) -> dict[str, torch.Tensor]:
    """Per-pixel cross-entropy over C + 1 classes + boundary BCE; returns the terms and 'loss'.
    Pixels whose target is :data:`IGNORE_ID` count in neither term."""
    class_logits, boundary_logits = output.class_logits.float(), output.boundary_logits.float()  # fp32 under autocast
    weight = torch.ones(class_logits.shape[1], device=class_logits.device)
    weight[0] = config.background_weight
    known = batch.semantic != IGNORE_ID
    pos_weight = torch.tensor(config.boundary_pos_weight, device=boundary_logits.device)
    if bool(known.all()):
        if config.small_instance_weight == 1.0 or batch.small is None:
            cls = F.cross_entropy(class_logits, batch.semantic, weight=weight)
        else:  # the weighted mean F.cross_entropy takes, with per-pixel weights
            pixel_weight = weight[batch.semantic] * torch.where(batch.small & (batch.semantic > 0), config.small_instance_weight, 1.0)
            per_pixel = F.cross_entropy(class_logits, batch.semantic, reduction="none")
            cls = (per_pixel * pixel_weight).sum() / pixel_weight.sum()
        bnd = F.binary_cross_entropy_with_logits(boundary_logits[:, 0], batch.boundary, pos_weight=pos_weight)
    else:  # the same weighted means over the known pixels only
        target = torch.where(known, batch.semantic, 0)
        small = batch.small if batch.small is not None and config.small_instance_weight != 1.0 else torch.zeros_like(known)
        pixel_weight = weight[target] * torch.where(small & (target > 0), config.small_instance_weight, 1.0) * known
        per_pixel = F.cross_entropy(class_logits, target, reduction="none")
        cls = (per_pixel * pixel_weight).sum() / pixel_weight.sum().clamp_min(1e-6)
        per_seam = F.binary_cross_entropy_with_logits(boundary_logits[:, 0], batch.boundary, pos_weight=pos_weight, reduction="none")
        bnd = (per_seam * known).sum() / known.sum().clamp_min(1)
    return {"loss": cls + config.boundary_weight * bnd, "loss_class": cls, "loss_boundary": bnd}


def train_step(
    net: DenseDetectorNet,
    optimizer: torch.optim.Optimizer,
    batch: TrainingBatch,
    loss_config: LossConfig = LossConfig(),
    precision: str = "fp32",
    fold: bool = True,
) -> dict[str, float]:
    """One optimisation step on an (already augmented) batch; returns the loss terms as floats.

    ``precision`` 'bf16' runs the forward pass under bf16 autocast (weights, gradients and the
    optimizer stay fp32); the loss is always computed in fp32. ``fold`` False trains the extra
    classes' own logits (targets above C); True folds them into background first.
    """
    net.train()
    images = batch.images.contiguous(memory_format=torch.channels_last)
    with autocast(images.device, precision):
        output = net(images, batch.depth, batch.height, fold=fold)
    losses = dense_loss(output, batch, loss_config)
    optimizer.zero_grad(set_to_none=True)
    losses["loss"].backward()
    optimizer.step()
    return {k: float(v.detach()) for k, v in losses.items()}


@torch.inference_mode()
def evaluate_loss(
    net: DenseDetectorNet, data: TrainingSet, device: torch.device | str = "cpu", batch_size: int = 64
) -> float:
    """Mean loss over a whole set, eval mode, no augmentation."""
    net.eval()
    total, n = 0.0, 0
    for start in range(0, len(data), batch_size):
        idx = np.arange(start, min(start + batch_size, len(data)))
        batch = data.batch(idx, device)
        total += float(dense_loss(net(batch.images, batch.depth, batch.height), batch)["loss"]) * len(idx)
        n += len(idx)
    return total / max(n, 1)


# -- the fit loop ------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainConfig:
    """How to train (the pretrain and finetune stages map their params onto this)."""

    epochs: int = 10
    batch_size: int = 32
    lr: float = 3e-3
    """Peak AdamW learning rate (after warm-up; cosine decay to 5% of it)."""
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    schedule: str = "cosine"
    """'cosine' (warm-up then cosine decay) or 'constant' (fine-tuning with a fixed rate)."""
    seed: int = 0
    precision: str = "auto"
    """'auto' (bf16 autocast where the hardware runs it fast: CUDA, CPUs with AMX), 'fp32' or 'bf16'.
    bf16 trains the default network 2.3x faster on an AMX CPU (6.9 vs 15.8 ms per image)."""
    checkpoint_every: int = 100
    """Steps between checkpoints (and at the end of every epoch)."""
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    extra_class_targets: bool = False
    """The semantic targets hold extra classes (ids above C, the net's ModelConfig.extra_classes):
    train their logits unfolded. False: the C + 1 classes, extra logits folded into background."""
    ema_decay: float = 0.0
    """Keep an exponential moving average of the weights (torch.optim.swa_utils, buffers too) with
    this decay per step; 0: none. :meth:`Trainer.use_average` puts the average into the net."""


@dataclass
class FitResult:
    steps: int
    epochs: int
    epoch_losses: list[float]
    """Mean training loss per epoch."""
    step_losses: list[float]
    """Training loss of every step (for loss curves)."""
    seconds: float
    resumed_from_step: int


def _lr_factor(step: int, total: int, config: TrainConfig) -> float:
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    if config.schedule == "constant":
        return 1.0
    progress = (step - config.warmup_steps) / max(1, total - config.warmup_steps)
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


def _epoch_order(n: int, seed: int, epoch: int) -> np.ndarray:
    return np.random.default_rng([seed, epoch, 0x5EED]).permutation(n)


class Trainer:
    """The training loop, one epoch at a time, checkpointed and resumable.

    Stages drive it epoch by epoch (one resumable unit per epoch); :func:`fit` runs all epochs.
    Construction loads ``checkpoint_path`` when it exists, so a killed run continues at the step
    it last saved, with the same data order and augmentations it would have had.
    """

    def __init__(
        self,
        net: DenseDetectorNet,
        data: TrainingSet,
        config: TrainConfig = TrainConfig(),
        device: torch.device | str = "cpu",
        checkpoint_path: str | Path | None = None,
    ) -> None:
        self.net, self.data, self.config = net, data, config
        self.device = torch.device(device)
        self.precision = resolve_precision(config.precision, self.device)
        net.to(self.device, memory_format=torch.channels_last)  # NHWC: faster convolutions on CPU and GPU
        self.batch_size = min(config.batch_size, len(data))
        self.steps_per_epoch = len(data) // self.batch_size
        self.total_steps = self.steps_per_epoch * config.epochs
        self.optimizer = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: _lr_factor(s, self.total_steps, config)
        )
        self.step, self.step_losses = 0, []
        self.average = None
        if config.ema_decay > 0:
            from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

            self.average = AveragedModel(net, device=self.device, multi_avg_fn=get_ema_multi_avg_fn(config.ema_decay),
                                         use_buffers=True)
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path is not None else None
        if self.checkpoint_path is not None and self.checkpoint_path.is_file():
            self._load_checkpoint()
        self.resumed_from_step = self.step
        self.seconds = 0.0

    def train_epoch(self, epoch: int, on_step: Callable[[int, int, dict[str, float]], None] | None = None) -> float:
        """Run the steps of ``epoch`` not done yet; checkpoint; return the epoch's mean loss."""
        started = time.perf_counter()
        end = min((epoch + 1) * self.steps_per_epoch, self.total_steps)
        cfg = self.config
        while self.step < end:
            e, index = divmod(self.step, self.steps_per_epoch)
            order = _epoch_order(len(self.data), cfg.seed, e)
            batch_idx = np.sort(order[index * self.batch_size : (index + 1) * self.batch_size])
            generator = torch.Generator().manual_seed(cfg.seed * 1_000_003 + self.step)
            batch = augment(self.data.batch(batch_idx, self.device), cfg.augment, generator)
            losses = train_step(self.net, self.optimizer, batch, cfg.loss, self.precision, fold=not cfg.extra_class_targets)
            self.scheduler.step()
            if self.average is not None:
                self.average.update_parameters(self.net)
            self.step += 1
            self.step_losses.append(losses["loss"])
            if on_step is not None:
                on_step(self.step, self.total_steps, losses)
            if self.step % cfg.checkpoint_every == 0 and self.step < end:
                self.save_checkpoint()
        self.save_checkpoint()
        self.net.eval()
        self.seconds += time.perf_counter() - started
        return self.epoch_losses()[epoch]

    def epoch_losses(self) -> list[float]:
        n = self.steps_per_epoch
        return [float(np.mean(self.step_losses[e * n : (e + 1) * n])) for e in range(len(self.step_losses) // n)]

    def save_checkpoint(self) -> None:
        if self.checkpoint_path is None:
            return
        state = {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "step": self.step,
            "step_losses": self.step_losses,
        }
        if self.average is not None:
            state["average"] = self.average.state_dict()
        with atomic_path(self.checkpoint_path) as tmp:
            torch.save(state, tmp)

    def _load_checkpoint(self) -> None:
        state = torch.load(self.checkpoint_path, map_location=self.device, weights_only=True)
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.step, self.step_losses = int(state["step"]), [float(v) for v in state["step_losses"]]
        if self.average is not None and "average" in state:
            self.average.load_state_dict(state["average"])

    def use_average(self) -> bool:
        """Copy the weight average's parameters and buffers into the net; False without an average."""
        if self.average is None or self.step == 0:
            return False
        self.net.load_state_dict(self.average.module.state_dict())
        return True

    def result(self) -> FitResult:
        return FitResult(
            steps=self.step,
            epochs=self.config.epochs,
            epoch_losses=self.epoch_losses(),
            step_losses=list(self.step_losses),
            seconds=self.seconds,
            resumed_from_step=self.resumed_from_step,
        )


def fit(
    net: DenseDetectorNet,
    data: TrainingSet,
    config: TrainConfig = TrainConfig(),
    device: torch.device | str = "cpu",
    checkpoint_path: str | Path | None = None,
    on_step: Callable[[int, int, dict[str, float]], None] | None = None,
) -> FitResult:
    """Train ``net`` in place on ``data`` for ``config.epochs``; resume from ``checkpoint_path``.

    ``on_step(step, total_steps, losses)`` is called after every step (progress bars). Each epoch
    sees ``len(data) // batch_size`` full batches (the remainder changes with the shuffle).
    """
    trainer = Trainer(net, data, config, device, checkpoint_path)
    for epoch in range(config.epochs):
        trainer.train_epoch(epoch, on_step)
    return trainer.result()
