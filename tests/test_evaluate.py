"""The evaluate stage: metrics table, Table-I report, several models, an empty prediction set."""

from __future__ import annotations

import math

import pytest
import torch

from curator.categories import CATEGORIES
from curator.detectors.builtin.detector import BuiltinDetector
from curator.detectors.builtin.model import DenseDetectorNet
from curator.detectors.builtin.postprocess import PostprocessConfig
from curator.pipeline.runner import StageFailed
from curator.evaluation.table import format_report
from curator.evaluation.ap import AP50Result
from support.labeling import run_stage_fn, synthetic_frames, write_stage
from support.pipelines import read_table


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("evaluate")
    frames, instances = synthetic_frames(episodes=2, frames=4)
    collect = write_stage(tmp, "collect_test", "collect", {"frames": frames, "instances": instances})
    _, labels = run_stage_fn(tmp, "label_test", "label", {"sample_frames": 5}, [collect], seed=3)
    torch.manual_seed(0)
    BuiltinDetector(DenseDetectorNet(), PostprocessConfig(score_threshold=1.01)).save(tmp / "silent")  # predicts nothing
    silent = write_stage(tmp, "silent", "pretrain", {})
    BuiltinDetector(DenseDetectorNet()).save(tmp / "noisy")
    noisy = write_stage(tmp, "noisy", "finetune", {}, summary={"labeled_frames": 7, "objects": 20, "steps": 3, "kept_epoch": 1,
                                                                 "objects_per_class": {"chair": 12, "couch": 8, "potted_plant": 0,
                                                                                       "bed": 0, "toilet": 0, "tv": 0},
                                                                 "empty_frames": 2})
    return tmp, collect, labels, silent, noisy


def test_empty_prediction_set_scores_zero_and_the_report_has_both_blocks(world):
    tmp, collect, labels, silent, noisy = world
    summary, _ = run_stage_fn(tmp, "evaluate", "evaluate", {"names": {"silent": "Pre-trained"}},
                              [silent, noisy, collect, labels])
    assert summary["frames"] == 5
    assert summary["ap50"]["Pre-trained"] == {"bbox": 0.0, "segm": 0.0}
    metrics = read_table(tmp, "evaluate", "metrics").to_pylist()
    assert {r["model"] for r in metrics} == {"Pre-trained", "noisy"}
    assert {r["task"] for r in metrics} == {"bbox", "segm"}
    assert {r["category"] for r in metrics} == {*CATEGORIES, "average"}
    assert all(r["n_images"] == 5 for r in metrics)
    silent_rows = [r for r in metrics if r["model"] == "Pre-trained"]
    assert all(r["ap50"] == 0.0 or math.isnan(r["ap50"]) for r in silent_rows)
    report = summary["report"]
    lines = report.splitlines()
    header = next(line for line in lines if line.startswith("AP50 bbox"))
    assert header.split()[2:] == ["chair", "couch", "plant", "bed", "toilet", "tv", "mean"]
    assert max(len(line) for line in lines) <= 80  # readable on an 80-column terminal
    assert any(line.startswith("noisy − Pre-trained: bbox ") and "its 95 % interval" in line for line in lines)
    assert "Paired difference to Pre-trained: difference ± standard error [95 % interval]" in report
    assert sum(line.startswith("AP50 bbox") for line in lines) == 1 and sum(line.startswith("AP50 segm") for line in lines) == 1
    assert "fine-tuned on 7 labeled frames" in report
    flat = " ".join(report.split())  # the notes wrap at 80 columns
    assert "labeled objects: chair 12, couch 8, potted_plant 0, bed 0, toilet 0, tv 0, 2 frames with none (no potted_plant, " \
           "bed, toilet, tv labeled: nothing new learned about them)" in flat
    assert f"weights: {tmp / 'noisy'}" in flat  # the stage's model artifact (here its folder: nothing declared)
    stamp_line, written = (tmp / "evaluate" / "report.txt").read_text().split("\n\n", 1)
    assert written.strip() == report.strip()  # the file opens with its stamp, then the summary's table
    assert "config hash" in stamp_line and "CPU" in stamp_line and "measured by stages run at" in stamp_line
    # intervals over the 2 episodes and the paired difference of the second model to the first
    assert summary["intervals"] == {"unit": "episode", "n_units": 2, "resamples": 1000, "reference": "Pre-trained"}
    # resampled, so every row (each category has ground truth here) carries its interval, around the estimate
    assert all(r["ap50_low"] is not None and r["ap50_low"] <= r["ap50"] <= r["ap50_high"] for r in metrics), metrics
    diffs = read_table(tmp, "evaluate", "ap50_differences").to_pylist()
    assert {(r["model"], r["reference"]) for r in diffs} == {("noisy", "Pre-trained")}
    mean = next(r for r in diffs if r["task"] == "bbox" and r["category"] == "average")
    assert mean["diff"] == pytest.approx(summary["ap50"]["noisy"]["bbox"] - summary["ap50"]["Pre-trained"]["bbox"], abs=0.01)
    assert "Paired difference to Pre-trained" in report and "noisy: bbox" in report


