"""Ingest real recordings written with the rosbags writers (ROS 1 .bag, ROS 2 sqlite3 and MCAP,
plain .mcap) and check images, depth, poses, intrinsics, drop counts and errors."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pyarrow as pa
import pytest

from curator.sources import (
    IntrinsicsParams,
    RosbagSourceParams,
    SourceError,
    SourceStats,
    iter_rosbag_frames,
    rosbag_episodes,
)
from curator.sources.__main__ import main as inspect_main
from curator.sources.synthetic import SyntheticLogSpec, write_rosbag
from curator.store.codecs import decode_depth, decode_rgb
from curator.store.schemas import FRAMES


def _record(tmp_path, fmt, spec=SyntheticLogSpec(), name="run"):
    path = tmp_path / (f"{name}.bag" if fmt == "ros1" else name)
    truth = write_rosbag(path, spec, fmt="mcap" if fmt == "plain_mcap" else fmt)
    if fmt == "plain_mcap":  # a bare .mcap file, without the ROS 2 bag folder around it
        bare = tmp_path / f"{name}.mcap"
        shutil.move(str(path / f"{name}.mcap"), bare)
        shutil.rmtree(path)
        path = bare
    return path, truth


def _ingest(path, **kw):
    stats = SourceStats()
    rows = list(iter_rosbag_frames(RosbagSourceParams(path=str(path), **kw), stats))
    return rows, stats


def _by_stamp(truth, rows):
    stamps = np.array([t.stamp for t in truth])
    out = []
    for r in rows:
        i = int(np.argmin(np.abs(stamps - r["timestamp"])))
        assert abs(stamps[i] - r["timestamp"]) < 1e-6
        out.append(truth[i])
    return out


def _pose_error(T, T_ref):
    dt = float(np.linalg.norm(T[:3, 3] - T_ref[:3, 3]))
    c = (np.trace(T[:3, :3].T @ T_ref[:3, :3]) - 1) / 2
    return dt, math.degrees(math.acos(np.clip(c, -1, 1)))


CASES = [
    ("ros1", "rgb8", "16UC1", 0, False),
    ("ros1", "bgr8", "32FC1", 8, True),
    ("sqlite3", "rgba8", "16UC1", 6, True),
    ("sqlite3", "jpeg", "compressedDepth-16UC1", 0, False),
    ("mcap", "bgra8", "compressedDepth-32FC1", 0, False),
    ("mcap", "png", "32FC1", 3, False),
    ("plain_mcap", "mono8", "16UC1", 2, False),
]


@pytest.mark.parametrize("fmt,color,depth,pad,bigendian", CASES)
def test_ingest_recovers_images_depth_poses_intrinsics(tmp_path, fmt, color, depth, pad, bigendian):
    spec = SyntheticLogSpec(n_frames=12, color=color, depth=depth, row_padding=pad, bigendian=bigendian)
    path, truth = _record(tmp_path, fmt, spec)
    rows, stats = _ingest(path)
    assert len(rows) == 12 and stats.kept == 12 and sum(stats.dropped.values()) == 0
    table = pa.Table.from_pylist(rows, schema=FRAMES.schema)  # rows conform to the frames schema
    assert table.num_rows == 12
    for row, tr in zip(rows, _by_stamp(truth, rows)):
        assert row["source"] == "rosbag" and row["scene_id"] == "run" and row["episode_index"] == 0
        assert row["instance_ids"] is None
        rgb = decode_rgb(row["rgb"])
        if color == "jpeg":
            assert row["rgb_format"] == "jpeg"
            assert np.abs(rgb.astype(int) - tr.rgb).mean() < 4.0
        else:
            np.testing.assert_array_equal(rgb, tr.rgb)
        d = decode_depth(row["depth"])
        tol = 3e-3 if depth == "compressedDepth-32FC1" else 1e-3  # that format is quantised
        np.testing.assert_allclose(d, tr.depth_m, atol=tol)
        assert d[0, 0] == 0.0  # "no reading" stays 0
        dt, dr = _pose_error(np.array(row["pose_matrix"]).reshape(4, 4), tr.T_world_cam)
        assert dt < 1e-3 and dr < 0.05
        assert (row["fx"], row["fy"], row["cx"], row["cy"]) == (60.0, 58.0, 32.0, 24.0)
        assert (row["width"], row["height"]) == (64, 48)
    assert [r["frame_index"] for r in rows] == list(range(12))


def test_pose_follows_curator_camera_convention(tmp_path):
    """Independent of the writer's own math: the optical camera looks along the robot's heading,
    pitched down, with image x to the robot's right and image y pointing down."""
    spec = SyntheticLogSpec(n_frames=4, camera_pitch=-0.2)
    path, _ = _record(tmp_path, "ros1", spec)
    rows, _ = _ingest(path)
    from curator.sources.synthetic import T_map_odom, T_odom_base

    for r in rows:
        T = np.array(r["pose_matrix"]).reshape(4, 4)
        base = T_map_odom(spec, r["timestamp"]) @ T_odom_base(spec, r["timestamp"])
        heading = math.atan2(base[1, 0], base[0, 0])
        assert abs(r["pose_yaw"] - heading) < 1e-3
        forward, right, down = T[:3, 2], T[:3, 0], T[:3, 1]
        assert forward[2] == pytest.approx(math.sin(-0.2), abs=1e-6)
        np.testing.assert_allclose(right, [math.sin(heading), -math.cos(heading), 0.0], atol=1e-6)
        assert down[2] < -0.9
        assert r["pose_z"] == pytest.approx(0.8 + 0.0, abs=1e-6)  # mast height, flat floor


