"""``finetune``: fine-tune a detector on labeled frames, starting from a checkpoint.

Inputs: the starting model (a ``pretrain`` / ``finetune`` input stage, or ``checkpoint``), one or
more ``labels`` tables (every round's labels train together) and the ``frames`` they refer to.

The stage picks the family of the starting model. The built-in model trains with
curator.detectors.builtin.finetune: fixed or cosine lr, seeded order and augmentation, all
``epochs`` (unset: by the number of labeled frames), the labeled frames mixed with as many of the
model's pre-training images (``replay``), optionally an episode tail held out for early stopping.
A torchvision Faster / Mask R-CNN trains with torchvision's recipe
(curator.detectors.torchvision.finetune; params under ``torchvision:``) and writes ``model.pt``;
when some of settings.categories have no output in its head (a COCO model and a class COCO
lacks), it first gets a head of the run's C + 1 classes, each category starting from the class
that predicted it (curator.detectors.torchvision.adapter.new_category_head).

Stage folder (declared output ``model``: the weights detect, evaluate and finetune load)::

    finetune/
        model.safetensors, model_card.json     the weights (best held-out epoch; torchvision: model.pt)
        loss_curve/part-*.parquet, .png        table loss_curve (train per step, holdout per epoch), its plot
        checkpoint.pt, best.pt, history.json   training state: a killed run resumes at its last step
                                               (one unit of work per epoch)
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from curator.detectors.builtin.configuration import TargetSettings
from curator.detectors.torchvision.configuration import TorchvisionRecipe
from curator.labeling.rounds import label_counts
from curator.pipeline import StageContext, StageParams, stage
from curator.pipeline.manifest import path_params_fingerprint
from curator.stages.models import (
    builtin_model_params,
    check_second_round,
    detector_for,
    input_errors,
    loss_curve_rows,
    model_path,
    train_epochs,
    training_labels,
    with_epochs,
)


class FinetuneParams(StageParams, TargetSettings):
    checkpoint: str | None = Field(
        None, description="Starting model (stage folder or .safetensors); default: the pretrain/finetune input stage."
    )
    epochs: int | None = Field(
        None, ge=1, description="Most passes over the labeled training frames (early stopping may end sooner). Unset: by the "
        "number of labeled frames n, 6,000 x (max(n, 150) / 150) ** 0.75 presentations (50 frames: 120 epochs, 150: 40, 600: 28, "
        "2,400: 20, within 5 and 120; curator.detectors.builtin.finetune.default_epochs, measured in "
        "benchmarks/results/regime/).")
    batch_size: int = Field(16, ge=1, description="Frames per optimisation step.")
    lr: float = Field(1e-4, gt=0, description="AdamW learning rate after the warm-up: fixed, or the cosine schedule's peak "
                                               "(the built-in model: a fixed 1e-4; see curator.detectors.builtin.finetune).")
    schedule: Literal["constant", "cosine"] = Field(
        "constant", description="'constant': a fixed rate; 'cosine': decay over all epochs to 5 % of lr (pre-training's schedule).")
    weight_decay: float = Field(1e-4, ge=0, description="AdamW weight decay.")
    warmup_steps: int = Field(10, ge=0, description="Linear warm-up steps before the rate (or its cosine decay).")
    augment: bool = Field(True, description="Random flips, zoom, shifts and colour jitter (as in pre-training).")
    holdout_fraction: float = Field(0.0, ge=0, lt=1, description="Tail of each episode's labeled frames held out for early "
                                    "stopping (default 0: none, all epochs; on a few hundred frames the held-out loss stops far "
                                    "too early, see curator.detectors.builtin.finetune).")
    patience: int = Field(8, ge=1, description="Stop after this many epochs without a better held-out loss.")
    ema_decay: float | None = Field(
        None, ge=0, lt=1, description="Keep the exponential moving average of the weights, this decay per step, instead of the "
        "last weights (0: the last weights; unset: an average over the last fifth of the steps, EMA_SHARE in "
        "curator.detectors.builtin.finetune, whatever the length). Averages out the last steps' noise, so a fine-tune's "
        "AP50 hangs less on its seed.", json_schema_extra={"cache": "when_set"})
    source_weights: dict[str, float] | None = Field(
        None, description="Presentations per epoch of a frame by where its labels came from (label_source: 'simulator', "
        "'coco', 'map', 'propagated', ...), e.g. {map: 0.5}: half of the map-labeled frames, drawn once by the seed, "
        "each epoch; 2: every such frame twice. Sources not named weigh 1; naming an absent source is an error.",
        json_schema_extra={"cache": "when_set"})
    min_confidence: float | None = Field(
        None, gt=0, le=1, description="Map labels (a pseudo_label input) of 3D objects whose confidence (map_objects) is below "
        "this are left out; frames left with none are dropped.", json_schema_extra={"cache": "when_set"})
    stack: bool = Field(
        False, description="Labels inputs of different kinds on one frame: human labels first, propagated second, map labels "
        "last, each only where the ones before left a frame unlabeled (default: any frame labeled twice is an error; "
        "curator.labeling.rounds).", json_schema_extra={"cache": "when_set"})
    unlabeled_pixels: Literal["background", "ignore"] = Field(
        "background", description="Frames labeled from the 3D map or by propagation (label_source 'map', 'propagated') "
        "mark only the objects the map is sure of: 'ignore' leaves their background pixels farther than ignore_margin_px "
        "from a labeled object out of the loss, instead of training them as background (curator.detectors.builtin.train."
        "ignore_far_background). Human and simulator labels are always complete.", json_schema_extra={"cache": "when_set"})
    ignore_margin_px: int = Field(4, ge=0, le=64, description="unlabeled_pixels 'ignore': the ring of background kept "
                                  "around each labeled object.", json_schema_extra={"cache": "when_set"})
    torchvision: TorchvisionRecipe = Field(
        default_factory=TorchvisionRecipe,
        description="torchvision checkpoints only: optimiser, learning rate, frozen stages, proposals, input size, class map.",
        json_schema_extra={"cache": "when_set"},
    )
    replay: float = Field(
        0.5, ge=0, le=0.9,
        description="Share of the training set made of the starting model's own pre-training images (catalog images "
                    "rendered again from its model card), so that fine-tuning on a few hundred frames does not forget the "
                    "categories they lack; 0.5 doubles the steps per epoch. Needs a model pre-trained by curator's "
                    "pretrain stage (0 for others; torchvision models have no replay). See curator.detectors.builtin.finetune "
                    "for the measurement.",
    )


# version 4: unset epochs follow default_epochs' 3/4-power rule; a cache key holds the params as
# written (epochs unset), so the version carries the rule and a fine-tune of the old length reruns.
# version 5: unset ema_decay keeps the weight average over the last fifth of the steps (EMA_SHARE)
@stage("finetune", params=FinetuneParams, outputs=("loss_curve",), version="5", needs=("frames", "labels"),
       fingerprint=path_params_fingerprint("checkpoint"), categories=builtin_model_params("checkpoint"))
def finetune(ctx: StageContext, params: FinetuneParams) -> dict:
    """Fine-tune the detector on labeled frames (fixed or cosine lr, seeded, held-out early stopping, resumable)."""
    from curator.detectors.builtin.detector import BuiltinDetector

    start = detector_for(ctx, model_path(ctx, params.checkpoint, "a starting model"), **params.torchvision.load_options())
    check_second_round(ctx, params.checkpoint)
    labels = training_labels(ctx, params.min_confidence, params.stack)
    if isinstance(start, BuiltinDetector):
        return _finetune_builtin(ctx, params, start, labels)
    return _finetune_torchvision(ctx, params, start, labels)


def _finetune_builtin(ctx: StageContext, params: FinetuneParams, start, labels: list[dict]) -> dict:
    """The built-in model: labeled frames (+ replayed pre-training images), curator's own recipe."""
    import torch

    from curator.detectors.builtin.detector import WEIGHTS_FILE
    from curator.detectors.builtin.finetune import FinetuneRun, finetune_config, finetune_data, finetune_metrics, save_finetuned
    from curator.detectors.curves import plot_loss_curve
    from curator.detectors.labeled import training_data

    parent_id = start.model_id  # before training changes the weights in place
    with input_errors():
        data = finetune_data(ctx.input_table("frames"), labels, params, start.card, ctx.seed, ctx.stage_name)
    params = with_epochs(params, data.train_frames)
    torch.manual_seed(ctx.seed)
    units = [f"epoch-{e:03d}" for e in range(params.epochs)]
    run = FinetuneRun(start.net, data.train, data.holdout, finetune_config(params, ctx.seed, ctx.precision), ctx.stage_dir,
                      ctx.device, epochs_done=sum(u in ctx.done_units for u in units))
    train_epochs(ctx, run, params.epochs)
    best = run.finish()
    replayed = f" + {data.replay_images} replayed" if data.replay_images else ""
    plot_loss_curve(loss_curve_rows(ctx), ctx.stage_dir / "loss_curve.png",
                    f"{ctx.stage_name}: {data.train_frames} labeled frames{replayed}", best.epoch if best else None)
    metrics = finetune_metrics(data, run, best, params.epochs)
    detector = save_finetuned(start, data, ctx.stage_dir, parent_model_id=parent_id, seed=ctx.seed, metrics=metrics,
                              training_data=training_data(labels, len(data.labeled.keys), data.labeled.objects, ctx.inputs),
                              training={**params.model_dump(), "optimizer": "AdamW", "precision": ctx.precision},
                              device=ctx.device, precision=ctx.precision)
    ctx.declare_output("model", WEIGHTS_FILE)
    return {"model_id": detector.model_id, "parent_model_id": parent_id, "labeled_frames": len(data.labeled.keys), **metrics,
            **label_counts(labels, ctx.categories.names)}


