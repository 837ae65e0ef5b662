"""Time alignment and thinning of recorded frames, as pure functions over timestamp arrays.

A recording is planned before any image is decoded: every colour frame is paired with the nearest
depth image and a pose; frames that cannot be paired are dropped with a reason; the survivors are
thinned by frame rate and by motion. Each colour frame ends up either kept or counted under
exactly one reason, in this order (the first that applies):

    time_backwards  a stamp not later than an earlier colour frame's (a clock reset or a repeated
                    stamp; with header stamps, `time_source: bag` orders by receive time instead)
    no_depth        no depth image within `tolerance_s`
    no_pose         no pose within `pose_tolerance_s` (never extrapolated, never shifted)
    no_intrinsics   no CameraInfo (and no `intrinsics` override)
    max_fps         closer in time to the previous kept frame than 1 / max_fps
    min_motion      moved less than min_motion since the previous kept frame
    max_frames      beyond the per-recording cap
    bad_image       an image that does not decode (found while decoding, after planning)
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

DROP_REASONS = ("time_backwards", "no_depth", "no_pose", "no_intrinsics", "max_fps", "min_motion", "max_frames", "bad_image")


def nearest(ref_times: np.ndarray, query: np.ndarray, tolerance_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest ``ref_times`` entry for each query time, and whether it is within tolerance.

    ``ref_times`` need not be sorted; ties go to the earlier reference. Returns (idx, ok) with idx
    = -1 where there is no reference at all.
    """
    ref = np.asarray(ref_times, dtype=np.float64)
    q = np.asarray(query, dtype=np.float64)
    if ref.size == 0:
        return np.full(q.shape, -1, dtype=np.int64), np.zeros(q.shape, dtype=bool)
    order = np.argsort(ref, kind="stable")
    srt = ref[order]
    right = np.clip(np.searchsorted(srt, q, side="left"), 0, len(srt) - 1)
    left = np.clip(right - 1, 0, len(srt) - 1)
    pick = np.where(np.abs(q - srt[left]) <= np.abs(srt[right] - q), left, right)
    idx = order[pick]
    return idx, np.abs(ref[idx] - q) <= tolerance_s


def stamps_advance(times: np.ndarray) -> np.ndarray:
    """Mask of frames whose stamp is later than every stamp before them (in recording order).

    Frame-rate thinning and pose lookup assume time moves forward; after a clock reset every later
    frame would otherwise look "too soon" and vanish as max_fps."""
    times = np.asarray(times, dtype=np.float64)
    if len(times) == 0:
        return np.zeros(0, dtype=bool)
    before = np.concatenate([[-np.inf], np.maximum.accumulate(times)[:-1]])
    return times > before


def thin_by_rate(times: np.ndarray, max_fps: float | None) -> np.ndarray:
    """Keep-mask so that kept frames are at least about 1 / max_fps apart (first frame kept).

    A slack of half the recording's median frame interval (at most a quarter period) absorbs
    timestamp jitter: 30 Hz thinned to 10 Hz keeps every third frame, 10 Hz to 2 Hz every fifth.
    """
    times = np.asarray(times, dtype=np.float64)
    keep = np.zeros(len(times), dtype=bool)
    if max_fps is None:
        keep[:] = True
        return keep
    period = 1.0 / max_fps
    dt = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
    slack = min(0.5 * max(dt, 0.0), 0.25 * period)
    last = -np.inf
    for i, t in enumerate(times):
        if t - last >= period - slack:
            keep[i] = True
            last = t
    return keep


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of the relative rotation between two 3x3 rotations, in degrees."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def thin_by_motion(poses: np.ndarray, min_translation_m: float, min_rotation_deg: float) -> np.ndarray:
    """Keep-mask: a frame is kept when the camera moved at least ``min_translation_m`` or turned at
    least ``min_rotation_deg`` since the previous kept frame (the first frame is kept). Both 0
    disables the filter."""
    n = len(poses)
    keep = np.zeros(n, dtype=bool)
    if n == 0:
        return keep
    if min_translation_m <= 0 and min_rotation_deg <= 0:
        keep[:] = True
        return keep
    last = poses[0]
    keep[0] = True
    for i in range(1, n):
        T = poses[i]
        moved = np.linalg.norm(T[:3, 3] - last[:3, 3])
        turned = rotation_angle_deg(last[:3, :3], T[:3, :3])
        if (min_translation_m > 0 and moved >= min_translation_m) or (
            min_rotation_deg > 0 and turned >= min_rotation_deg
        ):
            keep[i] = True
            last = T
    return keep


