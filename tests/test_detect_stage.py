"""The detect stage: detections table from a frames table, model from a path or an input stage,
resume after a failure mid-stage gives the same table."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import Field

import curator.detectors.detect as detect_mod
from curator.categories import NUM_CLASSES_WITH_BG
from curator.detectors import BuiltinDetector, DenseDetectorNet
from curator.detectors.rle import box_from_mask, rle_to_mask
from curator.pipeline import PipelineError, StageContext, StageParams, stage
from curator.store.codecs import encode_depth, encode_rgb
from curator.store.schemas import DETECTIONS
from support.pipelines import read_table, run_pipeline

H, W = 60, 80


class FramesParams(StageParams):
    episodes: int = Field(3, ge=1)
    frames: int = Field(5, ge=1)


@stage("test_detect_frames", params=FramesParams, outputs=("frames",), version="1")
def _frames(ctx: StageContext, params: FramesParams) -> dict:
    """Test-only: coloured rectangles on grey, one unit per episode."""
    for ep in range(params.episodes):
        rng = np.random.default_rng([ep, 7])
        rows = []
        for f in range(params.frames):
            rgb = np.full((H, W, 3), 120, np.uint8)
            for _ in range(2):
                x, y = rng.integers(0, W - 20), rng.integers(0, H - 20)
                rgb[y : y + 15, x : x + 18] = rng.integers(0, 256, 3)
            rows.append({
                "source": "test", "scene_id": "test-0000", "episode_index": ep, "frame_index": f,
                "timestamp": float(f), "pose_x": 0.0, "pose_y": 0.0, "pose_z": 1.0, "pose_yaw": 0.0,
                "pose_matrix": np.eye(4).ravel().tolist(), "fx": 50.0, "fy": 50.0, "cx": W / 2, "cy": H / 2,
                "width": W, "height": H, "rgb": encode_rgb(rgb), "rgb_format": "png",
                "depth": encode_depth(np.ones((H, W), np.float32)), "instance_ids": None, "action": None,
            })
        with ctx.unit(f"episode-{ep}") as out:
            out.write("frames", rows)
    return {}


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model")
    net = DenseDetectorNet()
    with torch.no_grad():  # an untrained network that does predict objects: background logit lowered
        net.heads.predictor.bias[0] -= 0.5
    BuiltinDetector(net).save(path)
    return path


def _spec(model_dir, batch_size=4):
    return {
        "seed": 3,
        "stages": [
            {"name": "frames", "type": "test_detect_frames"},
            {"name": "detect", "type": "detect", "inputs": ["frames"],
             "params": {"checkpoint": str(model_dir), "batch_size": batch_size}},
        ],
    }


def test_detections_table_agrees_with_the_model(tmp_path, model_dir):
    run_pipeline(_spec(model_dir), tmp_path)
    table = read_table(tmp_path / "work", "detect", "detections")
    assert table.schema.equals(DETECTIONS.schema, check_metadata=False)
    assert table.num_rows > 0
    rows = table.to_pylist()
    det = BuiltinDetector.load(model_dir)
    assert {r["model_id"] for r in rows} == {det.model_id}
    assert {r["episode_index"] for r in rows} <= {0, 1, 2}
    for r in rows[:50]:
        mask = rle_to_mask(r["mask_rle"], H, W)
        assert mask.any() and r["box"] == box_from_mask(mask).tolist()
        assert len(r["probs"]) == NUM_CLASSES_WITH_BG and abs(sum(r["probs"]) - 1) < 1e-3
        assert r["label"] == int(np.argmax(r["probs"][1:])) + 1 and abs(r["score"] - r["probs"][r["label"]]) < 1e-6


def test_detect_resumes_after_a_failure_and_gives_the_same_table(tmp_path, model_dir, monkeypatch):
    for sub in ("clean", "killed"):
        (tmp_path / sub).mkdir()
    run_pipeline(_spec(model_dir), tmp_path / "clean")
    clean = read_table(tmp_path / "clean" / "work", "detect", "detections")

    calls = {"n": 0}
    real = detect_mod.detect_batch

    def failing(detector, frames):
        calls["n"] += 1
        if calls["n"] == 4:  # the second batch of episode 1: episode 0 is committed, episode 1 is not
            raise RuntimeError("killed")
        return real(detector, frames)

    monkeypatch.setattr(detect_mod, "detect_batch", failing)
    with pytest.raises(RuntimeError, match="killed"):
        run_pipeline(_spec(model_dir), tmp_path / "killed")
    monkeypatch.setattr(detect_mod, "detect_batch", real)
    results = run_pipeline(_spec(model_dir), tmp_path / "killed")
    assert [r.status for r in results if r.name == "detect"] == ["resumed"]
    resumed = read_table(tmp_path / "killed" / "work", "detect", "detections")
    assert resumed.equals(clean)


def test_missing_model_is_a_clear_error(tmp_path):
    spec = {"stages": [{"name": "frames", "type": "test_detect_frames"}, {"name": "detect", "type": "detect", "inputs": ["frames"]}]}
    with pytest.raises(RuntimeError, match="needs a model"):
        run_pipeline(spec, tmp_path)
    spec["stages"][1]["params"] = {"checkpoint": str(tmp_path / "nothing.pt")}
    (tmp_path / "b").mkdir()
    with pytest.raises(PipelineError, match=r"stages\[1\]\.params\.checkpoint \(line \d+\): no such file or folder: .*nothing\.pt"):
        run_pipeline(spec, tmp_path / "b")  # refused before any stage runs
