"""Pre-training the built-in detector from nothing on the simulator's catalog images: the training
set, its cache between a killed run and its resume, the TrainConfig of the ``pretrain`` stage's
settings and what the model card records of the data.

Why the default mix and augmentation (measured with the previous RGB network, one pre-training of
36 epochs each, AP50 bbox on 640 frames at random poses in 8 `test` houses): half lifestyle shots,
half product shots with the full augmentation (mosaics, painted occluders) scored 10.5; 80 % home
photos with the full augmentation 11.2; 80 % home photos with the light augmentation 15.4.
Mosaics shrink objects that home photos already show small. It takes both: without the home
photos the light level is the worse one (7.6 against 10.3). Why 20 epochs: they fit 12 minutes in
fp32 on two cores without AMX (630 s with the RGB-D network: 80 s of catalog rendering, 27 s per
epoch); the RGB-D network then scores 14.3 on those frames.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from curator.detectors.builtin.configuration import LossConfig, TrainConfig, augment_config
from curator.detectors.builtin.data import TRAINING_ARRAYS, TrainingSet
from curator.store.tables import atomic_path


def pretrain_config(settings: Any, seed: int, precision: str) -> TrainConfig:
    """The TrainConfig of the ``pretrain`` stage's settings (epochs, batch_size, lr, weight_decay,
    augment level, small_instance_weight, extra_classes): warm-up, then cosine decay."""
    return TrainConfig(
        epochs=settings.epochs,
        batch_size=settings.batch_size,
        lr=settings.lr,
        weight_decay=settings.weight_decay,
        seed=seed,
        precision=precision,
        augment=augment_config(settings.augment),
        loss=LossConfig(small_instance_weight=settings.small_instance_weight),
        extra_class_targets=settings.extra_classes,
    )


def catalog_training_set(settings: Any, seed: int, width: int, height: int) -> TrainingSet:
    """The catalog's ``settings.images`` training images (split 'train') with their targets."""
    return TrainingSet.from_catalog(settings.images, seed, width, height, "train", settings.boundary_radius, settings.context,
                                    settings.homes, settings.extra_classes)


def save_training_set(path: Path, data: TrainingSet) -> None:
    """Cache a TrainingSet as one .npz (atomically), so a resumed run does not render it again."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **{k: getattr(data, k) for k in TRAINING_ARRAYS})


def load_training_set(path: Path) -> TrainingSet:
    with np.load(path) as z:
        return TrainingSet(*(z[k] if k in z else None for k in TRAINING_ARRAYS))


def catalog_card(settings: Any, seed: int, extra_classes: tuple[str, ...]) -> dict[str, Any]:
    """The model card's ``training_data``: which catalog images, so that fine-tuning can render
    them again for replay (curator.detectors.builtin.finetune.replay_set)."""
    from curator.sim.catalog import CATALOG_VERSION

    return {"source": "curator.sim.catalog", "catalog_version": CATALOG_VERSION, "split": "train", "images": settings.images,
            "seed": seed, "lifestyle_share": settings.context, "home_photo_share": settings.homes,
            "extra_classes": list(extra_classes)}
