"""One entry point to load any detector curator knows: ``load_detector(path)``.

- a folder holding ``model.safetensors`` (a pretrain / finetune stage folder), or that file:
  the built-in model (curator.detectors.builtin.detector);
- a folder holding ``model.pt`` (a finetune stage folder of a torchvision model), or any other
  file: a torchvision Faster/Mask R-CNN state dict (curator.detectors.torchvision.adapter), with
  the model card beside it when curator's finetune wrote one.

Anything else raises ModelLoadError saying what was found and what was expected.
"""

from __future__ import annotations

from pathlib import Path

import torch

from curator.categories import CategorySet
from curator.detectors.builtin.detector import WEIGHTS_FILE, BuiltinDetector, ModelLoadError
from curator.detectors.interface import Detector


def is_builtin(path: str | Path) -> bool:
    """Whether ``path`` holds the built-in model (a .safetensors file, or a folder with one)."""
    path = Path(path)
    return path.suffix == ".safetensors" or (path.is_dir() and (path / WEIGHTS_FILE).is_file())


def load_detector(path: str | Path, device: torch.device | str = "cpu", precision: str = "auto",
                  categories: CategorySet | None = None, **options) -> Detector:
    """Load the detector stored at ``path``, predicting ``categories`` (the run's; default the
    paper's six); ``options`` go to the adapter (min_size, class_map, ...).

    ``precision`` (curator.device) applies to the built-in model; torchvision models run in fp32.
    The built-in model knows the paper's six only: other categories are refused.
    """
    path = Path(path)
    if not path.exists():
        raise ModelLoadError(f"{path}: no such file or folder")
    if is_builtin(path):
        if categories is not None and not categories.is_paper:
            raise ModelLoadError(f"{path}: the built-in detector predicts the paper's six categories only, this run's are "
                                 f"[{categories.describe()}]; use a torchvision checkpoint (data/README.md, 'Your own categories')")
        return BuiltinDetector.load(path, device=device, precision=precision, **_builtin_options(options))
    if path.is_dir():
        from curator.detectors.torchvision.adapter import TORCHVISION_WEIGHTS

        if (path / TORCHVISION_WEIGHTS).is_file():
            path = path / TORCHVISION_WEIGHTS
        else:
            found = sorted(p.name for p in path.iterdir())[:10]
            raise ModelLoadError(
                f"{path}: folder without {WEIGHTS_FILE} or {TORCHVISION_WEIGHTS} (found: {', '.join(found) or 'nothing'})"
            )
    from curator.detectors.torchvision.adapter import load_torchvision_detector

    return load_torchvision_detector(path, device=device, categories=categories, **options)


def _builtin_options(options: dict) -> dict:
    allowed = {"batch_size"}
    unknown = set(options) - allowed
    if unknown:
        raise ValueError(f"options {sorted(unknown)} apply to torchvision checkpoints, not the built-in model")
    return options
