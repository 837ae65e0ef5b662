"""Perception: the detector contract, curator's built-in model, the torchvision Mask R-CNN
adapter, training and the per-batch detection function.

Public API::

    from curator.detectors import load_detector, FrameDetections
    det = load_detector(workdir / "pretrain")          # a stage folder, a .safetensors or a .pt file
    results = det.predict(frames, depth)                # (N, H, W, 3) uint8 (+ (N, H, W) metres) -> list[FrameDetections]
                                                        # depth is optional; torchvision detectors ignore it

    from curator.detectors import BuiltinDetector, TrainingSet, TrainConfig, fit, train_step
"""

from curator.detectors.builtin.detector import BuiltinDetector, ModelLoadError
from curator.detectors.interface import Detector, DetectionError, FrameDetections
from curator.detectors.loading import load_detector
from curator.detectors.builtin.model import DenseDetectorNet, DenseOutput, ModelConfig
from curator.detectors.builtin.postprocess import PostprocessConfig
from curator.detectors.builtin.configuration import AugmentConfig, LossConfig, TrainConfig
from curator.detectors.builtin.train import FitResult, Trainer, fit, train_step
from curator.detectors.builtin.data import TrainingBatch, TrainingSet, make_targets
from curator.detectors.builtin.augment import augment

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
