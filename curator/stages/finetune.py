"""``finetune``: fine-tune the built-in detector on labeled frames, starting from a checkpoint.

Inputs: the starting model (an input stage of type ``pretrain`` or ``finetune``, or the
``checkpoint`` param), a ``labels`` table (label or import stage) and the ``frames`` table those
labels refer to (collect or a robot-log source). The work is curator.training.finetune on top of
curator.perception.train: a fixed or cosine learning rate, seeded data order and augmentation, all
``epochs`` by default, the labeled frames mixed with as many of the model's own pre-training
images (``replay``); optionally the tail of each episode's labeled frames held out for early
stopping, the best epoch kept.

Stage folder (the weights are its declared output ``model``, which detect / evaluate / another
finetune load)::

    finetune/
        model.safetensors, model_card.json     the fine-tuned weights (best held-out epoch)
        loss_curve/part-*.parquet              table loss_curve (train per step, holdout per epoch)
        loss_curve.png                         the same as a plot
        checkpoint.pt, best.pt, history.json   training state: a killed run resumes from these

One unit of work per epoch; a killed run resumes at the step of its last checkpoint.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from curator.pipeline import StageContext, StageInputError, StageParams, stage
from curator.pipeline.manifest import path_params_fingerprint

MODEL_STAGE_TYPES = ("pretrain", "finetune")


class FinetuneParams(StageParams):
    checkpoint: str | None = Field(
        None, description="Starting model (stage folder or .safetensors); default: the pretrain/finetune input stage."
    )
    epochs: int = Field(60, ge=1, description="Most passes over the labeled training frames (early stopping may end sooner).")
    batch_size: int = Field(16, ge=1, description="Frames per optimisation step.")
    lr: float = Field(1e-4, gt=0, description="AdamW learning rate after the warm-up: fixed, or the cosine schedule's peak "
                                               "(the built-in model: a fixed 1e-4; see curator.training.finetune).")
    schedule: Literal["constant", "cosine"] = Field(
        "constant", description="'constant': a fixed rate; 'cosine': decay over all epochs to 5 % of lr (pre-training's schedule).")
    weight_decay: float = Field(1e-4, ge=0, description="AdamW weight decay.")
    warmup_steps: int = Field(10, ge=0, description="Linear warm-up steps before the rate (or its cosine decay).")
    augment: bool = Field(True, description="Random flips, zoom, shifts and colour jitter (as in pre-training).")
    holdout_fraction: float = Field(
        0.0, ge=0, lt=1,
        description="Tail of each episode's labeled frames held out for early stopping (default 0: none, train all epochs; "
                    "on a few hundred frames the held-out loss stops far too early, see curator.training.finetune).",
    )
    patience: int = Field(8, ge=1, description="Stop after this many epochs without a better held-out loss.")
    boundary_radius: int = Field(1, ge=1, le=4, description="Half-width (px) of the seam targets between touching objects.")
    small_instance_weight: float = Field(
        3.0, ge=1.0, le=20.0,
        description="Loss weight of the pixels of objects under 400 px (curator.perception.train.SMALL_INSTANCE_AREA), "
                    "on top of their class's; 1 = none. Small objects are most of what the detector misses.",
    )
    replay: float = Field(
        0.5, ge=0, le=0.9,
        description="Share of the training set made of the starting model's own pre-training images (catalog images "
                    "rendered again from its model card), so that fine-tuning on a few hundred frames does not forget the "
                    "categories they lack; 0.5 doubles the steps per epoch. Needs a model pre-trained by curator's "
                    "pretrain stage (0 for others). See curator.training.finetune for the measurement.",
    )

    def run_config(self, seed: int, precision: str):
        """The curator.training.finetune.FinetuneConfig these params describe (the stage and
        ``bench detect``'s fine-tuning both train through it)."""
        from curator.training.finetune import FinetuneConfig

        return FinetuneConfig(
            max_epochs=self.epochs, batch_size=self.batch_size, lr=self.lr, weight_decay=self.weight_decay,
            schedule=self.schedule, warmup_steps=self.warmup_steps, patience=self.patience, augment=self.augment, seed=seed,
            precision=precision, small_instance_weight=self.small_instance_weight,
        )


def _model_path(ctx: StageContext, params: FinetuneParams):
    if params.checkpoint is not None:
        return params.checkpoint
    source = ctx.input_of_types(*MODEL_STAGE_TYPES)
    if source is None:
        raise StageInputError(
            f"stage {ctx.stage_name!r} needs a starting model: set params.checkpoint or add a pretrain/finetune stage to its inputs"
        )
    return source.artifact("model")


def _replay(ctx: StageContext, params: FinetuneParams, pretraining: dict | None, train):
    """The pre-training images to mix into ``train`` (None when ``replay`` is 0)."""
    from curator.training.finetune import replay_count, replay_set

    if params.replay <= 0:
        return None
    if pretraining is None:
        raise StageInputError(
            f"stage {ctx.stage_name!r}: params.replay={params.replay} needs the starting model's pre-training images, "
            "but its model card names none from curator's catalog (a model not pre-trained by curator's pretrain stage); "
            "set replay: 0"
        )
    count = replay_count(len(train), params.replay, int(pretraining.get("images", 0)))
    if count == 0:
        return None
    height, width = train.images.shape[1:3]
    return replay_set(pretraining, count, width, height, params.boundary_radius)


@stage("finetune", params=FinetuneParams, outputs=("loss_curve",), version="3", needs=("frames", "labels"),
       fingerprint=path_params_fingerprint("checkpoint"))
def finetune(ctx: StageContext, params: FinetuneParams) -> dict:
    """Fine-tune the detector on labeled frames (fixed or cosine lr, seeded, held-out early stopping, resumable)."""
    import torch

    from curator.perception.builtin import WEIGHTS_FILE, BuiltinDetector
    from curator.perception.loading import load_detector
    from curator.sim.catalog import CATALOG_VERSION
    from curator.store.schemas import LOSS_CURVE
    from curator.store.tables import TableReader
    from curator.training.finetune import (
        FinetuneRun, concat, holdout_split, labeled_set, plot_loss_curve, pretraining_data, subset,
    )

    start = load_detector(_model_path(ctx, params), device=ctx.device, precision=ctx.precision)
    if not isinstance(start, BuiltinDetector):
        raise ValueError(
            f"stage {ctx.stage_name!r}: fine-tuning supports the built-in model; {type(start).__name__} "
            "checkpoints can be used by detect/evaluate but not trained here yet"
        )
    parent_id = start.model_id  # before training changes the weights in place
    labels = ctx.input_table("labels").read().to_pylist()
    sources = sorted({r["label_source"] for r in labels})
    labeled = labeled_set(ctx.input_table("frames"), labels, params.boundary_radius)
    train_idx, hold_idx = holdout_split(labeled.keys, params.holdout_fraction)
    train = subset(labeled.data, train_idx)
    holdout = subset(labeled.data, hold_idx) if len(hold_idx) else None
    pretraining = pretraining_data(start.card)
    replayed = _replay(ctx, params, pretraining, train)
    train_frames, replay_images = len(train), 0 if replayed is None else len(replayed)
    if replayed is not None:
        train = concat(train, replayed)

    torch.manual_seed(ctx.seed)
    config = params.run_config(ctx.seed, ctx.precision)
    units = [f"epoch-{e:03d}" for e in range(params.epochs)]
    done = sum(u in ctx.done_units for u in units)
    net = start.net
    run = FinetuneRun(net, train, holdout, config, ctx.stage_dir, ctx.device, epochs_done=done)
    with ctx.progress_task("fine-tuning", total=run.total_steps) as update:
        update(run.trainer.step)
        for unit in ctx.pending_units(units, label="epochs"):
            if run.done():
                break
            rows = run.epoch(units.index(unit), on_step=lambda step, total, losses: update(1, loss=losses["loss"]))
            with ctx.unit(unit) as out:
                out.write("loss_curve", rows)
    best = run.finish()

    rows = TableReader(ctx.stage_dir, LOSS_CURVE).read().to_pylist()
    plot_loss_curve(rows, ctx.stage_dir / "loss_curve.png", f"{ctx.stage_name}: {train_frames} labeled frames" + (f" + {replay_images} replayed" if replay_images else ""),
                    best.epoch if best else None)
    epochs_run = len(run.history.epochs)
    detector = BuiltinDetector(net, start.postprocess, device=ctx.device, precision=ctx.precision)
    metrics = {
        "train_frames": train_frames,
        "replay_images": replay_images,
        "replay_same_images": replay_images > 0 and pretraining.get("catalog_version", 1) == CATALOG_VERSION,
        "holdout_frames": 0 if holdout is None else len(holdout),
        "objects": labeled.objects,
        "epochs_run": epochs_run,
        "steps": run.trainer.step,
        "kept_epoch": (best.epoch + 1) if best else epochs_run,
        "final_train_loss": run.history.epochs[-1].train_loss if run.history.epochs else None,
        "best_holdout_loss": best.holdout_loss if best else None,
        "stopped_early": epochs_run < params.epochs,
    }
    detector.save(
        ctx.stage_dir,
        input_size={"width": int(train.images.shape[2]), "height": int(train.images.shape[1])},
        training_data={"labels_sources": sources, "frames": len(labeled.keys), "objects": labeled.objects,
                       "inputs": sorted(ctx.inputs)},
        training={**params.model_dump(), "optimizer": "AdamW", "precision": ctx.precision},
        parent_model_id=parent_id,
        pretraining_data=pretraining,
        seed=ctx.seed,
        metrics=metrics,
    )
    ctx.declare_output("model", WEIGHTS_FILE)
    return {"model_id": detector.model_id, "parent_model_id": parent_id, "labeled_frames": len(labeled.keys), **metrics}
