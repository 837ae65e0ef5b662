"""Geometry conventions, written once. Every module that touches poses or pixels uses these.

World frame: x east (forward at yaw 0), y north (left), z up; metres.
Agent pose: (x, y, yaw) on the floor plane; yaw in radians, 0 faces +x, positive turns left
(counter-clockwise seen from above). ``turn_left`` adds +30 degrees.
Camera frame: OpenCV convention, x right, y down, z forward (the optical axis).
Camera pose: a 4x4 camera-to-world matrix ``T_world_cam`` (so ``p_world = T @ p_cam``).
Camera pitch: radians, positive tilts the optical axis up, negative down.
Intrinsics: fx, fy, cx, cy in pixels; pixel (u, v) has its centre at (u + 0.5, v + 0.5), so a
centred principal point is cx = W / 2, cy = H / 2. Depth images hold z-depth (distance along the
optical axis), not ray length; 0 or NaN means "no reading".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np


class Intrinsics(NamedTuple):
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def matrix(self) -> np.ndarray:
        """3x3 K matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def intrinsics_from_hfov(width: int, height: int, hfov_deg: float) -> Intrinsics:
    """Square-pixel pinhole intrinsics for a horizontal field of view, principal point centred."""
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return Intrinsics(fx=fx, fy=fx, cx=width / 2.0, cy=height / 2.0, width=width, height=height)


def camera_rotation(yaw: float, pitch: float = 0.0) -> np.ndarray:
    """3x3 rotation camera->world for a camera at ``yaw`` (about +z) tilted by ``pitch``.

    Columns are the camera's x (right), y (down) and z (forward) axes in world coordinates.
    """
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    right = np.array([sy, -cy, 0.0])
    forward = np.array([cy * cp, sy * cp, sp])
    down = np.array([sp * cy, sp * sy, -cp])
    return np.stack([right, down, forward], axis=1)


def camera_to_world(x: float, y: float, yaw: float, height: float, pitch: float = 0.0) -> np.ndarray:
    """4x4 ``T_world_cam`` for an agent at (x, y, yaw) with its camera ``height`` m above the floor."""
    T = np.eye(4)
    T[:3, :3] = camera_rotation(yaw, pitch)
    T[:3, 3] = (x, y, height)
    return T


def height_above_floor(depth: np.ndarray, K: Intrinsics, T_world_cam: np.ndarray) -> np.ndarray:
    """(H, W) z-depth -> (H, W) float32 height of each pixel's point above the floor (world z,
    the floor at z = 0), NaN where depth has no reading. The detector reads it (the HHA idea of
    RGB-D segmentation: furniture classes differ in the heights of their surfaces)."""
    h, w = depth.shape
    d = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)
    rx = (np.arange(w, dtype=np.float32) + 0.5 - K.cx) / K.fx
    ry = (np.arange(h, dtype=np.float32) + 0.5 - K.cy) / K.fy
    r = np.asarray(T_world_cam, dtype=np.float32)[2]  # world z of p_cam: r[:3] . p_cam + r[3]
    return (d * (r[0] * rx[None, :] + r[1] * ry[:, None] + r[2]) + r[3]).astype(np.float32)


def frame_pose(row: Mapping[str, Any]) -> np.ndarray:
    """4x4 camera-to-world of a frames row: ``pose_matrix`` when known, else from x, y, z, yaw."""
    if row.get("pose_matrix") is not None:
        return np.asarray(row["pose_matrix"], dtype=np.float64).reshape(4, 4)
    return camera_to_world(row["pose_x"], row["pose_y"], row["pose_yaw"], row["pose_z"])


def frame_intrinsics(row: Mapping[str, Any], width: int | None = None, height: int | None = None) -> Intrinsics:
    """Intrinsics of a frames row (fx, fy, cx, cy); the image size is the row's unless given."""
    w, h = (int(row["width"]) if width is None else width), (int(row["height"]) if height is None else height)
    return Intrinsics(float(row["fx"]), float(row["fy"]), float(row["cx"]), float(row["cy"]), w, h)


def yaw_from_matrix(T_world_cam: np.ndarray) -> float:
    """Heading (yaw) of a camera pose: the angle of its forward axis projected on the floor."""
    forward = T_world_cam[:3, 2]
    return math.atan2(forward[1], forward[0])


def unproject_depth(depth: np.ndarray, K: Intrinsics, T_world_cam: np.ndarray | None = None) -> np.ndarray:
    """(H, W) z-depth -> (H, W, 3) points, in the camera frame, or the world frame if a pose is given.

    Invalid depth (0, NaN, inf) yields NaN points.
    """
    h, w = depth.shape
    u = np.arange(w, dtype=np.float64) + 0.5
    v = np.arange(h, dtype=np.float64) + 0.5
    uu, vv = np.meshgrid(u, v)
    d = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float64)
    pts = np.stack([(uu - K.cx) / K.fx * d, (vv - K.cy) / K.fy * d, d], axis=-1)
    if T_world_cam is not None:
        pts = pts @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    return pts


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi
