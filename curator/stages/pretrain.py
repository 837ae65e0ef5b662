"""``pretrain``: train the built-in detector from nothing on the simulator's catalog images.

The catalog (curator.sim.catalog) stands in for internet pre-training data: product shots of one
to three objects, for a share ``context`` of the images lifestyle shots of them among other
furniture in a room corner, and for a share ``homes`` home photos (whole homes of the catalog's
own, photographed from eye height), all built from objects and textures that never appear in the
houses the agent explores, so the pre-trained model has a real domain gap (the paper's COCO ->
Matterport3D).

Why the default mix, augmentation and 20 epochs, with the figures: curator.detectors.builtin.pretrain.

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

import torch
from pydantic import Field, field_validator, model_validator

from curator.detectors.builtin.configuration import TargetSettings
from curator.pipeline import StageContext, StageParams, stage

DATA_CACHE = "catalog_cache.npz"
CHECKPOINT = "checkpoint.pt"


class PretrainParams(StageParams, TargetSettings):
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
        description="Augmentation level (curator.detectors.builtin.configuration.augment_config): 'light' = flips, mild zoom and shifts, "
                    "colour jitter, noise; 'full' adds mosaics of shrunk images and painted occluders; 'off'. "
                    "true/false mean 'full'/'off' (the older boolean form).",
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


VERSION = "4"


def _bundle_fingerprint(params: PretrainParams) -> str:
    """The shipped bundle's weights digest, in the cache key of every stage that may reuse it."""
    from curator.detectors.builtin.bundle import bundle_digest

    return f"bundle:{bundle_digest()}" if params.bundled else ""


@stage("pretrain", params=PretrainParams, outputs=(), version=VERSION, fingerprint=_bundle_fingerprint,
       categories=lambda params: "the built-in detector's head and catalog images are the paper's six")
def pretrain(ctx: StageContext, params: PretrainParams) -> dict:
    """Pre-train the built-in detector on simulator catalog images (source-domain stand-in),
    or reuse the shipped pre-trained one where it was made with these params."""
    from curator.detectors.builtin import bundle
    from curator.detectors.builtin.detector import WEIGHTS_FILE

    wanted = bundle.recipe(params.model_dump(mode="json"), ctx.seed, ctx.settings.image_width, ctx.settings.image_height, VERSION)
    if params.bundled and bundle.matches(wanted):
        bundle.copy_bundle_to(ctx.stage_dir)
        ctx.declare_output("model", WEIGHTS_FILE)
        return bundle.reuse_summary()
    return _train(ctx, params)


def _train(ctx: StageContext, params: PretrainParams) -> dict:
    """Train from nothing: catalog images, epochs, held-out catalog AP50, weights + card."""
    from curator.detectors.builtin.detector import WEIGHTS_FILE, BuiltinDetector
    from curator.detectors.builtin.model import DenseDetectorNet, ModelConfig
    from curator.detectors.builtin import pretrain as recipe
    from curator.detectors.builtin.train import Trainer
    from curator.detectors.curves import plot_loss_curve
    from curator.evaluation.ap import catalog_ap50
    from curator.sim.catalog import EXTRA_CLASSES

    width, height = ctx.settings.image_width, ctx.settings.image_height
    seed = ctx.seed
    cache = ctx.stage_dir / DATA_CACHE

    # 1. training images (cached in the folder so a resumed run does not render them again)
    for unit in ctx.pending_units(["catalog"], label="catalog images"):
        recipe.save_training_set(cache, recipe.catalog_training_set(params, seed, width, height))
        with ctx.unit(unit):
            pass
    # killed after the image cache was dropped: render again (deterministic)
    data = recipe.load_training_set(cache) if cache.exists() else recipe.catalog_training_set(params, seed, width, height)

    # 2. train, one resumable unit per epoch
    torch.manual_seed(seed)
    net = DenseDetectorNet(ModelConfig(extra_classes=EXTRA_CLASSES if params.extra_classes else ()))
    trainer = Trainer(net, data, recipe.pretrain_config(params, seed, ctx.precision), device=ctx.device, checkpoint_path=ctx.stage_dir / CHECKPOINT)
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
        metrics.update(catalog_ap50(detector, params.val_images, seed, width, height, params.context, params.homes))

    # 4. weights + model card; drop the image cache
    detector.save(
        ctx.stage_dir,
        input_size={"width": width, "height": height},
        training_data=recipe.catalog_card(params, seed, net.config.extra_classes),
        training={**params.model_dump(), "steps": result.steps, "seconds_this_run": round(result.seconds, 1),
                  "precision": ctx.precision},
        seed=seed,
        metrics=metrics,
    )
    ctx.declare_output("model", WEIGHTS_FILE)
    plot_loss_curve([{"split": "train", "epoch": None, "step": i + 1, "loss": v} for i, v in enumerate(result.step_losses)],
                    ctx.stage_dir / "loss_curve.png", "pretrain (catalog)")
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
