"""LeRobot datasets as a rollout source (``source: lerobot``): Parquet tables plus MP4 per camera.

Two layouts are read, told apart by ``codebase_version`` in ``meta/info.json``:

- **v3.0**: several episodes per file. ``meta/episodes/chunk-*/file-*.parquet`` has one row per
  episode: ``episode_index``, ``length``, ``data/chunk_index`` and ``data/file_index`` (which
  Parquet file of ``data_path`` holds its rows) and, per video key, ``videos/<key>/chunk_index``,
  ``videos/<key>/file_index`` and ``videos/<key>/from_timestamp`` (where the episode starts in
  that MP4 of ``video_path``). A frame's video time is ``from_timestamp + timestamp``.
- **v2.0 / v2.1**: a file per episode. ``meta/episodes.jsonl`` lists ``episode_index`` and
  ``length``; ``data_path`` and ``video_path`` are formatted with ``episode_chunk`` (episode //
  ``chunks_size``), ``episode_index`` and ``video_key``; a frame's video time is its ``timestamp``.

``info.json``'s ``features`` say what each key is: ``video`` (an MP4 per camera, decoded with
PyAV: AV1, H.264, ...), ``image`` (encoded images in the Parquet rows) or a numeric array.

What a frame gets: the RGB of the camera ``camera``; depth from the feature ``depth`` (a 16-bit
image or numeric array, divided by ``depth_scale`` to metres; an 8-bit depth video is coarse) or
none; the camera pose from the feature ``pose`` (7 numbers x y z qx qy qz qw, or 16: a row-major
4x4 camera-to-world, OpenCV optical axes as everywhere in curator) or none; intrinsics from
``intrinsics`` (ROS/OpenCV convention) or the feature ``intrinsics_key`` (4 numbers fx fy cx cy,
or 9: K row-major) or none. A frame without depth stores an empty ``depth``; without a pose its
``pose_matrix`` is null; without intrinsics fx = fy = 0. ``score`` then scores u, entropy and
margin without the 3D map, and says so.

Each episode is one curator episode: scene_id is the dataset folder's name (or ``scene_id``),
episode_index and frame_index are the dataset's own, timestamp is the dataset's ``timestamp``.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import Field, field_validator

from curator.geometry import Intrinsics
from curator.sources.align import SourceStats
from curator.store.frames import frame_row
from curator.sources.common import (
    IntrinsicsParams,
    SourceModel,
    as_path_list,
    check_image_size,
    override_intrinsics,
    resize_frame,
    scene_name,
    to_curator_intrinsics,
)
from curator.sources.errors import SourceError
from curator.sources.transforms import make_transform
from curator.store.codecs import encode_depth, encode_rgb

SOURCE_NAME = "lerobot"
INFO = Path("meta") / "info.json"
V2_EPISODES = Path("meta") / "episodes.jsonl"
V3_EPISODES = Path("meta") / "episodes"
VERSIONS = ("v2.0", "v2.1", "v3.0")


class LerobotSourceParams(SourceModel):
    """Read LeRobot datasets (layouts v3.0 and v2.x) into the frames table (source = 'lerobot')."""

    path: str | list[str] = Field(description="Dataset folder(s) holding meta/info.json (a list reads several).")
    camera: str = Field(description="The colour camera's feature key, e.g. observation.images.front "
                                    "(python -m curator.sources DATASET lists them).")
    depth: str | None = Field(None, description="Feature key of a depth image registered to the camera (16-bit image, "
                                                "numeric array, or a depth video); None: no depth.")
    depth_scale: float = Field(1000.0, gt=0, description="Depth units per metre (1000: millimetres).")
    pose: str | None = Field(None, description="Feature key of the camera-to-world pose: 7 numbers (x y z qx qy qz qw) "
                                               "or 16 (row-major 4x4), OpenCV optical axes; None: no pose.")
    intrinsics: IntrinsicsParams | None = Field(None, description="The camera's intrinsics (ROS/OpenCV convention).")
    intrinsics_key: str | None = Field(None, description="Feature key of per-frame intrinsics: 4 numbers (fx fy cx cy) "
                                                         "or 9 (K row-major), ROS/OpenCV convention.")
    episodes: list[int] | None = Field(None, description="Episode indices to read (default: all), e.g. to hold some out.")
    scene_id: str | None = Field(None, description="scene_id of every frame. None: the dataset folder's name.")
    max_fps: float | None = Field(None, gt=0, description="Down-sample each episode to about this rate. None: every frame.")
    max_frames: int | None = Field(None, ge=1, description="Keep at most this many frames per episode.")
    tolerance_s: float | None = Field(None, gt=0, description="Largest distance between a frame's time and the video "
                                                              "frame decoded for it, seconds (default: half a frame).")
    image_size: tuple[int, int] | None = Field(None, description="Resize every frame to (width, height) (e.g. the "
                                                                 "detector's input size). None: keep the recorded size.")

    @field_validator("image_size")
    @classmethod
    def _possible_size(cls, v):
        return check_image_size(v)

    def paths(self) -> list[str]:
        return as_path_list(self.path)


@dataclass(frozen=True)
class Dataset:
    """A dataset folder and its meta/info.json."""

    root: Path
    info: dict

    @property
    def version(self) -> str:
        return str(self.info["codebase_version"])

    @property
    def fps(self) -> float:
        return float(self.info["fps"])

    def feature(self, key: str, role: str) -> dict:
        features = self.info["features"]
        if key not in features:
            raise SourceError(f"{self.root / INFO}: no feature {key!r} (the {role}); features: {', '.join(features)}")
        return features[key]

    def video_keys(self) -> list[str]:
        return [k for k, f in self.info["features"].items() if f.get("dtype") == "video"]


@dataclass(frozen=True)
class LerobotEpisode:
    """One episode of a dataset: where its rows and its videos are."""

    index: int
    """Position among every episode read (names the collect unit)."""
    path: Path
    """The dataset folder."""
    scene_id: str
    episode_index: int
    length: int
    data_file: Path
    videos: dict[str, tuple[Path, float]] = field(default_factory=dict)
    """Video key -> (MP4 file, time in it where the episode starts)."""


def read_dataset(root: Path) -> Dataset:
    """meta/info.json of ``root``, checked for the keys this reader uses."""
    path = root / INFO
    if not path.is_file():
        raise SourceError(f"{root}: not a LeRobot dataset (no {INFO}); point `path` at the folder holding meta/")
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise SourceError(f"{path}: not valid JSON ({exc})") from None
    for key in ("codebase_version", "fps", "features", "data_path"):
        if key not in info:
            raise SourceError(f"{path}: no {key!r} key (a LeRobot info.json has codebase_version, fps, features, data_path)")
    if str(info["codebase_version"]) not in VERSIONS:
        raise SourceError(f"{path}: codebase_version {info['codebase_version']!r} is not one this reader knows ({', '.join(VERSIONS)})")
    return Dataset(root, info)


def _v2_episodes(ds: Dataset) -> list[tuple[int, int, Path, dict[str, tuple[Path, float]]]]:
    path = ds.root / V2_EPISODES
    if not path.is_file():
        raise SourceError(f"{ds.root}: layout {ds.version} needs {V2_EPISODES} (one JSON line per episode)")
    chunks = int(ds.info.get("chunks_size", 1000))
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            ep, length = int(rec["episode_index"]), int(rec["length"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise SourceError(f"{path}:{n}: an episode line needs episode_index and length ({type(exc).__name__}: {exc})") from None
        fmt = {"episode_chunk": ep // chunks, "episode_index": ep}
        data = ds.root / ds.info["data_path"].format(**fmt)
        videos = {key: (ds.root / ds.info["video_path"].format(video_key=key, **fmt), 0.0)
                  for key in ds.video_keys()} if "video_path" in ds.info else {}
        out.append((ep, length, data, videos))
    return out


def _v3_episodes(ds: Dataset) -> list[tuple[int, int, Path, dict[str, tuple[Path, float]]]]:
    files = sorted((ds.root / V3_EPISODES).glob("chunk-*/file-*.parquet"))
    if not files:
        raise SourceError(f"{ds.root}: layout v3.0 needs {V3_EPISODES}/chunk-*/file-*.parquet (the episodes table)")
    out = []
    for f in files:
        table = pq.read_table(f)
        need = ["episode_index", "length", "data/chunk_index", "data/file_index"]
        for key in ds.video_keys():
            need += [f"videos/{key}/chunk_index", f"videos/{key}/file_index", f"videos/{key}/from_timestamp"]
        missing = [c for c in need if c not in table.column_names]
        if missing:
            raise SourceError(f"{f}: no column(s) {', '.join(missing)} (the v3.0 episodes table locates rows and videos with them)")
        for rec in table.select(need).to_pylist():
            data = ds.root / ds.info["data_path"].format(chunk_index=rec["data/chunk_index"], file_index=rec["data/file_index"])
            videos = {key: (ds.root / ds.info["video_path"].format(video_key=key, chunk_index=rec[f"videos/{key}/chunk_index"],
                                                                     file_index=rec[f"videos/{key}/file_index"]),
                            float(rec[f"videos/{key}/from_timestamp"])) for key in ds.video_keys()}
            out.append((int(rec["episode_index"]), int(rec["length"]), data, videos))
    return sorted(out, key=lambda e: e[0])


def _dataset_roots(params: LerobotSourceParams) -> list[Path]:
    import glob

    roots = []
    for raw in params.paths():
        matches = sorted(glob.glob(raw)) if glob.has_magic(raw) else [raw]
        if not matches:
            raise SourceError(f"{raw}: no folder matches this pattern")
        for m in matches:
            if not Path(m).exists():
                raise SourceError(f"{m}: no such folder")
            roots.append(Path(m))
    return roots


def lerobot_episodes(params: LerobotSourceParams) -> list[LerobotEpisode]:
    """Every episode named by ``params`` (datasets in order, episodes by index), checked against
    the features the params name."""
    episodes: list[LerobotEpisode] = []
    for root in _dataset_roots(params):
        ds = read_dataset(root)
        camera = ds.feature(params.camera, "camera")
        if camera.get("dtype") not in ("video", "image"):
            raise SourceError(f"{root / INFO}: feature {params.camera!r} is {camera.get('dtype')!r}, not a video or image camera")
        for key, role in ((params.depth, "depth"), (params.pose, "pose"), (params.intrinsics_key, "intrinsics")):
            if key is not None:
                ds.feature(key, role)
        found = _v3_episodes(ds) if ds.version == "v3.0" else _v2_episodes(ds)
        if params.episodes is not None:
            known = {e[0] for e in found}
            unknown = sorted(set(params.episodes) - known)
            if unknown:
                raise SourceError(f"{root}: episodes {unknown} are not in the dataset (it has {len(known)}: "
                                  f"{min(known)}..{max(known)})" if known else f"{root}: the dataset lists no episode")
            found = [e for e in found if e[0] in set(params.episodes)]
        scene = params.scene_id or scene_name(root)
        for ep, length, data, videos in found:
            episodes.append(LerobotEpisode(len(episodes), root, scene, ep, length, data, videos))
    return episodes


# -- reading an episode --------------------------------------------------------------------------


def _episode_rows(ep: LerobotEpisode, columns: list[str]) -> pa.Table:
    if not ep.data_file.is_file():
        raise SourceError(f"{ep.data_file}: missing (episode {ep.episode_index} of {ep.path})")
    schema = pq.read_schema(ep.data_file)
    missing = [c for c in columns if c not in schema.names]
    if missing:
        raise SourceError(f"{ep.data_file}: no column(s) {', '.join(missing)} (episode {ep.episode_index})")
    table = pq.read_table(ep.data_file, columns=columns, filters=[("episode_index", "=", ep.episode_index)])
    return table.sort_by("frame_index")


def _keep(timestamps: np.ndarray, max_fps: float | None, max_frames: int | None) -> tuple[list[int], Counter]:
    """Rows kept by the rate cap (a frame at least 1/max_fps after the last kept) and the count
    cap, and how many each dropped."""
    kept: list[int] = []
    dropped: Counter = Counter()
    last = -np.inf
    for t in timestamps:
        if max_fps is not None and t - last < 1.0 / max_fps - 1e-6:
            dropped["max_fps"] += 1
        elif max_frames is not None and len(kept) >= max_frames:
            dropped["max_frames"] += 1
        else:
            kept.append(len(kept) + sum(dropped.values()))
            last = t
    return kept, dropped


def decode_video_frames(path: Path, times: list[float], tolerance_s: float, gray: bool = False) -> list[np.ndarray | None]:
    """The frames of ``path`` nearest to each of ``times`` (seconds, ascending) as (H, W, 3) uint8
    RGB (or (H, W) uint8 with ``gray``); None where no frame lies within ``tolerance_s``."""
    import av

    if not path.is_file():
        raise SourceError(f"{path}: missing video file")
    out: list[np.ndarray | None] = [None] * len(times)
    best = [np.inf] * len(times)
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            if times:
                container.seek(max(0, int((times[0] - tolerance_s) / stream.time_base)), stream=stream, backward=True)
            j = 0
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                t = float(frame.pts * stream.time_base)
                while j < len(times) and t > times[j] + tolerance_s:
                    j += 1
                if j >= len(times):
                    break
                for k in range(j, len(times)):
                    if times[k] - tolerance_s > t:
                        break
                    if abs(t - times[k]) < best[k]:
                        best[k] = abs(t - times[k])
                        out[k] = frame.to_ndarray(format="gray" if gray else "rgb24")
    except av.error.FFmpegError as exc:
        raise SourceError(f"{path}: cannot decode the video ({exc})") from None
    return out


def _image_cell(value, where: str, unchanged: bool) -> np.ndarray | None:
    """An ``image`` feature's cell ({"bytes": ..., "path": ...}) decoded; None when undecodable."""
    data = value.get("bytes") if isinstance(value, dict) else value
    if not data:
        raise SourceError(f"{where}: the image cell holds no bytes (images stored as paths are not read)")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED if unchanged else cv2.IMREAD_COLOR)
    if img is None:
        return None
    return img if unchanged else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _pose(value, where: str) -> np.ndarray:
    v = np.asarray(value, np.float64).reshape(-1)
    if v.size == 16:
        return v.reshape(4, 4)
    if v.size == 7:
        return make_transform(v[:3], v[3:])
    raise SourceError(f"{where}: a pose needs 7 numbers (x y z qx qy qz qw) or 16 (4x4), got {v.size}")


