"""Fine-tuning a detector on labeled frames: the data, the held-out split, early stopping, the
loss curve.

The training itself is curator.detectors.builtin.train (``Trainer``: seeded order and augmentation,
checkpoints, resume); this module only decides *what* it trains on and *when* it stops:

1. ``labeled_set``: labels rows + their frames -> a TrainingSet (masks decoded from RLE; a frame
   labeled empty trains as all background);
2. ``holdout_split``: the last ``fraction`` of each episode's labeled frames (by frame index) are
   held out. Consecutive frames are near-duplicates, so a random split would leak; a tail per
   episode is the closest held-out set a trajectory gives;
3. ``FinetuneRun``: one epoch at a time with a fixed learning rate; after each epoch the mean
   held-out loss; the best epoch's weights are kept; training stops after ``patience`` epochs
   without improvement. Its state (``checkpoint.pt``, ``best.pt``, ``history.json``) lives in the
   stage folder, so a killed run resumes at the step it last saved.

Why no held-out set by default (``holdout_fraction`` 0: all epochs, the last weights kept): on the
demo's 150 labeled frames the held-out loss is lowest after 7-18 epochs, while AP50 on held-out
*houses* keeps rising to epoch 60 (same frames, same start, 4.11 pre-trained: early stopping 3.61,
all 60 epochs 6.18; earlier selection: 1.71 vs 5.18). The pixel loss on a tail of the same
trajectories measures how well near-duplicate frames are memorised, not how well objects are
found elsewhere. Early stopping stays available for labeled sets large enough to spare frames.

Why replay (``replay_set``, the stage's ``replay`` param, default 0.5: as many catalog images as
labeled frames): the labeled frames of a few houses hold few objects of some categories (the
demo's 150 frames: 7 couches, 31 TVs against 80 plants), and 60 epochs on them alone make the
model forget what pre-training taught it about the rest. On 640 frames at random poses in 8
`test` houses an earlier RGB pre-trained model scored AP50 10.5; fine-tuned on its 150 frames alone
6.4 (couch 12.1 -> 7.3, TV 19.8 -> 2.0), fine-tuned on them plus 150 of its catalog images 10.6
(TV 9.7, plants 14.9 -> 24.5, chairs 0.7 -> 4.4). On the demo's own 300 evaluation frames, which
hold few TVs and couches, the gain shrinks from 5.8 -> 8.6 to 5.8 -> 7.5 (one seed each; the
same frames fine-tuned with other seeds without replay scored 6.8-7.6 there). Replay is the
usual remedy for this forgetting; it doubles the steps per epoch. With a stronger RGB
pre-training (15.4 there) even 60 epochs with replay lost (12.2) while 20 gained (15.9; demo set
11.8 -> 14.9).

Why a fixed 1e-4 (AdamW) for the built-in model: about where pre-training's cosine schedule ends
(5 % of its 3e-3 peak), so a hundred frames adapt the features without wrecking them, and the
gain does not hang on which frames were drawn. On 150 random `train`-house frames with replay,
AP50 bbox on 640 `test`-house frames (2-core AMD EPYC Zen 4, fp32; section 0.5 of
benchmarks/results/archive/2026-12-21_detector_diagnosis.md), from a pre-trained model at 18.75: 40 epochs +4.05,
+3.91, +3.77 over three seeds (80 epochs +4.6; 2e-4: +4.6, +4.2, +1.3). A cosine schedule from
1e-3 without replay (``schedule: cosine``) gains more on average but swings with the draw: 80
epochs +9.1, +4.4, +0.5 (seed 2 lost the TVs it knew: 9.4 -> 3.1 AP50). With 2,000 labeled
frames the same cosine schedule gains +13.4 in 10 epochs (150 frames, as many steps: +7.1): the
150-frame gain is bound more by the labels than by the schedule. Those figures predate the
loss's small-object weight (``small_instance_weight``, 3 in pre-training and fine-tuning alike);
with it the same recipe lifts a pre-trained model at 23.67 by +6.04, +5.22 and +5.03 (the
60-epoch in-domain ceiling: 47.49). On that model and the bench's first draw (the demo's recipe:
+6.04), 3e-4 gains +3.47, a background weight of 0.15 +4.37, a small-object weight of 6 +4.69 and
a frozen stem and first three encoder stages +1.71 (section 0.8). The paper fine-tunes Mask
R-CNN at a fixed 1e-3 with SGD, a different optimiser on a different model.

Why a weight average by default (``ema_decay`` unset: the average over the last fifth of the
steps, ``EMA_SHARE``): at a fixed rate the last weights hang on the fine-tune's seed. On the
regime study's 2,400 random frames (seed 0, 20 epochs, 5,500 steps), three fine-tune seeds
scored 36.03, 33.73 and 31.18 AP50 bbox with the last weights (SD 2.43; toilet, 81 labeled
objects, 24.6 / 15.2 / 12.7) and 34.17, 33.90 and 31.97 with the average (SD 1.20), the
same-seed difference -0.30 +- 0.80 (n = 3; 1,000 frames of 20 `test` houses,
benchmarks/results/regime/weight_average_2400_3_seeds.txt). On 150 random frames three seeds
spread by SD 1.13 with the last weights and 0.83 with an average of decay 0.99 (about the last
100 of 720 steps), same-seed difference +0.23 +- 0.76 (n = 3;
benchmarks/results/archive/2026-12-22_finetune_stability.md); on the regime study's 150 random
frames (seed 0) 21.36, 22.59, 20.48 with the last weights (SD 1.06) and 21.56, 22.06, 21.56 with
this default (SD 0.29; its evaluate_checks_b150_s0). The average halved the seed's
spread at 2,400 frames and cut it by a quarter at 150, without moving the mean; three seeds each
cannot prove the variances differ, but the average costs nothing and both budgets point the same
way. ``ema_decay: 0`` keeps the last weights.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from curator.detectors.builtin.configuration import AugmentConfig, LossConfig, TrainConfig, augment_config
from curator.detectors.builtin.data import TRAINING_ARRAYS, TrainingSet
from curator.detectors.builtin.detector import BuiltinDetector
from curator.detectors.builtin.model import DenseDetectorNet
from curator.detectors.builtin.train import Trainer, evaluate_loss, ignore_far_background
from curator.detectors.detect import POSE_COLUMNS, frame_height
from curator.detectors.labeled import labeled_frames
from curator.store.codecs import decode_depth, decode_rgb
from curator.store.frames import FrameKey, key_of
from curator.store.tables import TableReader, atomic_path, atomic_write_bytes

# -- training length ---------------------------------------------------------------------------

EMA_SHARE = 0.2
"""A fine-tune with ``ema_decay`` unset keeps the moving average of its weights over about the
last fifth of its steps (decay 1 - 1 / (0.2 x steps): 0.993 for 720 steps, 0.9991 for 5,500)."""

PRESENTATIONS_AT_150 = 6000
"""Labeled-frame presentations of a fine-tune on 150 frames: 150 x 40 epochs, the demo's length
(its fine-tune: +3.33 +- 1.74 AP50 bbox over pre-trained, n = 40 evaluation episodes,
benchmarks/results/demo/report.txt)."""
BASE_FRAMES = 150
PRESENTATIONS_POWER = 0.75
"""How presentations grow with the labeled frames above 150 (default_epochs)."""
MIN_EPOCHS = 5
MAX_EPOCHS = 120
"""50 frames' epochs: below 50 the presentations shrink with the frames (a handful of frames
is not shown 6,000 times)."""


def default_epochs(labeled_frames: int) -> int:
    """Epochs of a fine-tune on ``labeled_frames`` when ``epochs`` is left unset.

    The presentations grow as the 3/4 power of the frames above 150: 6,000 x (n / 150) ** 0.75,
    so 600 frames train 28 epochs (17,000 presentations) and 2,400 frames 20 (48,000); within 5
    and 120 epochs. Equal epochs would give 2,400 frames 16 times the steps of 150; equal steps
    would show each of 2,400 frames 2.5 times. The regime study checks each length against
    two-thirds of its steps (benchmarks/results/regime/regime.md, AP50 bbox, seed 0): at 150
    frames 27 epochs scored +0.54 ± 1.01 against 40 (converged); at 2,400 frames a square-root
    rule's 10 epochs were still gaining (7 epochs −2.54 ± 1.20 against 10), hence the 3/4 power.
    At 2,400 frames AP50 bbox is 27.7, 30.2, 31.6, 36.0 and 37.2 at 7, 10, 13, 20 and 40 epochs
    (seed 0, one fine-tune seed each, benchmarks/results/regime/finetune_convergence.md); but two
    more fine-tune seeds at 20 epochs scored 33.7 and 31.2, so the steps past 10 epochs are within
    the seed's spread there (SD 2.4 with the last weights, 1.2 with the weight average that is now
    the default): whether 20 epochs are enough at 2,400 frames is still open.
    """
    if labeled_frames < 1:
        raise ValueError(f"default_epochs: {labeled_frames} labeled frames; a fine-tune needs at least one")
    presentations = PRESENTATIONS_AT_150 * max(1.0, labeled_frames / BASE_FRAMES) ** PRESENTATIONS_POWER
    return max(MIN_EPOCHS, min(MAX_EPOCHS, round(presentations / labeled_frames)))


CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"
HISTORY = "history.json"


# -- data --------------------------------------------------------------------------------------


@dataclass
class LabeledSet:
    data: TrainingSet
    keys: list[FrameKey]
    objects: int


def labeled_set(frames: TableReader, labels: Iterable[Mapping[str, Any]], boundary_radius: int = 1) -> LabeledSet:
    """Labels rows + the frames table -> a TrainingSet of the labeled frames, in key order."""
    labeled = labeled_frames(frames, labels, columns=("rgb", "depth", *POSE_COLUMNS))
    sizes = {(f.row["height"], f.row["width"]) for f in labeled}
    if len(sizes) > 1:
        raise ValueError(f"labeled frames come in several sizes {sorted(sizes)}; fine-tuning needs one size")
    rgbs, depths, heights = [], [], []
    for f in labeled:
        rgbs.append(decode_rgb(f.row["rgb"]))
        depths.append(decode_depth(f.row["depth"], (f.row["height"], f.row["width"])))
        heights.append(frame_height(f.row, depths[-1]) if depths[-1].shape == (f.row["height"], f.row["width"]) else None)
    data = TrainingSet.from_masks(rgbs, [f.masks for f in labeled], [f.categories for f in labeled],
                                  boundary_radius=boundary_radius, depths=depths, heights=heights)
    return LabeledSet(data=data, keys=[f.key for f in labeled], objects=sum(len(f.categories) for f in labeled))


def holdout_split(keys: Sequence[FrameKey], fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """(train indices, held-out indices): the last ``fraction`` of each episode's frames held out.

    Episodes with a single labeled frame stay wholly in training.
    """
    if fraction <= 0:
        return np.arange(len(keys)), np.zeros(0, np.int64)
    episodes: dict[tuple[str, int], list[int]] = {}
    for i, k in enumerate(keys):
        episodes.setdefault((k.scene_id, k.episode_index), []).append(i)
    held: list[int] = []
    for idx in episodes.values():
        idx = sorted(idx, key=lambda i: keys[i].frame_index)
        n = min(len(idx) - 1, math.ceil(fraction * len(idx)))
        held += idx[len(idx) - n :] if n > 0 else []
    held_set = set(held)
    return np.array([i for i in range(len(keys)) if i not in held_set], np.int64), np.array(sorted(held), np.int64)


def subset(data: TrainingSet, idx: np.ndarray) -> TrainingSet:
    return TrainingSet(*(getattr(data, f)[idx] for f in TRAINING_ARRAYS))


def concat(first: TrainingSet, second: TrainingSet) -> TrainingSet:
    """One TrainingSet holding both sets' images (same image size)."""
    if first.images.shape[1:] != second.images.shape[1:]:
        raise ValueError(f"cannot mix images of shape {first.images.shape[1:3]} and {second.images.shape[1:3]}")
    return first.concat(second)


