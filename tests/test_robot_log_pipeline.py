"""pipelines/robot_log.yaml end to end on a synthetic ROS 2 MCAP recording (tiny budgets)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from curator.pipeline import load_pipeline
from curator.pipeline.registry import load_stages
from curator.sources.synthetic import SyntheticLogSpec, write_rosbag
from support.pipelines import read_table, run_pipeline

PIPELINE = Path(__file__).resolve().parents[1] / "pipelines" / "robot_log.yaml"


def _spec() -> dict:
    spec = yaml.safe_load(PIPELINE.read_text())
    missing = sorted({s["type"] for s in spec["stages"]} - set(load_stages()))
    if missing:
        pytest.skip(f"stage types not implemented yet: {', '.join(missing)}")
    return spec


def test_robot_log_pipeline_file_is_valid(tmp_path):
    from curator.pipeline import PipelineError

    _spec()
    with pytest.raises(PipelineError, match=r"stages\[1\]\.params\.rosbag\.path \(line 23\): no such file or folder: "
                                            r"data/recordings/my_robot_run\.bag .*-s collect\.rosbag\.path=PATH"):
        load_pipeline(PIPELINE)  # the placeholder recording is refused before anything runs, at its line
    bag = tmp_path / "run.bag"
    bag.write_bytes(b"")
    pipeline = load_pipeline(PIPELINE, [f"collect.rosbag.path={bag}"])
    collect = pipeline.stage("collect").params
    assert collect.source == "rosbag" and collect.rosbag.path.endswith(".bag")


def test_robot_log_pipeline_end_to_end(tmp_path):
    import torch

    from curator.detectors.builtin.detector import BuiltinDetector

    spec = _spec()
    spec.pop("workdir")
    # an untrained built-in model stands in for the pretrain stage (its cost is not this test's)
    torch.manual_seed(0)
    BuiltinDetector().save(tmp_path / "model")
    spec["stages"] = [s for s in spec["stages"] if s["type"] != "pretrain"]
    for s in spec["stages"]:
        if s["type"] == "detect":
            s["inputs"] = [i for i in s["inputs"] if i != "pretrain"]
            s.setdefault("params", {})["checkpoint"] = str(tmp_path / "model")
    bag = tmp_path / "robot_run"
    # 6 s at 10 Hz, 160x120 (the detector's size), JPEG colour, depth withheld for two frames
    write_rosbag(bag, SyntheticLogSpec(n_frames=60, width=160, height=120, fx=150.0, fy=150.0,
                                       cx=79.5, cy=59.5, color="jpeg", withhold_depth=(10, 11)), fmt="mcap")
    results = run_pipeline(spec, tmp_path, [f"collect.rosbag.path={bag}", "select.allow_empty=true", "select.budget=8"])
    by_name = {r.name: r for r in results}
    assert {"collect", "detect", "score", "select", "export"} <= set(by_name)
    summary = by_name["collect"].summary
    assert summary["source"] == "rosbag" and summary["color_frames"] == 60
    assert summary["dropped"]["no_depth"] == 2
    frames = read_table(tmp_path / "work", "collect", "frames")
    # 2 Hz from 10 Hz keeps every 5th frame (the robot moves 0.25 m between them, > min_motion)
    assert frames.num_rows == summary["frames"] == 12
    assert set(frames.column("source").to_pylist()) == {"rosbag"}
    scores = read_table(tmp_path / "work", "score", "scores")
    assert scores.num_rows == frames.num_rows
    coco = json.loads((tmp_path / "work" / "export" / "coco" / "annotations.json").read_text())
    assert len(coco["images"]) == by_name["select"].rows["selections"]


def test_recorded_source_without_its_block_fails_validation(tmp_path):
    from curator.pipeline import PipelineError
    from support.pipelines import load_dict

    _spec()
    spec = {"stages": [{"name": "collect", "type": "collect", "params": {"source": "rosbag"}}]}
    with pytest.raises(PipelineError, match=r"stages\[0\]\.params.*needs its params block `rosbag:`"):
        load_dict(spec, tmp_path)
    spec["stages"][0]["params"]["rosbag"] = {"path": "x.bag", "topcs": {}}
    with pytest.raises(PipelineError, match=r"stages\[0\]\.params\.rosbag\.topcs.*unknown key"):
        load_dict(spec, tmp_path)


def test_a_recording_with_a_torchvision_detector_at_its_native_size(tmp_path):
    """pipelines/robot_log_torchvision.yaml: both placeholders refused up front; then end to end on
    a synthetic MCAP at 128x96 with a (random) torchvision Faster R-CNN state dict."""
    from curator.pipeline import PipelineError
    from test_finetune_torchvision import random_mobilenet

    path = PIPELINE.with_name("robot_log_torchvision.yaml")
    with pytest.raises(PipelineError) as refused:
        load_pipeline(path)
    assert "rosbag.path (line 19): no such file" in str(refused.value) and "checkpoint (line 33): no such file" in str(refused.value)
    spec = yaml.safe_load(path.read_text())
    spec.pop("workdir")
    bag = tmp_path / "robot_run"
    write_rosbag(bag, SyntheticLogSpec(n_frames=40, width=128, height=96, fx=120.0, fy=120.0, cx=63.5, cy=47.5, color="jpeg"),
                 fmt="mcap")
    checkpoint = random_mobilenet(tmp_path / "team_model.pt", num_classes=91)  # a COCO-sized head
    results = run_pipeline(spec, tmp_path, [f"collect.rosbag.path={bag}", f"detect.checkpoint={checkpoint}", "detect.min_size=96",
                                            "detect.score_threshold=0.01", "select.budget=3", "select.rules=[random]"])
    by_name = {r.name: r for r in results}
    frames = read_table(tmp_path / "work", "collect", "frames")
    assert frames.num_rows == by_name["collect"].summary["frames"] > 0
    assert {frames.column("width")[0].as_py(), frames.column("height")[0].as_py()} == {128, 96}  # the recorded size
    assert read_table(tmp_path / "work", "score", "scores").num_rows == frames.num_rows
    coco = json.loads((tmp_path / "work" / "export" / "coco" / "annotations.json").read_text())
    assert len(coco["images"]) == by_name["select"].rows["selections"] == 3 and coco["images"][0]["width"] == 128
