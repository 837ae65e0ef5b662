"""``pretrain``: train the built-in detector from nothing on the simulator's catalog images.

The catalog (curator.sim.catalog) stands in for internet pre-training data: product shots of one
to three objects, for a share ``context`` of the images lifestyle shots of them among other
furniture in a room corner, and for a share ``homes`` home photos (whole homes of the catalog's
own, photographed from eye height), all built from objects and textures that never appear in the
houses the agent explores, so the pre-trained model has a real domain gap (the paper's COCO ->
Matterport3D).

Why the default mix and augmentation (measured with the previous RGB network, one pre-training of
36 epochs each, AP50 bbox on 640 frames at random poses in 8 `test` houses): half lifestyle shots,
half product shots with the full augmentation (mosaics, painted occluders) scored 10.5; 80 % home
photos with the full augmentation 11.2; 80 % home photos with the light augmentation 15.4.
Mosaics shrink objects that home photos already show small. It takes both: without the home
photos the light level is the worse one (7.6 against 10.3). Why 20 epochs: they fit 12 minutes in
fp32 on two cores without AMX (630 s with the RGB-D network: 80 s of catalog rendering, 27 s per
epoch); the RGB-D network then scores 14.3 on those frames.

``extra_classes`` pre-trains on the same images with the catalog's 16 other furniture kinds labeled
as classes of their own, folded into background at inference and in fine-tuning
(curator.detectors.builtin.model.fold_extra_classes): the stand-in for a source detector of more classes
than the six (COCO's 80 in the paper's Pre-trained row), against the default six-class one (its
Re-trained row). The benchmark evaluates both.

Stage folder::

    pretrain/
        model.safetensors      the trained weights (model card in the metadata)
        model_card.json        classes, input size, training data, seed, metrics
        loss_curve.png         training loss per step
        checkpoint.pt          last training checkpoint (weights, optimizer, step)

Units of work: ``catalog`` (images generated and cached in the folder while the stage runs), then
one unit per epoch; a killed run resumes from ``checkpoint.pt`` at the step it last saved.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import Field, field_validator, model_validator

from curator.pipeline import StageContext, StageParams, stage

DATA_CACHE = "catalog_cache.npz"
CHECKPOINT = "checkpoint.pt"


class PretrainParams(StageParams):
    images: int = Field(2000, ge=1, description="Catalog training images.")
    val_images: int = Field(300, ge=0, description="Held-out catalog images for the model card's AP50 (split 'val').")
    epochs: int = Field(
        20, ge=1,
        description="Passes over the training images. 20 fit the 12-minute budget in fp32 on a 2-core CPU without AMX "
                    "(about 26 s an epoch for 2,000 images at 160x120; bf16 on an AMX CPU is faster still).",
    )
    batch_size: int = Field(32, ge=1, description="Images per optimisation step.")
    lr: float = Field(3e-3, gt=0, description="Peak AdamW learning rate (warm-up, then cosine decay).")
    weight_decay: float = Field(1e-4, ge=0, description="AdamW weight decay.")
    augment: Literal["light", "full", "off"] = Field(
        "light",
        description="Augmentation level (curator.detectors.builtin.train.augment_config): 'light' = flips, mild zoom and shifts, "
                    "colour jitter, noise; 'full' adds mosaics of shrunk images and painted occluders; 'off'. "
                    "true/false mean 'full'/'off' (the older boolean form).",
    )
    boundary_radius: int = Field(1, ge=1, le=4, description="Half-width (px) of the seam targets between touching objects.")
    small_instance_weight: float = Field(
        3.0, ge=1.0, le=20.0,
        description="Loss weight of the pixels of objects under 400 px (curator.detectors.builtin.train.SMALL_INSTANCE_AREA), "
                    "on top of their class's; 1 = none. Small objects are most of what the detector misses.",
    )
    context: float = Field(
        0.2, ge=0, le=1,
        description="Share of catalog images that are lifestyle shots (targets among other furniture in a room corner) "
                    "rather than product shots; see curator.sim.catalog.",
    )
    homes: float = Field(
        0.8, ge=0, le=1,
        description="Share of catalog images that are home photos (whole catalog homes photographed from eye height); "
                    "context + homes <= 1, the rest are product shots.",
    )

    extra_classes: bool = Field(
        False,
        description="Label the catalog's other furniture too (tables, cabinets, shelves, ...: the 16 kinds of "
                    "curator.sim.catalog.EXTRA_CLASSES) as classes of their own, folded into background at inference and in "
                    "fine-tuning: a source detector of more classes than the six, as COCO's 80 are in EITS. False: the six and "
                    "background only (the paper's Re-trained source).",
        json_schema_extra={"cache": "when_set"},
    )

    bundled: bool = Field(
        True,
        description="Reuse the pre-trained detector that ships with curator when these params, the seed, the image size and "
                    "this stage's version equal the ones that made it (curator.detectors.builtin.bundle); it saves the 11-13 minutes "
                    "of training on two CPU cores. false: train anyway (pipelines/pretrain.yaml, which re-creates the bundle).",
    )

    @field_validator("augment", mode="before")
    @classmethod
    def _boolean_augment(cls, value):
        return {True: "full", False: "off"}.get(value, value) if isinstance(value, bool) else value

    @model_validator(mode="after")
    def _shares(self) -> PretrainParams:
        if self.context + self.homes > 1.0:
            raise ValueError(f"context + homes must be at most 1 (they are shares of the images), got {self.context} + {self.homes}")
        return self


def _save_data(path: Path, data) -> None:
    from curator.detectors.builtin.train import TRAINING_ARRAYS
    from curator.store.tables import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **{k: getattr(data, k) for k in TRAINING_ARRAYS})


def _load_data(path: Path):
    from curator.detectors.builtin.train import TRAINING_ARRAYS, TrainingSet

    with np.load(path) as z:
        return TrainingSet(*(z[k] if k in z else None for k in TRAINING_ARRAYS))


def save_loss_plot(losses: list[float], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(np.arange(1, len(losses) + 1), losses, lw=0.8)
    ax.set(xlabel="step", ylabel="loss", title=title, yscale="log")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


VERSION = "4"


def _bundle_fingerprint(params: PretrainParams) -> str:
    """The shipped bundle's weights digest, in the cache key of every stage that may reuse it."""
    from curator.detectors.builtin.bundle import bundle_digest

    return f"bundle:{bundle_digest()}" if params.bundled else ""


