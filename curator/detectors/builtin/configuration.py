"""The built-in detector's training configuration, every setting declared once: how to train
(``TrainConfig``, pre-training and fine-tuning alike: the ``pretrain`` and ``finetune`` stages map
their params onto it), the augmentation (``AugmentConfig`` and its levels) and the loss weights
(``LossConfig``), each default with the figure behind it."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from pydantic import Field

from curator.strict_model import StrictModel

# -- augmentation ------------------------------------------------------------------------------


@dataclass(frozen=True)
class AugmentConfig:
    """Random photometric and geometric changes applied per image (off: ``enabled=False``)."""

    enabled: bool = True
    mosaic: float = 0.6
    """Probability that an image is replaced by a mosaic of smaller images of the batch: smaller
    objects, more of them and more varied background, as in a house view."""
    mosaic3: float = 0.4
    """Probability that a batch's mosaics are 3x3 rather than 2x2."""
    flip: bool = True
    """Horizontal flip with probability 1/2."""
    scale: tuple[float, float] = (0.5, 1.4)
    """Zoom factor range, log-uniform (> 1 zooms in; < 1 zooms out, the border reflected)."""
    shift: float = 0.15
    """Largest translation, as a fraction of the image size."""
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.4
    channel_gain: float = 0.08
    """Per-channel multiplicative jitter (white balance)."""
    channel_shuffle: float = 0.0
    """Probability of permuting the RGB channels (colour is a weak cue across domains)."""
    grayscale: float = 0.0
    """Probability of turning the image grey."""
    noise: float = 0.02
    """Std of additive Gaussian pixel noise (image in [0, 1])."""
    erase: float = 0.3
    """Probability that an image gets 1-3 random rectangles of flat colour, stripes or checks,
    labelled background: occluders and object-free structure the catalog backdrops lack."""
    depth_dropout: float = 0.1
    """Probability that an image's depth is removed (all "no reading"), so the network still
    detects on RGB alone (a photo, a recording without depth)."""
    height_dropout: float = 0.1
    """Probability that an image with depth loses its height (all unknown), so the network still
    detects from RGB-D without a camera pose."""


AUGMENT_LEVELS = ("light", "full", "off")
LIGHT_AUGMENT = {"mosaic": 0.0, "erase": 0.0, "scale": (0.8, 1.25), "shift": 0.1}
"""What the 'light' level changes in AugmentConfig: no mosaics of shrunk images, no painted
occluders, milder zoom and shifts; flips, colour jitter and noise stay. Fine-tuning uses it (its
frames already are house views), and so does pre-training: on a catalog of mostly home photos the
previous RGB network scored AP50 15.4 on 640 `test`-house frames with it against 11.2 with the
full level (curator.stages.pretrain)."""


def augment_config(level: str) -> AugmentConfig:
    """AugmentConfig of a level: 'light' (LIGHT_AUGMENT), 'full' (every default) or 'off'."""
    if level == "full":
        return AugmentConfig()
    if level == "light":
        return replace(AugmentConfig(), **LIGHT_AUGMENT)
    if level == "off":
        return AugmentConfig(enabled=False)
    raise ValueError(f"unknown augmentation level {level!r}; known: {', '.join(AUGMENT_LEVELS)}")



# -- loss --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LossConfig:
    boundary_weight: float = 1.0
    """Weight of the boundary BCE relative to the class cross-entropy."""
    boundary_pos_weight: float = 4.0
    """BCE positive weight: seams are rare pixels."""
    background_weight: float = 0.3
    """Cross-entropy weight of background pixels (categories weigh 1): objects are ~10% of the
    pixels, and small ones are otherwise cheaper to miss than to learn (0.3 vs 1.0 raised
    in-domain house AP50 from 7.6 to 12.2 in a short run)."""
    small_instance_weight: float = 3.0
    """Cross-entropy weight of the pixels of small target instances (TrainingSet.small, under
    SMALL_INSTANCE_AREA px), on top of their class's: Panoptic-DeepLab's remedy for small objects
    (it weighs them 3x). Most of what the detector misses are small objects painted background;
    3x raised in-domain house AP50 after 10 epochs from 15.65 to 19.9, after 60 from 41.5 to 47.5
    (640 test-house frames, 2-core AMD EPYC, fp32). 1 = no extra weight."""



# -- training ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainConfig:
    """How to train, pre-training and fine-tuning alike (the pretrain and finetune stages map their
    params onto this; :func:`curator.detectors.builtin.finetune.finetune_config` is the fine-tune's)."""

    epochs: int = 10
    batch_size: int = 32
    lr: float = 3e-3
    """Peak AdamW learning rate (after warm-up; cosine decay to 5% of it)."""
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    schedule: str = "cosine"
    """'cosine' (warm-up then cosine decay) or 'constant' (fine-tuning with a fixed rate)."""
    seed: int = 0
    precision: str = "auto"
    """'auto' (bf16 autocast where the hardware runs it fast: CUDA, CPUs with AMX), 'fp32' or 'bf16'.
    bf16 trains the default network 2.3x faster on an AMX CPU (6.9 vs 15.8 ms per image)."""
    checkpoint_every: int = 100
    """Steps between checkpoints (and at the end of every epoch)."""
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    extra_class_targets: bool = False
    """The semantic targets hold extra classes (ids above C, the net's ModelConfig.extra_classes):
    train their logits unfolded. False: the C + 1 classes, extra logits folded into background."""
    ema_decay: float = 0.0
    """Keep an exponential moving average of the weights (torch.optim.swa_utils, buffers too) with
    this decay per step; 0: none. :meth:`Trainer.use_average` puts the average into the net."""
    ema_share: float = 0.0
    """Instead of ``ema_decay`` (when > 0): average over about this share of the run's steps, a
    decay of 1 - 1 / (ema_share x total steps), so the average forgets its start (the pre-trained
    weights weigh e^(-1 / ema_share) at the end) at any length."""
    patience: int = 8
    """Fine-tuning with a held-out set: stop after this many epochs without a better held-out loss
    (no held-out set: never)."""
    min_delta: float = 1e-3
    """A held-out loss must beat the best by this much (relative) to count as better."""


class TargetSettings(StrictModel):
    """The training targets' settings a pipeline sets for the built-in model, the same for the
    ``pretrain`` and ``finetune`` stages (both params classes take these fields)."""

    boundary_radius: int = Field(1, ge=1, le=4, description="Half-width (px) of the seam targets between touching objects.")
    small_instance_weight: float = Field(
        3.0, ge=1.0, le=20.0,
        description="Loss weight of the pixels of objects under 400 px (curator.detectors.builtin.data.SMALL_INSTANCE_AREA), "
                    "on top of their class's; 1 = none. Small objects are most of what the detector misses.",
    )
