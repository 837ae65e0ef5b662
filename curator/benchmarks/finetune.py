"""Fine-tuning speed of torchvision detectors on CPU or CUDA: labeled frames per second of
torchvision's recipe (curator.detectors.torchvision.finetune) for a MobileNetV3-FPN Faster R-CNN
and a ResNet-50-FPN Mask R-CNN, initialised at random (no download), on simulator frames
labeled by the oracle. fp32: torchvision models train in fp32 here.

Full: 24 frames of 160x120 (the first epoch of 6 steps warms up, the second is timed), 4 per step, torchvision's 512 sampled proposals per image, MobileNet
at min_size 240 and Mask R-CNN at 480 (the sizes the docs quote). Quick: MobileNet only, 8 frames
at min_size 96 and 64 proposals, to check the bench works.
"""

from __future__ import annotations

import time

import numpy as np
import pyarrow as pa
import torch
import torchvision

from curator.provenance import code_commit, cpu_model
from curator.device import resolve_device
from curator.detectors.torchvision.adapter import TorchvisionDetector, freeze_batch_norm
from curator.detectors.torchvision.configuration import TorchvisionFinetuneConfig, TorchvisionRecipe
from curator.detectors.torchvision.finetune import TorchvisionFinetune, TrainingFrame

BUILDERS = {
    "fasterrcnn_mobilenet_v3_large_fpn": torchvision.models.detection.fasterrcnn_mobilenet_v3_large_fpn,
    "maskrcnn_resnet50_fpn": torchvision.models.detection.maskrcnn_resnet50_fpn,
}


def labeled_frames(n: int, width: int, height: int) -> list[TrainingFrame]:
    """``n`` simulator frames of one `train` house with their oracle masks and categories."""
    from curator.labeling.oracle import instance_categories, oracle_frame_labels
    from curator.detectors.rle import rle_to_mask
    from curator.exploration.episodes import EpisodeSpec, instance_rows, run_episode
    from curator.store.codecs import decode_rgb

    rows = run_episode(EpisodeSpec(scene_id="train-0002", episode_index=0, seed=0, steps=n - 1, width=width, height=height,
                                   policy="random_goal"))
    cats = instance_categories(pa.Table.from_pylist(instance_rows("train-0002")))
    frames = []
    for row in rows:
        objs = [r for r in oracle_frame_labels(row, cats) if r["category_id"] != 0]
        masks = np.stack([rle_to_mask(r["mask_rle"], height, width) for r in objs]) if objs else np.zeros((0, height, width), bool)
        frames.append(TrainingFrame(decode_rgb(row["rgb"]), masks, [r["category_id"] for r in objs]))
    return frames


def frames_per_s(arch: str, frames: list[TrainingFrame], min_size: int, rois: int, proposals: int, device) -> float:
    """Labeled frames per second over the second epoch (the first warms up)."""
    torch.manual_seed(0)
    model = freeze_batch_norm(BUILDERS[arch](weights=None, weights_backbone=None, num_classes=7))
    detector = TorchvisionDetector(model, device=device, min_size=min_size, max_size=int(min_size * 4 / 3) + 1, architecture=arch)
    config = TorchvisionFinetuneConfig(epochs=2, batch_size=4, warmup_steps=0,
                                       recipe=TorchvisionRecipe(rois_per_image=rois, proposals_per_image=proposals))
    run = TorchvisionFinetune(detector, frames, config)
    run.train_epoch(0)
    if device.type == "cuda":
        torch.cuda.synchronize()
    started = time.perf_counter()
    run.train_epoch(1)
    if device.type == "cuda":
        torch.cuda.synchronize()
    return run.steps_per_epoch * run.batch_size / (time.perf_counter() - started)


def run(quick: bool = False) -> dict:
    device = resolve_device("auto")
    result = {"device": str(device), "cpu_model": cpu_model(), "torch_threads": torch.get_num_threads(), "precision": "fp32",
              "commit": code_commit(mark_dirty=True)}
    if quick:
        frames = labeled_frames(8, 96, 72)
        result["frames_per_s_fasterrcnn_mobilenet_v3_large_fpn_96"] = round(
            frames_per_s("fasterrcnn_mobilenet_v3_large_fpn", frames, 96, 64, 200, device), 3)
        return result
    frames = labeled_frames(24, 160, 120)
    result["frames_per_s_fasterrcnn_mobilenet_v3_large_fpn_240"] = round(
        frames_per_s("fasterrcnn_mobilenet_v3_large_fpn", frames, 240, 512, 2000, device), 3)
    result["frames_per_s_maskrcnn_resnet50_fpn_480"] = round(frames_per_s("maskrcnn_resnet50_fpn", frames, 480, 512, 2000, device), 3)
    return result
