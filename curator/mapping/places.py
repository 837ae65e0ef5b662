"""Where a frame's uncertain objects are: one world cell per object, so that frames showing the
same object (from another step, angle or episode of the house) can be told apart from frames
showing a new one.

An object's place is the cell, in a grid of ``PLACE_M`` metres, of the median of its mask's 3D
points (depth back-projected with the frame's intrinsics and pose). Half a metre is about one
piece of furniture: two views of one chair agree on it up to the depth noise and mask edges,
two chairs side by side get different cells most of the time. Cells are scoped by scene; a key
packs the three cell indices into one int64. ``NO_PLACE`` marks an object whose mask has no
depth reading: it is never the same as any other.
"""

from __future__ import annotations

import numpy as np

from curator.geometry import Intrinsics, unproject_depth

PLACE_M = 0.5
"""Edge of a place cell, metres."""
NO_PLACE = -1
_OFFSET = 1 << 19  # cell indices within +-2^19 cells (+-262 km at 0.5 m) pack into 20 bits each
_SPAN = 1 << 20


def place_key(cell: np.ndarray) -> int:
    """(ix, iy, iz) cell indices -> one non-negative int64."""
    ix, iy, iz = (int(c) + _OFFSET for c in cell)
    return (ix * _SPAN + iy) * _SPAN + iz


def object_places(masks: np.ndarray, depth: np.ndarray, K: Intrinsics, T_world_cam: np.ndarray,
                  place_m: float = PLACE_M) -> list[int]:
    """(N, H, W) bool masks of one frame -> the place key of each object (NO_PLACE without depth)."""
    if len(masks) == 0:
        return []
    points = unproject_depth(depth, K, T_world_cam)  # (H, W, 3), NaN without a reading
    keys = []
    for mask in masks:
        p = points[mask]
        p = p[np.isfinite(p).all(axis=1)]
        if len(p) == 0:
            keys.append(NO_PLACE)
            continue
        keys.append(place_key(np.floor(np.median(p, axis=0) / place_m)))
    return keys
