"""Per-pixel class distributions painted from detected instances.

The map needs one C+1 distribution per pixel; a detector gives instances (mask + distribution).
Both the policy's online reward and the offline ``score`` stage go through
:func:`dense_from_instances`, so they see the same input.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import torch
from pycocotools import mask as mask_utils

from curator.categories import BACKGROUND_ID, NUM_CLASSES_WITH_BG


def dense_from_instances(
    masks: torch.Tensor | np.ndarray,
    probs: torch.Tensor | np.ndarray,
    height: int,
    width: int,
    scores: torch.Tensor | np.ndarray | None = None,
) -> torch.Tensor:
    """``(C+1, H, W)`` per-pixel distribution from ``N`` instances.

    Pixels under no mask get the background one-hot (index 0). Inside a mask a pixel takes that
    instance's whole distribution (background entry included). Where masks overlap the instance
    with the higher ``scores`` wins (default score: its largest category probability, i.e. the
    detector's confidence); ties go to the lower instance index.

    Args:
        masks: ``(N, H, W)`` bool. ``N`` may be 0.
        probs: ``(N, C+1)`` distributions, background first.
    """
    device = masks.device if isinstance(masks, torch.Tensor) else torch.device("cpu")
    masks_np = masks.cpu().numpy() if isinstance(masks, torch.Tensor) else np.asarray(masks)
    probs_np = (probs.cpu().numpy() if isinstance(probs, torch.Tensor) else np.asarray(probs)).astype(np.float32, copy=False)
    n_classes = probs_np.shape[-1] if probs_np.ndim == 2 else NUM_CLASSES_WITH_BG
    n = masks_np.shape[0] if masks_np.ndim == 3 else 0
    if n == 0:
        dense = torch.zeros(n_classes, height, width, dtype=torch.float32, device=device)
        dense[BACKGROUND_ID] = 1.0
        return dense
    if masks_np.shape[1:] != (height, width):
        raise ValueError(f"masks are {tuple(masks_np.shape[1:])}, expected ({height}, {width})")
    if scores is None:
        scores_np = probs_np[:, 1:].max(axis=1)
    else:
        scores_np = (scores.cpu().numpy() if isinstance(scores, torch.Tensor) else np.asarray(scores)).astype(np.float32)
    # Paint the instances from the lowest priority to the highest (ascending score, ties to the
    # higher index first), so where masks overlap the last one painted wins: a winner index per
    # pixel, then one gather per channel. The same result as ranking all N masks at every pixel,
    # 3x faster (0.15 against 0.5 ms per 128x128 frame).
    winner = np.zeros((height, width), np.intp)
    for i in np.argsort(-scores_np, kind="stable")[::-1]:
        winner[masks_np[i].astype(bool, copy=False)] = i + 1
    table = np.zeros((n_classes, n + 1), np.float32)  # column 0: the background one-hot
    table[BACKGROUND_ID, 0] = 1.0
    table[:, 1:] = probs_np.T
    return torch.from_numpy(np.take(table, winner.ravel(), axis=1).reshape(n_classes, height, width)).to(device)


def decode_masks(rles: Sequence[str], height: int, width: int) -> np.ndarray:
    """COCO compressed-RLE strings -> ``(N, H, W)`` bool (N may be 0)."""
    if len(rles) == 0:
        return np.zeros((0, height, width), dtype=bool)
    objs = [{"size": [height, width], "counts": r.encode() if isinstance(r, str) else r} for r in rles]
    with warnings.catch_warnings():  # pycocotools' own numpy-2 copy= deprecation, not ours
        warnings.simplefilter("ignore", DeprecationWarning)
        decoded = mask_utils.decode(objs)  # (H, W, N) uint8, Fortran order
    return np.ascontiguousarray(np.moveaxis(decoded, -1, 0)).astype(bool)


def encode_mask(mask: np.ndarray) -> str:
    """``(H, W)`` bool -> COCO compressed RLE string (the detections table's ``mask_rle``)."""
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return rle["counts"].decode()