# -- replay of pre-training images -------------------------------------------------------------

CATALOG_SOURCE = "curator.sim.catalog"


def pretraining_data(card: Mapping[str, Any]) -> dict | None:
    """What a built-in model was pre-trained on, from its model card; None when it is not catalog images.

    A pretrain card names its catalog images in ``training_data``; a fine-tuned model's card keeps
    its ancestor's as ``pretraining_data`` (its own ``training_data`` is the labeled frames).
    """
    for key in ("pretraining_data", "training_data"):
        data = card.get(key)
        if isinstance(data, Mapping) and data.get("source") == CATALOG_SOURCE:
            return dict(data)
    return None


def replay_count(labeled_frames: int, share: float, available: int) -> int:
    """Pre-training images to mix in so that they are ``share`` of the training set (at most ``available``)."""
    if share <= 0 or labeled_frames == 0:
        return 0
    return min(available, round(labeled_frames * share / (1.0 - share)))


def replay_set(pretraining: Mapping[str, Any], count: int, width: int, height: int, boundary_radius: int = 1) -> TrainingSet:
    """The first ``count`` catalog images a model was pre-trained on, rendered again at ``width`` x ``height``.

    Catalog images are fixed by (seed, split, index), so these are the very images pre-training
    saw (the first ``count`` of them) as long as the catalog's code is the one the model card
    names (``catalog_version``, curator.sim.catalog.CATALOG_VERSION); a model pre-trained on an
    older catalog gets the current catalog's images of the same mix, still source-domain photos.
    """
    return TrainingSet.from_catalog(
        count, int(pretraining["seed"]), width, height, split=str(pretraining.get("split", "train")), boundary_radius=boundary_radius,
        context=float(pretraining.get("lifestyle_share", 0.5)), homes=float(pretraining.get("home_photo_share", 0.0)),
    )


