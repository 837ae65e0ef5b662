"""Write frames-table rows (e.g. simulator episodes) as a LeRobot dataset, layout v3.0 or v2.1:
the tests' datasets, and a way to try ``source: lerobot`` without a robot.

The camera becomes an MP4 per file (AV1 via SVT-AV1 as LeRobot records by default, or H.264);
depth, when asked for, a 16-bit PNG ``image`` feature in millimetres; the camera pose a 7-number
feature (x y z qx qy qz qw); the intrinsics a 4-number feature (fx fy cx cy, ROS convention).
Frame i of an episode is stamped i / fps.

    write_lerobot(rows, root, version="v3.0", episodes_per_file=2)
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from curator.sources.common import ROS_TO_CURATOR_PIXEL_OFFSET
from curator.sources.transforms import matrix_to_quat
from curator.store.codecs import decode_depth, decode_rgb, encode_u16

CAMERA = "observation.images.front"
DEPTH = "observation.images.depth"
POSE = "observation.camera_pose"
INTRINSICS = "observation.camera_intrinsics"
V3_DATA = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_VIDEO = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
V2_DATA = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V2_VIDEO = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"


def write_video(path: Path, frames: Sequence[np.ndarray], fps: int, codec: str = "libsvtav1") -> None:
    """(H, W, 3) uint8 RGB frames -> an MP4 (yuv420p; frame i at i / fps)."""
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=fps)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        if codec == "libsvtav1":
            stream.options = {"preset": "12", "crf": "30"}
        for rgb in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def _features(h: int, w: int, fps: int, depth: bool, pose: bool, intrinsics: bool, codec: str) -> dict:
    scalar = lambda dtype: {"dtype": dtype, "shape": [1], "names": None}
    features = {
        CAMERA: {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                 "info": {"video.height": h, "video.width": w, "video.codec": "av1" if codec == "libsvtav1" else "h264",
                          "video.pix_fmt": "yuv420p", "video.fps": fps, "video.channels": 3, "has_audio": False}},
        "action": {"dtype": "float32", "shape": [2], "names": ["forward", "turn"]},
        "timestamp": scalar("float32"),
        "frame_index": scalar("int64"),
        "episode_index": scalar("int64"),
        "index": scalar("int64"),
        "task_index": scalar("int64"),
    }
    if depth:
        features[DEPTH] = {"dtype": "image", "shape": [h, w, 1], "names": ["height", "width", "channels"]}
    if pose:
        features[POSE] = {"dtype": "float32", "shape": [7], "names": ["x", "y", "z", "qx", "qy", "qz", "qw"]}
    if intrinsics:
        features[INTRINSICS] = {"dtype": "float32", "shape": [4], "names": ["fx", "fy", "cx", "cy"]}
    return features


def write_lerobot(rows: Sequence[dict], root: str | Path, version: Literal["v3.0", "v2.1"] = "v3.0", fps: int = 10,
                  episodes_per_file: int = 2, depth: bool = True, pose: bool = True, intrinsics: bool = True,
                  codec: str = "libsvtav1") -> dict[tuple[int, int], dict]:
    """Write ``rows`` (frames-table rows; one LeRobot episode per curator episode, renumbered
    0, 1, ... in key order) as a dataset under ``root``. Returns {(episode, frame): source row}
    so callers can find each dataset frame's original (its ground truth, for instance)."""
    root = Path(root)
    episodes: dict[tuple, list[dict]] = {}
    for r in sorted(rows, key=lambda r: (r["scene_id"], r["episode_index"], r["frame_index"])):
        episodes.setdefault((r["scene_id"], r["episode_index"]), []).append(r)
    first = decode_rgb(next(iter(episodes.values()))[0]["rgb"])
    h, w = first.shape[:2]
    origin: dict[tuple[int, int], dict] = {}
    tables, videos, meta = [], [], []
    index = 0
    for ep, (_, ep_rows) in enumerate(episodes.items()):
        cols: dict[str, list] = {k: [] for k in ("action", "timestamp", "frame_index", "episode_index", "index", "task_index")}
        if depth:
            cols[DEPTH] = []
        if pose:
            cols[POSE] = []
        if intrinsics:
            cols[INTRINSICS] = []
        frames = []
        for i, r in enumerate(ep_rows):
            origin[(ep, i)] = r
            frames.append(decode_rgb(r["rgb"]))
            cols["action"].append([0.25, 0.0])
            cols["timestamp"].append(i / fps)
            cols["frame_index"].append(i)
            cols["episode_index"].append(ep)
            cols["index"].append(index)
            cols["task_index"].append(0)
            index += 1
            if depth:
                mm = np.round(decode_depth(r["depth"], (h, w)) * 1000.0).astype(np.uint16)
                cols[DEPTH].append({"bytes": encode_u16(mm), "path": None})
            if pose:
                T = np.asarray(r["pose_matrix"], np.float64).reshape(4, 4)
                cols[POSE].append([*T[:3, 3].tolist(), *matrix_to_quat(T[:3, :3]).tolist()])
            if intrinsics:
                off = ROS_TO_CURATOR_PIXEL_OFFSET
                cols[INTRINSICS].append([r["fx"], r["fy"], r["cx"] - off, r["cy"] - off])
        tables.append(pa.table(_arrow_columns(cols)))
        videos.append(frames)
        meta.append({"episode_index": ep, "length": len(ep_rows), "tasks": ["explore the house"]})
    info = {
        "codebase_version": version, "robot_type": "curator-sim", "fps": fps, "chunks_size": 1000,
        "total_episodes": len(meta), "total_frames": index, "total_tasks": 1,
        "splits": {"train": f"0:{len(meta)}"},
        "data_path": V3_DATA if version == "v3.0" else V2_DATA,
        "video_path": V3_VIDEO if version == "v3.0" else V2_VIDEO,
        "features": _features(h, w, fps, depth, pose, intrinsics, codec),
    }
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    if version == "v3.0":
        _write_v3(root, tables, videos, meta, fps, episodes_per_file, codec)
    else:
        _write_v2(root, tables, videos, meta, fps, codec)
    return origin


