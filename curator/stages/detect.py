"""``detect``: run a detector over the ``frames`` table and write the ``detections`` table.

The model comes from the ``checkpoint`` param (a stage folder, a .safetensors file or a
torchvision .pt state dict; its content enters the cache key, so replacing the file reruns the
stage) or, when that is not set, from the declared ``model`` output of the one input stage of
type ``pretrain`` or ``finetune``. One unit of work per episode, so a killed run resumes at the
first episode it had not finished; each worker loads the model once (``executor: ray`` runs the
episodes on a pool of them). The real work is curator.detectors.detect.detect_batch.
"""

from __future__ import annotations

from functools import partial

from pydantic import Field

from curator.pipeline import StageContext, StageParams, stage
from curator.pipeline.executor import UnitOutput
from curator.pipeline.manifest import path_params_fingerprint
from curator.stages.models import builtin_model_params, model_path, unpredicted_categories
from curator.store.tables import RowSlice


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


def _episode_key(scene_id: str, episode_index: int) -> str:
    return f"{scene_id}/episode-{episode_index:05d}"


@stage("detect", params=DetectParams, outputs=("detections",), version="3", needs=("frames",),
       fingerprint=path_params_fingerprint("checkpoint"), distributed=True, categories=builtin_model_params("checkpoint"))
def detect(ctx: StageContext, params: DetectParams) -> dict:
    """Run the detector over every frame: boxes, masks (RLE), scores and full class distributions."""
    options = {"batch_size": params.batch_size}
    if params.min_size is not None:
        options["min_size"] = params.min_size
    path = str(model_path(ctx, params.checkpoint))
    model = partial(load_model, path, ctx.settings.device, ctx.settings.precision, options, params.score_threshold, ctx.categories)
    # loaded here first, so a model that does not fit the categories fails before any episode; a local run reuses it
    remote = ctx.executor == "ray"
    loaded = load_model(path, "cpu", "fp32", options, params.score_threshold, ctx.categories) if remote else model()
    unpredicted = unpredicted_categories(loaded)
    setup = model if remote else partial(_loaded, loaded)
    frames = ctx.input_table("frames")
    episodes = {_episode_key(*key): rows for key, rows in frames.slices_by(["scene_id", "episode_index"]).items()}
    work = partial(detect_episode, batch_size=params.batch_size)
    list(ctx.map_units(list(episodes), work, episodes, setup=setup, label="episodes"))  # each pending episode, once
    detections = [s for rec in ctx.done_units.values() for s in rec["shards"].get("detections", [])]
    summary = {"model_id": _model_id(ctx, detections) or loaded.model_id, "episodes": len(episodes),
               "frames": frames.num_rows, "detections": sum(s["rows"] for s in detections)}
    if unpredicted:
        summary["warning"] = (f"the model has no output for {', '.join(unpredicted)} (not in its head, e.g. not a COCO "
                              "class): it never predicts them, so their probability is 0 here; label them and fine-tune "
                              "(finetune gives a torchvision model a head for them)")
    return summary


def load_model(path: str, device: str, precision: str, options: dict, score_threshold: float | None, categories=None):
    """A worker's detector (its setup): device and precision resolve where it runs; its outputs
    map onto the run's ``categories``."""
    from curator.detectors.loading import load_detector
    from curator.device import resolve_device

    detector = load_detector(path, device=resolve_device(device), precision=precision, categories=categories, **options)
    if score_threshold is not None:
        _set_score_threshold(detector, score_threshold)
    return detector


def _loaded(detector):
    return detector


def detect_episode(detector, out: UnitOutput, frames: RowSlice, batch_size: int) -> int:
    """One unit: detect every frame of one episode, ``batch_size`` frames per forward pass."""
    from curator.detectors.detect import FRAME_COLUMNS, detect_batch

    table = frames.read(FRAME_COLUMNS)
    for start in range(0, table.num_rows, batch_size):
        out.write("detections", detect_batch(detector, table.slice(start, batch_size)))
    return table.num_rows


def _model_id(ctx: StageContext, shards: list[dict]) -> str | None:
    """The model id the detections carry (None when no frame had a detection)."""
    import pyarrow.parquet as pq

    for s in shards:
        if s["rows"]:
            return pq.read_table(ctx.stage_dir / s["file"], columns=["model_id"])["model_id"][0].as_py()
    return None


def _set_score_threshold(detector, threshold: float) -> None:
    from dataclasses import replace

    if hasattr(detector, "postprocess"):  # built-in
        detector.postprocess = replace(detector.postprocess, score_threshold=threshold)
    else:  # torchvision adapter
        detector.model.roi_heads.score_thresh = threshold