# -- what one fine-tune trains on ---------------------------------------------------------------

INCOMPLETE_SOURCES = ("map", "propagated")
"""label_source values whose frames mark only some of the objects in view."""


def frame_sources(labels: Sequence[Mapping[str, Any]], keys: Sequence[FrameKey]) -> list[str]:
    """The label_source of each labeled frame (in ``keys`` order; one input labels a frame)."""
    source = {key_of(r): r["label_source"] for r in labels}
    return [source[k] for k in keys]


def ignore_unlabeled(labeled: LabeledSet, sources: Sequence[str], margin: int) -> None:
    """Far background of the frames from INCOMPLETE_SOURCES -> IGNORE_ID (in place)."""
    idx = np.array([i for i, s in enumerate(sources) if s in INCOMPLETE_SOURCES], np.int64)
    if len(idx):
        labeled.data.semantic[idx] = ignore_far_background(labeled.data.semantic[idx], margin)


def weighted_indices(idx, sources: list[str], weights: dict[str, float], seed: int, stage_name: str):
    """Training-set indices with each source's frames ``weights[source]`` times: whole repeats,
    then a seeded draw of the fraction (0.5: half of them)."""
    present = {sources[i] for i in idx}
    absent = sorted(set(weights) - set(sources))
    if absent:
        raise ValueError(f"stage {stage_name!r}, params.source_weights: no labeled frame has label_source {absent}; "
                         f"the labels inputs hold {sorted(set(sources))}")
    rng = np.random.default_rng([seed, 0x5EED])
    out = []
    for source in sorted(present):
        mine = np.array([i for i in idx if sources[i] == source], np.int64)
        w = float(weights.get(source, 1.0))
        whole, frac = int(w), w - int(w)
        out += [mine] * whole
        if frac > 0:
            out.append(np.sort(rng.choice(mine, size=round(frac * len(mine)), replace=False)))
    result = np.concatenate(out) if out else np.zeros(0, np.int64)
    if not len(result):
        raise ValueError(f"stage {stage_name!r}, params.source_weights: {weights} leaves no frame to train on")
    return result


