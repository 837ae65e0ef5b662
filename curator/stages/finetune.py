"""``finetune``: fine-tune a detector on labeled frames, starting from a checkpoint.

Inputs: the starting model (an input stage of type ``pretrain`` or ``finetune``, or the
``checkpoint`` param), one or more ``labels`` tables (label or import stages: every round's labels
train together) and the ``frames`` table those labels refer to (collect or a robot-log source).

A torchvision Faster / Mask R-CNN checkpoint trains with torchvision's recipe
(curator.detectors.torchvision.finetune; params under ``torchvision:``) and writes ``model.pt`` +
``model_card.json``, which detect, evaluate and a further finetune load. The built-in model's
work is curator.detectors.builtin.finetune on top of
curator.detectors.builtin.train: a fixed or cosine learning rate, seeded data order and augmentation, all
``epochs`` by default, the labeled frames mixed with as many of the model's own pre-training
images (``replay``); optionally the tail of each episode's labeled frames held out for early
stopping, the best epoch kept.

Stage folder (the weights are its declared output ``model``, which detect / evaluate / another
finetune load)::

    finetune/
        model.safetensors, model_card.json     the fine-tuned weights (best held-out epoch);
                                               a torchvision model: model.pt, model_card.json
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
from curator.strict_model import StrictModel

MODEL_STAGE_TYPES = ("pretrain", "finetune")


class TorchvisionFinetuneParams(StrictModel):
    """torchvision's detection recipe (curator.detectors.torchvision.finetune); the stage's
    ``epochs``, ``batch_size``, ``warmup_steps``, ``schedule`` and ``augment`` (flips) apply too."""

    optimizer: Literal["sgd", "adamw"] = Field("sgd", description="SGD with momentum (torchvision's recipe) or AdamW.")
    lr: float = Field(0.005, gt=0, description="Learning rate (torchvision's fine-tuning tutorial: 0.005 with SGD; "
                                                "about 1e-4 suits AdamW).")
    momentum: float = Field(0.9, ge=0, lt=1, description="SGD momentum.")
    weight_decay: float = Field(5e-4, ge=0, description="Weight decay.")
    trainable_backbone_layers: int = Field(3, ge=0, le=6, description="Backbone stages left trainable, counted from "
                                           "the top (torchvision's default 3; ResNet has 5, MobileNetV3 6).")
    rois_per_image: int = Field(512, ge=16, description="Proposals sampled per image for the box head's loss "
                                "(torchvision: 512; fewer train faster on CPU).")
    proposals_per_image: int = Field(2000, ge=16, description="Proposals the RPN keeps per image in training "
                                     "(torchvision: 2000).")
    min_size: int | None = Field(None, ge=16, description="Resize the shorter side to this in training and in the saved "
                                 "model (default: the model's, torchvision's 800 or the card's).")
    max_size: int | None = Field(None, ge=16, description="Cap on the longer side after resizing (default: the model's).")
    class_map: dict[int, int | str] | Literal["coco", "curator"] | None = Field(
        None, description="Model class index -> curator category, for heads that are neither COCO (91) nor curator (7); "
        "default: the card's or the head size's.")


class FinetuneParams(StageParams):
    checkpoint: str | None = Field(
        None, description="Starting model (stage folder or .safetensors); default: the pretrain/finetune input stage."
    )
    epochs: int = Field(60, ge=1, description="Most passes over the labeled training frames (early stopping may end sooner).")
    batch_size: int = Field(16, ge=1, description="Frames per optimisation step.")
    lr: float = Field(1e-4, gt=0, description="AdamW learning rate after the warm-up: fixed, or the cosine schedule's peak "
                                               "(the built-in model: a fixed 1e-4; see curator.detectors.builtin.finetune).")
    schedule: Literal["constant", "cosine"] = Field(
        "constant", description="'constant': a fixed rate; 'cosine': decay over all epochs to 5 % of lr (pre-training's schedule).")
    weight_decay: float = Field(1e-4, ge=0, description="AdamW weight decay.")
    warmup_steps: int = Field(10, ge=0, description="Linear warm-up steps before the rate (or its cosine decay).")
    augment: bool = Field(True, description="Random flips, zoom, shifts and colour jitter (as in pre-training).")
    holdout_fraction: float = Field(
        0.0, ge=0, lt=1,
        description="Tail of each episode's labeled frames held out for early stopping (default 0: none, train all epochs; "
                    "on a few hundred frames the held-out loss stops far too early, see curator.detectors.builtin.finetune).",
    )
    patience: int = Field(8, ge=1, description="Stop after this many epochs without a better held-out loss.")
    boundary_radius: int = Field(1, ge=1, le=4, description="Half-width (px) of the seam targets between touching objects.")
    small_instance_weight: float = Field(
        3.0, ge=1.0, le=20.0,
        description="Loss weight of the pixels of objects under 400 px (curator.detectors.builtin.train.SMALL_INSTANCE_AREA), "
                    "on top of their class's; 1 = none. Small objects are most of what the detector misses.",
    )
    ema_decay: float = Field(
        0.0, ge=0, lt=1,
        description="Keep the exponential moving average of the weights, this decay per step, instead of the last "
                    "weights (0: the last weights). Averages out the last steps' noise, so a fine-tune's AP50 hangs "
                    "less on its seed.",
        json_schema_extra={"cache": "when_set"},
    )
    source_weights: dict[str, float] | None = Field(
        None, description="Presentations per epoch of a frame by where its labels came from (label_source: 'simulator', "
        "'coco', 'map', 'propagated', ...), e.g. {map: 0.5}: half of the map-labeled frames, drawn once by the seed, "
        "each epoch; 2: every such frame twice. Sources not named weigh 1; naming an absent source is an error.",
        json_schema_extra={"cache": "when_set"})
    min_confidence: float | None = Field(
        None, gt=0, le=1, description="Map labels (a pseudo_label input) of 3D objects whose confidence (map_objects) is below "
        "this are left out; frames left with none are dropped.", json_schema_extra={"cache": "when_set"})
    unlabeled_pixels: Literal["background", "ignore"] = Field(
        "background", description="Frames labeled from the 3D map or by propagation (label_source 'map', 'propagated') "
        "mark only the objects the map is sure of: 'ignore' leaves their background pixels farther than ignore_margin_px "
        "from a labeled object out of the loss, instead of training them as background (curator.detectors.builtin.train."
        "ignore_far_background). Human and simulator labels are always complete.", json_schema_extra={"cache": "when_set"})
    ignore_margin_px: int = Field(4, ge=0, le=64, description="unlabeled_pixels 'ignore': the ring of background kept "
                                  "around each labeled object.", json_schema_extra={"cache": "when_set"})
    torchvision: TorchvisionFinetuneParams = Field(
        default_factory=TorchvisionFinetuneParams,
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

    def run_config(self, seed: int, precision: str):
        """The curator.detectors.builtin.finetune.FinetuneConfig these params describe (the stage and
        ``bench detect``'s fine-tuning both train through it)."""
        from curator.detectors.builtin.finetune import FinetuneConfig

        return FinetuneConfig(
            max_epochs=self.epochs, batch_size=self.batch_size, lr=self.lr, weight_decay=self.weight_decay,
            schedule=self.schedule, warmup_steps=self.warmup_steps, patience=self.patience, augment=self.augment, seed=seed,
            precision=precision, small_instance_weight=self.small_instance_weight, ema_decay=self.ema_decay,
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
    from curator.detectors.builtin.finetune import replay_count, replay_set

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

    from curator.detectors.builtin.detector import WEIGHTS_FILE, BuiltinDetector
    from curator.detectors.loading import load_detector
    from curator.sim.catalog import CATALOG_VERSION
    from curator.store.schemas import LOSS_CURVE
    from curator.store.tables import TableReader
    from curator.detectors.builtin.finetune import (
        FinetuneRun, concat, holdout_split, labeled_set, plot_loss_curve, pretraining_data, subset,
    )

    start = load_detector(_model_path(ctx, params), device=ctx.device, precision=ctx.precision, **_load_options(params))
    labels = _confident(ctx, _labels(ctx), params.min_confidence)
    if not isinstance(start, BuiltinDetector):
        return _finetune_torchvision(ctx, params, start, labels)
    parent_id = start.model_id  # before training changes the weights in place
    sources = sorted({r["label_source"] for r in labels})
    labeled = labeled_set(ctx.input_table("frames"), labels, params.boundary_radius)
    if params.unlabeled_pixels == "ignore":
        _ignore_unlabeled(labeled, _frame_sources(labels, labeled.keys), params.ignore_margin_px)
    train_idx, hold_idx = holdout_split(labeled.keys, params.holdout_fraction)
    if params.source_weights is not None:
        train_idx = weighted_indices(train_idx, _frame_sources(labels, labeled.keys), params.source_weights, ctx.seed,
                                     ctx.stage_name)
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


INCOMPLETE_SOURCES = ("map", "propagated")
"""label_source values whose frames mark only some of the objects in view."""


def _ignore_unlabeled(labeled, sources: list[str], margin: int) -> None:
    """Far background of the frames from INCOMPLETE_SOURCES -> IGNORE_ID (in place)."""
    import numpy as np

    from curator.detectors.builtin.train import ignore_far_background

    idx = np.array([i for i, s in enumerate(sources) if s in INCOMPLETE_SOURCES], np.int64)
    if len(idx):
        labeled.data.semantic[idx] = ignore_far_background(labeled.data.semantic[idx], margin)


def _load_options(params: FinetuneParams) -> dict:
    """Loader options set under ``torchvision:`` (none for the built-in model)."""
    block = params.torchvision
    return {k: v for k, v in (("class_map", block.class_map), ("min_size", block.min_size), ("max_size", block.max_size))
            if v is not None}


def _frame_sources(labels: list[dict], keys: list) -> list[str]:
    """The label_source of each labeled frame (in ``keys`` order; one input labels a frame)."""
    from curator.store.frames import key_of

    source = {key_of(r): r["label_source"] for r in labels}
    return [source[k] for k in keys]


def weighted_indices(idx, sources: list[str], weights: dict[str, float], seed: int, stage_name: str):
    """Training-set indices with each source's frames ``weights[source]`` times: whole repeats,
    then a seeded draw of the fraction (0.5: half of them)."""
    import numpy as np

    present = {sources[i] for i in idx}
    absent = sorted(set(weights) - set(sources))
    if absent:
        raise StageInputError(f"stage {stage_name!r}, params.source_weights: no labeled frame has label_source {absent}; "
                              f"the labels inputs hold {sorted(set(sources))}")
    rng = np.random.default_rng([seed, 0x5EED])
    out = []
    for source in sorted(present):
        mine = np.array([i for i in idx if sources[i] == source], np.int64)
        w = float(weights.get(source, 1.0))
        whole, frac = int(w), w - int(w)
        out += [mine] * whole
        if frac > 0:
            out.append(np.sort(rng.choice(mine, size=round(frac * len(mine)), replace=False)))
    result = np.concatenate(out) if out else np.zeros(0, np.int64)
    if not len(result):
        raise StageInputError(f"stage {stage_name!r}, params.source_weights: {weights} leaves no frame to train on")
    return result


def _confident(ctx: StageContext, labels: list[dict], floor: float | None) -> list[dict]:
    """``labels`` without the map labels of 3D objects under the confidence ``floor``."""
    if floor is None:
        return labels
    maps = [inp for inp in ctx.inputs.values() if "map_objects" in inp.manifest.tables]
    if not maps:
        raise StageInputError(f"stage {ctx.stage_name!r}, params.min_confidence: no input has map labels (a pseudo_label "
                              "stage); remove min_confidence or add one")
    low = {(r["scene_id"], r["episode_index"], r["object_id"]) for inp in maps
           for r in inp.table("map_objects").read().to_pylist() if r["confidence"] < floor}
    kept = [r for r in labels if r["label_source"] != "map"
            or (r["scene_id"], r["episode_index"], r["annotation_index"]) not in low]
    if not kept:
        raise StageInputError(f"stage {ctx.stage_name!r}, params.min_confidence: {floor} leaves no label; lower it")
    return kept


def _labels(ctx: StageContext) -> list[dict]:
    """The rows of every labels input (rounds of labels train together); a frame labeled by two
    inputs is an error that names it and them."""
    by_input = {name: s.table("labels").read().to_pylist() for name, s in ctx.inputs.items() if "labels" in s.manifest.tables}
    owner: dict[tuple, str] = {}
    for name, rows in by_input.items():
        for key in {(r["scene_id"], r["episode_index"], r["frame_index"]) for r in rows}:
            if key in owner:
                raise StageInputError(
                    f"stage {ctx.stage_name!r}: frame {key} is labeled by both {owner[key]!r} and {name!r}; keep one of "
                    "them (select with the earlier round among its inputs never picks a labeled frame again)"
                )
            owner[key] = name
    return [r for rows in by_input.values() for r in rows]


def _finetune_torchvision(ctx: StageContext, params: FinetuneParams, start, labels: list[dict]) -> dict:
    """Fine-tune a torchvision Faster / Mask R-CNN with torchvision's recipe; one unit per epoch."""
    import time

    import torch

    from curator.detectors.torchvision.adapter import TORCHVISION_WEIGHTS, save_torchvision_detector
    from curator.store.schemas import LOSS_CURVE
    from curator.store.tables import TableReader
    from curator.detectors.builtin.finetune import labeled_frames, plot_loss_curve
    from curator.detectors.torchvision.finetune import TorchvisionFinetune, TorchvisionFinetuneConfig, training_frames

    if params.holdout_fraction > 0:
        raise StageInputError(f"stage {ctx.stage_name!r}: holdout_fraction applies to the built-in model only; set it to 0")
    if params.source_weights is not None:
        raise StageInputError(f"stage {ctx.stage_name!r}: source_weights applies to the built-in model only; remove it")
    if params.unlabeled_pixels != "background":
        raise StageInputError(f"stage {ctx.stage_name!r}: unlabeled_pixels applies to the built-in model only; remove it")
    block = params.torchvision
    parent_id = start.model_id
    labeled = labeled_frames(ctx.input_table("frames"), labels, columns=("rgb",))
    frames = training_frames(labeled)
    config = TorchvisionFinetuneConfig(
        epochs=params.epochs, batch_size=params.batch_size, optimizer=block.optimizer, lr=block.lr, momentum=block.momentum,
        weight_decay=block.weight_decay, warmup_steps=params.warmup_steps, schedule=params.schedule, hflip=params.augment,
        trainable_backbone_layers=block.trainable_backbone_layers, rois_per_image=block.rois_per_image,
        proposals_per_image=block.proposals_per_image, seed=ctx.seed,
    )
    torch.manual_seed(ctx.seed)
    run = TorchvisionFinetune(start, frames, config, ctx.stage_dir / "checkpoint.pt")
    units = [f"epoch-{e:03d}" for e in range(params.epochs)]
    started, resumed_from = time.perf_counter(), run.step
    with ctx.progress_task("fine-tuning", total=run.total_steps) as update:
        update(run.step)
        for unit in ctx.pending_units(units, label="epochs"):
            epoch = units.index(unit)
            run.train_epoch(epoch, on_step=lambda step, total, losses: update(1, loss=losses["loss"]))
            spe = run.steps_per_epoch
            rows = [{"split": "train", "epoch": epoch, "step": epoch * spe + i + 1, "loss": float(v)}
                    for i, v in enumerate(run.step_losses[epoch * spe : (epoch + 1) * spe])]
            with ctx.unit(unit) as out:
                out.write("loss_curve", rows)
    seconds = time.perf_counter() - started
    trained_steps = run.step - resumed_from
    curve = TableReader(ctx.stage_dir, LOSS_CURVE).read().to_pylist()
    plot_loss_curve(curve, ctx.stage_dir / "loss_curve.png", f"{ctx.stage_name}: {len(frames)} labeled frames ({start.architecture})")
    first = [r["loss"] for r in curve if r["epoch"] == 0]
    last = [r["loss"] for r in curve if r["epoch"] == params.epochs - 1]
    objects = sum(len(f.categories) for f in labeled)
    metrics = {
        "train_frames": len(frames),
        "objects": objects,
        "epochs_run": params.epochs,
        "steps": run.step,
        "first_epoch_loss": sum(first) / len(first) if first else None,
        "final_train_loss": sum(last) / len(last) if last else None,
        "frames_per_s": round(trained_steps * run.batch_size / seconds, 3) if trained_steps and seconds > 0 else None,
    }
    model_id = save_torchvision_detector(
        start, ctx.stage_dir,
        parent_model_id=parent_id,
        training_data={"labels_sources": sorted({r["label_source"] for r in labels}), "frames": len(frames), "objects": objects,
                       "inputs": sorted(ctx.inputs)},
        training={**params.model_dump(exclude={"replay", "holdout_fraction", "patience", "boundary_radius", "small_instance_weight",
                                               "lr", "weight_decay"}), "device": str(ctx.device), "precision": "fp32"},
        seed=ctx.seed,
        metrics=metrics,
    )
    ctx.declare_output("model", TORCHVISION_WEIGHTS)
    return {"model_id": model_id, "parent_model_id": parent_id, "architecture": start.architecture, "labeled_frames": len(frames),
            **metrics,
            "report": f"{ctx.stage_name}: {start.architecture} fine-tuned on {len(frames)} labeled frames, {run.step} steps, "
                      f"loss {metrics['first_epoch_loss']:.3f} -> {metrics['final_train_loss']:.3f}"
                      + (f", {metrics['frames_per_s']:.2f} frames/s" if metrics["frames_per_s"] else "")}

