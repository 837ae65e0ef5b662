"""The built-in detector: speed, pre-training time, domain gap, what labels buy, and a diagnosis.

One run prints every figure the detector is judged by, on one machine:

- ``pretrain_s``: the ``pretrain`` stage from nothing (catalog rendering + training + held-out
  catalog AP50), with its default params;
- ``houses_test_ap50_*``: that pre-trained model on 640 frames at random poses in the first 8
  `test` houses (80 each, the evaluation set of every detector figure in the README);
- ``indomain_ap50_*``: the *in-domain ceiling*: the same network trained from nothing on 2,000
  frames of 50 `train` houses instead of the catalog, with the pre-training's schedule
  stretched to ``INDOMAIN_EPOCHS`` (60) epochs: 47.5 AP50 bbox, 29-36 minutes (fp32, 2-core AMD
  EPYC Zen 4). The schedule's length binds it: the pre-training's own 20 epochs score 30.8
  there, and before the loss weighed small objects 20, 40, 60 and 80 epochs scored 30.6, 37.7,
  41.5 and 42.0 (benchmarks/results/archive/2026-12-21_detector_diagnosis.md section 0.4): what the network can
  learn from house frames levels off after about 60;
- ``finetune_gain_*``: the pre-trained model fine-tuned as the finetune stage does on 150 labeled
  frames (``FINETUNE_150``: its default 40 epochs, batch 16, lr 1e-4 fixed, as many replayed
  catalog images) on 150 frames drawn at random from those 2,000, for
  3 seeds (which frames, data order, augmentation): AP50 gain on the 640 frames;
- the diagnosis on the 640 frames: ground-truth semantics through the post-processing, with and
  without ground-truth boundaries (the grouping's ceiling); ground-truth instance masks with the
  model's class distributions (the classifier's ceiling); the model's per-pixel semantics as
  semantic segmentation (IoU per class, pixel recall of objects by size), for the pre-trained and
  the in-domain model;
- frames/s at 160x120 (network + post-processing, batch 1 and batched) and training ms per
  image, in the arithmetic ``auto`` picks here and in fp32, same run;
- ``*_cpu_steal_percent``: the share of CPU time the hypervisor gave elsewhere during
  pre-training, in-domain training and the speed figures (``cpu_steal_percent``: the whole run).
  Speeds from a run with much steal are not the machine's.

``CURATOR_BENCH_PRECISION`` (``auto``, ``fp32``, ``bf16``; default ``auto``) sets the arithmetic
of pre-training, in-domain training and fine-tuning; ``CURATOR_BENCH_INDOMAIN_EPOCHS`` (a positive
integer) the in-domain training's epochs (20 take a third of the time). Quick mode (CI-sized) shrinks every count.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from curator.benchmarks import CpuSteal, peak_rss_mb
from curator.provenance import cpu_model

WIDTH, HEIGHT = 160, 120
INDOMAIN_EPOCHS = 60
"""The in-domain training's default epochs: where the ceiling levels off (module docstring)."""


def house_frames(split: str, houses: int, per_house: int, seed: int) -> list:
    """Frames at random poses of the first ``houses`` houses of ``split`` showing a target."""
    from curator.sim import house_frames as frames_of, scene_ids

    frames = []
    for sid in scene_ids(split, houses):
        try:
            frames += list(frames_of(sid, per_house, seed=seed, width=WIDTH, height=HEIGHT, min_targets=1))
        except ValueError:  # a house the generator cannot build: skip it, the figure says how many frames
            continue
    return frames


def _truths(frames: list) -> list:
    from curator.evaluation.ap import objects_from_instance_ids

    return [objects_from_instance_ids(f.instance_ids, f.categories) for f in frames]


