"""``score``: replay each episode through the 3D semantic distribution map and score every frame.

Reads ``frames`` and ``detections``, writes ``scores`` (one row per frame: u / entropy / margin /
least-confidence aggregated over the frame's objects, map disagreement KL(m_t || M_{t-1}),
coverage gain in m^2, Semantic Curiosity label inconsistency, and the objects that set u_max).
One unit of work per episode (``executor: ray`` runs them on a pool of workers, each with its own
map). With ``save_maps`` the final map of each episode is written to
``<stage_dir>/maps/<scene_id>/episode-XXXXX.npz`` (observed voxels only; see
SemanticVoxelMap.export_sparse). The real work is curator.scoring.episode.score_episode.

Column meanings: ``disagreement`` is the KL summed over the voxels seen before and now (nats);
``label_inconsistency`` is the number of top-down cells that became inconsistent (labelled with
a second category) at this frame; ``margin_max`` is the largest 1 - (p1 - p2).
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial

import numpy as np
import torch
from pydantic import Field

from curator.pipeline import StageContext, StageParams, follows_categories, stage
from curator.pipeline.executor import UnitOutput
from curator.store.tables import RowSlice, TableReader
from curator.scoring.episode import DETECTION_COLUMNS, FRAME_COLUMNS, ScoreSettings, make_map, missing_map_inputs, score_episode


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


@stage("score", params=ScoreParams, outputs=("scores",), version="3", needs=("frames", "detections"), distributed=True,
       categories=follows_categories)
def score(ctx: StageContext, params: ScoreParams) -> dict:
    """Score every frame: uncertainty u / entropy / margin, 3D-map disagreement, coverage, inconsistency."""
    from curator.viz.live import live_recorder

    frames, detections = ctx.input_table("frames"), ctx.input_table("detections")
    keys = ["scene_id", "episode_index"]
    frame_slices, detection_slices = frames.slices_by(keys), detections.slices_by(keys)
    none_detected = TableReader(detections.stage_dir, detections.table, [])  # an episode without a single detection
    episodes = {episode_unit(*key): (rows, detection_slices.get(key) or RowSlice(none_detected, tuple(keys), key))
                for key, rows in frame_slices.items()}
    settings = params.settings()
    work = partial(score_one_episode, settings=settings, save_maps=params.save_maps, return_map=params.rerun_live)
    live = live_recorder(ctx, params.rerun_live)
    setup = partial(worker_map, settings, ctx.settings.device, ctx.categories.num_classes)
    for unit, sparse_map in ctx.map_units(list(episodes), work, episodes, setup=setup, label="episodes"):
        live.log_scores(ctx.unit_table(unit, "scores"))
        if sparse_map is not None:
            scene_id, episode_index = episodes[unit][0].values
            live.log_map(sparse_map, scene_id, episode_index)
    live.close()
    unmapped = episodes_without_map(frames)
    summary = {"episodes": len(episodes), "frames": frames.num_rows, "detections": detections.num_rows,
               "maps_saved": len(episodes) - len(unmapped) if params.save_maps else 0}
    if unmapped:
        reasons = Counter(unmapped.values())
        summary["episodes_without_map"] = len(unmapped)
        summary["report"] = (f"{ctx.stage_name}: {len(unmapped)} of {len(episodes)} episodes scored without the 3D map "
                             f"({', '.join(f'{n} {r}' for r, n in sorted(reasons.items()))}): u, entropy and margin per "
                             "frame only; disagreement, coverage and inconsistency are 0 there")
    if params.rerun_live:
        from curator.viz.recording import sdk_manifest_extra

        summary["_manifest_extra"] = sdk_manifest_extra()
    return summary


def episodes_without_map(frames: TableReader) -> dict[str, str]:
    """Episode unit -> why it has no 3D map (curator.scoring.episode.map_gap), for the episodes
    whose frames lack depth, pose or intrinsics; streams the table without decoding images."""
    from curator.scoring.episode import MAP_INPUT_COLUMNS, map_gap, map_input_flags

    seen: dict[tuple, list[bool]] = {}  # episode -> [every depth empty, some pose NaN, some fx <= 0]
    for batch in frames.iter_batches(columns=["scene_id", "episode_index", *MAP_INPUT_COLUMNS], batch_size=1024):
        flags_of_frames = zip(batch.column("scene_id").to_pylist(), batch.column("episode_index").to_pylist(),
                              *map_input_flags(batch))
        for scene, ep, no_depth, no_pose, no_k in flags_of_frames:
            flags = seen.setdefault((scene, ep), [True, False, False])
            flags[0] &= bool(no_depth)
            flags[1] |= bool(no_pose)
            flags[2] |= bool(no_k)
    gaps = {episode_unit(*key): map_gap(*flags) for key, flags in seen.items()}
    return {unit: gap for unit, gap in gaps.items() if gap is not None}


def worker_map(settings: ScoreSettings, device: str, num_classes: int):
    """A worker's voxel map (its setup), one channel per category, reset at each episode; ``device``
    resolves where it runs."""
    from curator.device import resolve_device

    return make_map(settings, resolve_device(device), num_classes)


def score_one_episode(vmap, out: UnitOutput, rows: tuple[RowSlice, RowSlice], settings: ScoreSettings, save_maps: bool,
                      return_map: bool) -> dict | None:
    """One unit: replay one episode's frames and detections through the map and write its scores;
    the final map (sparse) when asked for, else None. Runs in-process or on a Ray worker."""
    frame_rows, detection_rows = rows
    with _one_cpu_thread(vmap.device):
        frames = frame_rows.read(FRAME_COLUMNS)
        scores = score_episode(frames, detection_rows.read(DETECTION_COLUMNS), settings, vmap)
    mapped = len(scores) > 0 and missing_map_inputs(frames) is None
    sparse = vmap.export_sparse(0) if (save_maps or return_map) and mapped else None
    if save_maps and sparse is not None:
        scene_id, episode_index = frame_rows.values
        path = out.spec.stage_dir / "maps" / _safe(scene_id) / f"episode-{episode_index:05d}.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **sparse)
    out.write("scores", scores)
    return sparse if return_map else None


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