def replayed_images(stage_name: str, share: float, pretraining: dict | None, train: TrainingSet,
                    boundary_radius: int) -> TrainingSet | None:
    """The pre-training images to mix into ``train`` (None when ``share`` is 0)."""
    if share <= 0:
        return None
    if pretraining is None:
        raise ValueError(
            f"stage {stage_name!r}: params.replay={share} needs the starting model's pre-training images, "
            "but its model card names none from curator's catalog (a model not pre-trained by curator's pretrain stage); "
            "set replay: 0"
        )
    count = replay_count(len(train), share, int(pretraining.get("images", 0)))
    if count == 0:
        return None
    height, width = train.images.shape[1:3]
    return replay_set(pretraining, count, width, height, boundary_radius)


@dataclass
class FinetuneData:
    """What one fine-tune of the built-in model trains on, and how it was put together."""

    labeled: LabeledSet
    train: TrainingSet
    """The labeled training frames (weighted by source), then the replayed pre-training images."""
    holdout: TrainingSet | None
    train_frames: int
    replay_images: int
    pretraining: dict | None
    """The starting model's pre-training images (its card's), or None."""


def finetune_data(frames: TableReader, labels: Sequence[Mapping[str, Any]], settings: Any, card: Mapping[str, Any],
                  seed: int, stage_name: str) -> FinetuneData:
    """Labels + frames + the stage's settings (boundary_radius, unlabeled_pixels, ignore_margin_px,
    holdout_fraction, source_weights, replay) -> the training and held-out sets."""
    labeled = labeled_set(frames, labels, settings.boundary_radius)
    if settings.unlabeled_pixels == "ignore":
        ignore_unlabeled(labeled, frame_sources(labels, labeled.keys), settings.ignore_margin_px)
    train_idx, hold_idx = holdout_split(labeled.keys, settings.holdout_fraction)
    if settings.source_weights is not None:
        train_idx = weighted_indices(train_idx, frame_sources(labels, labeled.keys), settings.source_weights, seed, stage_name)
    train = subset(labeled.data, train_idx)
    holdout = subset(labeled.data, hold_idx) if len(hold_idx) else None
    pretraining = pretraining_data(card)
    replayed = replayed_images(stage_name, settings.replay, pretraining, train, settings.boundary_radius)
    train_frames, replay_images = len(train), 0 if replayed is None else len(replayed)
    if replayed is not None:
        train = concat(train, replayed)
    return FinetuneData(labeled, train, holdout, train_frames, replay_images, pretraining)


