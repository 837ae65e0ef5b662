"""pipelines/demo.yaml end to end on a tiny budget (the real stages, the real runner), then cached."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from curator.pipeline import load_pipeline
from curator.pipeline.registry import load_stages
from curator.pipeline.runner import plan
from support.pipelines import load_dict, read_table, run_pipeline

DEMO = Path(__file__).resolve().parents[1] / "pipelines" / "demo.yaml"

TINY = [
    "pretrain.images=48", "pretrain.val_images=0", "pretrain.epochs=1", "pretrain.batch_size=16",
    "collect.scenes=1", "collect.episodes_per_scene=1", "collect.steps=30",
    # a one-epoch detector finds few uncertain objects: draw the frames at random so the rest of
    # the loop always has labels to work with (the real file keeps u > 0.1, checked below)
    "select.rules=[random]", "select.budget=12", "select.min_frame_gap=0", "select.allow_empty=true",
    "finetune.epochs=2", "finetune.batch_size=8",
    "collect_test.scenes=1", "collect_test.episodes_per_scene=1", "collect_test.steps=20",
    "label_test.sample_frames=10", "label_test.min_instances_per_class=null", "evaluate.resamples=100",
]


def _spec() -> dict:
    spec = yaml.safe_load(DEMO.read_text())
    missing = sorted({s["type"] for s in spec["stages"]} - set(load_stages()))
    if missing:
        pytest.skip(f"stage types not implemented yet: {', '.join(missing)}")
    spec.pop("workdir")
    return spec


def test_demo_file_is_valid_and_shaped_like_the_paper_loop():
    _spec()
    p = load_pipeline(DEMO)
    assert [s.type.name for s in p.stages] == [
        "pretrain", "collect", "detect", "score", "select", "label", "propagate", "export", "finetune", "collect", "label",
        "evaluate"]
    assert p.stage("collect").params.scene_set == "train" and p.stage("collect_test").params.scene_set == "test"
    # the shipped detector (default params), walks that cover the houses (random goals until a policy beats them)
    assert p.stage("pretrain").params == type(p.stage("pretrain").params)()
    assert p.stage("collect").params.policy == "random_goal"
    assert p.stage("label_test").params.sample_frames and p.stage("select").params.u_threshold == 0.1
    # an evaluation set with enough objects of every class, intervals and the paired difference to the start
    assert p.stage("label_test").params.min_instances_per_class >= 30 and p.stage("select").params.spread
    assert p.stage("evaluate").params.reference == "pretrain" and p.stage("evaluate").params.resamples >= 1000


def test_demo_end_to_end_on_a_tiny_budget_then_cached(tmp_path):
    spec = _spec()
    results = run_pipeline(spec, tmp_path, TINY)
    by = {r.name: r for r in results}
    assert all(r.status == "ran" for r in results), [(r.name, r.status) for r in results]
    work = tmp_path / "work"
    labeled = {(r["episode_index"], r["frame_index"]) for r in read_table(work, "label", "labels").to_pylist()}
    propagated = {(r["episode_index"], r["frame_index"]) for r in read_table(work, "propagate", "labels").to_pylist()}
    assert len(labeled) == by["select"].rows["selections"] and not labeled & propagated
    assert by["finetune"].summary["frames_by_source"] == {"propagated": len(propagated), "simulator": len(labeled)}
    # the export: the labeled frames with their labels, the propagated ones with the propagated masks to check
    coco = json.loads((work / "export" / "coco" / "annotations.json").read_text())
    assert len(coco["images"]) == len(labeled | propagated) and (work / "export" / "coco" / "label_studio_tasks.json").exists()
    assert by["export"].summary["chosen_by"] == "labels + propagate"
    report = by["evaluate"].summary["report"]
    assert "Pre-trained" in report and "Fine-tuned" in report and "AP50 bbox" in report and "AP50 segm" in report
    assert max(len(line) for line in report.splitlines()) <= 80 and "Fine-tuned (+ propagation) − Pre-trained: bbox" in report
    assert str(work / "export" / "coco") in by["export"].summary["report"]
    assert "frames chosen" in by["select"].summary["report"] and "Paired difference to Pre-trained" in report
    metrics = read_table(work, "evaluate", "metrics")
    assert set(metrics.column("task").to_pylist()) == {"bbox", "segm"}

    again = plan(load_dict(spec, tmp_path, TINY))
    assert [i.action for i in again] == ["skip"] * len(again)


def test_demo_walkers_reuses_the_demos_stages_and_differs_in_the_walker_only():
    walkers = yaml.safe_load((DEMO.parent / "demo_walkers.yaml").read_text())
    demo = yaml.safe_load(DEMO.read_text())
    assert walkers["workdir"] == demo["workdir"] and walkers["settings"] == demo["settings"]
    mine, theirs = {s["name"]: s for s in walkers["stages"]}, {s["name"]: s for s in demo["stages"]}
    for name in ("pretrain", "collect", "detect", "score", "select", "label", "propagate", "finetune", "collect_test",
                 "label_test"):
        assert mine[name] == theirs[name], name  # the same definition: the same cache key, run once
    for name in ("collect", "detect", "score", "select", "label", "propagate", "finetune"):
        twin = mine[f"{name}_eits"]
        assert twin["type"] == mine[name]["type"] and twin.get("params", {}) == {**mine[name].get("params", {}),
                                                                              **({"policy": "eits"} if name == "collect" else {})}
    p = load_pipeline(DEMO.parent / "demo_walkers.yaml")
    assert p.stage("evaluate_walkers").params.reference == "finetune"
