"""The detector contract: RGB frames in, instances with full class distributions out.

Everything EITS measures comes from the detector's *distribution* over classes, not its top label,
so the distribution is part of the result, never an afterthought:

- every instance has a box, a boolean mask, a score and ``probs``: a distribution over the C + 1
  entries of the run's category set (:mod:`curator.categories`; index 0 = background, index k =
  category id k) that sums to 1; C is the frame's ``dense_probs``' first axis less one. ``label`` is the argmax over the categories 1..C (never background) and ``score`` is
  ``probs[label]``;
- every frame also has ``dense_probs``: a (C + 1, H, W) per-pixel distribution for the 3D
  semantic map (curator.mapping).

Boxes are pixel [x0, y0, x1, y1] with x1, y1 exclusive (a one-pixel mask at (3, 5) has box
[3, 5, 4, 6]); masks are at the frame's full resolution.
"""

from __future__ import annotations

import functools
import inspect
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from curator.categories import NUM_CLASSES_WITH_BG

PROB_TOLERANCE = 1e-3
"""How far a distribution's sum may stray from 1 (float32 rounding of means and softmaxes)."""


class DetectionError(ValueError):
    """A detector result that breaks the contract (shapes, dtypes, distributions)."""


@dataclass(frozen=True)
class FrameDetections:
    """All predictions for one frame, column-wise (K instances).

    Attributes:
        boxes: (K, 4) float32 pixel [x0, y0, x1, y1], x1/y1 exclusive.
        masks: (K, H, W) bool, one full-resolution mask per instance.
        scores: (K,) float32, ``probs[k, labels[k]]``.
        labels: (K,) int32 category ids in 1..C.
        probs: (K, C + 1) float32 class distributions, background at index 0, rows sum to 1.
        dense_probs: (C + 1, H, W) float32 per-pixel class distribution, sums to 1 over axis 0.
    """

    boxes: np.ndarray
    masks: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    probs: np.ndarray
    dense_probs: np.ndarray

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    @property
    def height(self) -> int:
        return int(self.dense_probs.shape[1])

    @property
    def width(self) -> int:
        return int(self.dense_probs.shape[2])

    @property
    def num_classes_with_bg(self) -> int:
        """C + 1 of the distributions (the categories the detector predicts, and background)."""
        return int(self.dense_probs.shape[0])

    @classmethod
    def empty(cls, height: int, width: int, dense_probs: np.ndarray | None = None,
              num_classes_with_bg: int = NUM_CLASSES_WITH_BG) -> FrameDetections:
        """A frame with no instance; the dense distribution is all background unless given."""
        if dense_probs is None:
            dense_probs = np.zeros((num_classes_with_bg, height, width), np.float32)
            dense_probs[0] = 1.0
        return cls(
            boxes=np.zeros((0, 4), np.float32),
            masks=np.zeros((0, height, width), bool),
            scores=np.zeros((0,), np.float32),
            labels=np.zeros((0,), np.int32),
            probs=np.zeros((0, dense_probs.shape[0]), np.float32),
            dense_probs=dense_probs.astype(np.float32, copy=False),
        )

    def validate(self, num_classes_with_bg: int | None = None) -> FrameDetections:
        """Check shapes, dtypes and distributions (C + 1 entries: ``num_classes_with_bg``, by default
        the dense distribution's); raise DetectionError naming what is wrong."""
        c1 = num_classes_with_bg or (self.dense_probs.shape[0] if self.dense_probs.ndim == 3 else NUM_CLASSES_WITH_BG)
        k = len(self)
        if self.dense_probs.ndim != 3 or self.dense_probs.shape[0] != c1:
            raise DetectionError(f"dense_probs must be ({c1}, H, W), got {self.dense_probs.shape}")
        h, w = self.height, self.width
        expected = {
            "boxes": ((k, 4), np.float32),
            "masks": ((k, h, w), np.bool_),
            "scores": ((k,), np.float32),
            "labels": ((k,), np.int32),
            "probs": ((k, c1), np.float32),
            "dense_probs": ((c1, h, w), np.float32),
        }
        for name, (shape, dtype) in expected.items():
            arr = getattr(self, name)
            if arr.shape != shape or arr.dtype != dtype:
                raise DetectionError(f"{name} must be {shape} {np.dtype(dtype)}, got {arr.shape} {arr.dtype}")
        if k and np.abs(self.probs.sum(1) - 1.0).max() > PROB_TOLERANCE:
            raise DetectionError("instance probs must sum to 1 over the C + 1 entries")
        if np.abs(self.dense_probs.sum(0) - 1.0).max() > PROB_TOLERANCE:
            raise DetectionError("dense_probs must sum to 1 over the class axis")
        if k and (self.labels.min() < 1 or self.labels.max() > c1 - 1):
            raise DetectionError(f"labels must be category ids 1..{c1 - 1}, got {self.labels.tolist()}")
        if k and not np.array_equal(self.labels, self.probs[:, 1:].argmax(1).astype(np.int32) + 1):
            raise DetectionError("labels must be the argmax of probs over the categories 1..C")
        return self


