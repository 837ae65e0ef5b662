"""Fine-tuning a torchvision detector (a MobileNetV3-FPN Faster R-CNN initialised at random, no
downloaded weights): the loss falls, the saved model and its card load in detect and evaluate,
a second round trains on from the first, and a killed run resumes to the same weights."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import torchvision

from curator.detectors.loading import load_detector
from curator.detectors.torchvision.adapter import TorchvisionDetector
from curator.pipeline.runner import StageFailed
from curator.store.codecs import decode_rgb
from support.labeling import run_stage_fn, synthetic_frames, write_stage
from support.pipelines import read_table

TV = {"min_size": 96, "max_size": 128, "rois_per_image": 64, "proposals_per_image": 200}
PARAMS = {"epochs": 10, "batch_size": 4, "warmup_steps": 2, "torchvision": {**TV, "lr": 0.02}}


def random_mobilenet(path, num_classes: int = 7, seed: int = 0):
    """A fasterrcnn_mobilenet_v3_large_fpn state dict with random weights, saved at ``path``."""
    torch.manual_seed(seed)
    model = torchvision.models.detection.fasterrcnn_mobilenet_v3_large_fpn(
        weights=None, weights_backbone=None, num_classes=num_classes)
    torch.save(model.state_dict(), path)
    return path


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("finetune_tv")
    frames, instances = synthetic_frames(episodes=2, frames=8, height=48, width=64, drift=1)
    collect = write_stage(tmp, "collect", "collect", {"frames": frames, "instances": instances})
    pick = lambda parity: [{"scene_id": f["scene_id"], "episode_index": f["episode_index"], "frame_index": f["frame_index"],
                            "rule": "test", "score": 0.0, "rank": 0} for f in frames if f["frame_index"] % 2 == parity]
    _, round1 = run_stage_fn(tmp, "label_r1", "label", {}, [collect, write_stage(tmp, "sel_r1", "select", {"selections": pick(0)})])
    _, round2 = run_stage_fn(tmp, "label_r2", "label", {}, [collect, write_stage(tmp, "sel_r2", "select", {"selections": pick(1)})])
    checkpoint = random_mobilenet(tmp / "mobilenet.pt")
    return tmp, collect, round1, round2, checkpoint


def test_short_finetune_lowers_the_loss_and_the_saved_model_detects(world):
    tmp, collect, round1, _, checkpoint = world
    summary, tuned = run_stage_fn(tmp, "ft", "finetune", {**PARAMS, "checkpoint": str(checkpoint)}, [collect, round1])
    assert summary["architecture"] == "fasterrcnn_mobilenet_v3_large_fpn" and summary["labeled_frames"] == 8
    assert summary["final_train_loss"] < 0.8 * summary["first_epoch_loss"], summary["report"]
    assert summary["frames_per_s"] > 0 and summary["steps"] == 10 * 2
    curve = read_table(tmp, "ft", "loss_curve").to_pandas()
    assert list(curve.step) == list(range(1, 21))
    card = json.loads((tmp / "ft" / "model_card.json").read_text())
    assert card["kind"] == "torchvision" and card["input"] == {"min_size": 96, "max_size": 128}
    assert card["model_id"] == summary["model_id"] and card["parent_model_id"] == summary["parent_model_id"]
    assert card["class_map"] == {str(k): k for k in range(1, 7)}

    # the stage folder; the card gives size and class map (a low threshold: 20 steps from random weights)
    detector = load_detector(tmp / "ft", score_threshold=0.01)
    assert isinstance(detector, TorchvisionDetector) and detector.model_id == summary["model_id"]
    assert detector.model.transform.min_size == (96,)
    rgb = read_table(tmp, "collect", "frames").slice(0, 2).column("rgb").to_pylist()
    out = detector.predict(np.stack([decode_rgb(b) for b in rgb]))
    assert len(out) == 2 and all(len(o.validate()) > 0 for o in out)

    det, _ = run_stage_fn(tmp, "detect", "detect", {"batch_size": 4, "score_threshold": 0.01}, [collect, tuned])
    assert det["model_id"] == summary["model_id"] and det["detections"] > 0
    # the bare checkpoint has no card: min_size keeps it at the test's 96 pixels (torchvision's default, 800,
    # made this evaluation most of the test's time)
    ev, _ = run_stage_fn(tmp, "evaluate", "evaluate", {"checkpoints": {"random": str(checkpoint)}, "min_size": TV["min_size"]},
                         [tuned, collect, round1])
    assert set(ev["ap50"]) == {"ft", "random"}


def test_a_second_round_trains_on_from_the_first_with_both_rounds_labels(world):
    tmp, collect, round1, round2, checkpoint = world
    _, first = run_stage_fn(tmp, "ft_r1", "finetune", {**PARAMS, "epochs": 1, "checkpoint": str(checkpoint)}, [collect, round1])
    second, _ = run_stage_fn(tmp, "ft_r2", "finetune", {**PARAMS, "epochs": 1}, [first, collect, round1, round2])
    assert second["labeled_frames"] == 16 and second["parent_model_id"] != second["model_id"]
    assert second["parent_model_id"] == json.loads((tmp / "ft_r1" / "model_card.json").read_text())["model_id"]
    with pytest.raises(StageFailed, match="labeled by both"):
        run_stage_fn(tmp, "ft_dup", "finetune", {**PARAMS, "epochs": 1}, [first, collect, round1,
                                                                          write_stage(tmp, "dup", "import", {"labels": read_table(tmp, "label_r1", "labels")})])


def test_resume_after_a_kill_gives_the_same_model(world, monkeypatch):
    tmp, collect, round1, _, checkpoint = world
    params = {**PARAMS, "epochs": 3, "checkpoint": str(checkpoint)}
    ref, _ = run_stage_fn(tmp, "ft_ref", "finetune", params, [collect, round1], seed=3)

    from curator.detectors.torchvision import finetune as torchvision_finetune

    real = torchvision_finetune.TorchvisionFinetune.train_epoch

    def dies_in_epoch_2(self, epoch, on_step=None):
        if epoch == 2:
            raise KeyboardInterrupt
        return real(self, epoch, on_step)

    monkeypatch.setattr(torchvision_finetune.TorchvisionFinetune, "train_epoch", dies_in_epoch_2)
    with pytest.raises(KeyboardInterrupt):
        run_stage_fn(tmp, "ft_kill", "finetune", params, [collect, round1], seed=3)
    monkeypatch.setattr(torchvision_finetune.TorchvisionFinetune, "train_epoch", real)
    resumed, _ = run_stage_fn(tmp, "ft_kill", "finetune", params, [collect, round1], seed=3, action="resume")
    a = torch.load(tmp / "ft_ref" / "model.pt", weights_only=True)
    b = torch.load(tmp / "ft_kill" / "model.pt", weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert resumed["final_train_loss"] == ref["final_train_loss"]