def _arrow_columns(cols: dict[str, list]) -> dict[str, pa.Array]:
    out = {}
    for key, values in cols.items():
        if key in ("action", POSE, INTRINSICS):
            out[key] = pa.array(values, pa.list_(pa.float32()))
        elif key == "timestamp":
            out[key] = pa.array(values, pa.float32())
        elif key == DEPTH:
            out[key] = pa.array(values, pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
        else:
            out[key] = pa.array(values, pa.int64())
    return out


def _write_v3(root: Path, tables, videos, meta, fps: int, per_file: int, codec: str) -> None:
    rows = []
    for start in range(0, len(tables), per_file):
        file_index = start // per_file
        pq.write_table(pa.concat_tables(tables[start : start + per_file]), _mkparent(root / V3_DATA.format(chunk_index=0, file_index=file_index)))
        frames = [f for v in videos[start : start + per_file] for f in v]
        write_video(root / V3_VIDEO.format(video_key=CAMERA, chunk_index=0, file_index=file_index), frames, fps, codec)
        offset = 0
        for m in meta[start : start + per_file]:
            rows.append({**m, "data/chunk_index": 0, "data/file_index": file_index,
                         "dataset_from_index": sum(x["length"] for x in meta[: m["episode_index"]]),
                         "dataset_to_index": sum(x["length"] for x in meta[: m["episode_index"] + 1]),
                         f"videos/{CAMERA}/chunk_index": 0, f"videos/{CAMERA}/file_index": file_index,
                         f"videos/{CAMERA}/from_timestamp": offset / fps,
                         f"videos/{CAMERA}/to_timestamp": (offset + m["length"]) / fps})
            offset += m["length"]
    pq.write_table(pa.Table.from_pylist(rows), _mkparent(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"))


def _write_v2(root: Path, tables, videos, meta, fps: int, codec: str) -> None:
    lines = []
    for table, frames, m in zip(tables, videos, meta):
        fmt = {"episode_chunk": 0, "episode_index": m["episode_index"]}
        pq.write_table(table, _mkparent(root / V2_DATA.format(**fmt)))
        write_video(root / V2_VIDEO.format(video_key=CAMERA, **fmt), frames, fps, codec)
        lines.append(json.dumps(m))
    (root / "meta" / "episodes.jsonl").write_text("\n".join(lines) + "\n")


def _mkparent(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return path
