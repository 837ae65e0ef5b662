"""What every recorded-log source shares: param blocks, recording discovery, the frame row.

Pixel convention. ROS CameraInfo K and the TUM calibration are OpenCV calibrations, in which the
centre of pixel (0, 0) sits at coordinate (0, 0). curator puts pixel centres at +0.5
(curator.geometry), so ``cx_curator = cx_ros + 0.5`` and ``cy_curator = cy_ros + 0.5``; fx and fy are
unchanged. Every intrinsics value entering from a recording or from a source config is in the
ROS/OpenCV convention and is converted here, once.
"""

from __future__ import annotations

import glob
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from pydantic import Field, field_validator

from curator.geometry import Intrinsics
from curator.strict_model import StrictModel
from curator.sources.errors import SourceError

ROS_TO_CURATOR_PIXEL_OFFSET = 0.5


class SourceModel(StrictModel):
    """Base of the source param blocks: frozen, unknown keys rejected, strict numbers."""


class IntrinsicsParams(SourceModel):
    """Pinhole intrinsics in the ROS/OpenCV convention (as in a CameraInfo K matrix)."""

    fx: float = Field(gt=0, description="Focal length x, pixels.")
    fy: float = Field(gt=0, description="Focal length y, pixels.")
    cx: float = Field(description="Principal point x, pixels, OpenCV convention (pixel 0's centre at 0).")
    cy: float = Field(description="Principal point y, pixels, OpenCV convention.")
    width: int | None = Field(
        None, ge=16, le=4096,
        description="Image width these were calibrated at; scaled to the actual image. None: the image's.",
    )
    height: int | None = Field(None, ge=16, le=4096, description="Image height these were calibrated at. None: the image's.")


class MinMotion(SourceModel):
    """Keep a frame only when the camera moved or turned enough since the previous kept one."""

    translation_m: float = Field(0.0, ge=0, description="Minimum camera translation, metres (0 = ignore).")
    rotation_deg: float = Field(0.0, ge=0, description="Minimum camera rotation, degrees (0 = ignore).")


def check_image_size(v: tuple[int, int] | None) -> tuple[int, int] | None:
    """An ``image_size`` param: None, or [width, height] with each side 16-4096 pixels."""
    if v is not None and (min(v) < 16 or max(v) > 4096):
        raise ValueError(f"image_size must be [width, height] with each side 16-4096 pixels, got {list(v)}")
    return v


def as_path_list(path: str | list[str]) -> list[str]:
    """A ``path`` param (one path or a list) as a list."""
    return [path] if isinstance(path, str) else list(path)


class RecordedSourceParams(SourceModel):
    """Fields shared by the rosbag and TUM sources."""

    path: str | list[str] = Field(
        description="Recording(s): a file or folder, a glob pattern, or a list of them. Each "
        "recording becomes one episode (episode_index in sorted order)."
    )
    scene_id: str | None = Field(
        None, description="scene_id of every frame. None: the recording's file or folder name."
    )
    tolerance_s: float = Field(
        0.02, gt=0, description="Largest colour-depth time difference for a pair, seconds."
    )
    pose_tolerance_s: float = Field(
        0.05,
        gt=0,
        description="Largest distance in time to a pose sample, seconds, or the pose stream's median "
        "sample interval when that is longer (poses are never extrapolated).",
    )
    interpolate_pose: bool = Field(
        True, description="Interpolate between the pose samples around a frame (else take the nearest)."
    )
    max_fps: float | None = Field(None, gt=0, description="Down-sample colour frames to about this rate. None: keep all.")
    min_motion: MinMotion = Field(default_factory=MinMotion, description="Minimum motion between kept frames.")
    max_frames: int | None = Field(None, ge=1, description="Keep at most this many frames per recording.")
    intrinsics: IntrinsicsParams | None = Field(
        None, description="Override the recording's intrinsics (ROS/OpenCV convention)."
    )
    image_size: tuple[int, int] | None = Field(
        None,
        description="Resize every frame to (width, height) (colour area-averaged, depth nearest, "
        "intrinsics scaled), e.g. to the detector's input size. None: keep the recorded size.",
    )
    world_transform: tuple[float, ...] | None = Field(
        None,
        description="Row-major 4x4 applied on the left of every camera pose (T_world_recordingworld), "
        "e.g. to make a recording's world z-up. None: identity.",
    )

    @field_validator("image_size")
    @classmethod
    def _possible_size(cls, v):
        return check_image_size(v)

    @field_validator("world_transform")
    @classmethod
    def _sixteen(cls, v):
        if v is not None and len(v) != 16:
            raise ValueError(f"world_transform needs 16 numbers (row-major 4x4), got {len(v)}")
        return v

    def world_matrix(self) -> np.ndarray:
        return np.eye(4) if self.world_transform is None else np.asarray(self.world_transform, float).reshape(4, 4)

    def paths(self) -> list[str]:
        return as_path_list(self.path)