def _inputs(frames: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, H, W, 3) RGB, (N, H, W) depth and height above the floor of HouseFrames."""
    from curator.detectors.builtin.data import sample_height

    return np.stack([f.rgb for f in frames]), np.stack([f.depth for f in frames]), np.stack([sample_height(f) for f in frames])


def _ap(detector, frames: list, prefix: str) -> dict:
    from curator.evaluation.ap import evaluate_detector

    rgbs, depths, heights = _inputs(frames)
    res = evaluate_detector(detector, rgbs, _truths(frames), depths=depths, heights=heights)
    out = {f"{prefix}_ap50_bbox": round(res.bbox, 2), f"{prefix}_ap50_segm": round(res.segm, 2)}
    out.update({f"{prefix}_ap50_bbox_{c}": round(v, 1) for c, v in res.ap50["bbox"].items() if c != "average"})
    return out


# -- diagnosis ---------------------------------------------------------------------------------


def grouping_ceiling(frames: list, boundaries: bool) -> float:
    """AP50 bbox of one-hot ground-truth semantics (and boundaries) through the post-processing."""
    from curator.detectors.builtin.postprocess import instances_from_dense
    from curator.detectors.builtin.data import make_targets
    from curator.evaluation.ap import EvalImage, evaluate_ap50, objects_from_detections

    images = []
    for f, truth in zip(frames, _truths(frames)):
        sem, bnd = make_targets(f.instance_ids, f.categories)
        probs = np.eye(7, dtype=np.float32)[sem].transpose(2, 0, 1)
        seams = bnd.astype(np.float32) if boundaries else np.zeros(sem.shape, np.float32)
        images.append(EvalImage(HEIGHT, WIDTH, truth, objects_from_detections(instances_from_dense(probs, seams))))
    return evaluate_ap50(images).bbox


def _dense_probs(detector, frames: list) -> np.ndarray:
    out = []
    for start in range(0, len(frames), 64):
        dense = detector.forward(*_inputs(frames[start : start + 64]))
        out.append(dense.class_logits.softmax(1).numpy())
    return np.concatenate(out)


def classifier_ceiling(frames: list, probs: np.ndarray) -> float:
    """AP50 bbox of the ground-truth instance masks, each labelled by the mean of the model's
    per-pixel distribution over it: what perfect grouping would give with these semantics."""
    from curator.evaluation.ap import EvalImage, evaluate_ap50, objects_from_masks

    images = []
    for f, p, truth in zip(frames, probs, _truths(frames)):
        ids = [i for i in sorted(f.categories) if f.categories[i]]
        preds = []
        if ids:
            masks = np.stack([f.instance_ids == i for i in ids])
            dist = np.stack([p[:, m].mean(axis=1) for m in masks])
            labels = dist[:, 1:].argmax(1) + 1
            preds = objects_from_masks(masks, labels, dist[np.arange(len(ids)), labels])
        images.append(EvalImage(HEIGHT, WIDTH, truth, preds))
    return evaluate_ap50(images).bbox


SIZE_BUCKETS = ((0, 64), (64, 256), (256, 1024), (1024, None))
"""Object sizes (pixels at 160x120) for the pixel recall of the semantics."""


def semantic_figures(frames: list, probs: np.ndarray, prefix: str) -> dict:
    """IoU per class of the argmax semantics, and the share of each object's pixels given its class."""
    from curator.categories import CATEGORIES
    from curator.detectors.builtin.data import make_targets

    pred = probs.argmax(1)
    sem = np.stack([make_targets(f.instance_ids, f.categories)[0] for f in frames])
    out = {}
    for k, name in enumerate(("background", *CATEGORIES)):
        inter, union = np.sum((pred == k) & (sem == k)), np.sum((pred == k) | (sem == k))
        out[f"{prefix}_iou_{name}"] = round(100.0 * inter / max(union, 1), 1)
    recall: dict[tuple, list[float]] = {b: [] for b in SIZE_BUCKETS}
    for f, p in zip(frames, pred):
        for i, c in f.categories.items():
            m = f.instance_ids == i
            area = int(m.sum())
            for lo, hi in SIZE_BUCKETS:
                if area >= lo and (hi is None or area < hi):
                    recall[(lo, hi)].append(float(np.mean(p[m] == c)))
    for (lo, hi), v in recall.items():
        out[f"{prefix}_pixel_recall_{lo}_{hi or 'up'}px"] = round(100.0 * float(np.mean(v)), 1) if v else None
    return out


# -- speed -------------------------------------------------------------------------------------


def _fps(detector, rgbs: np.ndarray, depths: np.ndarray, heights: np.ndarray, batch: int, seconds: float = 3.0) -> float:
    """Best frames/s over repeated passes (network + post-processing)."""
    detector.batch_size = batch
    detector.predict(rgbs[:batch], depths[:batch], heights[:batch])  # warm-up
    best, deadline = 0.0, time.perf_counter() + seconds
    while time.perf_counter() < deadline:
        t = time.perf_counter()
        if batch == 1:
            for f, d, h in zip(rgbs[:16], depths[:16], heights[:16]):
                detector.predict(f[None], d[None], h[None])
            n = 16
        else:
            detector.predict(rgbs, depths, heights)
            n = len(rgbs)
        best = max(best, n / (time.perf_counter() - t))
    return best