def test_reference_and_frame_resampling(world):
    tmp, collect, labels, silent, noisy = world
    summary, _ = run_stage_fn(tmp, "eval_ref", "evaluate", {"reference": "noisy", "resample": "frame", "resamples": 50},
                              [silent, noisy, collect, labels])
    assert summary["intervals"] == {"unit": "frame", "n_units": 5, "resamples": 50, "reference": "noisy"}
    assert list(summary["paired_difference"]) == ["silent"]
    none, _ = run_stage_fn(tmp, "eval_noboot", "evaluate", {"resamples": 0}, [silent, noisy, collect, labels])
    assert "intervals" not in none and read_table(tmp, "eval_noboot", "ap50_differences").num_rows == 0
    with pytest.raises(StageFailed, match="reference 'typo' is not an evaluated model"):
        run_stage_fn(tmp, "eval_badref", "evaluate", {"reference": "typo"}, [silent, noisy, collect, labels])


def test_checkpoints_param_and_name_errors(world):
    tmp, collect, labels, silent, _ = world
    summary, _ = run_stage_fn(tmp, "eval_ckpt", "evaluate", {"checkpoints": {"extra": str(tmp / "noisy")}},
                              [collect, labels])
    assert list(summary["ap50"]) == ["extra"]
    with pytest.raises(StageFailed, match="neither model inputs nor checkpoints"):
        run_stage_fn(tmp, "eval_bad", "evaluate", {"names": {"typo": "X"}}, [silent, collect, labels])
    with pytest.raises(StageFailed, match="no model to evaluate"):
        run_stage_fn(tmp, "eval_none", "evaluate", {}, [collect, labels])


def test_min_area_leaves_small_objects_out_of_the_count(world):
    tmp, collect, labels, _, noisy = world
    every, _ = run_stage_fn(tmp, "eval_all", "evaluate", {}, [noisy, collect, labels])
    areas = sorted(r["area"] for r in read_table(tmp, "label_test", "labels").to_pylist() if r["category_id"] > 0)
    cut = areas[len(areas) // 2] + 1  # at least half of the objects are smaller than this
    large, _ = run_stage_fn(tmp, "eval_large", "evaluate", {"min_area": cut}, [noisy, collect, labels])
    assert large["objects"] == sum(a >= cut for a in areas) < every["objects"] == len(areas)
    assert large["min_area"] == cut and f"objects under {cut:g} px ignored" in large["report"]


def test_report_marks_categories_without_ground_truth():
    nan = float("nan")
    table = {c: nan for c in CATEGORIES}
    table.update(chair=50.0, average=50.0)
    res = AP50Result(ap50={"bbox": table, "segm": table}, n_images=3, n_truth={"chair": 4})
    report = format_report({"A": res}, 3, res.n_truth)
    lines = report.splitlines()
    row = lines[lines.index(next(line for line in lines if line.startswith("AP50 bbox"))) + 1]
    assert row.split() == ["A", "50.00", "-", "-", "-", "-", "-", "50.00"]
