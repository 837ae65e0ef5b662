"""``detect``: run a detector over the ``frames`` table and write the ``detections`` table.

The model comes from the ``checkpoint`` param (a stage folder, a .safetensors file or a
torchvision .pt state dict; its content enters the cache key, so replacing the file reruns the
stage) or, when that is not set, from the declared ``model`` output of the one input stage of
type ``pretrain`` or ``finetune``. One unit of work per episode, so a killed run resumes at the
first episode it had not finished. The real work is curator.perception.detect.detect_batch.
"""

from __future__ import annotations

from collections import defaultdict

import pyarrow as pa
from pydantic import Field

from curator.pipeline import StageContext, StageInputError, StageParams, stage
from curator.pipeline.manifest import path_params_fingerprint

MODEL_STAGE_TYPES = ("pretrain", "finetune")


class DetectParams(StageParams):
    checkpoint: str | None = Field(
        None, description="Model path (stage folder, .safetensors or torchvision .pt); default: the pretrain/finetune input."
    )
    batch_size: int = Field(32, ge=1, description="Frames per forward pass.")
    min_size: int | None = Field(
        None, ge=16, description="torchvision checkpoints only: resize the shorter side to this (torchvision's default 800)."
    )
    score_threshold: float | None = Field(
        None, ge=0, le=1, description="Drop instances scoring below this (default: the model's own threshold)."
    )


def _model_path(ctx: StageContext, params: DetectParams):
    if params.checkpoint is not None:
        return params.checkpoint
    source = ctx.input_of_types(*MODEL_STAGE_TYPES)
    if source is None:
        raise StageInputError(
            f"stage {ctx.stage_name!r} needs a model: set params.checkpoint or add a pretrain/finetune stage to its inputs"
        )
    return source.artifact("model")


def _episode_key(scene_id: str, episode_index: int) -> str:
    return f"{scene_id}/episode-{episode_index:05d}"


@stage("detect", params=DetectParams, outputs=("detections",), version="3", needs=("frames",),
       fingerprint=path_params_fingerprint("checkpoint"))
def detect(ctx: StageContext, params: DetectParams) -> dict:
    """Run the detector over every frame: boxes, masks (RLE), scores and full class distributions."""
    from curator.perception.detect import FRAME_COLUMNS, detect_batch
    from curator.perception.loading import load_detector

    options = {"batch_size": params.batch_size}
    if params.min_size is not None:
        options["min_size"] = params.min_size
    detector = load_detector(_model_path(ctx, params), device=ctx.device, precision=ctx.precision, **options)
    if params.score_threshold is not None:
        _set_score_threshold(detector, params.score_threshold)
    frames = ctx.input_table("frames")

    # episodes in order of first appearance, and how many frames each has
    keys = frames.read(["scene_id", "episode_index"]).to_pydict()
    counts: dict[str, int] = {}
    for scene, ep in zip(keys["scene_id"], keys["episode_index"]):
        k = _episode_key(scene, ep)
        counts[k] = counts.get(k, 0) + 1
    units = list(counts)
    pending = set(units) - set(ctx.done_units)

    # stream the frames once; hand each pending episode over when all its rows have been read
    stream = frames.iter_batches(columns=FRAME_COLUMNS, batch_size=params.batch_size)
    buffers: dict[str, list[pa.Table]] = defaultdict(list)
    seen: dict[str, int] = defaultdict(int)

    def episode_frames(unit: str) -> pa.Table:
        while seen[unit] < counts[unit]:
            batch = pa.Table.from_batches([next(stream)])
            ep_keys = [_episode_key(s, e) for s, e in zip(batch["scene_id"].to_pylist(), batch["episode_index"].to_pylist())]
            for k in dict.fromkeys(ep_keys):
                seen[k] += ep_keys.count(k)
                if k in pending:
                    mask = pa.array([e == k for e in ep_keys])
                    buffers[k].append(batch.filter(mask))
        return pa.concat_tables(buffers.pop(unit))

    for unit in ctx.pending_units(units, label="episodes"):
        table = episode_frames(unit)
        with ctx.unit(unit) as out:
            for start in range(0, table.num_rows, params.batch_size):
                out.write("detections", detect_batch(detector, table.slice(start, params.batch_size)))
    n_detections = sum(s["rows"] for rec in ctx.done_units.values() for s in rec["shards"].get("detections", []))
    return {"model_id": detector.model_id, "episodes": len(units), "frames": sum(counts.values()), "detections": n_detections}


def _set_score_threshold(detector, threshold: float) -> None:
    from dataclasses import replace

    if hasattr(detector, "postprocess"):  # built-in
        detector.postprocess = replace(detector.postprocess, score_threshold=threshold)
    else:  # torchvision adapter
        detector.model.roi_heads.score_thresh = threshold
