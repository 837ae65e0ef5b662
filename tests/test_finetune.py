"""Fine-tuning: a short fine-tune on a few labeled frames beats the starting checkpoint on their
held-out neighbours; early stopping, the loss curve, and resuming after a kill."""

from __future__ import annotations

import json

import pytest
import torch

from curator.store.frames import FrameKey
from curator.detectors.builtin.detector import BuiltinDetector
from curator.detectors.builtin.model import DenseDetectorNet
from curator.pipeline.runner import StageFailed
from curator.sim.catalog import CATALOG_VERSION
from curator.detectors.builtin.configuration import TrainConfig
from curator.detectors.builtin.finetune import EMA_SHARE, EpochRecord, History, finetune_config, holdout_split
from support.images import assert_figure
from support.labeling import run_stage_fn, synthetic_frames, write_stage
from support.pipelines import read_table

PARAMS = {"epochs": 25, "batch_size": 4, "lr": 3e-3, "warmup_steps": 2, "holdout_fraction": 0.2, "patience": 6,
          "replay": 0.0}  # the synthetic start model has no catalog to replay (tested below)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Three synthetic episodes; even frames labeled for training, odd frames (neighbours) for evaluation."""
    tmp = tmp_path_factory.mktemp("finetune")
    frames, instances = synthetic_frames(episodes=3, frames=10, height=48, width=64, drift=1)
    collect = write_stage(tmp, "collect", "collect", {"frames": frames, "instances": instances})
    pick = lambda parity: [{"scene_id": f["scene_id"], "episode_index": f["episode_index"], "frame_index": f["frame_index"],
                            "rule": "test", "score": 0.0, "rank": 0} for f in frames if f["frame_index"] % 2 == parity]
    train_sel = write_stage(tmp, "select_train", "select", {"selections": pick(0)})
    eval_sel = write_stage(tmp, "select_eval", "select", {"selections": pick(1)})
    _, train_labels = run_stage_fn(tmp, "label_train", "label", {}, [collect, train_sel])
    _, eval_labels = run_stage_fn(tmp, "label_eval", "label", {}, [collect, eval_sel])
    torch.manual_seed(0)
    start = BuiltinDetector(DenseDetectorNet())
    start.save(tmp / "pretrain")
    pretrain = write_stage(tmp, "pretrain", "pretrain", {})
    return tmp, collect, train_labels, eval_labels, pretrain


def test_short_finetune_beats_the_starting_checkpoint_on_held_out_neighbours(world):
    tmp, collect, train_labels, eval_labels, pretrain = world
    summary, finetuned = run_stage_fn(tmp, "finetune", "finetune", PARAMS, [pretrain, collect, train_labels], seed=1)
    assert summary["labeled_frames"] == 15 and summary["holdout_frames"] == 3 and summary["train_frames"] == 12
    card = json.loads((tmp / "finetune" / "model_card.json").read_text())
    assert card["parent_model_id"] == summary["parent_model_id"] != summary["model_id"]
    curve = read_table(tmp, "finetune", "loss_curve").to_pandas()
    train = curve[curve.split == "train"]
    assert len(train) == summary["steps"] and list(train.step) == list(range(1, summary["steps"] + 1))
    assert (curve.split == "holdout").sum() == summary["epochs_run"]
    assert train.loss.iloc[-3:].mean() < train.loss.iloc[:3].mean()
    assert_figure(tmp / "finetune" / "loss_curve.png", 600, 350, min_data_pixels=200)  # figsize (6, 3.5) at 100 dpi; more than the legend

    ev, _ = run_stage_fn(tmp, "evaluate", "evaluate", {"names": {"pretrain": "Pre-trained", "finetune": "Fine-tuned"}},
                         [pretrain, finetuned, collect, eval_labels])
    before, after = ev["ap50"]["Pre-trained"]["bbox"], ev["ap50"]["Fine-tuned"]["bbox"]
    assert after > before + 20, ev["report"]
    assert ev["ap50"]["Fine-tuned"]["segm"] > ev["ap50"]["Pre-trained"]["segm"]
    assert "Fine-tuned" in ev["report"] and "fine-tuned on 15 labeled frames" in ev["report"]