def _finetune_torchvision(ctx: StageContext, params: FinetuneParams, start, labels: list[dict]) -> dict:
    """A torchvision Faster / Mask R-CNN with torchvision's recipe."""
    import time

    import torch

    from curator.detectors.curves import plot_loss_curve
    from curator.detectors.labeled import labeled_frames, training_data
    from curator.detectors.torchvision.adapter import TORCHVISION_WEIGHTS
    from curator.detectors.torchvision.finetune import (
        TorchvisionFinetune,
        check_settings,
        finetune_config,
        finetune_metrics,
        finetune_report,
        fit_category_head,
        save_finetuned,
        training_frames,
    )

    with input_errors():
        check_settings(params, ctx.stage_name)
    parent_id = start.model_id
    frames = training_frames(labeled_frames(ctx.input_table("frames"), labels, columns=("rgb",)))
    params = with_epochs(params, len(frames))
    torch.manual_seed(ctx.seed)
    head = fit_category_head(start, ctx.categories)  # seeded, so a resumed run rebuilds the head its checkpoint.pt holds
    run = TorchvisionFinetune(start, frames, finetune_config(params, ctx.seed), ctx.stage_dir / "checkpoint.pt")
    started, resumed_from = time.perf_counter(), run.step
    train_epochs(ctx, run, params.epochs)
    curve = loss_curve_rows(ctx)
    plot_loss_curve(curve, ctx.stage_dir / "loss_curve.png", f"{ctx.stage_name}: {len(frames)} labeled frames ({start.architecture})")
    metrics = finetune_metrics(curve, frames, run, params.epochs, run.step - resumed_from, time.perf_counter() - started)
    model_id = save_finetuned(start, ctx.stage_dir, params, parent_model_id=parent_id, device=ctx.device, seed=ctx.seed,
                              metrics=metrics, head=head,
                              training_data=training_data(labels, len(frames), metrics["objects"], ctx.inputs))
    ctx.declare_output("model", TORCHVISION_WEIGHTS)
    return {"model_id": model_id, "parent_model_id": parent_id, "architecture": start.architecture, "labeled_frames": len(frames),
            **metrics, **label_counts(labels, ctx.categories.names), **head,
            "report": finetune_report(ctx.stage_name, start, len(frames), run.step, metrics, head, ctx.categories)}