@runtime_checkable
class Detector(Protocol):
    """What every detector (built-in, torchvision adapter, ...) offers curator."""

    model_id: str
    """Stable id of the weights (kind + content hash); written into every detections row."""

    def predict(self, frames: np.ndarray, depth: np.ndarray | None = None) -> list[FrameDetections]:
        """(N, H, W, 3) uint8 RGB frames (+ optional (N, H, W) depth in metres, 0 = no reading)
        -> one FrameDetections per frame, in order. Detectors that see RGB only ignore depth. A
        detector may also take ``height`` ((N, H, W) metres above the floor, NaN = unknown), as
        the built-in one does; curator passes it where its ``predict`` has that parameter."""
        ...


def check_frames(frames: np.ndarray) -> np.ndarray:
    """Accept (N, H, W, 3) or a single (H, W, 3) uint8 frame; return the (N, H, W, 3) batch."""
    frames = np.asarray(frames)
    if frames.ndim == 3:
        frames = frames[None]
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise DetectionError(f"frames must be (N, H, W, 3) uint8 RGB, got {frames.shape} {frames.dtype}")
    return frames


def predict_with_depth(
    detector: Detector, frames: np.ndarray, depth: np.ndarray | None, height: np.ndarray | None = None
) -> list[FrameDetections]:
    """``detector.predict(frames, depth, height)``, passing only what its ``predict`` takes: a
    user's own class written against the RGB-only protocol gets ``predict(frames)``; the
    torchvision adapter gets no height."""
    takes = _predict_inputs(type(detector))
    extra = {k: v for k, v in (("depth", depth), ("height", height)) if k in takes}
    return detector.predict(frames, **extra)


def takes_height(detector: Detector) -> bool:
    """Whether ``detector.predict`` reads a height image (so callers compute one only then)."""
    return "height" in _predict_inputs(type(detector))


@functools.lru_cache(maxsize=None)
def _predict_inputs(detector_type: type) -> frozenset[str]:
    """Which of ``depth`` and ``height`` a detector class's ``predict`` takes (asked once per
    class: the policy loop calls the detector at every step)."""
    try:
        params = inspect.signature(detector_type.predict).parameters
    except (AttributeError, TypeError, ValueError):
        return frozenset()
    return frozenset(k for k in ("depth", "height") if k in params)


def check_depth(depth: np.ndarray | None, frames: np.ndarray, name: str = "depth") -> np.ndarray | None:
    """``None``, or (N, H, W) / a single (H, W) image in metres (depth, or height above the
    floor) matching ``frames``' batch."""
    if depth is None:
        return None
    depth = np.asarray(depth)
    if depth.ndim == 2:
        depth = depth[None]
    if depth.shape != frames.shape[:3] or not np.issubdtype(depth.dtype, np.floating):
        raise DetectionError(f"{name} must be float metres of shape {frames.shape[:3]} (one per frame), got {depth.shape} {depth.dtype}")
    return depth
