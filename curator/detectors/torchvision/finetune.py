"""Fine-tuning a torchvision Faster / Mask R-CNN on labeled frames, with torchvision's recipe.

The recipe is torchvision's own (``references/detection`` and its fine-tuning tutorial):

- the model's own losses: RPN objectness and box regression, the box head's classifier and box
  regression, and the mask loss when the model has a mask head;
- SGD with momentum 0.9 and weight decay 5e-4 at lr 0.005 for a few images per step (or AdamW),
  a linear warm-up from 0.1 % of the rate, then a fixed rate or a cosine decay;
- random horizontal flips;
- batch norm frozen (``FrozenBatchNorm2d``: a handful of frames per step cannot estimate batch
  statistics) and the backbone's first stages frozen (``trainable_backbone_layers``, torchvision's
  default 3 of 5 for ResNet-50, 3 of 6 for MobileNetV3).

Labels are curator category ids; each goes to the model class its ClassMap maps to it (a COCO
head trains chair as class 62). The model keeps its head: a 91-class COCO model stays one.

Every step seeds torch's generator from (seed, step), since torchvision's proposal sampling
draws from it. State lives in the stage folder (``checkpoint.pt``: weights, optimiser, schedule, step, losses),
saved after every epoch and every ``checkpoint_every`` steps, so a killed run resumes at the step
it last saved with the same data order and flips.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from curator.categories import CategorySet
from curator.detectors.torchvision.adapter import (
    TorchvisionDetector,
    freeze_batch_norm,
    needs_new_head,
    new_category_head,
    save_torchvision_detector,
    torchvision_targets,
)
from curator.detectors.torchvision.configuration import TorchvisionFinetuneConfig
from curator.store.codecs import decode_rgb
from curator.store.tables import atomic_path
from curator.detectors.labeled import LabeledFrame

RESNET_STAGES = ("layer4", "layer3", "layer2", "layer1", "conv1")
"""torchvision's order of ResNet stages to unfreeze (trainable_backbone_layers takes a prefix)."""


def freeze_backbone_layers(model: nn.Module, trainable: int) -> None:
    """Leave only the last ``trainable`` backbone stages trainable (torchvision's rule)."""
    body = model.backbone.body
    names = [n for n, _ in body.named_children()]
    if "layer4" in names:  # ResNet
        if not 0 <= trainable <= len(RESNET_STAGES):
            raise ValueError(f"trainable_backbone_layers must be 0..{len(RESNET_STAGES)} for a ResNet, got {trainable}")
        train = RESNET_STAGES[:trainable]
        for name, p in body.named_parameters():
            p.requires_grad_(any(name.startswith(stage) for stage in train))
        return
    blocks = list(body.children())  # MobileNetV3 features
    stages = [0] + [i for i, b in enumerate(blocks) if getattr(b, "_is_cn", False)] + [len(blocks) - 1]
    if not 0 <= trainable <= len(stages):
        raise ValueError(f"trainable_backbone_layers must be 0..{len(stages)} for a MobileNetV3, got {trainable}")
    freeze_before = len(blocks) if trainable == 0 else stages[len(stages) - trainable]
    for i, block in enumerate(blocks):
        for p in block.parameters():
            p.requires_grad_(i >= freeze_before)


def prepare_for_finetuning(detector: TorchvisionDetector, config: TorchvisionFinetuneConfig) -> None:
    """Freeze batch norm and the first backbone stages; set the training proposal counts."""
    model = detector.model
    freeze_batch_norm(model)
    freeze_backbone_layers(model, config.recipe.trainable_backbone_layers)
    model.roi_heads.fg_bg_sampler.batch_size_per_image = int(config.recipe.rois_per_image)
    model.rpn._post_nms_top_n = {**model.rpn._post_nms_top_n, "training": int(config.recipe.proposals_per_image)}
    model.rpn._pre_nms_top_n = {**model.rpn._pre_nms_top_n,
                                "training": max(int(config.recipe.proposals_per_image), model.rpn._pre_nms_top_n["training"])}


def _lr_factor(step: int, total: int, config: TorchvisionFinetuneConfig) -> float:
    if step < config.warmup_steps:  # torchvision's linear warm-up from 0.1 %
        alpha = step / max(config.warmup_steps, 1)
        return 0.001 * (1 - alpha) + alpha
    if config.schedule == "cosine":
        progress = min(1.0, (step - config.warmup_steps) / max(total - config.warmup_steps, 1))
        return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress))
    return 1.0


@dataclass
class TrainingFrame:
    """A labeled frame held in memory for training: RGB and its objects."""

    rgb: np.ndarray
    masks: np.ndarray
    categories: list[int]