@pytest.mark.parametrize("ema_decay", [0.0, 0.9])
def test_resume_after_a_kill_gives_the_same_model(world, monkeypatch, ema_decay):
    tmp, collect, train_labels, _, pretrain = world
    params = {**PARAMS, "epochs": 3, "holdout_fraction": 0.0, "ema_decay": ema_decay}
    ref, _ = run_stage_fn(tmp, f"ft_ref_{int(ema_decay * 10)}", "finetune", params, [pretrain, collect, train_labels], seed=2)

    from curator.detectors.builtin import finetune as ft

    original = ft.FinetuneRun.epoch

    def killed_at_epoch_1(self, epoch, on_step=None):
        rows = original(self, epoch, on_step)
        if epoch == 1:
            raise RuntimeError("killed")  # after the checkpoint, before the unit commits
        return rows

    monkeypatch.setattr(ft.FinetuneRun, "epoch", killed_at_epoch_1)
    with pytest.raises(StageFailed, match="killed"):
        run_stage_fn(tmp, f"ft_kill_{int(ema_decay * 10)}", "finetune", params, [pretrain, collect, train_labels], seed=2)
    monkeypatch.setattr(ft.FinetuneRun, "epoch", original)
    resumed, _ = run_stage_fn(tmp, f"ft_kill_{int(ema_decay * 10)}", "finetune", params, [pretrain, collect, train_labels], seed=2,
                              action="resume")
    assert resumed["model_id"] == ref["model_id"] and resumed["steps"] == ref["steps"]
    a = read_table(tmp, f"ft_ref_{int(ema_decay * 10)}", "loss_curve").to_pylist()
    b = read_table(tmp, f"ft_kill_{int(ema_decay * 10)}", "loss_curve").to_pylist()
    assert a == b


def test_weight_average_is_kept_instead_of_the_last_weights(world):
    tmp, collect, train_labels, _, pretrain = world
    params = {**PARAMS, "epochs": 2, "holdout_fraction": 0.0}
    last, _ = run_stage_fn(tmp, "ft_last", "finetune", {**params, "ema_decay": 0.0}, [pretrain, collect, train_labels], seed=4)
    averaged, _ = run_stage_fn(tmp, "ft_avg", "finetune", {**params, "ema_decay": 0.8}, [pretrain, collect, train_labels], seed=4)
    default, _ = run_stage_fn(tmp, "ft_default", "finetune", params, [pretrain, collect, train_labels], seed=4)
    assert averaged["steps"] == last["steps"] == default["steps"]
    assert len({last["model_id"], averaged["model_id"], default["model_id"]}) == 3
    # unset: the average over the last fifth of the steps, whatever the length
    assert (last["weight_average_decay"], averaged["weight_average_decay"]) == (0.0, 0.8)
    assert default["weight_average_decay"] == pytest.approx(1 - 1 / (EMA_SHARE * default["steps"]))
    a, b, c = (read_table(tmp, name, "loss_curve").to_pylist() for name in ("ft_last", "ft_avg", "ft_default"))
    assert a == b == c  # the same training; only the kept weights differ


def test_ema_share_gives_a_decay_by_the_length():
    from curator.detectors.builtin.configuration import TrainConfig
    from curator.detectors.builtin.train import ema_decay_of

    assert ema_decay_of(TrainConfig(ema_share=0.2), 720) == pytest.approx(1 - 1 / 144)
    assert ema_decay_of(TrainConfig(ema_share=0.2), 5500) == pytest.approx(1 - 1 / 1100)
    assert ema_decay_of(TrainConfig(ema_share=0.2), 3) == 0.0  # too short to average: the last weights
    assert ema_decay_of(TrainConfig(ema_decay=0.9), 720) == 0.9 and ema_decay_of(TrainConfig(), 720) == 0.0


