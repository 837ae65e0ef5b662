"""Training the built-in detector: the loss, one training step, the fit loop.

Used by the ``pretrain`` stage (catalog images) and by fine-tuning (labeled house frames):

    data = TrainingSet.from_samples(catalog_samples(...))        # or TrainingSet.from_masks(...)
    net = DenseDetectorNet()
    result = fit(net, data, TrainConfig(epochs=8), checkpoint_path=stage_dir / "checkpoint.pt")

or, for a custom loop, ``train_step(net, optimizer, batch)`` on a ``TrainingBatch``.

Targets per pixel: ``semantic`` = category id (0 for background and for distractor objects),
``boundary`` = 1 on pixels of a target instance that lie within ``boundary_radius`` pixels of a
*different* target instance (the seams the boundary head learns, so touching objects split).
Everything is deterministic given the seed: the epoch's order and each step's augmentation are
drawn from (seed, step), so a run resumed from a checkpoint continues exactly where it stopped.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from curator.detectors.builtin.augment import augment
from curator.detectors.builtin.configuration import LossConfig, TrainConfig
from curator.detectors.builtin.data import TrainingBatch, TrainingSet
from curator.detectors.builtin.model import DenseDetectorNet, DenseOutput
from curator.device import autocast, resolve_precision
from curator.store.tables import atomic_path

IGNORE_ID = 255
"""Semantic target of a pixel whose class nobody knows (see :func:`ignore_far_background`): it
adds nothing to either loss term. It survives the augmentations (nearest warps and tiling);
painted occluders set their pixels to background, which they are."""


def ignore_far_background(semantic: np.ndarray, margin: int) -> np.ndarray:
    """(N, H, W) targets with every background pixel farther than ``margin`` px from a labeled
    object set to :data:`IGNORE_ID`.

    Labels from the 3D map (and propagated ones) mark the objects the map is sure of, not every
    object in view: trained as background, the rest of the frame teaches the detector that the
    objects the map missed (most of them: map labels recall 0.24) are background. A ring of
    ``margin`` pixels around each labeled object stays background, so its outline is still learned.
    """
    from scipy.ndimage import binary_dilation

    out = semantic.copy()
    for i in range(len(out)):
        objects = (out[i] > 0) & (out[i] != IGNORE_ID)
        near = binary_dilation(objects, iterations=margin) if margin > 0 and objects.any() else objects
        out[i][(out[i] == 0) & ~near] = IGNORE_ID
    return out


def dense_loss(output: DenseOutput, batch: TrainingBatch, config: LossConfig = LossConfig()) -> dict[str, torch.Tensor]:
    """Per-pixel cross-entropy over C + 1 classes + boundary BCE; returns the terms and 'loss'.
    Pixels whose target is :data:`IGNORE_ID` count in neither term."""
    class_logits, boundary_logits = output.class_logits.float(), output.boundary_logits.float()  # fp32 under autocast
    weight = torch.ones(class_logits.shape[1], device=class_logits.device)
    weight[0] = config.background_weight
    known = batch.semantic != IGNORE_ID
    pos_weight = torch.tensor(config.boundary_pos_weight, device=boundary_logits.device)
    if bool(known.all()):
        if config.small_instance_weight == 1.0 or batch.small is None:
            cls = F.cross_entropy(class_logits, batch.semantic, weight=weight)
        else:  # the weighted mean F.cross_entropy takes, with per-pixel weights
            pixel_weight = weight[batch.semantic] * torch.where(batch.small & (batch.semantic > 0), config.small_instance_weight, 1.0)
            per_pixel = F.cross_entropy(class_logits, batch.semantic, reduction="none")
            cls = (per_pixel * pixel_weight).sum() / pixel_weight.sum()
        bnd = F.binary_cross_entropy_with_logits(boundary_logits[:, 0], batch.boundary, pos_weight=pos_weight)
    else:  # the same weighted means over the known pixels only
        target = torch.where(known, batch.semantic, 0)
        small = batch.small if batch.small is not None and config.small_instance_weight != 1.0 else torch.zeros_like(known)
        pixel_weight = weight[target] * torch.where(small & (target > 0), config.small_instance_weight, 1.0) * known
        per_pixel = F.cross_entropy(class_logits, target, reduction="none")
        cls = (per_pixel * pixel_weight).sum() / pixel_weight.sum().clamp_min(1e-6)
        per_seam = F.binary_cross_entropy_with_logits(boundary_logits[:, 0], batch.boundary, pos_weight=pos_weight, reduction="none")
        bnd = (per_seam * known).sum() / known.sum().clamp_min(1)
    return {"loss": cls + config.boundary_weight * bnd, "loss_class": cls, "loss_boundary": bnd}


def train_step(
    net: DenseDetectorNet,
    optimizer: torch.optim.Optimizer,
    batch: TrainingBatch,
    loss_config: LossConfig = LossConfig(),
    precision: str = "fp32",
    fold: bool = True,
) -> dict[str, float]:
    """One optimisation step on an (already augmented) batch; returns the loss terms as floats.

    ``precision`` 'bf16' runs the forward pass under bf16 autocast (weights, gradients and the
    optimizer stay fp32); the loss is always computed in fp32. ``fold`` False trains the extra
    classes' own logits (targets above C); True folds them into background first.
    """
    net.train()
    images = batch.images.contiguous(memory_format=torch.channels_last)
    with autocast(images.device, precision):
        output = net(images, batch.depth, batch.height, fold=fold)
    losses = dense_loss(output, batch, loss_config)
    optimizer.zero_grad(set_to_none=True)
    losses["loss"].backward()
    optimizer.step()
    return {k: float(v.detach()) for k, v in losses.items()}


@torch.inference_mode()
def evaluate_loss(
    net: DenseDetectorNet, data: TrainingSet, device: torch.device | str = "cpu", batch_size: int = 64
) -> float:
    """Mean loss over a whole set, eval mode, no augmentation."""
    net.eval()
    total, n = 0.0, 0
    for start in range(0, len(data), batch_size):
        idx = np.arange(start, min(start + batch_size, len(data)))
        batch = data.batch(idx, device)
        total += float(dense_loss(net(batch.images, batch.depth, batch.height), batch)["loss"]) * len(idx)
        n += len(idx)
    return total / max(n, 1)


# -- the fit loop ------------------------------------------------------------------------------


@dataclass
class FitResult:
    steps: int
    epochs: int
    epoch_losses: list[float]
    """Mean training loss per epoch."""
    step_losses: list[float]
    """Training loss of every step (for loss curves)."""
    seconds: float
    resumed_from_step: int


def _lr_factor(step: int, total: int, config: TrainConfig) -> float:
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    if config.schedule == "constant":
        return 1.0
    progress = (step - config.warmup_steps) / max(1, total - config.warmup_steps)
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


def _epoch_order(n: int, seed: int, epoch: int) -> np.ndarray:
    return np.random.default_rng([seed, epoch, 0x5EED]).permutation(n)


def ema_decay_of(config: TrainConfig, total_steps: int) -> float:
    """The weight average's decay per step: ``ema_share``'s (about that share of ``total_steps``
    averaged) when set, else ``ema_decay``; 0 for none."""
    if config.ema_share > 0:
        return max(0.0, 1.0 - 1.0 / max(config.ema_share * total_steps, 1.0))
    return config.ema_decay


class Trainer:
    """The training loop, one epoch at a time, checkpointed and resumable.

    Stages drive it epoch by epoch (one resumable unit per epoch); :func:`fit` runs all epochs.
    Construction loads ``checkpoint_path`` when it exists, so a killed run continues at the step
    it last saved, with the same data order and augmentations it would have had.
    """

    def __init__(
        self,
        net: DenseDetectorNet,
        data: TrainingSet,
        config: TrainConfig = TrainConfig(),
        device: torch.device | str = "cpu",
        checkpoint_path: str | Path | None = None,
    ) -> None:
        self.net, self.data, self.config = net, data, config
        self.device = torch.device(device)
        self.precision = resolve_precision(config.precision, self.device)
        net.to(self.device, memory_format=torch.channels_last)  # NHWC: faster convolutions on CPU and GPU
        self.batch_size = min(config.batch_size, len(data))
        self.steps_per_epoch = len(data) // self.batch_size
        self.total_steps = self.steps_per_epoch * config.epochs
        self.optimizer = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: _lr_factor(s, self.total_steps, config)
        )
        self.step, self.step_losses = 0, []
        self.average = None
        self.ema_decay = ema_decay_of(config, self.total_steps)
        if self.ema_decay > 0:
            from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

            self.average = AveragedModel(net, device=self.device, multi_avg_fn=get_ema_multi_avg_fn(self.ema_decay),
                                         use_buffers=True)
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path is not None else None
        if self.checkpoint_path is not None and self.checkpoint_path.is_file():
            self._load_checkpoint()
        self.resumed_from_step = self.step
        self.seconds = 0.0

    def train_epoch(self, epoch: int, on_step: Callable[[int, int, dict[str, float]], None] | None = None) -> float:
        """Run the steps of ``epoch`` not done yet; checkpoint; return the epoch's mean loss."""
        started = time.perf_counter()
        end = min((epoch + 1) * self.steps_per_epoch, self.total_steps)
        cfg = self.config
        while self.step < end:
            e, index = divmod(self.step, self.steps_per_epoch)
            order = _epoch_order(len(self.data), cfg.seed, e)
            batch_idx = np.sort(order[index * self.batch_size : (index + 1) * self.batch_size])
            generator = torch.Generator().manual_seed(cfg.seed * 1_000_003 + self.step)
            batch = augment(self.data.batch(batch_idx, self.device), cfg.augment, generator)
            losses = train_step(self.net, self.optimizer, batch, cfg.loss, self.precision, fold=not cfg.extra_class_targets)
            self.scheduler.step()
            if self.average is not None:
                self.average.update_parameters(self.net)
            self.step += 1
            self.step_losses.append(losses["loss"])
            if on_step is not None:
                on_step(self.step, self.total_steps, losses)
            if self.step % cfg.checkpoint_every == 0 and self.step < end:
                self.save_checkpoint()
        self.save_checkpoint()
        self.net.eval()
        self.seconds += time.perf_counter() - started
        return self.epoch_losses()[epoch]

    def epoch_losses(self) -> list[float]:
        n = self.steps_per_epoch
        return [float(np.mean(self.step_losses[e * n : (e + 1) * n])) for e in range(len(self.step_losses) // n)]

    def save_checkpoint(self) -> None:
        if self.checkpoint_path is None:
            return
        state = {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "step": self.step,
            "step_losses": self.step_losses,
        }
        if self.average is not None:
            state["average"] = self.average.state_dict()
        with atomic_path(self.checkpoint_path) as tmp:
            torch.save(state, tmp)

    def _load_checkpoint(self) -> None:
        state = torch.load(self.checkpoint_path, map_location=self.device, weights_only=True)
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.step, self.step_losses = int(state["step"]), [float(v) for v in state["step_losses"]]
        if self.average is not None and "average" in state:
            self.average.load_state_dict(state["average"])

    def use_average(self) -> bool:
        """Copy the weight average's parameters and buffers into the net; False without an average."""
        if self.average is None or self.step == 0:
            return False
        self.net.load_state_dict(self.average.module.state_dict())
        return True

    def result(self) -> FitResult:
        return FitResult(
            steps=self.step,
            epochs=self.config.epochs,
            epoch_losses=self.epoch_losses(),
            step_losses=list(self.step_losses),
            seconds=self.seconds,
            resumed_from_step=self.resumed_from_step,
        )


def fit(
    net: DenseDetectorNet,
    data: TrainingSet,
    config: TrainConfig = TrainConfig(),
    device: torch.device | str = "cpu",
    checkpoint_path: str | Path | None = None,
    on_step: Callable[[int, int, dict[str, float]], None] | None = None,
) -> FitResult:
    """Train ``net`` in place on ``data`` for ``config.epochs``; resume from ``checkpoint_path``.

    ``on_step(step, total_steps, losses)`` is called after every step (progress bars). Each epoch
    sees ``len(data) // batch_size`` full batches (the remainder changes with the shuffle).
    """
    trainer = Trainer(net, data, config, device, checkpoint_path)
    for epoch in range(config.epochs):
        trainer.train_epoch(epoch, on_step)
    return trainer.result()