def training_frames(labeled: Sequence[LabeledFrame]) -> list[TrainingFrame]:
    """Decode the labeled frames' RGB once (rows read with the ``rgb`` column)."""
    return [TrainingFrame(decode_rgb(f.row["rgb"]), f.masks, f.categories) for f in labeled]


def flipped(frame: TrainingFrame) -> TrainingFrame:
    """The frame mirrored left-right (boxes follow, as they are recomputed from the masks)."""
    return TrainingFrame(np.ascontiguousarray(frame.rgb[:, ::-1]), np.ascontiguousarray(frame.masks[:, :, ::-1]), frame.categories)


class TorchvisionFinetune:
    """Fine-tune a TorchvisionDetector's model in place, one epoch per :meth:`train_epoch`."""

    def __init__(self, detector: TorchvisionDetector, frames: Sequence[TrainingFrame], config: TorchvisionFinetuneConfig,
                 checkpoint_path: str | Path | None = None) -> None:
        if not frames:
            raise ValueError("no labeled frame to fine-tune on")
        self.detector, self.frames, self.config = detector, list(frames), config
        prepare_for_finetuning(detector, config)
        params = [p for p in detector.model.parameters() if p.requires_grad]
        if config.recipe.optimizer == "sgd":
            self.optimizer = torch.optim.SGD(params, lr=config.recipe.lr, momentum=config.recipe.momentum, weight_decay=config.recipe.weight_decay)
        elif config.recipe.optimizer == "adamw":
            self.optimizer = torch.optim.AdamW(params, lr=config.recipe.lr, weight_decay=config.recipe.weight_decay)
        else:
            raise ValueError(f"optimizer must be 'sgd' or 'adamw', got {config.recipe.optimizer!r}")
        self.batch_size = min(config.batch_size, len(self.frames))
        self.steps_per_epoch = len(self.frames) // self.batch_size
        self.total_steps = self.steps_per_epoch * config.epochs
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda s: _lr_factor(s, self.total_steps, config))
        self.step, self.step_losses = 0, []
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path is not None else None
        if self.checkpoint_path is not None and self.checkpoint_path.is_file():
            self._load_checkpoint()
        self.resumed_from_step = self.step

    def _batch(self, step: int) -> tuple[list[np.ndarray], list[dict]]:
        epoch, index = divmod(step, self.steps_per_epoch)
        order = np.random.default_rng([self.config.seed, epoch]).permutation(len(self.frames))
        chosen = order[index * self.batch_size : (index + 1) * self.batch_size]
        flips = np.random.default_rng([self.config.seed, step, 1]).random(len(chosen)) < 0.5
        images, targets = [], []
        for i, flip in zip(chosen, flips):
            frame = flipped(self.frames[i]) if flip and self.config.hflip else self.frames[i]
            images.append(frame.rgb)
            targets.append(torchvision_targets(frame.masks, frame.categories, self.detector.class_map))
        return images, targets

    def train_epoch(self, epoch: int, on_step: Callable[[int, int, dict[str, float]], None] | None = None) -> float:
        """Run the steps of ``epoch`` not done yet; checkpoint; the epoch's mean loss."""
        from curator.detectors.torchvision.adapter import torchvision_train_step

        end = min((epoch + 1) * self.steps_per_epoch, self.total_steps)
        while self.step < end:
            images, targets = self._batch(self.step)
            # torchvision samples proposals with the global generator: a seed per step makes a
            # resumed run draw what an uninterrupted one would
            torch.manual_seed(self.config.seed * 1_000_003 + self.step)
            losses = torchvision_train_step(self.detector, self.optimizer, images, targets)
            self.scheduler.step()
            self.step += 1
            self.step_losses.append(losses["loss"])
            if on_step is not None:
                on_step(self.step, self.total_steps, losses)
            if self.step % self.config.checkpoint_every == 0 and self.step < end:
                self.save_checkpoint()
        self.save_checkpoint()
        n = self.steps_per_epoch
        return float(np.mean(self.step_losses[epoch * n : (epoch + 1) * n]))

    def epoch(self, epoch: int, on_step: Callable[[int, int, dict[str, float]], None] | None = None) -> list[dict]:
        """Train epoch ``epoch``; its loss_curve rows (one per step)."""
        self.train_epoch(epoch, on_step)
        spe = self.steps_per_epoch
        return [{"split": "train", "epoch": epoch, "step": epoch * spe + i + 1, "loss": float(v)}
                for i, v in enumerate(self.step_losses[epoch * spe : (epoch + 1) * spe])]

    def done(self) -> bool:
        """Every epoch runs (no early stopping in torchvision's recipe)."""
        return False

    def save_checkpoint(self) -> None:
        if self.checkpoint_path is None:
            return
        state = {"model": self.detector.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                 "scheduler": self.scheduler.state_dict(), "step": self.step, "step_losses": self.step_losses}
        with atomic_path(self.checkpoint_path) as tmp:
            torch.save(state, tmp)

    def _load_checkpoint(self) -> None:
        state = torch.load(self.checkpoint_path, map_location=self.detector.device, weights_only=True)
        self.detector.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.step, self.step_losses = int(state["step"]), [float(v) for v in state["step_losses"]]


