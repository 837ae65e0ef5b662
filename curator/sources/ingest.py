"""The body of the ``collect`` stage for recorded sources (``source: rosbag`` / ``tum`` / ``lerobot``).

One unit of work per recording (``rosbag-00000``, ...; a LeRobot dataset: per episode), so a killed run resumes at the first
recording it had not finished. Rows are written in batches to keep memory flat on long logs. Each
finished recording's counts are kept in the stage folder (``source-stats/<unit>.json``) so that
the summary of a resumed run still covers every recording.

Summary (stored in the manifest, printed by `curator run`)::

    {"source": "rosbag", "recordings": 2, "color_frames": 1800, "frames": 412,
     "dropped": {"no_depth": 3, "no_pose": 10, "no_intrinsics": 0, "max_fps": 1200,
                 "min_motion": 175, "max_frames": 0, "bad_image": 0},
     "per_recording": {"/data/run1.bag": {...}, ...}}
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

from curator.sources.align import SourceStats
from curator.sources.errors import SourceError
from curator.sources.lerobot import LerobotSourceParams, iter_lerobot_episode, lerobot_episodes
from curator.sources.rosbag import RosbagSourceParams, iter_rosbag_episode, rosbag_episodes
from curator.sources.tum import TumSourceParams, iter_tum_episode, tum_episodes
from curator.store.tables import atomic_write_bytes

WRITE_BATCH_ROWS = 64
STATS_DIR = "source-stats"

_SOURCES = {
    "rosbag": (RosbagSourceParams, rosbag_episodes, iter_rosbag_episode),
    "tum": (TumSourceParams, tum_episodes, iter_tum_episode),
    "lerobot": (LerobotSourceParams, lerobot_episodes, iter_lerobot_episode),
}


def collect_recordings(ctx: Any, source: str, params: RosbagSourceParams | TumSourceParams | LerobotSourceParams | None) -> dict:
    """Write the ``frames`` table of every recording named by ``params``; return the summary.

    ``ctx`` is the stage's StageContext. Raises SourceError when the params are missing or when
    not a single frame survives (with the drop counts, so the cause is visible).
    """
    if source not in _SOURCES:
        raise SourceError(f"unknown recorded source {source!r}; known: {', '.join(_SOURCES)}")
    model, list_episodes, _ = _SOURCES[source]
    if params is None:
        raise SourceError(f"source {source!r} needs its params block `{source}:` (at least `path:`)")
    if not isinstance(params, model):
        raise SourceError(f"source {source!r} needs {model.__name__}, got {type(params).__name__}")
    episodes = list_episodes(params)
    units = [f"{source}-{e.index:05d}" for e in episodes]
    stats_dir = Path(ctx.stage_dir) / STATS_DIR
    stats_dir.mkdir(parents=True, exist_ok=True)
    recordings = {u: (source, params, e, stats_dir / f"{u}.json") for u, e in zip(units, episodes)}
    list(ctx.map_units(units, ingest_recording, recordings, label="recordings"))  # each pending recording, once
    total = _merge_stats(stats_dir, units)
    summary = {"source": source, **total.as_dict(), "per_recording": total.per_recording}
    if total.kept == 0 and total.recordings == len(units):
        raise SourceError(
            f"no frame of {', '.join(str(e.path) for e in episodes)} could be used: "
            f"{total.color_frames} colour frames, dropped {dict(total.dropped)}. Check the topics, "
            "tolerance_s / pose_tolerance_s and the tf frames (python -m curator.sources FILE lists topics)."
        )
    return summary


def ingest_recording(state: None, out: Any, recording: tuple) -> int:
    """One unit: read one recording into ``frames`` rows (written in batches) and save its drop
    counts next to the shards; the number of frames kept. Runs in-process or on a Ray worker."""
    source, params, episode, stats_path = recording
    iter_episode = _SOURCES[source][2]
    stats = SourceStats()
    batch: list[dict] = []
    kept = 0
    for row in iter_episode(params, episode, stats):
        batch.append(row)
        if len(batch) >= WRITE_BATCH_ROWS:
            out.write("frames", batch)
            kept += len(batch)
            batch = []
    if batch:
        out.write("frames", batch)
        kept += len(batch)
    atomic_write_bytes(stats_path, json.dumps(stats.per_recording).encode())
    return kept


def _merge_stats(stats_dir: Path, units: list[str]) -> SourceStats:
    total = SourceStats()
    for unit in units:
        path = stats_dir / f"{unit}.json"
        if not path.exists():  # a unit committed just before a kill, before its counts were saved
            continue
        for name, rec in json.loads(path.read_text()).items():
            total.add(name, rec["color_frames"], rec["kept"], Counter(rec["dropped"]))
    return total