def test_holdout_is_each_episodes_tail():
    keys = [FrameKey("s", e, f) for e in range(2) for f in range(10)] + [FrameKey("s", 9, 0)]
    train, held = holdout_split(keys, 0.2)
    assert [keys[i] for i in held] == [FrameKey("s", e, f) for e in range(2) for f in (8, 9)]
    assert len(train) == 17 and FrameKey("s", 9, 0) in [keys[i] for i in train]  # a lone frame stays in training
    assert len(holdout_split(keys, 0.0)[1]) == 0


def test_early_stopping_rule():
    cfg = TrainConfig(patience=2)
    h = History([EpochRecord(i, i, 1.0, v) for i, v in enumerate([1.0, 0.8, 0.81, 0.85])])
    assert h.stopped(cfg) and h.best.epoch == 1
    h = History([EpochRecord(i, i, 1.0, v) for i, v in enumerate([1.0, 0.8, 0.81, 0.7])])
    assert not h.stopped(cfg)


def test_finetune_needs_labels_and_a_model(world, tmp_path):
    _, collect, _, _, _ = world
    empty = write_stage(tmp_path, "label", "label", {"labels": []})
    model = BuiltinDetector(DenseDetectorNet())
    model.save(tmp_path / "pretrain")
    pre = write_stage(tmp_path, "pretrain", "pretrain", {})
    coll = write_stage(tmp_path, "collect", "collect", {"frames": [], "instances": []})
    with pytest.raises(StageFailed, match="labels input is empty"):
        run_stage_fn(tmp_path, "ft", "finetune", {}, [pre, coll, empty])
    with pytest.raises(StageFailed, match="needs a starting model"):
        run_stage_fn(tmp_path, "ft2", "finetune", {}, [coll, empty])


CATALOG_CARD = {"source": "curator.sim.catalog", "catalog_version": CATALOG_VERSION, "split": "train", "images": 40,
                "seed": 3, "lifestyle_share": 0.5, "home_photo_share": 0.0}


