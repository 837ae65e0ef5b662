"""Recorded ROS logs as a rollout source: ROS 1 .bag, ROS 2 bags (sqlite3 or MCAP), plain .mcap.

Read with ``rosbags`` (AnyReader; no ROS installation). One recording becomes one episode. A
recording is read twice: pass 1 reads the small streams (tf, odometry, CameraInfo) and only the
header stamps of the image messages, and plans which colour frames to keep (curator.sources.align);
pass 2 decodes just the kept colour frames and their depth partners.

Poses. The camera pose is ``T_world_camera`` looked up in the tf tree built from ``/tf_static``
and ``/tf`` (or, with ``pose_source: odometry``, from ``/tf_static`` plus the odometry topic, whose
messages are the edge header.frame_id -> child_frame_id). Chains are composed edge by edge; moving
edges are interpolated (or nearest) within ``pose_tolerance_s``, never extrapolated.

Camera convention. curator's camera frame is the OpenCV optical frame (x right, y down, z
forward), which is exactly the ROS optical frame of REP 103 (``*_optical_frame``), so an optical
camera frame's pose is used as is. A ROS body-convention camera frame (x forward, y left, z up,
e.g. ``camera_link``) is turned into the optical one: ``T_world_opt = T_world_body @ [R | 0]`` with
R = transforms.R_BODY_OPTICAL. ``frames.camera_axes: auto`` picks optical when the frame name
contains "optical", body otherwise.

Time. Frames are paired by their header stamps (``time_source: header``; a zero stamp falls back to
the bag's receive time), or by receive time (``time_source: bag``).
"""

from __future__ import annotations

import logging
import struct
from collections import Counter, defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import Field, model_validator

from curator.store.codecs import encode_depth, encode_rgb
from curator.sources.align import Plan, SourceStats, nearest, plan_frames
from curator.store.frames import frame_row
from curator.sources.common import (
    Episode,
    RecordedSourceParams,
    SourceModel,
    discover,
    make_episodes,
    override_intrinsics,
    resize_frame,
    to_curator_intrinsics,
)
from curator.sources.errors import SourceError
from curator.sources.images import (
    BadImageError,
    decode_color_image,
    decode_compressed_color,
    decode_compressed_depth,
    decode_depth_image,
)
from curator.sources.transforms import R_BODY_OPTICAL, TransformBuffer, make_transform

SOURCE_NAME = "rosbag"

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
ODOMETRY = "nav_msgs/msg/Odometry"


class RosbagTopics(SourceModel):
    """Topic names in the recording."""

    color: str = Field(
        "/camera/color/image_raw",
        description="Colour images: sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) or CompressedImage (JPEG/PNG).",
    )
    depth: str | None = Field(
        "/camera/aligned_depth_to_color/image_raw",
        description="Depth registered to the colour camera: Image 16UC1 (mm) / 32FC1 (m), or "
        "CompressedImage in compressedDepth format. None: no depth (every depth pixel 'no reading').",
    )
    camera_info: str | None = Field(
        "/camera/color/camera_info",
        description="sensor_msgs/CameraInfo of the colour camera (K -> fx, fy, cx, cy). None: use `intrinsics`.",
    )
    tf: str = Field("/tf", description="tf2_msgs/TFMessage with moving transforms.")
    tf_static: str = Field("/tf_static", description="tf2_msgs/TFMessage with static transforms.")
    odometry: str | None = Field(
        None, description="nav_msgs/Odometry; used for poses when pose_source is 'odometry'."
    )


class RosbagFrames(SourceModel):
    """tf frame names."""

    world: str | None = Field(
        None, description="World frame (e.g. 'map' or 'odom'). None: the root of the camera's tf tree."
    )
    camera: str | None = Field(None, description="Camera frame. None: the colour images' header.frame_id.")
    camera_axes: Literal["auto", "optical", "body"] = Field(
        "auto",
        description="Axes of the camera frame: 'optical' (z forward, x right, y down; REP 103 "
        "*_optical_frame), 'body' (x forward, y left, z up), 'auto' (optical iff the name contains 'optical').",
    )


