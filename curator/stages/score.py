"""``score``: replay each episode through the 3D semantic distribution map and score every frame.

Reads ``frames`` and ``detections``, writes ``scores`` (one row per frame: u / entropy / margin /
least-confidence aggregated over the frame's objects, map disagreement KL(m_t || M_{t-1}),
coverage gain in m^2, Semantic Curiosity label inconsistency, and the objects that set u_max).
One unit of work per episode. With ``save_maps`` the final map of each episode is written to
``<stage_dir>/maps/<scene_id>/episode-XXXXX.npz`` (observed voxels only; see
SemanticVoxelMap.export_sparse). The real work is curator.scoring.episode.score_episode.

Column meanings: ``disagreement`` is the KL summed over the voxels seen before and now (nats);
``label_inconsistency`` is the number of top-down cells that became inconsistent (labelled with
a second category) at this frame; ``margin_max`` is the largest 1 - (p1 - p2).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import torch
from pydantic import Field

from curator.pipeline import StageContext, StageParams, stage
from curator.scoring.episode import DETECTION_COLUMNS, FRAME_COLUMNS, ScoreSettings, make_map, score_episode


class ScoreParams(StageParams, ScoreSettings):
    # ScoreSettings' fields (map and thresholds) are the params; these say what else to write

    save_maps: bool = Field(True, description="Write each episode's final map as a small npz in the stage folder.")
    rerun_live: bool = Field(False, description="Also log scores and each episode's map to <stage>/live.rrd while scoring.",
                             json_schema_extra={"cache": False})

    def settings(self) -> ScoreSettings:
        """The library settings these params hold."""
        return ScoreSettings(**self.model_dump(include=set(ScoreSettings.model_fields)))


def episode_unit(scene_id: str, episode_index: int) -> str:
    return f"{scene_id}/episode-{episode_index:05d}"


def _select(table: pa.Table, scene_id: str, episode_index: int) -> pa.Table:
    mask = pc.and_(pc.equal(table["scene_id"], scene_id), pc.equal(table["episode_index"], episode_index))
    return table.filter(mask)


@stage("score", params=ScoreParams, outputs=("scores",), version="1", needs=("frames", "detections"))
def score(ctx: StageContext, params: ScoreParams) -> dict:
    """Score every frame: uncertainty u / entropy / margin, 3D-map disagreement, coverage, inconsistency."""
    frames = ctx.input_table("frames").read(FRAME_COLUMNS)
    detections = ctx.input_table("detections").read(DETECTION_COLUMNS)
    episodes = list(dict.fromkeys(zip(frames["scene_id"].to_pylist(), frames["episode_index"].to_pylist())))
    units = {episode_unit(s, e): (s, e) for s, e in episodes}
    settings = params.settings()
    vmap = make_map(settings, ctx.device)
    maps_dir = ctx.stage_dir / "maps"
    from curator.viz.live import live_recorder

    live = live_recorder(ctx, params.rerun_live)
    for unit in ctx.pending_units(list(units), label="episodes"):
        scene_id, episode_index = units[unit]
        with _one_cpu_thread(ctx.device):
            rows = score_episode(
                _select(frames, scene_id, episode_index), _select(detections, scene_id, episode_index), settings, vmap
            )
        if params.save_maps:
            path = maps_dir / _safe(scene_id) / f"episode-{episode_index:05d}.npz"
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(path, **vmap.export_sparse(0))
        with ctx.unit(unit) as out:
            out.write("scores", rows)
        live.log_scores(rows)
        live.log_map(vmap.export_sparse(0), scene_id, episode_index)
    live.close()
    summary = {"episodes": len(units), "frames": frames.num_rows, "detections": detections.num_rows,
               "maps_saved": len(units) if params.save_maps else 0}
    if params.rerun_live:
        from curator.viz.recording import sdk_manifest_extra

        summary["_manifest_extra"] = sdk_manifest_extra()
    return summary


@contextmanager
def _one_cpu_thread(device: torch.device) -> Iterator[None]:
    """Replay one env on a single torch thread (CPU only), then restore the setting.

    A one-env map step is a chain of small ops: a second intra-op thread gains nothing on an idle
    machine and, on a shared one, each op waits for it to be scheduled (measured 60 ms instead
    of 2 ms per 160x120 frame with 2 threads on a loaded 2-core box).
    """
    if device.type != "cpu":
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", name)