def _train_ms_per_image(net, data, precision: str, steps: int = 6) -> float:
    """Wall ms per training image of pre-training's step (light augmentation + forward + backward + AdamW)."""
    import copy

    from curator.detectors.builtin.augment import augment
    from curator.detectors.builtin.configuration import augment_config
    from curator.detectors.builtin.train import train_step

    net = copy.deepcopy(net).to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    idx = np.arange(min(32, len(data)))
    gen = torch.Generator().manual_seed(0)
    aug = augment_config("light")
    train_step(net, opt, augment(data.batch(idx), aug, gen), precision=precision)  # warm-up
    t = time.perf_counter()
    for _ in range(steps):
        train_step(net, opt, augment(data.batch(idx), aug, gen), precision=precision)
    return 1000.0 * (time.perf_counter() - t) / (steps * len(idx))


# -- training runs -----------------------------------------------------------------------------


def train_in_domain(data, params, precision: str, seed: int = 0):
    """The pretrain stage's network and schedule, trained on house frames instead of the catalog."""
    from curator.detectors import BuiltinDetector
    from curator.detectors.builtin.model import DenseDetectorNet
    from curator.detectors.builtin.configuration import LossConfig, TrainConfig, augment_config
    from curator.detectors.builtin.train import fit

    torch.manual_seed(seed)
    net = DenseDetectorNet()
    config = TrainConfig(epochs=params.epochs, batch_size=params.batch_size, lr=params.lr, weight_decay=params.weight_decay,
                         seed=seed, precision=precision, augment=augment_config(params.augment),
                         loss=LossConfig(small_instance_weight=params.small_instance_weight))
    fit(net, data, config)
    return BuiltinDetector(net, precision=precision)


FINETUNE_150 = {"epochs": 40, "batch_size": 16, "lr": 1e-4, "schedule": "constant", "warmup_steps": 10, "replay": 0.5}
"""The finetune stage's params for 150 labeled frames: its defaults, epochs by default_epochs (a
test keeps them equal)."""


def finetune_random(model_dir: Path, frames: list, count: int, seed: int, precision: str, work: Path,
                    epochs: int | None = None):
    """The finetune stage's recipe for 150 frames (FINETUNE_150) on ``count`` frames drawn at random (oracle labels);
    ``epochs`` shortens it (quick mode)."""
    import json

    from curator.detectors import BuiltinDetector
    from curator.detectors.builtin.data import TrainingSet
    from curator.stages.finetune import FinetuneParams
    from curator.detectors.builtin.finetune import FinetuneRun, concat, finetune_config, replay_count, replay_set

    params = FinetuneParams(**{**FINETUNE_150, **({"epochs": epochs} if epochs else {})})
    pick = np.random.default_rng([seed, 150]).choice(len(frames), size=min(count, len(frames)), replace=False)
    data = TrainingSet.from_samples([frames[i] for i in sorted(pick)])
    card = json.loads((model_dir / "model_card.json").read_text())
    replayed = replay_count(len(data), params.replay, card["training_data"]["images"])
    if replayed:
        data = concat(data, replay_set(card["training_data"], replayed, WIDTH, HEIGHT))
    detector = BuiltinDetector.load(model_dir, precision=precision)
    net = detector.net
    folder = work / f"finetune-{seed}"
    folder.mkdir(parents=True, exist_ok=True)
    config = finetune_config(params, seed, precision)
    run = FinetuneRun(net, data, None, config, folder)
    for epoch in range(config.epochs):
        run.epoch(epoch)
    run.finish()
    return BuiltinDetector(net, detector.postprocess, precision=precision)


def indomain_epochs(default: int) -> int:
    """The in-domain training's epochs: ``CURATOR_BENCH_INDOMAIN_EPOCHS`` when set, else ``default``."""
    value = os.environ.get("CURATOR_BENCH_INDOMAIN_EPOCHS", "").strip()
    if not value:
        return default
    if not value.isdigit() or int(value) < 1:
        raise ValueError(f"CURATOR_BENCH_INDOMAIN_EPOCHS={value!r}: give a positive whole number of epochs (e.g. 20), or unset it "
                         f"for {default}")
    return int(value)


