"""Dense predictions -> instances with class distributions (the built-in model's post-processing).

Per frame, in steps (see ``instances_from_dense``): foreground = argmax is not background;
seeds = foreground minus predicted instance boundaries; instances = connected components of the
seeds *of one predicted class each*, grown back over the foreground pixels the boundary removed,
each pixel only into a component *of its own class* (pixels no seed of their class claims form
pieces of their own); per-instance distribution = mean of the per-pixel softmax over the
instance's mask, renormalised.

Why components per class: where the network paints half a blob "chair" and half "couch", it has
itself said these are different things; merging them into one instance gave masks no ground-truth
object matches (AP50 on 200 held-out house frames: 4.7 -> 6.6 for an earlier pre-trained model).
Why growing within a class: growing into the nearest seed of *any* class merged specks and
boundary bands into a neighbour of another class and stretched its box (ground-truth semantics
with ground-truth boundaries scored 71.1 against 84.2 without them on the demo's 300 evaluation
frames; on the 640-frame set of curator.detectors.builtin.model, 86.0 and 86.7 with this rule). Smoothing the probabilities before the argmax (3x3, 5x5) or larger minimum areas
(25, 50 px) changed AP50 by at most 0.5 on 320 `val`-house frames, so the defaults stay.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy import ndimage

from curator.detectors.builtin.model import DenseOutput
from curator.detectors.interface import FrameDetections

_EIGHT_CONNECTED = np.ones((3, 3), bool)


@dataclass(frozen=True)
class PostprocessConfig:
    """Knobs of the instance extraction (stored in the model card)."""

    boundary_threshold: float = 0.5
    """Pixels whose boundary probability exceeds this separate instances."""
    min_seed_area: int = 6
    """Connected components of seeds smaller than this (pixels) are dropped before growing."""
    min_area: int = 12
    """Instances smaller than this (pixels, after growing) are dropped."""
    score_threshold: float = 0.05
    """Instances whose score (probability of their label) is below this are dropped."""
    max_instances: int = 100
    """At most this many instances per frame, highest score first."""


def dense_probabilities(output: DenseOutput) -> tuple[torch.Tensor, torch.Tensor]:
    """Network output -> (N, C+1, H, W) class softmax and (N, H, W) boundary probability.

    The logits are made contiguous first: the channels-last network hands over a strided slice,
    on which the channel softmax runs 1.8 times slower (same values either way)."""
    return output.class_logits.contiguous().softmax(dim=1), output.boundary_logits[:, 0].contiguous().sigmoid()


def _components_per_class(seeds: np.ndarray, classes: np.ndarray) -> tuple[np.ndarray, int]:
    """8-connected components of ``seeds``, labelled separately for each predicted class; ids 1..n overall."""
    components = np.zeros(seeds.shape, np.int32)
    n = 0
    seed_classes = np.where(seeds, classes, 0)
    # Each class is labelled inside the bounding box of its seeds: the same components, numbered
    # in the same raster order, at a fraction of the full frame's cost.
    for k, box in enumerate(ndimage.find_objects(seed_classes), start=1):
        if box is None:
            continue
        labels, count = ndimage.label(seed_classes[box] == k, structure=_EIGHT_CONNECTED)
        inside = labels > 0
        components[box][inside] = labels[inside] + n
        n += count
    return components, n


def _grow_within_class(components: np.ndarray, foreground: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """Assign unlabelled foreground pixels to the nearest component of the same predicted class
    (never across classes, so a boundary band or a speck never stretches another class's box);
    leftovers of a class with no component nearby are labelled as components of their own."""
    unassigned = foreground & (components == 0)
    if not unassigned.any():
        return components
    components = components.copy()
    n = int(components.max())
    for k in np.unique(classes[unassigned]):
        todo = unassigned & (classes == k)
        own = (components > 0) & (classes == k)
        if own.any():
            _, (iy, ix) = ndimage.distance_transform_edt(~own, return_indices=True)
            components[todo] = components[iy[todo], ix[todo]]
        else:
            labels, count = ndimage.label(todo, structure=_EIGHT_CONNECTED)
            components[todo] = labels[todo] + n
            n += count
    return components


def most_likely_class(probs: np.ndarray) -> np.ndarray:
    """Per-pixel argmax over the channels of a (C+1, H, W) array, first maximum on ties.

    A running maximum over the C+1 planes: 5x faster than ``probs.argmax(axis=0)``, which walks
    the channel axis with a stride of H*W (0.06 against 0.33 ms per 160x120 frame).
    """
    best = probs[0].copy()
    classes = np.zeros(probs.shape[1:], np.int64)
    for c in range(1, probs.shape[0]):
        better = probs[c] > best
        np.maximum(best, probs[c], out=best)
        classes[better] = c
    return classes


def instances_from_dense(
    probs: np.ndarray, boundary: np.ndarray, config: PostprocessConfig = PostprocessConfig()
) -> FrameDetections:
    """One frame: (C+1, H, W) float32 class softmax and (H, W) boundary probability -> instances."""
    c1, h, w = probs.shape

    # 1. foreground: pixels whose most likely class is not background
    classes = most_likely_class(probs)
    foreground = classes != 0
    if not foreground.any():
        return FrameDetections.empty(h, w, probs)

    # 2. seeds: foreground pixels away from predicted seams between touching instances
    seeds = foreground & (boundary < config.boundary_threshold)

    # 3. connected components of the seeds, one class at a time; drop specks
    components, n = _components_per_class(seeds, classes)
    areas = np.bincount(components.ravel(), minlength=n + 1)
    small = areas < config.min_seed_area
    small[0] = False
    if small.any():
        components[small[components]] = 0

    # 4. grow the components back over the foreground pixels that were cut away: each pixel joins
    #    the nearest seed *of its own class*; what no seed of its class claims becomes its own piece
    components = _grow_within_class(components, foreground, classes)

    # 5. renumber the surviving components 1..K in order of their ids (a lookup table, not a
    #    sort of every pixel) and measure their areas
    counts = np.bincount(components.ravel())
    ids = np.flatnonzero(counts[1:]) + 1
    k = len(ids)
    if k == 0:
        return FrameDetections.empty(h, w, probs)
    renumber = np.zeros(len(counts), np.int64)
    renumber[ids] = np.arange(1, k + 1)
    components = renumber[components]
    flat = components.ravel()
    areas = counts[ids].astype(np.float64)

    # 6. per-instance distribution: mean of the pixel softmax over the mask, renormalised
    # (only the instances' pixels: background's bin is dropped, and each bin adds its pixels in
    #  the same order either way)
    inside = np.flatnonzero(flat)
    members = flat[inside]
    sums = np.stack([np.bincount(members, weights=p[inside], minlength=k + 1)[1:] for p in probs.reshape(c1, -1)], axis=1)
    inst_probs = sums / areas[:, None]
    inst_probs /= inst_probs.sum(axis=1, keepdims=True)

    # 7. label = most likely category (never background); score = its probability
    labels = inst_probs[:, 1:].argmax(axis=1) + 1
    scores = inst_probs[np.arange(k), labels]

    # 8. keep instances large and confident enough, best first, at most max_instances
    keep = np.flatnonzero((areas >= config.min_area) & (scores >= config.score_threshold))
    keep = keep[np.argsort(-scores[keep], kind="stable")][: config.max_instances]

    # 9. masks and boxes of the kept instances (boxes from the components' bounding slices)
    slices = ndimage.find_objects(components, max_label=k)
    boxes = np.array(
        [[slices[i][1].start, slices[i][0].start, slices[i][1].stop, slices[i][0].stop] for i in keep], np.float32
    ).reshape(-1, 4)
    masks = components[None] == (keep + 1)[:, None, None]
    return FrameDetections(
        boxes=boxes,
        masks=masks,
        scores=scores[keep].astype(np.float32),
        labels=labels[keep].astype(np.int32),
        probs=inst_probs[keep].astype(np.float32),
        dense_probs=probs,
    )


def postprocess_batch(output: DenseOutput, config: PostprocessConfig = PostprocessConfig()) -> list[FrameDetections]:
    """Network output for N frames -> N FrameDetections (softmax on the device, rest on CPU)."""
    probs, boundary = dense_probabilities(output)
    probs_np = probs.float().cpu().numpy()
    boundary_np = boundary.float().cpu().numpy()
    return [instances_from_dense(p, b, config) for p, b in zip(probs_np, boundary_np)]
