"""Masks as COCO RLE strings, and boxes from masks.

The detections and labels tables store masks as pycocotools *compressed* RLE: ``counts`` decoded
from bytes to an ASCII string, size implied by the frame's (height, width). pycocotools wants a
Fortran-ordered uint8 array, which is easy to get wrong, so every conversion goes through here.
"""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils


def mask_to_rle(mask: np.ndarray) -> str:
    """(H, W) bool mask -> compressed COCO RLE counts string."""
    rle = mask_utils.encode(np.asfortranarray(np.asarray(mask, dtype=np.uint8)))
    return rle["counts"].decode("ascii")


def masks_to_rles(masks: np.ndarray) -> list[str]:
    """(K, H, W) bool masks -> K RLE strings (one pycocotools call)."""
    if len(masks) == 0:
        return []
    stacked = np.asfortranarray(np.moveaxis(np.asarray(masks, dtype=np.uint8), 0, -1))
    return [r["counts"].decode("ascii") for r in mask_utils.encode(stacked)]


def rle_object(counts: str, height: int, width: int) -> dict:
    """The pycocotools RLE dict of a counts string at a frame size."""
    return {"size": [int(height), int(width)], "counts": counts.encode("ascii")}


def rle_to_mask(counts: str, height: int, width: int) -> np.ndarray:
    """Compressed RLE counts string -> (H, W) bool mask."""
    return mask_utils.decode(rle_object(counts, height, width)).astype(bool)


def box_from_mask(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool -> float32 [x0, y0, x1, y1] (x1, y1 exclusive); zeros for an empty mask."""
    ys = np.flatnonzero(mask.any(axis=1))
    xs = np.flatnonzero(mask.any(axis=0))
    if len(xs) == 0:
        return np.zeros(4, np.float32)
    return np.array([xs[0], ys[0], xs[-1] + 1, ys[-1] + 1], np.float32)


def xyxy_to_xywh(box) -> list[float]:
    """[x0, y0, x1, y1] -> COCO [x, y, w, h]."""
    x0, y0, x1, y1 = (float(v) for v in box)
    return [x0, y0, x1 - x0, y1 - y0]
