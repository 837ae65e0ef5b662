"""Unit tests of curator.sources building blocks: transforms, tf buffer, alignment, image decoding."""

from __future__ import annotations

import math
from collections import Counter
from types import SimpleNamespace

import numpy as np
import pytest

from curator.geometry import camera_rotation
from curator.sources.align import nearest, plan_frames, thin_by_motion, thin_by_rate
from curator.sources.common import to_curator_intrinsics
from curator.sources.errors import SourceError
from curator.sources.images import (
    BadImageError,
    decode_color_image,
    decode_compressed_depth,
    decode_depth_image,
    encode_compressed_depth,
)
from curator.sources.transforms import (
    R_BODY_OPTICAL,
    PoseTrack,
    TransformBuffer,
    invert,
    make_transform,
    matrix_to_quat,
    quat_to_matrix,
)


def _yaw_q(yaw):
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


# ------------------------------------------------------------------ transforms


def test_quaternion_roundtrip_and_known_rotation():
    rng = np.random.default_rng(0)
    for q in rng.normal(size=(20, 4)):
        q = q / np.linalg.norm(q)
        q = q if q[3] >= 0 else -q
        np.testing.assert_allclose(matrix_to_quat(quat_to_matrix(q)), q, atol=1e-9)
    # 90 degrees about +z maps x to y
    np.testing.assert_allclose(quat_to_matrix(_yaw_q(math.pi / 2)) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_body_to_optical_matches_curator_camera_convention():
    """A ROS body camera frame (x fwd, y left, z up) at yaw 0, level, turned into optical axes equals
    curator.geometry's camera rotation at yaw 0 (x right, y down, z forward)."""
    np.testing.assert_allclose(np.eye(3) @ R_BODY_OPTICAL, camera_rotation(0.0), atol=1e-12)
    # and the usual REP 103 optical quaternion
    np.testing.assert_allclose(matrix_to_quat(R_BODY_OPTICAL), [-0.5, 0.5, -0.5, 0.5], atol=1e-12)


def test_pose_track_interpolates_and_respects_gaps():
    tr = PoseTrack()
    for t in np.arange(0.0, 1.01, 0.1):
        tr.add(t, (t, 0.0, 0.0), _yaw_q(t))
    T, ok = tr.sample(np.array([0.25, 0.5, -0.5, 1.5]), tolerance_s=0.06)
    assert ok.tolist() == [True, True, False, False]  # never extrapolated beyond the tolerance
    np.testing.assert_allclose(T[0, :3, 3], [0.25, 0, 0], atol=1e-12)
    np.testing.assert_allclose(T[0, :3, :3], quat_to_matrix(_yaw_q(0.25)), atol=1e-9)
    Tn, okn = tr.sample(np.array([0.26]), tolerance_s=0.06, interpolate=False)
    assert okn[0]
    np.testing.assert_allclose(Tn[0, :3, 3], [0.3, 0, 0], atol=1e-12)
    # a gap: samples at 0.4, 0.5, 0.6 removed -> 0.5 is 0.2 from any sample
    gap = PoseTrack()
    for t in np.arange(0.0, 1.01, 0.1):
        if not 0.35 < t < 0.65:
            gap.add(t, (t, 0, 0), _yaw_q(0))
    _, ok = gap.sample(np.array([0.5, 0.3]), tolerance_s=0.05)
    assert ok.tolist() == [False, True]


def test_transform_buffer_composes_chains_both_ways():
    buf = TransformBuffer()
    buf.add_static("base_link", "cam", make_transform((0.1, 0, 0.5), (0, 0, 0, 1)))
    for t in (0.0, 1.0):
        buf.add("odom", "/base_link", t, (t, 0, 0), _yaw_q(0.0))  # ROS 1 style leading slash
        buf.add("map", "odom", t, (0, 2.0, 0), _yaw_q(math.pi / 2))
    T, ok = buf.lookup("map", "cam", np.array([0.5]), tolerance_s=0.6)
    assert ok[0]
    # map->odom: +2 y then 90 deg; base at x=0.5 in odom -> (0, 2.5) in map; cam 0.1 ahead
    np.testing.assert_allclose(T[0, :3, 3], [0.0, 2.6, 0.5], atol=1e-9)
    T_inv, _ = buf.lookup("cam", "map", np.array([0.5]), tolerance_s=0.6)
    np.testing.assert_allclose(T_inv[0], invert(T[0]), atol=1e-9)
    assert buf.root("cam") == "map"
    with pytest.raises(SourceError, match="no transform chain"):
        buf.add_static("elsewhere", "lidar", np.eye(4))
        buf.lookup("map", "lidar", np.array([0.5]), 0.1)


def test_transform_buffer_rejects_two_parents():
    buf = TransformBuffer()
    buf.add_static("a", "c", np.eye(4))
    with pytest.raises(SourceError, match="two parents"):
        buf.add_static("b", "c", np.eye(4))


# ------------------------------------------------------------------ alignment


def test_nearest_with_tolerance_unsorted_reference():
    idx, ok = nearest(np.array([0.3, 0.1, 0.2]), np.array([0.11, 0.26, 0.5]), 0.05)
    assert idx.tolist() == [1, 0, 0]
    assert ok.tolist() == [True, True, False]
    idx, ok = nearest(np.array([]), np.array([1.0]), 0.1)
    assert idx.tolist() == [-1] and not ok.any()


def test_thin_by_rate_despite_jitter():
    rng = np.random.default_rng(1)
    t = np.arange(30) / 30.0 + rng.uniform(-0.003, 0.003, 30)
    keep = thin_by_rate(t, 10.0)
    assert np.flatnonzero(keep).tolist() == list(range(0, 30, 3))
    t10 = np.arange(40) / 10.0 + rng.uniform(-0.005, 0.005, 40)
    assert np.flatnonzero(thin_by_rate(t10, 2.0)).tolist() == list(range(0, 40, 5))
    assert thin_by_rate(t, None).all()


def test_thin_by_motion_translation_or_rotation():
    poses = np.tile(np.eye(4), (6, 1, 1))
    poses[1, 0, 3] = 0.01  # small move
    poses[2, 0, 3] = 0.2  # big move
    poses[3, :3, :3] = quat_to_matrix(_yaw_q(math.radians(20)))  # back near origin but turned... and moved
    poses[3, 0, 3] = 0.2
    poses[4] = poses[3]
    poses[5] = poses[3]
    poses[5, :3, :3] = quat_to_matrix(_yaw_q(math.radians(21)))
    keep = thin_by_motion(poses, 0.1, 10.0)
    assert keep.tolist() == [True, False, True, True, False, False]
    assert thin_by_motion(poses, 0.0, 0.0).all()


def test_plan_counts_each_dropped_frame_once_in_order():
    n = 10
    color = np.arange(n) * 0.1
    depth = np.delete(color + 0.004, [2])  # frame 2 has no depth
    pose_ok = np.ones(n, bool)
    pose_ok[[2, 5]] = False  # frame 2 is counted as no_depth (first reason), 5 as no_pose
    intr_ok = np.ones(n, bool)
    intr_ok[7] = False
    poses = np.tile(np.eye(4), (n, 1, 1))
    plan = plan_frames(color, depth_times=depth, poses=poses, pose_ok=pose_ok, intrinsics_ok=intr_ok,
                       tolerance_s=0.02, max_fps=None, max_frames=5)
    assert plan.reasons == Counter(no_depth=1, no_pose=1, no_intrinsics=1, max_frames=2)
    assert plan.kept.tolist() == [0, 1, 3, 4, 6]
    assert plan.keep.sum() + sum(plan.reasons.values()) == n
    # all kept frames are paired with their own depth (index shifted after the removed one)
    np.testing.assert_allclose(depth[plan.depth_index[plan.kept]], color[plan.kept] + 0.004)


def test_stamps_that_jump_back_are_dropped_as_time_backwards_not_max_fps():
    color = np.concatenate([np.arange(6) * 0.1, 0.05 + np.arange(6) * 0.1, [0.9, 0.9]])  # clock reset, then a repeat
    n = len(color)
    plan = plan_frames(color, depth_times=None, poses=np.tile(np.eye(4), (n, 1, 1)), pose_ok=np.ones(n, bool),
                       intrinsics_ok=np.ones(n, bool), tolerance_s=0.02, max_fps=5.0)
    assert plan.reasons["time_backwards"] == 6  # 0.05 .. 0.45 are before 0.5, and the repeated 0.9
    assert plan.kept.tolist() == [0, 2, 4, 11, 12]  # 0.0, 0.2, 0.4, 0.55, 0.9 at about 5 fps
    assert plan.keep.sum() + sum(plan.reasons.values()) == n


# ------------------------------------------------------------------ images


def _image_msg(arr, encoding, pad=0, bigendian=False):
    h = arr.shape[0]
    a = np.ascontiguousarray(arr)
    if bigendian:
        a = a.astype(a.dtype.newbyteorder(">"))
    rows = a.reshape(h, -1).view(np.uint8).reshape(h, -1)
    rows = np.concatenate([rows, np.full((h, pad), 7, np.uint8)], 1)
    return SimpleNamespace(height=h, width=arr.shape[1], encoding=encoding, is_bigendian=int(bigendian),
                           step=rows.shape[1], data=rows.reshape(-1))


def test_decode_color_encodings_with_row_padding():
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    alpha = np.full((5, 7, 1), 9, np.uint8)
    cases = {
        "rgb8": rgb,
        "bgr8": rgb[..., ::-1],
        "rgba8": np.concatenate([rgb, alpha], -1),
        "bgra8": np.concatenate([rgb[..., ::-1], alpha], -1),
    }
    for enc, arr in cases.items():
        out = decode_color_image(_image_msg(arr, enc, pad=3), "/c")
        np.testing.assert_array_equal(out, rgb, err_msg=enc)
    mono = decode_color_image(_image_msg(rgb[..., 0], "mono8", pad=1), "/c")
    np.testing.assert_array_equal(mono, np.repeat(rgb[..., :1], 3, -1))


def test_decode_depth_encodings_endianness_and_invalid_values():
    mm = np.array([[0, 1000, 2345], [65535, 10, 500]], np.uint16)
    for be in (False, True):
        d = decode_depth_image(_image_msg(mm, "16UC1", pad=2, bigendian=be), "/d")
        np.testing.assert_allclose(d, mm.astype(np.float32) / 1000, rtol=0, atol=1e-6)
    m = np.array([[np.nan, 1.5, -1.0], [np.inf, 0.25, 3.0]], np.float32)
    for be in (False, True):
        d = decode_depth_image(_image_msg(m, "32FC1", pad=4, bigendian=be), "/d")
        np.testing.assert_allclose(d, [[0, 1.5, 0], [0, 0.25, 3.0]])


def test_compressed_depth_roundtrip():
    mm = np.array([[0, 1000], [4321, 800]], np.uint16)
    msg = SimpleNamespace(format="16UC1; compressedDepth png", data=np.frombuffer(encode_compressed_depth(mm, "16UC1"), np.uint8))
    np.testing.assert_allclose(decode_compressed_depth(msg, "/d"), mm / 1000.0, atol=1e-6)
    m = np.array([[0.0, 0.5], [2.0, 4.5]], np.float32)
    msg = SimpleNamespace(format="32FC1; compressedDepth", data=np.frombuffer(encode_compressed_depth(m, "32FC1"), np.uint8))
    out = decode_compressed_depth(msg, "/d")
    assert out[0, 0] == 0
    np.testing.assert_allclose(out, m, atol=2e-3)  # quantised inverse depth


def test_unsupported_and_corrupt_images_are_named():
    with pytest.raises(SourceError, match=r"unsupported colour encoding 'yuv422'.*rgb8.*bgr8"):
        decode_color_image(_image_msg(np.zeros((2, 4), np.uint8), "yuv422"), "/c")
    with pytest.raises(SourceError, match="unsupported depth encoding 'rgb8'"):
        decode_depth_image(_image_msg(np.zeros((2, 2, 3), np.uint8), "rgb8"), "/d")
    msg = SimpleNamespace(format="16UC1; compressedDepth rvl", data=np.zeros(20, np.uint8))
    with pytest.raises(SourceError, match="rvl"):
        decode_compressed_depth(msg, "/d")
    short = _image_msg(np.zeros((4, 4), np.uint16), "16UC1")
    short.data = short.data[:10]
    with pytest.raises(BadImageError, match="truncated"):
        decode_depth_image(short, "/d")


def test_intrinsics_pixel_centre_offset_and_scaling():
    K = to_curator_intrinsics(500.0, 500.0, 319.5, 239.5, (640, 480), (640, 480))
    assert (K.cx, K.cy) == (320.0, 240.0)  # centred principal point in curator's convention
    K2 = to_curator_intrinsics(500.0, 500.0, 319.5, 239.5, (640, 480), (320, 240))
    assert (K2.fx, K2.cx, K2.cy, K2.width) == (250.0, 160.0, 120.0, 320)