class StaticTransform(SourceModel):
    """An extra fixed transform, e.g. the camera mount when the recording has no /tf_static."""

    parent: str = Field(description="Parent frame, e.g. 'base_link'.")
    child: str = Field(description="Child frame, e.g. 'camera_color_optical_frame'.")
    translation: tuple[float, float, float] = Field(description="Child origin in the parent frame, metres.")
    rotation: tuple[float, float, float, float] = Field(
        (0.0, 0.0, 0.0, 1.0), description="Quaternion (x, y, z, w) of the child in the parent frame."
    )


class RosbagSourceParams(RecordedSourceParams):
    """Ingest ROS 1 / ROS 2 / MCAP recordings into the frames table (source = 'rosbag')."""

    topics: RosbagTopics = Field(default_factory=RosbagTopics, description="Topic names.")
    frames: RosbagFrames = Field(default_factory=RosbagFrames, description="tf frame names.")
    pose_source: Literal["tf", "odometry"] = Field(
        "tf",
        description="'tf': /tf + /tf_static; 'odometry': the odometry topic's edge (e.g. odom -> "
        "base_link) replaces that edge of /tf; the other /tf and /tf_static edges still apply.",
    )
    static_transforms: tuple[StaticTransform, ...] = Field(
        (), description="Extra fixed transforms added to the tf tree."
    )
    depth_unit_m: float = Field(0.001, gt=0, description="Metres per unit of 16UC1 depth (0.001 = millimetres).")
    keep_compressed: bool = Field(
        True, description="Store CompressedImage JPEG/PNG bytes as they are (else re-encode as PNG)."
    )
    time_source: Literal["header", "bag"] = Field(
        "header", description="Pair frames by header stamps ('header') or by the bag's receive times ('bag')."
    )

    @model_validator(mode="after")
    def _consistent(self):
        if self.pose_source == "odometry" and not self.topics.odometry:
            raise ValueError("pose_source 'odometry' needs topics.odometry (a nav_msgs/Odometry topic)")
        if self.topics.camera_info is None and self.intrinsics is None:
            raise ValueError("set topics.camera_info or intrinsics: the frames need intrinsics")
        return self


# ---------------------------------------------------------------- discovery


def is_recording(p: Path) -> bool:
    """A ROS 1 bag, an MCAP or sqlite3 file, or a ROS 2 bag folder (with metadata.yaml)."""
    if p.is_dir():
        return (p / "metadata.yaml").exists()
    return p.suffix in (".bag", ".mcap", ".db3")


def _in_folder(p: Path) -> list[Path]:
    return sorted(c for c in p.iterdir() if is_recording(c) and not c.name.startswith("."))


def rosbag_episodes(params: RosbagSourceParams) -> list[Episode]:
    """The recordings named by ``params.path``, one episode each."""
    return make_episodes(params, discover(params.paths(), is_recording, _in_folder, "ROS bag / MCAP"))


# ---------------------------------------------------------------- reading


