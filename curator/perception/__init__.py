"""Perception: the detector contract, curator's built-in model, the torchvision Mask R-CNN
adapter, training and the per-batch detection function.

Public API::

    from curator.perception import load_detector, FrameDetections
    det = load_detector(workdir / "pretrain")          # a stage folder, a .safetensors or a .pt file
    results = det.predict(frames, depth)                # (N, H, W, 3) uint8 (+ (N, H, W) metres) -> list[FrameDetections]
                                                        # depth is optional; torchvision detectors ignore it

    from curator.perception import BuiltinDetector, TrainingSet, TrainConfig, fit, train_step
"""

from curator.perception.builtin import BuiltinDetector, ModelLoadError
from curator.perception.interface import Detector, DetectionError, FrameDetections
from curator.perception.loading import load_detector
from curator.perception.model import DenseDetectorNet, DenseOutput, ModelConfig
from curator.perception.postprocess import PostprocessConfig
from curator.perception.train import (
    AugmentConfig,
    FitResult,
    LossConfig,
    TrainConfig,
    Trainer,
    TrainingBatch,
    TrainingSet,
    augment,
    fit,
    make_targets,
    train_step,
)

__all__ = [
    "AugmentConfig",
    "BuiltinDetector",
    "DenseDetectorNet",
    "DenseOutput",
    "DetectionError",
    "Detector",
    "FitResult",
    "FrameDetections",
    "LossConfig",
    "ModelConfig",
    "ModelLoadError",
    "PostprocessConfig",
    "TrainConfig",
    "Trainer",
    "TrainingBatch",
    "TrainingSet",
    "augment",
    "fit",
    "load_detector",
    "make_targets",
    "train_step",
]