def run(quick: bool = False) -> dict:
    from curator.device import bf16_is_fast, resolve_precision
    from curator.detectors import BuiltinDetector
    from curator.detectors.builtin.data import TrainingSet
    from curator.pipeline import validate_pipeline
    from curator.pipeline.runner import plan, run_pipeline
    from curator.stages.pretrain import PretrainParams

    requested = os.environ.get("CURATOR_BENCH_PRECISION", "auto")
    precision = resolve_precision(requested, "cpu")
    # bundled: false, so the pre-training is timed rather than copied from the shipped model
    pretrain_params = {"images": 64, "epochs": 1, "val_images": 16, "bundled": False} if quick else {"bundled": False}
    params = PretrainParams(**pretrain_params)
    indomain_params = params.model_copy(update={"epochs": indomain_epochs(params.epochs if quick else INDOMAIN_EPOCHS)})
    out: dict = {"cpu": cpu_model(), "amx_bf16_fast": bf16_is_fast("cpu"), "precision": precision,
                 "torch_threads": torch.get_num_threads()}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0, steal = time.perf_counter(), CpuSteal()
        pipeline = validate_pipeline({"workdir": str(tmp / "work"), "seed": 0, "settings": {"precision": requested},
                                      "stages": [{"name": "pretrain", "type": "pretrain", "params": pretrain_params}]})
        result = run_pipeline(pipeline, plan(pipeline))[0]
        if result.status == "failed":
            raise RuntimeError(result.error)
        summary = result.summary
        out.update(pretrain_s=round(time.perf_counter() - t0, 1), pretrain_cpu_steal_percent=steal.percent(),
                   pretrain_images=params.images, pretrain_epochs=params.epochs,
                   catalog_val_ap50_bbox=summary.get("catalog_val_ap50_bbox"))
        model_dir = tmp / "work" / "pretrain"
        pretrained = BuiltinDetector.load(model_dir, precision=precision)

        test = house_frames("test", 3 if quick else 8, 20 if quick else 80, seed=1)
        train = house_frames("train", 4 if quick else 50, 10 if quick else 40, seed=7)
        out.update(houses_test_frames=len(test), houses_train_frames=len(train))
        out.update(_ap(pretrained, test, "houses_test"))

        # diagnosis: the grouping's and the classifier's ceilings, the semantics
        out["gt_semantics_ap50_bbox"] = round(grouping_ceiling(test, boundaries=False), 2)
        out["gt_semantics_gt_boundaries_ap50_bbox"] = round(grouping_ceiling(test, boundaries=True), 2)
        probs = _dense_probs(pretrained, test)
        out["pretrained_gt_masks_ap50_bbox"] = round(classifier_ceiling(test, probs), 2)
        out.update(semantic_figures(test, probs, "pretrained"))

        # in-domain ceiling
        t, steal = time.perf_counter(), CpuSteal()
        indomain = train_in_domain(TrainingSet.from_samples(train), indomain_params, precision)
        out.update(indomain_epochs=indomain_params.epochs, indomain_train_s=round(time.perf_counter() - t, 1),
                   indomain_cpu_steal_percent=steal.percent())
        out.update(_ap(indomain, test, "indomain"))
        probs = _dense_probs(indomain, test)
        out["indomain_gt_masks_ap50_bbox"] = round(classifier_ceiling(test, probs), 2)
        out.update(semantic_figures(test, probs, "indomain"))

        # what 150 random labels buy
        gains = []
        for seed in range(3):
            tuned = finetune_random(model_dir, train, 20 if quick else 150, seed, precision, tmp, epochs=2 if quick else None)
            ap = _ap(tuned, test, "tuned")["tuned_ap50_bbox"]
            gains.append(round(ap - out["houses_test_ap50_bbox"], 2))
        out.update(finetune_labeled_frames=20 if quick else 150, finetune_epochs=2 if quick else FINETUNE_150["epochs"],
                   finetune_gain_bbox_per_seed=gains,
                   finetune_gain_bbox_mean=round(float(np.mean(gains)), 2))

        # speed
        steal = CpuSteal()
        inputs = _inputs(test[:64])
        fp32 = BuiltinDetector(pretrained.net, pretrained.postprocess, precision="fp32")
        seconds = 1.0 if quick else 3.0
        out["fps_160x120_batch1_fp32"] = round(_fps(fp32, *inputs, 1, seconds), 1)
        out["fps_160x120_batched_fp32"] = round(_fps(fp32, *inputs, 32, seconds), 1)
        data = TrainingSet.from_samples(test[:32])
        steps = 2 if quick else 6
        out["train_ms_per_image_160x120_fp32"] = round(_train_ms_per_image(pretrained.net, data, "fp32", steps), 2)
        if precision != "fp32":
            auto = BuiltinDetector(pretrained.net, pretrained.postprocess, precision=precision)
            out[f"fps_160x120_batched_{precision}"] = round(_fps(auto, *inputs, 32, seconds), 1)
            out[f"train_ms_per_image_160x120_{precision}"] = round(_train_ms_per_image(pretrained.net, data, precision, steps), 2)
        out["speed_cpu_steal_percent"] = steal.percent()
    out["peak_rss_mb"] = round(peak_rss_mb(), 1)
    return out