def _open_reader(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except FileNotFoundError as err:
        raise SourceError(f"{path}: {err}") from None
    except Exception as err:  # rosbags raises many types for damaged files
        raise SourceError(
            f"{path}: cannot open the recording ({type(err).__name__}: {err}){_repair_hint(path)}"
        ) from None
    return reader


def _repair_hint(path: Path) -> str:
    if path.suffix == ".bag":
        return "; a ROS 1 bag cut short by a crash can often be repaired with `rosbag reindex`"
    if path.suffix == ".mcap" or (path.is_dir() and any(path.glob("*.mcap"))):
        return "; a truncated MCAP file can often be repaired with `mcap recover`"
    return ""


def _messages(reader, path: Path, connections) -> Iterator[tuple[object, int, bytes]]:
    """reader.messages(), with any read failure (truncated/corrupt file) as a SourceError."""
    it = reader.messages(connections=connections)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as err:
            raise SourceError(
                f"{path}: the recording is truncated or corrupt ({type(err).__name__}: {err})"
                f"{_repair_hint(path)}"
            ) from None
        yield item


def _deserialize(reader, path: Path, raw: bytes, msgtype: str, topic: str):
    try:
        return reader.deserialize(raw, msgtype)
    except Exception as err:
        raise SourceError(f"{path}: a {msgtype} message on {topic} does not deserialize ({err})") from None


def _raw_stamp(raw: bytes, ros2: bool) -> float | None:
    """Header stamp (s) straight from the serialized bytes, without deserializing the image.

    Every message read here starts with std_msgs/Header. ROS 1: seq u32, stamp secs u32, nsecs u32.
    ROS 2 CDR: 4-byte encapsulation header (byte 1: 1 = little endian), stamp sec i32, nanosec u32.
    """
    if len(raw) < 12:
        return None
    if ros2:
        fmt = "<iI" if raw[1] & 1 else ">iI"
    else:
        fmt = "<II"
    sec, nsec = struct.unpack_from(fmt, raw, 4)
    return sec + nsec * 1e-9


def _stamp_of(msg) -> float:
    s = msg.header.stamp
    return float(s.sec) + float(s.nanosec) * 1e-9


def _topic_table(reader) -> str:
    rows = [f"  {name}  [{info.msgtype}]  {info.msgcount} msgs" for name, info in sorted(reader.topics.items())]
    return "\n".join(rows) if rows else "  (no topics)"


def describe_recording(path: str | Path) -> str:
    """Topics of a recording with their types and message counts (what `python -m curator.sources` prints)."""
    path = Path(path)
    reader = _open_reader(path)
    try:
        return f"{path}:\n{_topic_table(reader)}"
    finally:
        reader.close()


class _Stream:
    """The image messages of one topic: keys, stamps and the first message's metadata."""

    def __init__(self, topic: str, msgtype: str):
        self.topic = topic
        self.msgtype = msgtype
        self.keys: list[tuple[int, int]] = []  # (bag time ns, duplicate counter)
        self.times: list[float] = []
        self.frame_id: str | None = None
        self._dups: Counter = Counter()

    def key(self, bag_ns: int) -> tuple[int, int]:
        k = (bag_ns, self._dups[bag_ns])
        self._dups[bag_ns] += 1
        return k


class RosbagReader:
    """Ingest one recording (one episode). Use via `iter_rosbag_episode`."""

    def __init__(self, params: RosbagSourceParams, episode: Episode):
        self.p = params
        self.episode = episode
        self.path = episode.path

    # -- topic checks

    def _check_topics(self, reader) -> dict[str, list]:
        topics = reader.topics
        t = self.p.topics
        want: list[tuple[str, str, tuple[str, ...]]] = [("color", t.color, (IMAGE, COMPRESSED))]
        if t.depth:
            want.append(("depth", t.depth, (IMAGE, COMPRESSED)))
        if t.camera_info:
            want.append(("camera_info", t.camera_info, (CAMERA_INFO,)))
        if self.p.pose_source == "odometry":
            want.append(("odometry", t.odometry, (ODOMETRY,)))
        missing = [name for _, name, _ in want if name not in topics]
        if self.p.pose_source == "tf" and t.tf not in topics and t.tf_static not in topics:
            missing.append(f"{t.tf} or {t.tf_static}")
        if missing:
            raise SourceError(
                f"{self.path}: topic(s) {', '.join(repr(m) for m in missing)} not in the recording; "
                f"it has:\n{_topic_table(reader)}\nSet topics.* in the source params (e.g. "
                "collect.rosbag.topics.color) to the right names."
            )
        for role, name, types in want:
            have = topics[name].msgtype
            if have not in types:
                raise SourceError(
                    f"{self.path}: topics.{role} {name!r} has type {have}, expected {' or '.join(types)}"
                )
        conns: dict[str, list] = defaultdict(list)
        for c in reader.connections:
            conns[c.topic].append(c)
        return conns

    # -- decoding

    def _decode_color(self, msg, msgtype: str) -> tuple[np.ndarray, bytes, str]:
        topic = self.p.topics.color
        if msgtype == COMPRESSED:
            rgb, kind, data = decode_compressed_color(msg, topic)
            if self.p.keep_compressed:
                return rgb, data, kind
            return rgb, encode_rgb(rgb, "png"), "png"
        rgb = decode_color_image(msg, topic)
        return rgb, encode_rgb(rgb, "png"), "png"

    def _decode_depth(self, msg, msgtype: str) -> np.ndarray:
        topic = self.p.topics.depth
        if msgtype == COMPRESSED:
            if "compressedDepth" not in str(msg.format):
                raise SourceError(
                    f"{self.path}: depth topic {topic} carries CompressedImage format {msg.format!r}; "
                    "supported: compressedDepth (16UC1 or 32FC1, PNG)"
                )
            return decode_compressed_depth(msg, topic, self.p.depth_unit_m)
        return decode_depth_image(msg, topic, self.p.depth_unit_m)

    # -- pass 1

    def _index(self, reader, conns) -> dict:
        """Read the small streams fully and the image streams' stamps; validate the first images."""
        t, p = self.p.topics, self.p
        ros2 = reader.is2
        color = _Stream(t.color, conns[t.color][0].msgtype)
        depth = _Stream(t.depth, conns[t.depth][0].msgtype) if t.depth else None
        infos: list[tuple[float, np.ndarray, int, int]] = []
        buffer = TransformBuffer()
        names = (t.color, t.depth, t.camera_info, t.tf_static, t.tf)
        if p.pose_source == "odometry":
            names += (t.odometry,)
        selected = [c for name in names if name for c in conns.get(name, [])]
        moving: list[tuple] = []  # /tf edges, added after the loop
        odom_children: set[str] = set()
        for conn, bag_ns, raw in _messages(reader, self.path, selected):
            topic = conn.topic
            if topic in (t.color, t.depth):
                stream = color if topic == t.color else depth
                key = stream.key(bag_ns)
                stamp = _raw_stamp(raw, ros2) if p.time_source == "header" else None
                if stream.frame_id is None:  # validate the encoding early, learn the frame id
                    msg = _deserialize(reader, self.path, raw, conn.msgtype, topic)
                    stream.frame_id = str(msg.header.frame_id)
                    try:
                        if stream is color:
                            self._decode_color(msg, conn.msgtype)
                        else:
                            self._decode_depth(msg, conn.msgtype)
                    except BadImageError:
                        pass  # counted as bad_image in pass 2
                    if p.time_source == "header":
                        stamp = _stamp_of(msg)
                if not stamp:
                    stamp = bag_ns * 1e-9
                stream.keys.append(key)
                stream.times.append(stamp)
            elif topic == t.camera_info:
                msg = _deserialize(reader, self.path, raw, conn.msgtype, topic)
                K = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=np.float64)  # ROS 2 k, ROS 1 K
                stamp = _stamp_of(msg) if p.time_source == "header" else 0.0
                infos.append((stamp or bag_ns * 1e-9, K.reshape(3, 3), int(msg.width), int(msg.height)))
            elif topic in (t.tf, t.tf_static):
                msg = _deserialize(reader, self.path, raw, conn.msgtype, topic)
                for tr in msg.transforms:
                    parent, child = str(tr.header.frame_id), str(tr.child_frame_id)
                    tt, q = tr.transform.translation, tr.transform.rotation
                    if topic == t.tf_static:
                        buffer.add_static(parent, child, make_transform((tt.x, tt.y, tt.z), (q.x, q.y, q.z, q.w)))
                    else:
                        stamp = _stamp_of(tr) if p.time_source == "header" else 0.0
                        moving.append((parent, child, stamp or bag_ns * 1e-9, (tt.x, tt.y, tt.z), (q.x, q.y, q.z, q.w)))
            else:  # odometry: the edge header.frame_id -> child_frame_id
                msg = _deserialize(reader, self.path, raw, conn.msgtype, topic)
                child = str(msg.child_frame_id) or "base_link"
                odom_children.add(TransformBuffer.clean(child))
                pp, q = msg.pose.pose.position, msg.pose.pose.orientation
                stamp = _stamp_of(msg) if p.time_source == "header" else 0.0
                buffer.add(str(msg.header.frame_id), child, stamp or bag_ns * 1e-9, (pp.x, pp.y, pp.z), (q.x, q.y, q.z, q.w))
        for parent, child, stamp, tt, q in moving:  # with odometry poses, /tf still gives e.g. map -> odom
            if TransformBuffer.clean(child) not in odom_children:
                buffer.add(parent, child, stamp, tt, q)
        for st in p.static_transforms:
            buffer.add_static(st.parent, st.child, make_transform(st.translation, st.rotation))
        return {"color": color, "depth": depth, "infos": infos, "buffer": buffer}

    def _camera_poses(self, buffer: TransformBuffer, color: _Stream) -> tuple[np.ndarray, np.ndarray]:
        p = self.p
        camera = p.frames.camera or color.frame_id
        if not camera:
            raise SourceError(
                f"{self.path}: the colour images carry no header.frame_id; set source.frames.camera"
            )
        camera = TransformBuffer.clean(camera)
        if camera not in buffer.frames():
            raise SourceError(
                f"{self.path}: camera frame {camera!r} is not in the tf tree; edges in the recording: "
                f"{buffer.describe()}. Set source.frames.camera, or add the camera mount under "
                "source.static_transforms."
            )
        world = p.frames.world or buffer.root(camera)
        if world not in buffer.frames():
            raise SourceError(
                f"{self.path}: world frame {world!r} is not in the tf tree; edges: {buffer.describe()}"
            )
        T, ok = buffer.lookup(world, camera, np.asarray(color.times), p.pose_tolerance_s, p.interpolate_pose)
        axes = p.frames.camera_axes
        if axes == "body" or (axes == "auto" and "optical" not in camera.lower()):
            B = np.eye(4)
            B[:3, :3] = R_BODY_OPTICAL
            T = T @ B
        return p.world_matrix() @ T, ok

    def _plan(self, idx: dict) -> Plan:
        color, depth, infos = idx["color"], idx["depth"], idx["infos"]
        times = np.asarray(color.times, dtype=np.float64)
        poses, pose_ok = self._camera_poses(idx["buffer"], color) if len(times) else (np.zeros((0, 4, 4)), np.zeros(0, bool))
        if self.p.intrinsics is not None:
            intr_ok = np.ones(len(times), dtype=bool)
        else:
            intr_ok = np.full(len(times), bool(infos) and any(K[0, 0] > 0 for _, K, _, _ in infos))
        p = self.p
        return plan_frames(
            times,
            depth_times=None if depth is None else np.asarray(depth.times, dtype=np.float64),
            poses=poses,
            pose_ok=pose_ok,
            intrinsics_ok=intr_ok,
            tolerance_s=p.tolerance_s,
            max_fps=p.max_fps,
            min_translation_m=p.min_motion.translation_m,
            min_rotation_deg=p.min_motion.rotation_deg,
            max_frames=p.max_frames,
        )

    def _intrinsics(self, infos, stamp: float, size: tuple[int, int]):
        if self.p.intrinsics is not None:
            return override_intrinsics(self.p.intrinsics, size)
        valid = [x for x in infos if x[1][0, 0] > 0]
        i, _ = nearest(np.asarray([x[0] for x in valid]), np.asarray([stamp]), np.inf)
        _, K, w, h = valid[int(i[0])]
        return to_curator_intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], (w, h), size)

    # -- pass 2

    def frames(self, stats: SourceStats | None = None) -> Iterator[dict]:
        reader = _open_reader(self.path)
        try:
            conns = self._check_topics(reader)
            idx = self._index(reader, conns)
            plan = self._plan(idx)
            reasons = Counter(plan.reasons)
            if reasons["time_backwards"]:
                hint = " (they are header stamps: try `time_source: bag`, the bag's receive time)" if self.p.time_source == "header" else ""
                logging.getLogger(__name__).warning(
                    "%s: %d colour frame(s) dropped as time_backwards: their stamps are not later than an earlier frame's, "
                    "as after a clock reset%s", self.path, reasons["time_backwards"], hint)
            emitted = 0
            for row in self._decode(reader, conns, idx, plan, reasons):
                emitted += 1
                yield row
            if stats is not None:
                stats.add(str(self.path), len(idx["color"].times), emitted, reasons)
        finally:
            reader.close()

    def _decode(self, reader, conns, idx, plan: Plan, reasons: Counter) -> Iterator[dict]:
        """Read the kept colour frames and their depth in one pass; yield rows in colour order."""
        t = self.p.topics
        color, depth = idx["color"], idx["depth"]
        if len(plan.kept) == 0:
            return
        want_color = {color.keys[i]: int(i) for i in plan.kept}
        depths = _DepthFrames(plan, depth)
        pending: list[tuple[int, object, str]] = []  # colour frames waiting for their depth
        streams = {t.color: _Stream(t.color, color.msgtype)}
        if depth is not None:
            streams[t.depth] = _Stream(t.depth, depth.msgtype)
        selected = conns[t.color] + (conns[t.depth] if depth is not None else [])
        frame_index = 0
        for conn, bag_ns, raw in _messages(reader, self.path, selected):
            key = streams[conn.topic].key(bag_ns)
            if conn.topic == t.color:
                i = want_color.get(key)
                if i is None:
                    continue
                pending.append((i, _deserialize(reader, self.path, raw, conn.msgtype, conn.topic), conn.msgtype))
            else:
                j = depths.index_of_key.get(key)
                if j is None:
                    continue
                msg = _deserialize(reader, self.path, raw, conn.msgtype, conn.topic)
                try:
                    depths.decoded[j] = self._decode_depth(msg, conn.msgtype)
                except BadImageError:
                    depths.decoded[j] = None
            # emit, in colour order, every pending frame whose depth has been read
            while pending and depths.ready(pending[0][0]):
                i, cmsg, ctype = pending.pop(0)
                row = self._frame_row(idx, plan, i, cmsg, ctype, depths.take(i), depth is not None, frame_index, reasons)
                if row is not None:
                    frame_index += 1
                    yield row
        for _ in pending:  # depth never arrived (cannot happen for a consistent file)
            reasons["bad_image"] += 1

    def _frame_row(
        self, idx: dict, plan: Plan, i: int, cmsg, ctype: str, d: np.ndarray | None, has_depth: bool, frame_index: int,
        reasons: Counter,
    ) -> dict | None:
        """The row of kept colour frame ``i`` with its depth ``d`` (None: no depth topic, or a corrupt
        depth message); None, counted as ``bad_image``, when either image is unreadable."""
        try:
            rgb, rgb_bytes, rgb_fmt = self._decode_color(cmsg, ctype)
        except BadImageError:
            reasons["bad_image"] += 1
            return None
        if has_depth and d is None:  # its depth message was corrupt
            reasons["bad_image"] += 1
            return None
        h, w = rgb.shape[:2]
        if d is None:
            d = np.zeros((h, w), np.float32)
        elif d.shape != (h, w):  # registered depth at another resolution
            d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
        color = idx["color"]
        K = self._intrinsics(idx["infos"], color.times[i], (w, h))
        rgb, d, K, resized = resize_frame(rgb, d, K, self.p.image_size)
        if resized:
            rgb_bytes, rgb_fmt = encode_rgb(rgb, "png"), "png"
        return frame_row(
            source=SOURCE_NAME,
            scene_id=self.episode.scene_id,
            episode_index=self.episode.index,
            frame_index=frame_index,
            timestamp=color.times[i],
            T_world_cam=plan.poses[i],
            K=K,
            rgb=rgb_bytes,
            rgb_format=rgb_fmt,
            depth_png=encode_depth(d),
        )


