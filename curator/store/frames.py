"""The ``frames`` table's rows: the one builder every source uses (the simulator and each recording
reader), frame keys, the file names exported frames get, and reading chosen frames back.

Frames are addressed by (scene_id, episode_index, frame_index) everywhere. Only exports give
them a file name, built from the key so that an annotator's returned file can be matched back:

    <scene_id>_e<episode:04d>_f<frame:04d>.<ext>       e.g. train-0003_e0002_f0042.png

Characters outside ``[A-Za-z0-9._-]`` in the scene id become ``-``. Imports match returned images
to frames through :func:`frame_names` (built from the frames table, not by parsing the name), so
the sanitising never has to be undone.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Iterable, Iterator, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
import pyarrow as pa

from curator.geometry import Intrinsics, yaw_from_matrix
from curator.store.tables import TableReader

KEY_COLUMNS = ("scene_id", "episode_index", "frame_index")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")


def frame_row(
    *,
    source: str,
    scene_id: str,
    episode_index: int,
    frame_index: int,
    timestamp: float,
    T_world_cam: np.ndarray | None,
    K: Intrinsics,
    rgb: bytes,
    rgb_format: str,
    depth_png: bytes,
    instance_ids: bytes | None = None,
    yaw: float | None = None,
) -> dict[str, Any]:
    """One row of the ``frames`` table (curator.store.schemas.FRAMES).

    ``T_world_cam`` None (a source without poses): position and yaw NaN, ``pose_matrix`` null.
    ``depth_png`` empty: a source without depth. ``yaw``: the pose sensor's own heading where it
    reports one (the simulator), else it is read off the matrix. ``instance_ids``: ground truth
    (16-bit PNG), only where the source knows it. ``action`` is left None for the caller."""
    T = np.full((4, 4), np.nan) if T_world_cam is None else np.asarray(T_world_cam, dtype=np.float64)
    if yaw is None:
        yaw = float("nan") if T_world_cam is None else yaw_from_matrix(T)
    return {
        "source": source,
        "scene_id": scene_id,
        "episode_index": episode_index,
        "frame_index": frame_index,
        "timestamp": float(timestamp),
        "pose_x": float(T[0, 3]),
        "pose_y": float(T[1, 3]),
        "pose_z": float(T[2, 3]),
        "pose_yaw": float(yaw),
        "pose_matrix": None if T_world_cam is None else T.reshape(-1).tolist(),
        "fx": K.fx,
        "fy": K.fy,
        "cx": K.cx,
        "cy": K.cy,
        "width": K.width,
        "height": K.height,
        "rgb": rgb,
        "rgb_format": rgb_format,
        "depth": depth_png,
        "instance_ids": instance_ids,
        "action": None,
    }


class FrameKey(NamedTuple):
    scene_id: str
    episode_index: int
    frame_index: int


def key_of(row: Mapping[str, Any]) -> FrameKey:
    """The frame key of a row of any table that carries the three key columns."""
    return FrameKey(str(row["scene_id"]), int(row["episode_index"]), int(row["frame_index"]))


def frame_stem(key: FrameKey) -> str:
    """File name of a frame without extension: ``<scene_id>_e0003_f0042``."""
    return f"{_UNSAFE.sub('-', key.scene_id)}_e{key.episode_index:04d}_f{key.frame_index:04d}"


def keys_of_table(table: pa.Table) -> list[FrameKey]:
    """Frame keys of every row of a table with the key columns, in row order."""
    cols = [table.column(c).to_pylist() for c in KEY_COLUMNS]
    return [FrameKey(s, int(e), int(f)) for s, e, f in zip(*cols)]


def frame_names(keys: Iterable[FrameKey]) -> dict[str, FrameKey]:
    """{file stem: key}; raises if two frames would get the same name (sanitised scene ids)."""
    out: dict[str, FrameKey] = {}
    for key in keys:
        stem = frame_stem(key)
        if stem in out and out[stem] != key:
            raise ValueError(f"frames {out[stem]} and {key} would both be exported as {stem!r}; rename a scene")
        out[stem] = key
    return out


def iter_frames(
    reader: TableReader,
    keys: Collection[FrameKey] | None = None,
    columns: Sequence[str] = ("width", "height", "rgb", "rgb_format"),
    batch_size: int = 256,
) -> Iterator[dict[str, Any]]:
    """Row dicts (key columns + ``columns``) of the frames whose key is in ``keys`` (all if None).

    Streams the table batch by batch; key columns are filtered first so image bytes of frames not
    asked for are never turned into Python objects.
    """
    wanted = set(keys) if keys is not None else None
    cols = list(dict.fromkeys([*KEY_COLUMNS, *columns]))
    for batch in reader.iter_batches(columns=cols, batch_size=batch_size):
        table = pa.Table.from_batches([batch])
        batch_keys = keys_of_table(table)
        if wanted is not None:
            idx = [i for i, k in enumerate(batch_keys) if k in wanted]
            if not idx:
                continue
            table = table.take(idx)
        yield from table.to_pylist()


def frame_keys(reader: TableReader) -> list[FrameKey]:
    """Every frame key of a frames table, in table order."""
    out: list[FrameKey] = []
    for batch in reader.iter_batches(columns=list(KEY_COLUMNS), batch_size=4096):
        out.extend(keys_of_table(pa.Table.from_batches([batch])))
    return out