def test_replay_mixes_the_models_own_pretraining_images_into_every_epoch(world):
    tmp, collect, train_labels, _, _ = world
    torch.manual_seed(0)
    BuiltinDetector(DenseDetectorNet()).save(tmp / "pretrain_catalog", training_data=CATALOG_CARD)
    pre = write_stage(tmp, "pretrain_catalog", "pretrain", {})
    params = {"epochs": 2, "batch_size": 4, "warmup_steps": 1, "replay": 0.5, "schedule": "cosine"}
    summary, tuned = run_stage_fn(tmp, "ft_replay", "finetune", params, [pre, collect, train_labels])
    assert summary["train_frames"] == 15 and summary["replay_images"] == 15 and summary["replay_same_images"]
    assert summary["steps"] == 2 * (30 // 4)  # labeled frames + as many catalog images, every epoch
    card = json.loads((tmp / "ft_replay" / "model_card.json").read_text())
    assert card["pretraining_data"] == CATALOG_CARD and card["training"]["replay"] == 0.5
    assert card["training"]["schedule"] == "cosine"  # the card says how it was trained
    # a fine-tune of the fine-tuned model still knows what to replay
    again, _ = run_stage_fn(tmp, "ft_replay2", "finetune", {**params, "replay": 0.75}, [tuned, collect, train_labels])
    assert again["replay_images"] == 40  # 45 wanted, capped at the 40 images pre-training had


def test_replayed_images_are_the_pretraining_images():
    from curator.sim.catalog import catalog_samples
    from curator.detectors.builtin.finetune import pretraining_data, replay_count, replay_set

    replayed = replay_set(CATALOG_CARD, 5, width=64, height=48)
    originals = list(catalog_samples(8, 3, width=64, height=48, split="train"))[:5]
    assert (replayed.images == [s.rgb for s in originals]).all()
    assert replayed.semantic.max() > 0  # targets, not just background
    assert pretraining_data({"training_data": {"labels_sources": ["simulator"]}}) is None
    assert pretraining_data({"training_data": {}, "pretraining_data": CATALOG_CARD}) == CATALOG_CARD
    assert [replay_count(150, s, 2000) for s in (0.0, 0.25, 0.5)] == [0, 50, 150]
    assert replay_count(0, 0.5, 2000) == 0 and replay_count(150, 0.9, 100) == 100


def test_replay_without_catalog_pretraining_is_a_clear_error(world):
    tmp, collect, train_labels, _, pretrain = world  # the fixture's model card names no training data
    with pytest.raises(StageFailed, match="names none from curator's catalog.*set replay: 0"):
        run_stage_fn(tmp, "ft_noreplay", "finetune", {"epochs": 1, "replay": 0.5}, [pretrain, collect, train_labels])


@pytest.mark.parametrize("schedule, last_factor", [("constant", 1.0), ("cosine", 0.05)])
def test_learning_rate_schedule_fixed_or_cosine_over_all_epochs(tmp_path, schedule, last_factor):
    import numpy as np

    from curator.detectors.builtin.data import TrainingSet
    from curator.detectors.builtin.finetune import FinetuneRun

    rng = np.random.default_rng(0)
    masks = [np.zeros((1, 24, 32), bool) for _ in range(4)]
    for m in masks:
        m[0, 4:12, 6:20] = True
    data = TrainingSet.from_masks([rng.integers(0, 255, (24, 32, 3), np.uint8) for _ in range(4)], masks, [[1]] * 4)
    torch.manual_seed(0)
    from curator.stages.finetune import FinetuneParams

    config = finetune_config(FinetuneParams(epochs=3, batch_size=2, lr=1e-3, warmup_steps=1, schedule=schedule), 0, "fp32")
    assert config.schedule == schedule and config.epochs == 3 and config.checkpoint_every == 50
    run = FinetuneRun(DenseDetectorNet(), data, None, config, tmp_path)
    rates = []
    for epoch in range(3):
        run.epoch(epoch)
        rates.append(run.trainer.optimizer.param_groups[0]["lr"])
    assert rates[-1] == pytest.approx(1e-3 * last_factor)
    assert (rates[0] > rates[1] > rates[2]) if schedule == "cosine" else (rates[0] == rates[2])


def test_small_object_weight_reaches_the_loss_and_labeled_frames_mark_small_objects():
    import numpy as np

    from curator.detectors.builtin.data import SMALL_INSTANCE_AREA, TrainingSet
    from curator.stages.finetune import FinetuneParams

    assert finetune_config(FinetuneParams(), 0, "fp32").loss.small_instance_weight == 3.0
    assert finetune_config(FinetuneParams(small_instance_weight=1.0), 0, "fp32").loss.small_instance_weight == 1.0
    masks = np.zeros((2, 40, 60), bool)
    masks[0, 2:8, 2:8] = True  # 36 px: small
    masks[1, 10:35, 10:50] = True  # 1,000 px: not small
    assert masks[1].sum() >= SMALL_INSTANCE_AREA > masks[0].sum()
    data = TrainingSet.from_masks([np.zeros((40, 60, 3), np.uint8)], [masks], [[1, 2]])
    assert data.small[0][masks[0]].all() and not data.small[0][~masks[0]].any()
    both = data.concat(data)
    assert both.small.shape == (2, 40, 60) and both.batch(np.arange(2)).small.dtype == torch.bool


def test_source_weights_and_the_confidence_floor_choose_what_trains(world):
    tmp, collect, train_labels, eval_labels, pretrain = world
    rows = read_table(tmp, "label_eval", "labels").to_pylist()
    for r in rows:
        r["label_source"] = "map"
    objects = [{"scene_id": r["scene_id"], "episode_index": r["episode_index"], "object_id": r["annotation_index"],
                "category_id": max(r["category_id"], 1), "voxels": 50, "confidence": 0.9 if r["annotation_index"] % 2 else 0.5,
                "frames": 1} for r in rows]
    objects = list({(o["scene_id"], o["episode_index"], o["object_id"]): o for o in objects}.values())
    pseudo = write_stage(tmp, "pseudo", "pseudo_label", {"labels": rows, "map_objects": objects})
    params = {**PARAMS, "epochs": 1, "holdout_fraction": 0.0}
    both, _ = run_stage_fn(tmp, "ft_both", "finetune", params, [pretrain, collect, train_labels, pseudo], seed=1)
    half, _ = run_stage_fn(tmp, "ft_half", "finetune", {**params, "source_weights": {"map": 0.5, "simulator": 2}},
                           [pretrain, collect, train_labels, pseudo], seed=1)
    n_sim = len({(r["episode_index"], r["frame_index"]) for r in read_table(tmp, "label_train", "labels").to_pylist()})
    n_map = len({(r["episode_index"], r["frame_index"]) for r in rows})
    assert both["train_frames"] == n_sim + n_map and half["train_frames"] == 2 * n_sim + round(0.5 * n_map)
    with pytest.raises(StageFailed, match=r"params.source_weights: no labeled frame has label_source \['coco'\]"):
        run_stage_fn(tmp, "ft_absent", "finetune", {**params, "source_weights": {"coco": 1.0}}, [pretrain, collect, train_labels])
    floor, _ = run_stage_fn(tmp, "ft_floor", "finetune", {**params, "min_confidence": 0.8}, [pretrain, collect, train_labels, pseudo],
                            seed=1)
    assert floor["objects"] < both["objects"]
    with pytest.raises(StageFailed, match="params.min_confidence: no input has map labels"):
        run_stage_fn(tmp, "ft_nomap", "finetune", {**params, "min_confidence": 0.8}, [pretrain, collect, train_labels])


def test_map_labeled_frames_can_leave_their_far_background_out_of_the_loss(world, monkeypatch):
    from curator.detectors.builtin.train import IGNORE_ID
    from curator.detectors.builtin import finetune as finetune_lib

    tmp, collect, train_labels, eval_labels, pretrain = world
    rows = read_table(tmp, "label_eval", "labels").to_pylist()
    for r in rows:
        r["label_source"] = "map"
    pseudo = write_stage(tmp, "pseudo_ignore", "pseudo_label", {"labels": rows})
    seen = []
    original = finetune_lib.FinetuneRun.__init__

    def spy(self, net, train, *args, **kwargs):
        seen.append(train.semantic.copy())
        original(self, net, train, *args, **kwargs)

    monkeypatch.setattr(finetune_lib.FinetuneRun, "__init__", spy)
    params = {**PARAMS, "epochs": 1, "holdout_fraction": 0.0, "replay": 0.0}
    run_stage_fn(tmp, "ft_bg", "finetune", params, [pretrain, collect, train_labels, pseudo], seed=1)
    run_stage_fn(tmp, "ft_ignore", "finetune", {**params, "unlabeled_pixels": "ignore"}, [pretrain, collect, train_labels, pseudo],
                 seed=1)
    background, ignored = seen
    n_sim = len({(r["episode_index"], r["frame_index"]) for r in read_table(tmp, "label_train", "labels").to_pylist()})
    assert not (background == IGNORE_ID).any()
    per_frame = (ignored == IGNORE_ID).reshape(len(ignored), -1).any(1)
    assert per_frame.sum() == len(ignored) - n_sim > 0  # every map frame has unknown pixels, no simulator frame has
    assert ((ignored != IGNORE_ID) == (background != IGNORE_ID))[~per_frame].all()


def test_unset_epochs_grow_with_the_three_quarter_power_of_the_labeled_frames():
    from curator.detectors.builtin.finetune import default_epochs
    from curator.stages.finetune import FinetuneParams
    from curator.stages.models import with_epochs

    assert {n: default_epochs(n) for n in (10, 50, 150, 600, 2400, 10_000, 100_000)} == {
        10: 120, 50: 120, 150: 40, 600: 28, 2400: 20, 10_000: 14, 100_000: 8}
    # presentations: 6,000 up to 150 frames, then 6,000 x (n / 150) ** 0.75
    assert default_epochs(2400) * 2400 == 48_000
    with pytest.raises(ValueError, match="at least one"):
        default_epochs(0)
    assert FinetuneParams().epochs is None
    assert with_epochs(FinetuneParams(), 600).epochs == 28 and with_epochs(FinetuneParams(epochs=3), 600).epochs == 3
