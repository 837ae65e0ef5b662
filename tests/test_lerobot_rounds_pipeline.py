"""pipelines/lerobot_rounds.yaml end to end at toy sizes: a LeRobot dataset written from simulator
episodes, a torchvision Faster R-CNN (MobileNetV3-FPN, random weights) as the team's detector,
two labeling rounds with annotators played from the simulator's ground truth, both fine-tunes
and the evaluation on a held-out dataset."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pytest
import yaml

from curator.store.frames import FrameKey
from curator.labeling.oracle import instance_categories
from curator.pipeline import load_pipeline
from curator.sources.lerobot_write import write_lerobot
from support.annotators import annotate_export
from support.pipelines import read_table, run_pipeline
from test_finetune_torchvision import random_mobilenet

PIPELINE = Path(__file__).resolve().parents[1] / "pipelines" / "lerobot_rounds.yaml"
TOY = {"min_size": 96, "max_size": 128, "rois_per_image": 64, "proposals_per_image": 200}


def test_pipeline_file_is_valid():
    from curator.pipeline import PipelineError

    with pytest.raises(PipelineError) as err:  # its placeholder dataset, model and annotation files are named at their lines
        load_pipeline(PIPELINE)
    for place in ("stages[0].params.lerobot.path (line 25): no such file or folder: data/lerobot/my_dataset",
                  "params.checkpoint (line 44): no such file or folder: data/models/my_maskrcnn.pt",
                  "params.annotations (line 67): no such file or folder: data/annotations/round1.json"):
        assert place in str(err.value)
    pipeline = load_pipeline(PIPELINE, check_paths=False)
    assert pipeline.stage("collect").params.source == "lerobot"
    assert {"import_r1", "score_r2"} <= {i for i in pipeline.stage("select_r2").spec.inputs}


def _dataset(tmp: Path, name: str, scene_id: str, episodes: int, steps: int, version: str):
    """A LeRobot dataset of simulator episodes; (its root, {key: sim row}, categories by key scene)."""
    from curator.exploration.episodes import EpisodeSpec, instance_rows, run_episode

    rows = [r for e in range(episodes) for r in run_episode(EpisodeSpec(
        scene_id=scene_id, episode_index=e, seed=e, steps=steps, width=96, height=72, policy="random_goal"))]
    root = tmp / name
    origin = write_lerobot(rows, root, version=version, depth=False, pose=False, intrinsics=False)
    truth = {FrameKey(name, ep, f): row for (ep, f), row in origin.items()}
    cats = instance_categories(pa.Table.from_pylist(instance_rows(scene_id)))
    return root, truth, {(name, inst): c for (_, inst), c in cats.items()}


def test_two_rounds_from_a_lerobot_dataset_to_a_fine_tuned_torchvision_model(tmp_path):
    train_root, truth, cats = _dataset(tmp_path, "house_a", "train-0001", episodes=2, steps=19, version="v3.0")
    eval_root, eval_truth, eval_cats = _dataset(tmp_path, "house_b", "val-0000", episodes=1, steps=15, version="v2.1")
    checkpoint = random_mobilenet(tmp_path / "team_model.pt")
    notes = tmp_path / "annotations"

    spec = yaml.safe_load(PIPELINE.read_text())
    spec.pop("workdir")
    for s in spec["stages"]:
        p = s.setdefault("params", {})
        if s["type"] == "collect":
            p["lerobot"].update(path=str(train_root if s["name"] == "collect" else eval_root), max_fps=None)
        if s["type"] == "detect":
            p.update(batch_size=8, score_threshold=0.01, min_size=96)
            if "checkpoint" in p:
                p["checkpoint"] = str(checkpoint)
        if s["type"] == "select":
            p.update(budget=6, min_frame_gap=2, max_class_share=0.5)  # at most 3 frames of one predicted class
        if s["type"] == "import":
            p["annotations"] = str(notes / Path(p["annotations"]).name)
        if s["type"] == "finetune":
            p.update(epochs=2, batch_size=3, torchvision={**p["torchvision"], **TOY, "lr": 0.01})
            if "checkpoint" in p:
                p["checkpoint"] = str(checkpoint)
        if s["type"] == "evaluate":
            p.update(checkpoints={"pretrained": str(checkpoint)}, min_size=96, batch_size=8)

    run_pipeline(spec, tmp_path, to_stage="export_r1")
    run_pipeline(spec, tmp_path, to_stage="export_eval")
    work = tmp_path / "work"
    annotate_export(work / "export_r1" / "coco", truth, cats, notes / "round1.json")
    annotate_export(work / "export_eval" / "coco", eval_truth, eval_cats, notes / "eval.json")
    run_pipeline(spec, tmp_path, to_stage="export_r2")
    annotate_export(work / "export_r2" / "coco", truth, cats, notes / "round2.json")
    results = {r.name: r for r in run_pipeline(spec, tmp_path)}

    keys = lambda stage: set(zip(*(read_table(work, stage, "selections").column(c).to_pylist()
                                   for c in ("episode_index", "frame_index"))))
    r1, r2 = keys("select_r1"), keys("select_r2")
    assert r1 and r2 and not r1 & r2  # round 2 never re-picks round 1's frames
    for stage in ("select_r1", "select_r2"):
        summary = results[stage].summary if stage in results else None
        assert summary is None or summary["class_cap"] == 3
    assert results["select_r2"].summary["excluded"] == len(r1)
    assert results["score_r1"].summary["episodes_without_map"] == 2  # RGB only: no 3D map, said so
    ft1, ft2 = results["finetune_r1"].summary, results["finetune_r2"].summary
    assert ft1["architecture"] == ft2["architecture"] == "fasterrcnn_mobilenet_v3_large_fpn"
    assert ft1["labeled_frames"] == len(r1) and ft2["labeled_frames"] == len(r1) + len(r2)
    assert ft2["parent_model_id"] == ft1["model_id"]
    assert results["detect_r2"].summary["model_id"] == ft1["model_id"]
    ev = results["evaluate"].summary
    assert set(ev["ap50"]) == {"Your model", "Round 1", "Round 2"} and ev["frames"] == 16
    assert "Paired difference to Your model" in ev["report"]  # each round against the model it started from