@stage("pretrain", params=PretrainParams, outputs=(), version=VERSION, fingerprint=_bundle_fingerprint)
def pretrain(ctx: StageContext, params: PretrainParams) -> dict:
    """Pre-train the built-in detector on simulator catalog images (source-domain stand-in),
    or reuse the shipped pre-trained one where it was made with these params."""
    from curator.detectors.builtin import bundle
    from curator.detectors.builtin.detector import WEIGHTS_FILE

    wanted = bundle.recipe(params.model_dump(mode="json"), ctx.seed, ctx.settings.image_width, ctx.settings.image_height, VERSION)
    if params.bundled and bundle.matches(wanted):
        bundle.copy_bundle_to(ctx.stage_dir)
        ctx.declare_output("model", WEIGHTS_FILE)
        card = bundle.bundle_card()  # the card's model_id is the weights' own hash (BuiltinDetector.model_id)
        return {"model_id": card["model_id"], "reused": "the bundled pre-trained detector",
                "bundle_commit": card["bundle"]["commit"], **{k: round(v, 4) for k, v in card.get("metrics", {}).items()}}
    return _train(ctx, params)


def _train(ctx: StageContext, params: PretrainParams) -> dict:
    """Train from nothing: catalog images, epochs, held-out catalog AP50, weights + card."""
    from curator.detectors.builtin.detector import WEIGHTS_FILE, BuiltinDetector
    from curator.detectors.builtin.model import DenseDetectorNet, ModelConfig
    from curator.detectors.builtin.train import LossConfig, TrainConfig, Trainer, TrainingSet, augment_config, sample_height
    from curator.sim.catalog import CATALOG_VERSION, EXTRA_CLASSES
    from curator.evaluation.ap import evaluate_detector, objects_from_instance_ids

    width, height = ctx.settings.image_width, ctx.settings.image_height
    seed = ctx.seed
    cache = ctx.stage_dir / DATA_CACHE

    # 1. training images (cached in the folder so a resumed run does not render them again)
    def render_catalog() -> TrainingSet:
        return TrainingSet.from_catalog(params.images, seed, width, height, "train", params.boundary_radius, params.context, params.homes,
                                        params.extra_classes)

    for unit in ctx.pending_units(["catalog"], label="catalog images"):
        data = render_catalog()
        _save_data(cache, data)
        with ctx.unit(unit):
            pass
    if cache.exists():
        data = _load_data(cache)
    else:  # killed after the image cache was dropped: render again (deterministic)
        data = render_catalog()

    # 2. train, one resumable unit per epoch
    torch.manual_seed(seed)
    net = DenseDetectorNet(ModelConfig(extra_classes=EXTRA_CLASSES if params.extra_classes else ()))
    config = TrainConfig(
        epochs=params.epochs,
        batch_size=params.batch_size,
        lr=params.lr,
        weight_decay=params.weight_decay,
        seed=seed,
        precision=ctx.precision,
        augment=augment_config(params.augment),
        loss=LossConfig(small_instance_weight=params.small_instance_weight),
        extra_class_targets=params.extra_classes,
    )
    trainer = Trainer(net, data, config, device=ctx.device, checkpoint_path=ctx.stage_dir / CHECKPOINT)
    epochs = [f"epoch-{e:03d}" for e in range(params.epochs)]
    with ctx.progress_task("training", total=trainer.total_steps) as update:
        update(trainer.step)
        for unit in ctx.pending_units(epochs, label="epochs"):
            epoch = epochs.index(unit)
            trainer.train_epoch(epoch, on_step=lambda step, total, losses: update(1, loss=losses["loss"]))
            with ctx.unit(unit):
                pass
    result = trainer.result()

    # 3. held-out catalog AP50 for the model card
    detector = BuiltinDetector(net, device=ctx.device, precision=ctx.precision)
    metrics = {"train_loss_first_epoch": result.epoch_losses[0], "train_loss_last_epoch": result.epoch_losses[-1]}
    if params.val_images:
        from curator.sim.catalog import catalog_samples

        val = list(catalog_samples(params.val_images, seed, width=width, height=height, split="val", context=params.context, homes=params.homes))
        truths = [objects_from_instance_ids(s.instance_ids, s.categories) for s in val]
        heights = np.stack([sample_height(s) for s in val])
        ap = evaluate_detector(detector, np.stack([s.rgb for s in val]), truths, depths=np.stack([s.depth for s in val]), heights=heights)
        metrics.update({"catalog_val_ap50_bbox": ap.bbox, "catalog_val_ap50_segm": ap.segm, "catalog_val_images": len(val)})

    # 4. weights + model card; drop the image cache
    detector.save(
        ctx.stage_dir,
        input_size={"width": width, "height": height},
        training_data={"source": "curator.sim.catalog", "catalog_version": CATALOG_VERSION, "split": "train", "images": params.images, "seed": seed,
                       "lifestyle_share": params.context, "home_photo_share": params.homes,
                       "extra_classes": list(net.config.extra_classes)},
        training={**params.model_dump(), "steps": result.steps, "seconds_this_run": round(result.seconds, 1),
                  "precision": ctx.precision},
        seed=seed,
        metrics=metrics,
    )
    ctx.declare_output("model", WEIGHTS_FILE)
    save_loss_plot(result.step_losses, ctx.stage_dir / "loss_curve.png", "pretrain (catalog)")
    cache.unlink(missing_ok=True)
    return {"model_id": detector.model_id, "steps": result.steps, **{k: round(v, 4) for k, v in metrics.items()}}


def pack_bundle(stage_dir: Path, dest: Path | None = None) -> Path:
    """Pack a finished pretrain stage folder as the detector that ships with curator
    (``curator bundle STAGE_DIR``): its manifest says which params and code version made it."""
    from curator.detectors.builtin import bundle
    from curator.pipeline.manifest import read_manifest

    manifest = read_manifest(Path(stage_dir))
    if manifest is None or manifest.type != "pretrain":
        raise ValueError(f"{stage_dir}: not a finished pretrain stage (no pretrain manifest.json)")
    return bundle.write_bundle(Path(stage_dir), manifest.params, manifest.cache_key, manifest.code_version, VERSION,
                               dest=bundle.BUNDLE_DIR if dest is None else Path(dest))