def _intrinsics(value, where: str, image_size: tuple[int, int]) -> Intrinsics:
    v = np.asarray(value, np.float64).reshape(-1)
    if v.size == 9:
        v = v[[0, 4, 2, 5]]
    elif v.size != 4:
        raise SourceError(f"{where}: intrinsics need 4 numbers (fx fy cx cy) or 9 (K), got {v.size}")
    return to_curator_intrinsics(*v, None, image_size)


def _no_intrinsics(w: int, h: int) -> Intrinsics:
    return Intrinsics(fx=0.0, fy=0.0, cx=w / 2, cy=h / 2, width=w, height=h)


def iter_lerobot_episode(params: LerobotSourceParams, episode: LerobotEpisode, stats: SourceStats | None = None) -> Iterator[dict]:
    """Frame rows (curator.store.schemas.FRAMES) of one LeRobot episode."""
    ds = read_dataset(episode.path)
    camera = ds.feature(params.camera, "camera")
    columns = ["episode_index", "frame_index", "timestamp"]
    columns += [k for k in (params.pose, params.intrinsics_key) if k is not None]
    depth_kind = ds.feature(params.depth, "depth").get("dtype") if params.depth else None
    for key, kind in ((params.camera, camera["dtype"]), (params.depth, depth_kind)):
        if key is not None and kind != "video":
            columns.append(key)
    rows = _episode_rows(episode, list(dict.fromkeys(columns)))
    timestamps = np.asarray(rows.column("timestamp").to_pylist(), np.float64)
    kept, reasons = _keep(timestamps, params.max_fps, params.max_frames)
    tolerance = params.tolerance_s or 0.5 / ds.fps
    where = f"{episode.data_file} episode {episode.episode_index}"

    def video(key: str, gray: bool = False) -> list[np.ndarray | None]:
        if key not in episode.videos:
            raise SourceError(f"{ds.root}: no video located for feature {key!r} in episode {episode.episode_index}")
        path, start = episode.videos[key]
        return decode_video_frames(path, [start + float(timestamps[i]) for i in kept], tolerance, gray)

    rgbs = video(params.camera) if camera["dtype"] == "video" else [
        _image_cell(rows.column(params.camera)[i].as_py(), where, False) for i in kept]
    depths: list[np.ndarray | None] | None = None
    if params.depth is not None:
        if depth_kind == "video":
            depths = [None if d is None else d.astype(np.float32) for d in video(params.depth, gray=True)]
        elif depth_kind == "image":
            depths = [_image_cell(rows.column(params.depth)[i].as_py(), where, True) for i in kept]
        else:
            shape = ds.feature(params.depth, "depth").get("shape")
            depths = [np.asarray(rows.column(params.depth)[i].as_py(), np.float32).reshape(shape[:2]) for i in kept]
    frame_index = rows.column("frame_index").to_pylist()
    written = 0
    for n, i in enumerate(kept):
        rgb = rgbs[n]
        if rgb is None:  # no video frame within tolerance_s of the row's time, or an undecodable image
            reasons["bad_image"] += 1
            continue
        h, w = rgb.shape[:2]
        depth_m = None
        if depths is not None:
            if depths[n] is None:
                reasons["no_depth"] += 1
                continue
            depth_m = np.asarray(depths[n], np.float32).reshape(depths[n].shape[:2]) / np.float32(params.depth_scale)
            if depth_m.shape != (h, w):
                depth_m = cv2.resize(depth_m, (w, h), interpolation=cv2.INTER_NEAREST)
        if params.intrinsics is not None:
            K = override_intrinsics(params.intrinsics, (w, h))
        elif params.intrinsics_key is not None:
            K = _intrinsics(rows.column(params.intrinsics_key)[i].as_py(), where, (w, h))
        else:
            K = _no_intrinsics(w, h)
        T = _pose(rows.column(params.pose)[i].as_py(), where) if params.pose is not None else None
        if params.image_size is not None and tuple(params.image_size) != (w, h):
            rgb, resized_depth, K2, _ = resize_frame(rgb, depth_m if depth_m is not None else np.zeros((h, w), np.float32),
                                                     K, params.image_size)
            depth_m = resized_depth if depth_m is not None else None
            K = K2 if K.fx > 0 else _no_intrinsics(*params.image_size)
        yield frame_row(
            source=SOURCE_NAME, scene_id=episode.scene_id, episode_index=episode.episode_index, frame_index=int(frame_index[i]), timestamp=float(timestamps[i]),
            T_world_cam=T, K=K, rgb=encode_rgb(rgb, "png"), rgb_format="png",
            depth_png=b"" if depth_m is None else encode_depth(depth_m),
        )
        written += 1
    if stats is not None:
        stats.add(f"{episode.path}#episode-{episode.episode_index}", len(timestamps), written, reasons)


def describe_dataset(root: str | Path) -> str:
    """A dataset's layout, fps, episodes and features (what `python -m curator.sources` prints)."""
    ds = read_dataset(Path(root))
    lines = [f"{ds.root}: LeRobot {ds.version}, {ds.fps:g} fps, {ds.info.get('total_episodes', '?')} episodes, "
             f"{ds.info.get('total_frames', '?')} frames", "features:"]
    for key, f in ds.info["features"].items():
        lines.append(f"  {key:<40} {f.get('dtype', '?'):<8} {f.get('shape', '')}")
    return "\n".join(lines)