def finetune_metrics(data: FinetuneData, run: FinetuneRun, best: EpochRecord | None, epochs: int) -> dict[str, Any]:
    """The summary and model-card metrics of a finished fine-tune."""
    from curator.sim.catalog import CATALOG_VERSION

    epochs_run = len(run.history.epochs)
    return {
        "train_frames": data.train_frames,
        "replay_images": data.replay_images,
        "replay_same_images": data.replay_images > 0 and data.pretraining.get("catalog_version", 1) == CATALOG_VERSION,
        "holdout_frames": 0 if data.holdout is None else len(data.holdout),
        "objects": data.labeled.objects,
        "epochs_run": epochs_run,
        "steps": run.step,
        "kept_epoch": (best.epoch + 1) if best else epochs_run,
        "final_train_loss": run.history.epochs[-1].train_loss if run.history.epochs else None,
        "best_holdout_loss": best.holdout_loss if best else None,
        "stopped_early": epochs_run < epochs,
        "weight_average_decay": run.trainer.ema_decay,  # 0: the last weights were kept
    }


def save_finetuned(start: BuiltinDetector, data: FinetuneData, folder: Path, *, training_data: dict[str, Any],
                   training: dict[str, Any], parent_model_id: str, seed: int, metrics: dict[str, Any],
                   device: torch.device | str, precision: str) -> BuiltinDetector:
    """The fine-tuned model (``start``'s network, trained in place) saved in ``folder``; its card
    holds the input size it trained at and the starting model's pre-training images, which a
    later fine-tune replays."""
    detector = BuiltinDetector(start.net, start.postprocess, device=device, precision=precision)
    detector.save(
        folder,
        input_size={"width": int(data.train.images.shape[2]), "height": int(data.train.images.shape[1])},
        training_data=training_data,
        training=training,
        parent_model_id=parent_model_id,
        pretraining_data=data.pretraining,
        seed=seed,
        metrics=metrics,
    )
    return detector


# -- the run -----------------------------------------------------------------------------------


def finetune_config(settings: Any, seed: int, precision: str) -> TrainConfig:
    """The TrainConfig of a fine-tune from the ``finetune`` stage's settings (its params object: epochs,
    batch_size, lr, weight_decay, schedule, warmup_steps, patience, augment, small_instance_weight,
    ema_decay); ``bench detect``'s fine-tuning trains through it too."""
    return TrainConfig(
        epochs=settings.epochs, batch_size=settings.batch_size, lr=settings.lr, weight_decay=settings.weight_decay,
        warmup_steps=settings.warmup_steps, schedule=settings.schedule, seed=seed, checkpoint_every=50, precision=precision,
        augment=finetune_augmentation(settings.augment), loss=LossConfig(small_instance_weight=settings.small_instance_weight),
        ema_decay=settings.ema_decay or 0.0, ema_share=EMA_SHARE if settings.ema_decay is None else 0.0,
        patience=settings.patience,
    )