class _DepthFrames:
    """The depth images the kept colour frames use, each kept decoded until its last user is written."""

    def __init__(self, plan: Plan, depth: _Stream | None):
        self.plan = plan
        self.present = depth is not None
        self.users: Counter = Counter()  # depth index -> kept colour frames still to write with it
        if depth is not None:
            for i in plan.kept:
                self.users[int(plan.depth_index[i])] += 1
        self.index_of_key = {depth.keys[j]: j for j in self.users} if depth is not None else {}
        self.decoded: dict[int, np.ndarray | None] = {}  # None: a corrupt message

    def ready(self, i: int) -> bool:
        """Whether colour frame ``i``'s depth has been read (always true without a depth topic)."""
        return not self.present or int(self.plan.depth_index[i]) in self.decoded

    def take(self, i: int) -> np.ndarray | None:
        """Colour frame ``i``'s depth (None without a depth topic); forgotten after its last user."""
        if not self.present:
            return None
        j = int(self.plan.depth_index[i])
        d = self.decoded.get(j)
        self.users[j] -= 1
        if self.users[j] == 0:
            self.decoded.pop(j, None)
        return d


def iter_rosbag_episode(params: RosbagSourceParams, episode: Episode, stats: SourceStats | None = None) -> Iterator[dict]:
    """Frame rows of one recording (see the module docstring)."""
    yield from RosbagReader(params, episode).frames(stats)


def iter_rosbag_frames(params: RosbagSourceParams, stats: SourceStats | None = None) -> Iterator[dict]:
    """Frame rows (curator.store.schemas.FRAMES) of every recording named by ``params.path``.

    Drop counts are added to ``stats`` (a SourceStats) as each recording finishes.
    """
    for episode in rosbag_episodes(params):
        yield from iter_rosbag_episode(params, episode, stats)
