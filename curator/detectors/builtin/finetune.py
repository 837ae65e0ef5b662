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
benchmarks/results/detector_diagnosis.md), from a pre-trained model at 18.75: 40 epochs +4.05,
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

Why no weight average by default (``ema_decay`` 0): on one set of 150 random frames, three
fine-tune seeds spread by SD 1.13 AP50 bbox with the last weights and 0.83 with an average of
decay 0.99 (about the last 100 of 720 steps), on 400 frames of 10 `test` houses; the same-seed
difference was +0.23 ± 0.76 (n = 3; benchmarks/results/finetune_stability.md). Three seeds cannot
tell 1.13 from 0.83, so the average stays a choice (``ema_decay``) until more seeds say it helps.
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

from curator.store.frames import FrameKey, iter_frames, key_of
from curator.detectors.detect import POSE_COLUMNS, frame_height
from curator.detectors.builtin.model import DenseDetectorNet
from curator.detectors.rle import rle_to_mask
from curator.detectors.builtin.train import TRAINING_ARRAYS, AugmentConfig, LossConfig, TrainConfig, Trainer, TrainingSet, augment_config, evaluate_loss
from curator.store.codecs import decode_depth, decode_rgb
from curator.store.tables import TableReader, atomic_path, atomic_write_bytes

CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"
HISTORY = "history.json"


# -- data --------------------------------------------------------------------------------------


@dataclass
class LabeledFrame:
    """One labeled frame: its frames-table row (``columns`` asked for), object masks and categories."""

    key: FrameKey
    row: Mapping[str, Any]
    masks: np.ndarray
    """(K, H, W) bool, in annotation order; (0, H, W) for a frame labeled empty."""
    categories: list[int]
    """K curator category ids."""


def labeled_frames(frames: TableReader, labels: Iterable[Mapping[str, Any]],
                   columns: Sequence[str] = ("width", "height", "rgb")) -> list[LabeledFrame]:
    """Labels rows + the frames table -> the labeled frames in key order (masks decoded from RLE).

    Raises ValueError when there are no labels or a labeled frame is not in ``frames``.
    """
    by_key: dict[FrameKey, list[Mapping[str, Any]]] = {}
    for r in labels:
        by_key.setdefault(key_of(r), []).append(r)
    if not by_key:
        raise ValueError("the labels input is empty: nothing to fine-tune on")
    columns = list(dict.fromkeys(["width", "height", *columns]))
    rows = {key_of(f): f for f in iter_frames(frames, set(by_key), columns=columns)}
    missing = set(by_key) - set(rows)
    if missing:
        raise ValueError(f"{len(missing)} labeled frame(s) are not in the frames input, e.g. {sorted(missing)[0]}")
    out = []
    for k in sorted(by_key):
        h, w = rows[k]["height"], rows[k]["width"]
        objs = sorted((r for r in by_key[k] if int(r["category_id"]) != 0), key=lambda r: r["annotation_index"])
        masks = np.stack([rle_to_mask(r["mask_rle"], h, w) for r in objs]) if objs else np.zeros((0, h, w), bool)
        out.append(LabeledFrame(k, rows[k], masks, [int(r["category_id"]) for r in objs]))
    return out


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


# -- the run -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class FinetuneConfig:
    """How to fine-tune (the finetune stage maps its params onto this)."""

    max_epochs: int = 60
    batch_size: int = 16
    lr: float = 1e-4
    """AdamW learning rate after ``warmup_steps``: fixed, or the peak of a cosine decay (``schedule``)."""
    schedule: str = "constant"
    """'constant' (a fixed rate) or 'cosine' (decay over all ``max_epochs`` to 5 % of ``lr``)."""
    weight_decay: float = 1e-4
    warmup_steps: int = 10
    patience: int = 8
    """Stop after this many epochs without a better held-out loss (no held-out set: never)."""
    min_delta: float = 1e-3
    """A held-out loss must beat the best by this much (relative) to count as better."""
    augment: bool = True
    seed: int = 0
    precision: str = "auto"
    """Arithmetic of the training forward pass (curator.device: 'auto', 'fp32', 'bf16')."""
    small_instance_weight: float = 3.0
    """Loss weight of small objects' pixels (curator.detectors.builtin.train.LossConfig), as in pre-training."""
    ema_decay: float = 0.0
    """Per-step decay of the weights' exponential moving average kept instead of the last weights (0: none)."""

    def train_config(self) -> TrainConfig:
        return TrainConfig(
            epochs=self.max_epochs, batch_size=self.batch_size, lr=self.lr, weight_decay=self.weight_decay,
            warmup_steps=self.warmup_steps, schedule=self.schedule, seed=self.seed, checkpoint_every=50, precision=self.precision,
            augment=finetune_augmentation(self.augment), loss=LossConfig(small_instance_weight=self.small_instance_weight),
            ema_decay=self.ema_decay,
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

    def stopped(self, config: FinetuneConfig) -> bool:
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
                 config: FinetuneConfig, folder: Path, device: torch.device | str = "cpu", epochs_done: int = 0):
        self.net, self.holdout, self.config, self.folder = net, holdout, config, Path(folder)
        self.device = torch.device(device)
        self.trainer = Trainer(net, train, config.train_config(), device=self.device, checkpoint_path=self.folder / CHECKPOINT)
        self.history = History.load(self.folder / HISTORY, epochs_done)

    @property
    def total_steps(self) -> int:
        return self.trainer.total_steps

    def done(self) -> bool:
        return len(self.history.epochs) >= self.config.max_epochs or self.history.stopped(self.config)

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


def plot_loss_curve(rows: Iterable[Mapping[str, Any]], path: Path, title: str, best_epoch: int | None = None) -> None:
    """PNG of the training loss per step and the held-out loss per epoch (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(rows)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    train = [(r["step"], r["loss"]) for r in rows if r["split"] == "train"]
    hold = [(r["step"], r["loss"]) for r in rows if r["split"] == "holdout"]
    if train:
        ax.plot(*zip(*train), lw=0.8, label="train (per step)")
    if hold:
        ax.plot(*zip(*hold), "o-", ms=3, label="held out (per epoch)")
        if best_epoch is not None:
            best = [r for r in rows if r["split"] == "holdout" and r["epoch"] == best_epoch]
            if best:
                ax.axvline(best[0]["step"], color="grey", ls="--", lw=0.8, label=f"kept: epoch {best_epoch + 1}")
    ax.set(xlabel="step", ylabel="loss", title=title, yscale="log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
