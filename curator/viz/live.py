"""Log to Rerun while a stage runs (off by default: a stage's ``rerun_live: bool`` param).

A stage makes one recorder and hands it the rows it writes anyway::

    from curator.viz.live import live_recorder

    with live_recorder(ctx, params.rerun_live) as live:     # a no-op recorder when False
        for unit in ctx.pending_units(units):
            rows = ...
            with ctx.unit(unit) as out:
                out.write("frames", rows)
            live.log_frames(rows)                            # collect
            # live.log_detections(det_rows, h, w, frames=keys)  # detect; keys: (scene, episode, frame)
            # live.log_scores(score_rows)                       # score
            # live.log_map(vmap.export_sparse(0), scene_id, episode_index)  # score, once per episode

The recording goes to ``<stage_dir>/live.rrd`` (open it with ``rerun <file>``, even while it
grows) and, when the environment variable ``CURATOR_RERUN_URL`` is set (e.g.
``rerun+http://127.0.0.1:9876/proxy`` of a viewer started with ``rerun``), to that viewer too.
Entity paths and the layout are those of ``curator inspect``, so both look the same.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import rerun as rr

from curator.categories import PAPER_CATEGORIES, CategorySet
from curator.geometry import frame_pose
from curator.viz import log as vlog
from curator.viz.blueprint import build_blueprint
from curator.viz.map_data import MapView
from curator.viz.paths import EpisodePaths
from curator.viz.recording import new_recording
from curator.viz.run_data import Detection

LIVE_RRD = "live.rrd"
URL_ENV = "CURATOR_RERUN_URL"

Rows = pa.Table | pa.RecordBatch | Sequence[dict[str, Any]]


def _rows(rows: Rows) -> list[dict[str, Any]]:
    if isinstance(rows, (pa.Table, pa.RecordBatch)):
        return rows.to_pylist()
    return list(rows)


class LiveRecorder:
    """Rows in, Rerun out. With ``enabled=False`` every method returns at once."""

    def __init__(self, path: Path | None = None, url: str | None = None, enabled: bool = True, recording_id: str | None = None,
                 categories: CategorySet = PAPER_CATEGORIES):
        self.categories = categories
        self.enabled = enabled and (path is not None or url is not None)
        self.path = Path(path) if path is not None else None
        self._rec: rr.RecordingStream | None = None
        self._episodes: list[tuple[str, int]] = []  # (scene_id, episode_index) seen so far
        self._categories: dict[str, dict[int, int]] = {}  # scene -> instance id -> category
        self._positions: dict[tuple[str, int], dict[int, np.ndarray]] = {}
        if not self.enabled:
            return
        rec = new_recording(recording_id)
        sinks: list[Any] = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.path)))
        if url:
            sinks.append(rr.GrpcSink(url))
        rec.set_sinks(*sinks)
        vlog.log_static_context(rec, categories)
        self._rec = rec

    # ------------------------------------------------------------------ what stages call

    def log_instances(self, rows: Rows) -> None:
        """Ground-truth instances (collect's ``instances`` rows): lets frames show GT segmentation."""
        if self._rec is None:
            return
        for r in _rows(rows):
            self._categories.setdefault(r["scene_id"], {})[int(r["instance_id"])] = int(r["category_id"])

    def log_frames(self, rows: Rows) -> None:
        """``frames`` rows: camera pose, RGB, depth, GT segmentation, on the frame timeline."""
        if self._rec is None:
            return
        for r in _rows(rows):
            key = (r["scene_id"], int(r["episode_index"]))
            p = self._episode(key)
            vlog.log_frame(self._rec, p, r, static_pinhole=False, instance_categories=self._categories.get(r["scene_id"]))
            self._positions.setdefault(key, {})[int(r["frame_index"])] = frame_pose(r)[:3, 3]

    def log_detections(self, rows: Rows, height: int, width: int,
                       frames: Sequence[tuple[str, int, int]] = ()) -> None:
        """``detections`` rows (any number of frames): boxes and painted masks per frame.

        ``frames``: the (scene_id, episode_index, frame_index) keys the rows cover, so that frames
        with no detection are cleared too (they have no rows).
        """
        if self._rec is None:
            return
        by_frame: dict[tuple[str, int, int], list[Detection]] = {(s, int(e), int(f)): [] for s, e, f in frames}
        for r in _rows(rows):
            by_frame.setdefault((r["scene_id"], int(r["episode_index"]), int(r["frame_index"])), []).append(Detection(
                r["instance_index"], np.asarray(r["box"], np.float32), r["mask_rle"], float(r["score"]), int(r["label"]),
                np.asarray(r["probs"], np.float32)))
        for (scene, ep, frame), dets in sorted(by_frame.items()):
            vlog.log_detections(self._rec, self._episode((scene, ep)), frame, dets, height, width, self.categories)

    def log_scores(self, rows: Rows) -> None:
        """``scores`` rows: one point per frame on each score's time series."""
        if self._rec is None:
            return
        table = rows if isinstance(rows, pa.Table) else pa.Table.from_pylist(_rows(rows))
        if table.num_rows == 0:
            return
        keys = sorted(set(zip(table.column("scene_id").to_pylist(), table.column("episode_index").to_pylist())))
        for scene, ep in keys:
            mask = pc.and_(pc.equal(table.column("scene_id"), scene), pc.equal(table.column("episode_index"), ep))
            vlog.log_scores(self._rec, self._episode((scene, ep)), table.filter(mask).sort_by("frame_index"))

    def log_map(self, export: dict[str, np.ndarray], scene_id: str, episode: int,
                disagreement: np.ndarray | None = None) -> None:
        """A map as :meth:`SemanticVoxelMap.export_sparse` gives it (replaces the previous one)."""
        if self._rec is None:
            return
        m = MapView(voxel_m=float(export["voxel_m"]), corner=np.asarray(export["corner"], np.float32),
                    voxel_index=np.asarray(export["voxel_index"], np.int32),
                    class_probs=np.asarray(export["class_probs"], np.float32),
                    explored_2d=np.asarray(export["explored_2d"], bool), obstacle_2d=np.asarray(export["obstacle_2d"], bool),
                    semantic_2d=np.asarray(export["semantic_2d"], np.float32), disagreement=disagreement, source="live")
        p = self._episode((scene_id, episode))
        vlog.log_map(self._rec, p, m)
        vlog.log_topdown(self._rec, p, m, self._positions.get((scene_id, episode), {}), self.categories.colors)

    def close(self) -> None:
        if self._rec is not None:
            self._rec.flush()
            self._rec.disconnect()
            self._rec = None

    def __enter__(self) -> LiveRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _episode(self, key: tuple[str, int]) -> EpisodePaths:
        p = EpisodePaths.of(*key)
        if key not in self._episodes and self._rec is not None:
            self._episodes.append(key)
            self._rec.log(p.world, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
            self._rec.send_blueprint(build_blueprint(self._episodes))
        return p


def live_recorder(ctx: Any, enabled: bool) -> LiveRecorder:
    """The recorder a stage uses: ``<ctx.stage_dir>/live.rrd`` (+ ``$CURATOR_RERUN_URL``) when
    ``enabled``, else a no-op. ``ctx`` is the stage's StageContext."""
    if not enabled:
        return LiveRecorder(enabled=False)
    return LiveRecorder(path=Path(ctx.stage_dir) / LIVE_RRD, url=os.environ.get(URL_ENV) or None,
                        recording_id=f"live-{ctx.stage_name}", categories=ctx.categories)