BUILTIN_ONLY = (("holdout_fraction", lambda s: s.holdout_fraction > 0, "set it to 0"),
                ("source_weights", lambda s: s.source_weights is not None, "remove it"),
                ("unlabeled_pixels", lambda s: s.unlabeled_pixels != "background", "remove it"))
"""Fine-tune settings of the built-in model that torchvision's recipe has no use for."""


def check_settings(settings: Any, stage_name: str) -> None:
    """Refuse, naming the fix, a built-in-model setting given to a torchvision fine-tune."""
    for name, is_set, fix in BUILTIN_ONLY:
        if is_set(settings):
            raise ValueError(f"stage {stage_name!r}: {name} applies to the built-in model only; {fix}")


def finetune_config(settings: Any, seed: int) -> TorchvisionFinetuneConfig:
    """The TorchvisionFinetuneConfig of the ``finetune`` stage's settings (epochs, batch_size,
    warmup_steps, schedule, augment and the ``torchvision`` recipe)."""
    return TorchvisionFinetuneConfig(epochs=settings.epochs, batch_size=settings.batch_size, warmup_steps=settings.warmup_steps,
                                     schedule=settings.schedule, hflip=settings.augment, seed=seed, recipe=settings.torchvision)


def finetune_metrics(curve: Sequence[Mapping[str, Any]], frames: Sequence[TrainingFrame], run: TorchvisionFinetune,
                     epochs: int, trained_steps: int, seconds: float) -> dict[str, Any]:
    """The summary and model-card metrics of a finished torchvision fine-tune."""
    first = [r["loss"] for r in curve if r["epoch"] == 0]
    last = [r["loss"] for r in curve if r["epoch"] == epochs - 1]
    return {
        "train_frames": len(frames),
        "objects": sum(len(f.categories) for f in frames),
        "epochs_run": epochs,
        "steps": run.step,
        "first_epoch_loss": sum(first) / len(first) if first else None,
        "final_train_loss": sum(last) / len(last) if last else None,
        "frames_per_s": round(trained_steps * run.batch_size / seconds, 3) if trained_steps and seconds > 0 else None,
    }


TORCHVISION_UNUSED = ("replay", "holdout_fraction", "patience", "boundary_radius", "small_instance_weight", "lr", "weight_decay")
"""Params of the built-in model's recipe that a torchvision model card leaves out."""


def fit_category_head(detector: TorchvisionDetector, categories: CategorySet) -> dict[str, Any]:
    """Give the model a head of the run's C + 1 classes when some categories have no output in its
    own (new_category_head): the ``new_head`` record of its card and summary, {} when it keeps its
    head. Seed torch first, so a resumed run rebuilds the head its checkpoint.pt holds."""
    if not needs_new_head(detector):
        return {}
    return {"new_head": {"from_classes": detector.class_map.num_model_classes, "classes": categories.num_classes_with_bg,
                         "started_from_scratch": new_category_head(detector)}}


def save_finetuned(detector: TorchvisionDetector, folder: Path, settings: Any, *, parent_model_id: str,
                   training_data: dict[str, Any], device: torch.device | str, seed: int, metrics: dict[str, Any],
                   head: Mapping[str, Any]) -> str:
    """Save the fine-tuned model and its card in ``folder`` (its training settings less the built-in
    model's own, TORCHVISION_UNUSED; ``head``: fit_category_head's record); its model id."""
    return save_torchvision_detector(
        detector, folder,
        parent_model_id=parent_model_id,
        training_data=training_data,
        training={**settings.model_dump(exclude=set(TORCHVISION_UNUSED)), "device": str(device), "precision": "fp32"},
        seed=seed,
        metrics=metrics,
        **head,
    )


def finetune_report(stage_name: str, detector: TorchvisionDetector, frames: int, steps: int, metrics: Mapping[str, Any],
                    head: Mapping[str, Any], categories: CategorySet) -> str:
    """The summary's one-line report of a finished torchvision fine-tune (``head``: fit_category_head's record)."""
    new_head = (f"; a new head of {categories.num_classes_with_bg} classes (background, {categories.describe()}), "
                f"{', '.join(head['new_head']['started_from_scratch'])} from scratch") if head else ""
    return (f"{stage_name}: {detector.architecture} fine-tuned on {frames} labeled frames, {steps} steps, "
            f"loss {metrics['first_epoch_loss']:.3f} -> {metrics['final_train_loss']:.3f}"
            + (f", {metrics['frames_per_s']:.2f} frames/s" if metrics["frames_per_s"] else "") + new_head)