def finetune_augmentation(enabled: bool = True) -> AugmentConfig:
    """AugmentConfig for fine-tuning: the 'light' level (flips, mild zoom and shifts, colour jitter,
    noise; no mosaics of shrunk images or painted occluders: fine-tuning frames already are house
    views, and their objects are small enough)."""
    return augment_config("light" if enabled else "off")


@dataclass
class EpochRecord:
    epoch: int
    step: int
    train_loss: float
    holdout_loss: float | None


@dataclass
class History:
    epochs: list[EpochRecord] = field(default_factory=list)

    @property
    def best(self) -> EpochRecord | None:
        scored = [e for e in self.epochs if e.holdout_loss is not None]
        return min(scored, key=lambda e: e.holdout_loss) if scored else None

    def stopped(self, config: TrainConfig) -> bool:
        """True when the last ``patience`` epochs brought no improvement over the best before them."""
        scored = [e for e in self.epochs if e.holdout_loss is not None]
        if len(scored) <= config.patience:
            return False
        best_before = min(e.holdout_loss for e in scored[: -config.patience])
        return all(e.holdout_loss > best_before * (1 - config.min_delta) for e in scored[-config.patience :])

    def save(self, path: Path) -> None:
        atomic_write_bytes(path, json.dumps([asdict(e) for e in self.epochs], indent=1).encode())

    @classmethod
    def load(cls, path: Path, epochs_done: int) -> History:
        if not path.exists():
            return cls()
        return cls([EpochRecord(**e) for e in json.loads(path.read_text())][:epochs_done])


class FinetuneRun:
    """Fine-tune ``net`` in place, one epoch per call to :meth:`epoch`, state in ``folder``."""

    def __init__(self, net: DenseDetectorNet, train: TrainingSet, holdout: TrainingSet | None,
                 config: TrainConfig, folder: Path, device: torch.device | str = "cpu", epochs_done: int = 0):
        self.net, self.holdout, self.config, self.folder = net, holdout, config, Path(folder)
        self.device = torch.device(device)
        self.trainer = Trainer(net, train, config, device=self.device, checkpoint_path=self.folder / CHECKPOINT)
        self.history = History.load(self.folder / HISTORY, epochs_done)

    @property
    def total_steps(self) -> int:
        return self.trainer.total_steps

    @property
    def step(self) -> int:
        return self.trainer.step

    def done(self) -> bool:
        return len(self.history.epochs) >= self.config.epochs or self.history.stopped(self.config)

    def epoch(self, epoch: int, on_step: Callable | None = None) -> list[dict[str, Any]]:
        """Train epoch ``epoch``, score the held-out set, keep the best weights; loss_curve rows."""
        train_loss = self.trainer.train_epoch(epoch, on_step)
        hold = evaluate_loss(self.net, self.holdout, self.device) if self.holdout is not None and len(self.holdout) else None
        record = EpochRecord(epoch, self.trainer.step, float(train_loss), None if hold is None else float(hold))
        self.history.epochs.append(record)
        if hold is not None and self.history.best is record:
            with atomic_path(self.folder / BEST) as tmp:
                torch.save(self.net.state_dict(), tmp)
        self.history.save(self.folder / HISTORY)
        spe = self.trainer.steps_per_epoch
        steps = self.trainer.step_losses[epoch * spe : (epoch + 1) * spe]
        rows = [{"split": "train", "epoch": epoch, "step": epoch * spe + i + 1, "loss": float(v)} for i, v in enumerate(steps)]
        if hold is not None:
            rows.append({"split": "holdout", "epoch": epoch, "step": self.trainer.step, "loss": float(hold)})
        return rows

    def finish(self) -> EpochRecord | None:
        """Load the best epoch's weights (when there is a held-out set), else the weight average
        when one is kept; return the best epoch."""
        best = self.history.best
        if best is not None and (self.folder / BEST).exists():
            self.net.load_state_dict(torch.load(self.folder / BEST, map_location=self.device, weights_only=True))
        else:
            self.trainer.use_average()
        self.net.eval()
        return best
