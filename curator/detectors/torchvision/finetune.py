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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from curator.detectors.torchvision.adapter import TorchvisionDetector, freeze_batch_norm, torchvision_targets
from curator.store.codecs import decode_rgb
from curator.store.tables import atomic_path
from curator.detectors.builtin.finetune import LabeledFrame

RESNET_STAGES = ("layer4", "layer3", "layer2", "layer1", "conv1")
"""torchvision's order of ResNet stages to unfreeze (trainable_backbone_layers takes a prefix)."""


@dataclass(frozen=True)
class TorchvisionFinetuneConfig:
    """How to fine-tune a torchvision detector (the finetune stage maps its params onto this)."""

    epochs: int = 20
    batch_size: int = 4
    optimizer: str = "sgd"
    """'sgd' (momentum ``momentum``) or 'adamw'."""
    lr: float = 0.005
    momentum: float = 0.9
    weight_decay: float = 5e-4
    warmup_steps: int = 10
    schedule: str = "constant"
    """'constant' or 'cosine' (decay over all epochs to 5 % of lr)."""
    hflip: bool = True
    trainable_backbone_layers: int = 3
    rois_per_image: int = 512
    """Proposals sampled per image for the box head's loss (torchvision: 512)."""
    proposals_per_image: int = 2000
    """Proposals kept by the RPN per image in training (torchvision: 2000)."""
    seed: int = 0
    checkpoint_every: int = 50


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
    freeze_backbone_layers(model, config.trainable_backbone_layers)
    model.roi_heads.fg_bg_sampler.batch_size_per_image = int(config.rois_per_image)
    model.rpn._post_nms_top_n = {**model.rpn._post_nms_top_n, "training": int(config.proposals_per_image)}
    model.rpn._pre_nms_top_n = {**model.rpn._pre_nms_top_n,
                                "training": max(int(config.proposals_per_image), model.rpn._pre_nms_top_n["training"])}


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
        if config.optimizer == "sgd":
            self.optimizer = torch.optim.SGD(params, lr=config.lr, momentum=config.momentum, weight_decay=config.weight_decay)
        elif config.optimizer == "adamw":
            self.optimizer = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
        else:
            raise ValueError(f"optimizer must be 'sgd' or 'adamw', got {config.optimizer!r}")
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

