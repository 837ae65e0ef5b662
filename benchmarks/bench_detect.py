"""Detector speed and domain gap: frames/s of the built-in model at 160x120 (batch 1 and
batched, network + post-processing, the way the policy and the detect stage call it), the wall
time of the ``pretrain`` stage from nothing (catalog rendering + training + held-out evaluation),
and the pre-trained model's AP50 on held-out catalog images vs frames of `test` houses.

Full mode runs the pretrain stage with its default params (the <= 15 minute target on two CPU
cores) and scores it on 640 frames at random poses in the first 8 `test` houses (80 each, the
set the README's detector figures use; until session 9 it was 240 frames of 6 houses, on which
the session-9 default scored 14.0 against 15.4-15.5 on the 640); quick mode a short one (200
images, 1 epoch) on 60 frames. Frames/s are measured with the model that run produced, on
rendered house frames, so post-processing sees realistic instance maps.

``precision`` is what settings' ``auto`` chose on this machine (curator.device: bf16 autocast on
CUDA and AMX CPUs, else fp32). Frames/s and training ms per image are also measured in fp32 in the
same run (``*_fp32`` keys), so the speed-up is a ratio of two figures from one machine state.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from curator.bench import peak_rss_mb

WIDTH, HEIGHT = 160, 120


def _house_frames(houses: int, per_house: int) -> list:
    """Frames at random poses of the first `test` houses that show at least one target."""
    from curator.sim import house_frames, scene_ids

    frames = []
    for sid in scene_ids("test", houses):
        try:
            frames += list(house_frames(sid, per_house, seed=1, width=WIDTH, height=HEIGHT, min_targets=1))
        except ValueError:  # a house the generator cannot build: skip it, the figure says how many frames
            continue
    return frames


def _house_ap50(detector, frames: list) -> dict:
    from curator.training.evaluation import evaluate_detector, objects_from_instance_ids

    truths = [objects_from_instance_ids(f.instance_ids, f.categories) for f in frames]
    rgbs = np.stack([f.rgb for f in frames])
    all_sizes = evaluate_detector(detector, rgbs, truths)
    large = evaluate_detector(detector, rgbs, truths, min_area=200)
    return {
        "houses_test_ap50_bbox": round(all_sizes.bbox, 2),
        "houses_test_ap50_segm": round(all_sizes.segm, 2),
        "houses_test_ap50_bbox_min200px": round(large.bbox, 2),
        "houses_test_frames": len(frames),
    }


def _fps(detector, frames: np.ndarray, batch: int, seconds: float = 3.0) -> tuple[float, float]:
    """(frames/s, CPU ms per frame) over repeated passes.

    Frames/s is the best pass (the machine may be shared); CPU ms per frame is this process's CPU
    time over all passes, which contention inflates far less than wall time (two threads: a
    dedicated two-core machine runs at about 2000 / cpu_ms frames/s at best).
    """
    detector.batch_size = batch
    detector.predict(frames[:batch])  # warm-up
    best, frames_done = 0.0, 0
    cpu0, deadline = time.process_time(), time.perf_counter() + seconds
    while time.perf_counter() < deadline:
        t = time.perf_counter()
        if batch == 1:
            for f in frames[:16]:
                detector.predict(f[None])
            n = 16
        else:
            detector.predict(frames)
            n = len(frames)
        frames_done += n
        best = max(best, n / (time.perf_counter() - t))
    return best, 1000.0 * (time.process_time() - cpu0) / frames_done


def _train_ms_per_image(net, data, precision: str, steps: int = 6) -> float:
    """Wall ms per training image of pre-training's step (augmentation + forward + backward + AdamW)."""
    import copy

    from curator.perception.train import AugmentConfig, augment, train_step

    net = copy.deepcopy(net).to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    idx = np.arange(min(32, len(data)))
    gen = torch.Generator().manual_seed(0)
    train_step(net, opt, augment(data.batch(idx), AugmentConfig(), gen), precision=precision)  # warm-up
    t = time.perf_counter()
    for _ in range(steps):
        train_step(net, opt, augment(data.batch(idx), AugmentConfig(), gen), precision=precision)
    return 1000.0 * (time.perf_counter() - t) / (steps * len(idx))


def run(quick: bool = False, keep_model: str | None = None) -> dict:
    from curator.perception import BuiltinDetector
    from curator.pipeline.testing import run_pipeline
    from curator.stages.pretrain import PretrainParams

    params = {"images": 200, "epochs": 1, "val_images": 50} if quick else {}
    with tempfile.TemporaryDirectory() as tmp:
        t0, cpu0 = time.perf_counter(), time.process_time()
        results = run_pipeline({"seed": 0, "stages": [{"name": "pretrain", "type": "pretrain", "params": params}]}, Path(tmp))
        pretrain_s, pretrain_cpu_s = time.perf_counter() - t0, time.process_time() - cpu0
        summary = results[0].summary
        detector = BuiltinDetector.load(Path(tmp) / "work" / "pretrain", device="cpu")
        if keep_model is not None:  # keep the trained model (to look at, or reuse)
            shutil.copytree(Path(tmp) / "work" / "pretrain", keep_model, dirs_exist_ok=True)
    from curator.device import resolve_precision
    from curator.perception.train import TrainingSet

    precision = resolve_precision("auto", "cpu")
    houses = _house_frames(3 if quick else 8, 20 if quick else 80)  # full: the README's 640 frames of 8 test houses
    frames = np.stack([f.rgb for f in houses[:64]])
    fps1, cpu1 = _fps(detector, frames, 1)
    fps32, cpu32 = _fps(detector, frames, 32)
    fp32 = BuiltinDetector(detector.net, detector.postprocess, device="cpu", precision="fp32")
    fps1_fp32, _ = _fps(fp32, frames, 1)
    fps32_fp32, _ = _fps(fp32, frames, 32)
    data = TrainingSet.from_samples(houses[:32])
    train_ms = _train_ms_per_image(detector.net, data, precision)
    train_ms_fp32 = _train_ms_per_image(detector.net, data, "fp32")
    return {
        "precision": precision,
        "pretrain_s": round(pretrain_s, 1),
        "pretrain_cpu_s": round(pretrain_cpu_s, 1),
        "pretrain_images": params.get("images", PretrainParams().images),
        "pretrain_epochs": params.get("epochs", PretrainParams().epochs),
        "catalog_val_ap50_bbox": summary.get("catalog_val_ap50_bbox"),
        "catalog_val_ap50_segm": summary.get("catalog_val_ap50_segm"),
        **_house_ap50(detector, houses),
        "fps_160x120_batch1": round(fps1, 1),
        "fps_160x120_batched": round(fps32, 1),
        "fps_160x120_batch1_fp32": round(fps1_fp32, 1),
        "fps_160x120_batched_fp32": round(fps32_fp32, 1),
        "train_ms_per_image_160x120": round(train_ms, 2),
        "train_ms_per_image_160x120_fp32": round(train_ms_fp32, 2),
        "cpu_ms_per_frame_160x120_batch1": round(cpu1, 2),
        "cpu_ms_per_frame_160x120_batched": round(cpu32, 2),
        "batch_size_batched": 32,
        "torch_threads": torch.get_num_threads(),
        "peak_rss_mb": round(peak_rss_mb(), 1),
    }