def test_dropped_frames_are_counted_by_reason_and_never_shifted(tmp_path):
    spec = SyntheticLogSpec(n_frames=20, withhold_depth=(3, 7), withhold_pose=(11, 15))
    path, truth = _record(tmp_path, "sqlite3", spec)
    rows, stats = _ingest(path)
    d = stats.as_dict()
    assert d["dropped"]["no_depth"] == 2 and d["dropped"]["no_pose"] == 2
    assert d["color_frames"] == 20 and d["frames"] == 16 == len(rows)
    kept = {t.index for t in _by_stamp(truth, rows)}
    assert kept == set(range(20)) - {3, 7, 11, 15}
    for row, tr in zip(rows, _by_stamp(truth, rows)):  # neighbours of the gaps keep their own pose
        dt, dr = _pose_error(np.array(row["pose_matrix"]).reshape(4, 4), tr.T_world_cam)
        assert dt < 0.01 and dr < 0.5
        np.testing.assert_allclose(decode_depth(row["depth"]), tr.depth_m, atol=1e-3)


@pytest.mark.parametrize("color", ["jpeg", "rgb8"])
def test_corrupt_images_are_counted_not_fatal(tmp_path, color):
    path, truth = _record(tmp_path, "mcap", SyntheticLogSpec(n_frames=6, color=color, corrupt_color=(0, 4)))
    rows, stats = _ingest(path)
    assert stats.dropped["bad_image"] == 2 and len(rows) == 4
    assert {t.index for t in _by_stamp(truth, rows)} == {1, 2, 3, 5}


def test_max_fps_and_min_motion_thin_frames(tmp_path):
    spec = SyntheticLogSpec(n_frames=20, still=(5, 12))
    path, truth = _record(tmp_path, "mcap", spec)
    rows, stats = _ingest(path, max_fps=5.0)
    assert len(rows) == 10 and stats.dropped["max_fps"] == 10
    rows, stats = _ingest(path, min_motion={"translation_m": 0.02, "rotation_deg": 10.0})
    assert stats.dropped["min_motion"] == 6  # frames 6..11 stand where frame 5 stood
    assert {t.index for t in _by_stamp(truth, rows)} == set(range(20)) - set(range(6, 12))
    rows, stats = _ingest(path, max_frames=4)
    assert len(rows) == 4 and stats.dropped["max_frames"] == 16


def test_odometry_pose_source(tmp_path):
    spec = SyntheticLogSpec(n_frames=8, pose="odometry")
    path, truth = _record(tmp_path, "ros1", spec)
    rows, stats = _ingest(path, pose_source="odometry", topics={"odometry": "/odom"})
    assert len(rows) == 8
    for row, tr in zip(rows, _by_stamp(truth, rows)):  # world = odom, the root of the tree
        dt, dr = _pose_error(np.array(row["pose_matrix"]).reshape(4, 4), tr.T_world_cam)
        assert dt < 1e-3 and dr < 0.05


