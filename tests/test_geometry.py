"""The geometry conventions of curator.geometry, pinned."""

from __future__ import annotations

import math

import numpy as np
import pytest

from curator.geometry import camera_to_world, intrinsics_from_hfov, unproject_depth, wrap_angle, yaw_from_matrix


def test_camera_axes_at_yaw_zero_and_ninety():
    T = camera_to_world(1.0, 2.0, 0.0, 0.88)
    assert np.allclose(T[:3, 2], [1, 0, 0])  # optical axis looks east (+x)
    assert np.allclose(T[:3, 0], [0, -1, 0])  # image right is south
    assert np.allclose(T[:3, 1], [0, 0, -1])  # image down is down
    assert np.allclose(T[:3, 3], [1, 2, 0.88])
    T90 = camera_to_world(0, 0, math.pi / 2, 1.0)
    assert np.allclose(T90[:3, 2], [0, 1, 0])  # positive yaw turns left, to north
    assert yaw_from_matrix(T90) == pytest.approx(math.pi / 2)
    assert np.allclose(T90[:3, :3] @ T90[:3, :3].T, np.eye(3))
    assert np.linalg.det(T90[:3, :3]) == pytest.approx(1.0)


def test_pitch_up_tilts_forward_axis_up():
    T = camera_to_world(0, 0, 0, 1.0, pitch=math.radians(30))
    assert T[2, 2] == pytest.approx(0.5)


def test_intrinsics_and_unprojection():
    K = intrinsics_from_hfov(160, 120, 90.0)
    assert K.fx == pytest.approx(80.0) and K.cx == 80.0 and K.cy == 60.0
    depth = np.full((120, 160), 2.0, dtype=np.float32)
    depth[0, 0] = 0
    depth[0, 1] = np.nan
    pts = unproject_depth(depth, K, camera_to_world(0, 0, 0, 1.0))
    assert np.isnan(pts[0, 0]).all() and np.isnan(pts[0, 1]).all()
    assert np.allclose(pts[1:, :, 0], 2.0)  # a wall 2 m ahead (east) of the camera
    # the right image edge lies south (negative y) at 2 m * tan(45 deg) (pixel-centre convention)
    assert pts[60, 159, 1] == pytest.approx(-2.0 * (159.5 - 80) / 80)
    assert pts[119, 80, 2] < 1.0 < pts[0 + 1, 80, 2]  # image rows go down in the world


def test_wrap_angle():
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(-math.pi / 2) == pytest.approx(-math.pi / 2)


def test_height_above_floor_is_the_world_z_of_each_pixel():
    from curator.geometry import height_above_floor

    K = intrinsics_from_hfov(32, 24, 79.0)
    depth = np.random.default_rng(0).uniform(0.5, 4.0, (24, 32)).astype(np.float32)
    depth[0, 0] = 0.0  # no reading
    for T in (camera_to_world(1.0, -2.0, 0.7, 0.88), camera_to_world(0.0, 0.0, -1.2, 1.5, pitch=-0.5)):
        height = height_above_floor(depth, K, T)
        world = unproject_depth(depth, K, T)
        np.testing.assert_allclose(height[1:], world[1:, :, 2], atol=1e-5)
        assert np.isnan(height[0, 0])
    # a level camera 0.88 m up: its optical axis is at 0.88 m, the bottom rows are lower
    level = height_above_floor(np.full((24, 32), 2.0, np.float32), K, camera_to_world(0, 0, 0, 0.88))
    assert level[-1].max() < 0.88 < level[0].min()
