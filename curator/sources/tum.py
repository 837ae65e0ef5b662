"""TUM RGB-D folders as a rollout source (source = 'tum').

A sequence folder (e.g. ``rgbd_dataset_freiburg1_xyz/``) holds::

    rgb.txt           "timestamp filename" per colour PNG (lines starting with # are comments)
    depth.txt         "timestamp filename" per 16-bit depth PNG, value / 5000 = metres
    groundtruth.txt   "timestamp tx ty tz qx qy qz qw": pose of the colour camera's optical
                      centre in the motion-capture world
    rgb/  depth/      the images

The TUM camera frame is the OpenCV optical frame (x right, y down, z forward), which is curator's
camera convention, so ``T_world_cam = [R(q) | t]`` is used as is (then ``world_transform``, if
set, on the left). The world is the motion-capture frame of the sequence; set
``world_transform`` when its up axis is not +z. Depth is registered to the colour images. The
images are used as recorded (fr1/fr2 colour images have some lens distortion; it is ignored).
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from curator.store.codecs import decode_rgb, encode_depth, encode_rgb
from curator.sources.align import SourceStats, plan_frames
from curator.store.frames import frame_row
from curator.sources.common import (
    Episode,
    IntrinsicsParams,
    RecordedSourceParams,
    discover,
    make_episodes,
    override_intrinsics,
    resize_frame,
)
from curator.sources.errors import SourceError
from curator.sources.transforms import PoseTrack

SOURCE_NAME = "tum"

# Published colour-camera calibrations of the TUM RGB-D benchmark (ROS/OpenCV convention, 640x480).
TUM_INTRINSICS: dict[str, IntrinsicsParams] = {
    "fr1": IntrinsicsParams(fx=517.3, fy=516.5, cx=318.6, cy=255.3, width=640, height=480),
    "fr2": IntrinsicsParams(fx=520.9, fy=521.0, cx=325.1, cy=249.7, width=640, height=480),
    "fr3": IntrinsicsParams(fx=535.4, fy=539.2, cx=320.1, cy=247.6, width=640, height=480),
    "ros_default": IntrinsicsParams(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480),
}


class TumSourceParams(RecordedSourceParams):
    """Ingest TUM RGB-D sequence folders into the frames table (source = 'tum')."""

    camera: Literal["auto", "fr1", "fr2", "fr3", "ros_default"] = Field(
        "auto",
        description="Which published calibration to use: 'auto' picks fr1/fr2/fr3 from the folder "
        "name (freiburg1_..., fr2_...), else 'ros_default' (525, 525, 319.5, 239.5). "
        "`intrinsics` overrides it.",
    )
    depth_scale: float = Field(5000.0, gt=0, description="Depth PNG units per metre (TUM: 5000).")
    groundtruth: str = Field("groundtruth.txt", description="Pose file inside the sequence folder.")


def is_recording(p: Path) -> bool:
    return p.is_dir() and (p / "rgb.txt").exists()


def _in_folder(p: Path) -> list[Path]:
    return sorted(c for c in p.iterdir() if is_recording(c))


def tum_episodes(params: TumSourceParams) -> list[Episode]:
    """The sequence folders named by ``params.path``, one episode each."""
    return make_episodes(params, discover(params.paths(), is_recording, _in_folder, "TUM RGB-D"))


def camera_for(folder: Path, choice: str) -> str:
    if choice != "auto":
        return choice
    m = re.search(r"(?:freiburg|fr)([123])", folder.name.lower())
    return f"fr{m.group(1)}" if m else "ros_default"


def read_list(path: Path, columns: int) -> list[list[str]]:
    """Rows of a TUM text file (comments and blank lines skipped); SourceError on a bad line."""
    if not path.exists():
        raise SourceError(f"{path}: missing (a TUM RGB-D folder has rgb.txt, depth.txt, groundtruth.txt)")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) < columns:
            raise SourceError(f"{path}:{n}: expected {columns} columns, got {len(parts)}: {line!r}")
        rows.append(parts[:columns])
    return rows


def read_groundtruth(path: Path) -> PoseTrack:
    track = PoseTrack()
    for n, row in enumerate(read_list(path, 8), 1):
        try:
            t, tx, ty, tz, qx, qy, qz, qw = map(float, row)
        except ValueError:
            raise SourceError(f"{path}: a line has a non-number: {' '.join(row)!r}") from None
        track.add(t, (tx, ty, tz), (qx, qy, qz, qw))
    return track


def _stamped_files(path: Path) -> tuple[np.ndarray, list[Path]]:
    rows = read_list(path, 2)
    try:
        times = np.asarray([float(r[0]) for r in rows], dtype=np.float64)
    except ValueError:
        raise SourceError(f"{path}: a timestamp is not a number") from None
    return times, [path.parent / r[1] for r in rows]


def iter_tum_episode(params: TumSourceParams, episode: Episode, stats: SourceStats | None = None) -> Iterator[dict]:
    """Frame rows of one TUM sequence folder."""
    folder = episode.path
    rgb_times, rgb_files = _stamped_files(folder / "rgb.txt")
    depth_times, depth_files = _stamped_files(folder / "depth.txt")
    track = read_groundtruth(folder / params.groundtruth)
    poses, pose_ok = track.sample(rgb_times, params.pose_tolerance_s, params.interpolate_pose)
    poses = params.world_matrix() @ poses
    plan = plan_frames(
        rgb_times,
        depth_times=depth_times,
        poses=poses,
        pose_ok=pose_ok,
        intrinsics_ok=np.ones(len(rgb_times), dtype=bool),
        tolerance_s=params.tolerance_s,
        max_fps=params.max_fps,
        min_translation_m=params.min_motion.translation_m,
        min_rotation_deg=params.min_motion.rotation_deg,
        max_frames=params.max_frames,
    )
    calib = params.intrinsics or TUM_INTRINSICS[camera_for(folder, params.camera)]
    reasons = Counter(plan.reasons)
    frame_index = 0
    for i in plan.kept:
        rgb_path, depth_path = rgb_files[i], depth_files[int(plan.depth_index[i])]
        for f in (rgb_path, depth_path):
            if not f.exists():
                raise SourceError(f"{f}: listed in {f.parent.parent.name}/{'rgb' if f is rgb_path else 'depth'}.txt but missing")
        data = rgb_path.read_bytes()
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        raw_depth = cv2.imdecode(np.frombuffer(depth_path.read_bytes(), np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None or raw_depth is None or raw_depth.ndim != 2:
            reasons["bad_image"] += 1
            continue
        if img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8 and data[:4] == b"\x89PNG":
            rgb_bytes, rgb_fmt = data, "png"  # already an 8-bit colour PNG: keep the file's bytes
            h, w = img.shape[:2]
        else:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            rgb_bytes, rgb_fmt = encode_rgb(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), "png"), "png"
            h, w = img.shape[:2]
        depth_m = raw_depth.astype(np.float32) / np.float32(params.depth_scale)
        if depth_m.shape != (h, w):
            depth_m = cv2.resize(depth_m, (w, h), interpolation=cv2.INTER_NEAREST)
        K = override_intrinsics(calib, (w, h))
        if params.image_size is not None and tuple(params.image_size) != (w, h):
            rgb = decode_rgb(rgb_bytes)
            rgb, depth_m, K, _ = resize_frame(rgb, depth_m, K, params.image_size)
            rgb_bytes = encode_rgb(rgb, "png")
        yield frame_row(
            source=SOURCE_NAME,
            scene_id=episode.scene_id,
            episode_index=episode.index,
            frame_index=frame_index,
            timestamp=float(rgb_times[i]),
            T_world_cam=poses[i],
            K=K,
            rgb=rgb_bytes,
            rgb_format=rgb_fmt,
            depth_png=encode_depth(depth_m),
        )
        frame_index += 1
    if stats is not None:
        stats.add(str(folder), len(rgb_times), frame_index, reasons)


def iter_tum_frames(params: TumSourceParams, stats: SourceStats | None = None) -> Iterator[dict]:
    """Frame rows (curator.store.schemas.FRAMES) of every TUM sequence named by ``params.path``."""
    for episode in tum_episodes(params):
        yield from iter_tum_episode(params, episode, stats)
