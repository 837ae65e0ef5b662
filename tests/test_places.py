"""An object's place: the world cell of its mask's 3D median, the same from two viewpoints."""

from __future__ import annotations

import numpy as np

from curator.geometry import Intrinsics, camera_to_world
from curator.mapping.places import NO_PLACE, PLACE_M, object_places, place_key

W, H = 40, 30
K = Intrinsics(fx=40.0, fy=40.0, cx=20.0, cy=15.0, width=W, height=H)  # 0.5 m sideways at 2 m = 10 columns


def test_one_object_from_two_viewpoints_has_one_place_and_two_objects_have_two():
    wall = np.full((H, W), 2.0, np.float32)  # a wall 2 m ahead
    patch, other, unseen = (np.zeros((H, W), bool) for _ in range(3))
    patch[10:20, 4:12] = True
    other[10:20, 28:36] = True  # 1.2 m to the right of `patch` on the wall
    unseen[0:4, 0:4] = True
    depth = wall.copy()
    depth[0:4, 0:4] = 0.0  # no reading under `unseen`
    here = camera_to_world(0.0, 0.0, 0.0, 1.0)
    a, b, c = object_places(np.stack([patch, other, unseen]), depth, K, here)
    assert a >= 0 and b >= 0 and a != b and c == NO_PLACE

    # 0.5 m to the left (world +y) the same wall patch appears 10 columns further right
    left = camera_to_world(0.0, 0.5, 0.0, 1.0)
    (a_left,) = object_places(np.roll(patch, 10, axis=1)[None], wall, K, left)
    assert a_left == a
    assert object_places(np.zeros((0, H, W), bool), wall, K, here) == []


def test_place_keys_pack_cells_apart():
    assert place_key(np.array([0, 0, 0])) != place_key(np.array([0, 0, 1]))
    assert place_key(np.array([-3, 5, 1])) != place_key(np.array([5, -3, 1]))
    assert PLACE_M == 0.5