@dataclass
class Plan:
    """Which colour frames to decode, with their partners, from `plan_frames`."""

    keep: np.ndarray  # (N,) bool over colour frames
    depth_index: np.ndarray  # (N,) index into the depth list (-1 = none)
    poses: np.ndarray  # (N, 4, 4) camera-to-world (identity where invalid)
    reasons: Counter  # drop reason -> count

    @property
    def kept(self) -> np.ndarray:
        return np.flatnonzero(self.keep)


def plan_frames(
    color_times: np.ndarray,
    *,
    depth_times: np.ndarray | None,
    poses: np.ndarray,
    pose_ok: np.ndarray,
    intrinsics_ok: np.ndarray,
    tolerance_s: float,
    max_fps: float | None = None,
    min_translation_m: float = 0.0,
    min_rotation_deg: float = 0.0,
    max_frames: int | None = None,
) -> Plan:
    """Pair, drop and thin colour frames (see the module docstring for the order of reasons).

    ``depth_times=None`` means the recording has no depth stream configured: no frame is dropped
    for depth. ``poses``/``pose_ok`` are the already looked-up camera poses per colour frame.
    """
    color_times = np.asarray(color_times, dtype=np.float64)
    n = len(color_times)
    reasons: Counter = Counter()
    alive = np.ones(n, dtype=bool)

    def drop(mask: np.ndarray, reason: str) -> None:
        nonlocal alive
        hit = alive & mask
        if hit.any():
            reasons[reason] += int(hit.sum())
        alive = alive & ~mask

    drop(~stamps_advance(color_times), "time_backwards")
    if depth_times is None:
        depth_index = np.full(n, -1, dtype=np.int64)
    else:
        depth_index, depth_ok = nearest(depth_times, color_times, tolerance_s)
        drop(~depth_ok, "no_depth")
    drop(~np.asarray(pose_ok, dtype=bool), "no_pose")
    drop(~np.asarray(intrinsics_ok, dtype=bool), "no_intrinsics")

    idx = np.flatnonzero(alive)
    rate = thin_by_rate(color_times[idx], max_fps)
    drop(np.isin(np.arange(n), idx[~rate]), "max_fps")

    idx = np.flatnonzero(alive)
    moved = thin_by_motion(poses[idx], min_translation_m, min_rotation_deg)
    drop(np.isin(np.arange(n), idx[~moved]), "min_motion")

    if max_frames is not None:
        idx = np.flatnonzero(alive)
        drop(np.isin(np.arange(n), idx[max_frames:]), "max_frames")
    return Plan(keep=alive, depth_index=depth_index, poses=poses, reasons=reasons)


@dataclass
class SourceStats:
    """Counts over all recordings of one ingestion: what was seen, kept and dropped, and why."""

    recordings: int = 0
    color_frames: int = 0
    kept: int = 0
    dropped: Counter = field(default_factory=Counter)
    per_recording: dict[str, dict] = field(default_factory=dict)

    def add(self, name: str, color_frames: int, kept: int, dropped: Counter) -> None:
        self.recordings += 1
        self.color_frames += color_frames
        self.kept += kept
        self.dropped.update(dropped)
        self.per_recording[name] = {"color_frames": color_frames, "kept": kept, "dropped": dict(dropped)}

    def as_dict(self) -> dict:
        """Flat summary for a stage's manifest: every reason present, 0 when it never happened."""
        return {
            "recordings": self.recordings,
            "color_frames": self.color_frames,
            "frames": self.kept,
            "dropped": {r: int(self.dropped.get(r, 0)) for r in DROP_REASONS},
        }