def test_odometry_replaces_its_tf_edge_and_keeps_map_to_odom(tmp_path):
    spec = SyntheticLogSpec(n_frames=6, pose="odometry+tf")
    path, truth = _record(tmp_path, "mcap", spec)
    rows, _ = _ingest(path, pose_source="odometry", topics={"odometry": "/odom"})
    assert len(rows) == 6
    for row, tr in zip(rows, _by_stamp(truth, rows)):  # world = map, odom -> base_link from /odom
        dt, dr = _pose_error(np.array(row["pose_matrix"]).reshape(4, 4), tr.T_world_cam)
        assert dt < 1e-3 and dr < 0.05
    rows, _ = _ingest(path)  # from /tf alone, the deliberately wrong edge shows
    dt, _ = _pose_error(np.array(rows[0]["pose_matrix"]).reshape(4, 4), _by_stamp(truth, rows)[0].T_world_cam)
    assert dt > 0.5


def test_body_camera_frame_is_turned_into_optical(tmp_path):
    path, truth = _record(tmp_path, "ros1", SyntheticLogSpec(n_frames=4))
    rows, _ = _ingest(path, frames={"camera": "camera_link"})  # x forward, y left, z up
    for row, tr in zip(rows, _by_stamp(truth, rows)):
        dt, dr = _pose_error(np.array(row["pose_matrix"]).reshape(4, 4), tr.T_world_cam)
        assert dt < 1e-3 and dr < 0.05
    rows, _ = _ingest(path, frames={"world": "odom"})
    assert len(rows) == 4  # a chosen world frame works too


def test_missing_camera_info_and_override(tmp_path):
    path, _ = _record(tmp_path, "sqlite3", SyntheticLogSpec(n_frames=5, camera_info=False))
    rows, stats = _ingest(path)
    assert rows == [] and stats.dropped["no_intrinsics"] == 5
    rows, _ = _ingest(path, intrinsics=IntrinsicsParams(fx=100, fy=100, cx=63.5, cy=47.5, width=128, height=96))
    assert len(rows) == 5 and (rows[0]["fx"], rows[0]["cx"], rows[0]["cy"]) == (50.0, 32.0, 24.0)


def test_colour_only_recording(tmp_path):
    path, _ = _record(tmp_path, "ros1", SyntheticLogSpec(n_frames=3, depth=None))
    rows, _ = _ingest(path, topics={"depth": None})
    assert len(rows) == 3 and not decode_depth(rows[0]["depth"]).any()


def test_several_recordings_are_episodes(tmp_path):
    for name in ("b_run", "a_run"):
        _record(tmp_path, "ros1", SyntheticLogSpec(n_frames=3), name=name)
    eps = rosbag_episodes(RosbagSourceParams(path=str(tmp_path)))
    assert [(e.index, e.scene_id) for e in eps] == [(0, "a_run"), (1, "b_run")]
    rows, stats = _ingest(tmp_path / "*.bag", scene_id="flat")
    assert [r["episode_index"] for r in rows] == [0, 0, 0, 1, 1, 1]
    assert {r["scene_id"] for r in rows} == {"flat"} and stats.recordings == 2


# ------------------------------------------------------------------ bad input


def test_missing_topic_lists_the_topics_and_types(tmp_path):
    path, _ = _record(tmp_path, "mcap", SyntheticLogSpec(n_frames=2))
    with pytest.raises(SourceError) as err:
        _ingest(path, topics={"color": "/kinect2/qhd/image_color_rect"})
    msg = str(err.value)
    assert str(path) in msg and "/kinect2/qhd/image_color_rect" in msg
    assert "/camera/color/image_raw  [sensor_msgs/msg/Image]" in msg
    assert "/tf  [tf2_msgs/msg/TFMessage]" in msg
    with pytest.raises(SourceError, match="has type sensor_msgs/msg/CameraInfo"):
        _ingest(path, topics={"depth": "/camera/color/camera_info"})


def test_unknown_frames_are_reported_with_the_tf_tree(tmp_path):
    path, _ = _record(tmp_path, "ros1", SyntheticLogSpec(n_frames=2))
    with pytest.raises(SourceError, match=r"camera frame 'kinect2_rgb_optical_frame'.*odom -> base_link"):
        _ingest(path, frames={"camera": "kinect2_rgb_optical_frame"})


def test_unsupported_encoding_is_named(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    path = tmp_path / "yuv"
    with Writer(path, version=9) as w:
        conn = w.add_connection("/camera/color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        w.add_connection("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="cam")
        msg = T["sensor_msgs/msg/Image"](header=header, height=2, width=2, encoding="yuv422",
                                         is_bigendian=0, step=4, data=np.zeros(8, np.uint8))
        w.write(conn, 1_000_000_000, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    with pytest.raises(SourceError, match=r"unsupported colour encoding 'yuv422'; supported: rgb8, bgr8"):
        _ingest(path, topics={"depth": None})


@pytest.mark.parametrize("fmt", ["ros1", "sqlite3", "mcap"])
def test_truncated_or_corrupt_file_names_the_file(tmp_path, fmt):
    path, _ = _record(tmp_path, fmt, SyntheticLogSpec(n_frames=4))
    target = path if fmt == "ros1" else next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
    data = target.read_bytes()
    target.write_bytes(data[: len(data) // 2])
    with pytest.raises(SourceError) as err:
        _ingest(path)
    assert str(path) in str(err.value)
    garbage = tmp_path / "noise.bag"
    garbage.write_bytes(b"\x00not a bag" * 50)
    with pytest.raises(SourceError, match="noise.bag"):
        _ingest(garbage)


def test_missing_path_and_bad_params(tmp_path):
    with pytest.raises(SourceError, match="no such file"):
        _ingest(tmp_path / "nope.bag")
    with pytest.raises(ValueError, match="topics.odometry"):
        RosbagSourceParams(path="x.bag", pose_source="odometry")
    with pytest.raises(ValueError):
        RosbagSourceParams(path="x.bag", colour_topic="/c")  # unknown keys are rejected


def test_inspect_command_lists_topics(tmp_path, capsys):
    path, _ = _record(tmp_path, "ros1", SyntheticLogSpec(n_frames=2))
    assert inspect_main([str(path)]) == 0
    out = capsys.readouterr().out
    assert "/camera/aligned_depth_to_color/image_raw  [sensor_msgs/msg/Image]  2 msgs" in out
    assert inspect_main([str(tmp_path / "missing.bag")]) == 1


def test_inspect_command_on_a_missing_path_prints_one_line(tmp_path):
    import subprocess
    import sys

    missing = tmp_path / "missing.bag"
    r = subprocess.run([sys.executable, "-m", "curator.sources", str(missing)], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 1 and r.stdout == "" and "Traceback" not in r.stderr
    assert r.stderr.splitlines() == [r.stderr.strip()] and r.stderr.startswith(f"error: {missing}: no such file or folder (give ")


def test_resize_scales_images_depth_and_intrinsics(tmp_path):
    path, truth = _record(tmp_path, "ros1", SyntheticLogSpec(n_frames=2, color="jpeg"))
    rows, _ = _ingest(path, image_size=(32, 24))
    r = rows[0]
    assert r["rgb_format"] == "png" and decode_rgb(r["rgb"]).shape == (24, 32, 3)
    d = decode_depth(r["depth"])
    assert d.shape == (24, 32)
    assert set(np.round(d.ravel(), 3)) <= set(np.round(truth[0].depth_m.ravel(), 3))  # nearest: no new depths
    assert (r["fx"], r["fy"], r["cx"], r["cy"], r["width"], r["height"]) == (30.0, 29.0, 16.0, 12.0, 32, 24)


def test_frames_survive_a_round_trip_through_a_bag(tmp_path):
    """frames rows -> bag (write_frames_as_rosbag) -> frames rows gives the same frames."""
    from curator.sources.synthetic import write_frames_as_rosbag

    path, _ = _record(tmp_path, "ros1", SyntheticLogSpec(n_frames=5))
    first, _ = _ingest(path)
    write_frames_as_rosbag(first, tmp_path / "again", fmt="sqlite3")
    second, _ = _ingest(tmp_path / "again")
    assert len(second) == len(first)
    for a, b in zip(first, second):
        np.testing.assert_array_equal(decode_rgb(a["rgb"]), decode_rgb(b["rgb"]))
        np.testing.assert_array_equal(decode_depth(a["depth"]), decode_depth(b["depth"]))
        np.testing.assert_allclose(a["pose_matrix"], b["pose_matrix"], atol=1e-9)
        assert [a[k] for k in ("fx", "fy", "cx", "cy", "width", "height")] == [b[k] for k in ("fx", "fy", "cx", "cy", "width", "height")]
