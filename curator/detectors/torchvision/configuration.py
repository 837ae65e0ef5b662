"""The torchvision family's fine-tuning configuration, every setting declared once: the recipe a
pipeline writes under ``finetune``'s ``torchvision:`` and the schedule the trainer runs."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pydantic import Field

from curator.strict_model import StrictModel


class TorchvisionRecipe(StrictModel):
    """torchvision's detection recipe: optimiser, learning rate, frozen stages, proposals, input size
    and class map (the ``finetune`` stage's ``torchvision:`` block). The stage's ``epochs``,
    ``batch_size``, ``warmup_steps``, ``schedule`` and ``augment`` (flips) apply too, through
    :class:`TorchvisionFinetuneConfig`."""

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
        None, description="Model class index -> category (id or name of settings.categories), for heads that are neither "
        "COCO (91) nor the categories' own (C + 1); default: the card's or the head size's.")

    def load_options(self) -> dict:
        """The loader options set here (curator.detectors.loading.load_detector's keywords)."""
        return {k: v for k, v in (("class_map", self.class_map), ("min_size", self.min_size), ("max_size", self.max_size))
                if v is not None}


@dataclass(frozen=True)
class TorchvisionFinetuneConfig:
    """How to fine-tune a torchvision detector: the schedule the stage sets (its epochs, batch size,
    warm-up, schedule and flips) and the recipe (its ``torchvision:`` block)."""

    epochs: int = 20
    batch_size: int = 4
    warmup_steps: int = 10
    schedule: str = "constant"
    """'constant' or 'cosine' (decay over all epochs to 5 % of lr)."""
    hflip: bool = True
    seed: int = 0
    checkpoint_every: int = 50
    recipe: TorchvisionRecipe = field(default_factory=TorchvisionRecipe)