@dataclass(frozen=True)
class Episode:
    """One recording = one episode of the frames table."""

    index: int
    path: Path
    scene_id: str


def scene_name(path: Path) -> str:
    """A scene id from a file or folder name: the stem, with odd characters replaced by '_'."""
    stem = path.name
    for suffix in (".bag", ".mcap", ".db3"):
        if stem.endswith(suffix):
            stem = stem[: -len(suffix)]
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", stem) or "recording"


def recording_files(paths: list[str]) -> list[str]:
    """``paths`` with their glob patterns expanded (sorted), for a recorded source's content
    fingerprint; a pattern that matches nothing stays as written."""
    return [m for p in paths for m in (sorted(glob.glob(p)) or [p])]


def discover(paths: list[str], is_recording, find_in_folder, kind: str) -> list[Path]:
    """Expand globs and folders into recordings, in the given order (globs and folders sorted)."""
    found: list[Path] = []
    for raw in paths:
        matches = sorted(glob.glob(raw)) if glob.has_magic(raw) else [raw]
        if not matches:
            raise SourceError(f"{raw}: no file matches this pattern")
        for m in matches:
            p = Path(m)
            if not p.exists():
                raise SourceError(f"{p}: no such file or folder")
            if is_recording(p):
                found.append(p)
                continue
            inside = find_in_folder(p) if p.is_dir() else []
            if not inside:
                raise SourceError(f"{p}: not a {kind} recording, and holds none")
            found.extend(inside)
    return found


def make_episodes(params: RecordedSourceParams, recordings: list[Path]) -> list[Episode]:
    return [
        Episode(index=i, path=p, scene_id=params.scene_id or scene_name(p)) for i, p in enumerate(recordings)
    ]


def to_curator_intrinsics(
    fx: float, fy: float, cx: float, cy: float, calib_size: tuple[int, int] | None, image_size: tuple[int, int]
) -> Intrinsics:
    """ROS/OpenCV intrinsics calibrated at ``calib_size`` (w, h) -> curator Intrinsics at ``image_size``."""
    w, h = image_size
    cx, cy = cx + ROS_TO_CURATOR_PIXEL_OFFSET, cy + ROS_TO_CURATOR_PIXEL_OFFSET
    if calib_size is not None and calib_size[0] > 0 and calib_size[1] > 0 and tuple(calib_size) != (w, h):
        sx, sy = w / calib_size[0], h / calib_size[1]
        fx, cx, fy, cy = fx * sx, cx * sx, fy * sy, cy * sy
    return Intrinsics(fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy), width=int(w), height=int(h))


def override_intrinsics(p: IntrinsicsParams, image_size: tuple[int, int]) -> Intrinsics:
    calib = (p.width, p.height) if p.width and p.height else None
    return to_curator_intrinsics(p.fx, p.fy, p.cx, p.cy, calib, image_size)


def resize_frame(
    rgb: np.ndarray, depth_m: np.ndarray, K: Intrinsics, size: tuple[int, int] | None
) -> tuple[np.ndarray, np.ndarray, Intrinsics, bool]:
    """Resize colour (area), depth (nearest, so no invented depths) and intrinsics to ``size``.

    Returns (rgb, depth, K, resized). In curator's pixel convention scaling is exact: the image
    edges stay at 0 and W, so fx, cx scale by W'/W and fy, cy by H'/H.
    """
    h, w = rgb.shape[:2]
    if size is None or tuple(size) == (w, h):
        return rgb, depth_m, K, False
    nw, nh = int(size[0]), int(size[1])
    sx, sy = nw / w, nh / h
    rgb = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_AREA if sx < 1 and sy < 1 else cv2.INTER_LINEAR)
    depth_m = cv2.resize(depth_m, (nw, nh), interpolation=cv2.INTER_NEAREST)
    K = Intrinsics(fx=K.fx * sx, fy=K.fy * sy, cx=K.cx * sx, cy=K.cy * sy, width=nw, height=nh)
    return rgb, depth_m, K, True
