"""audit_uncertainty: each detection attributed to what lies under its mask; shares per u threshold."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from curator.detectors.rle import box_from_mask, mask_to_rle
from curator.pipeline.runner import StageFailed
from curator.scoring.audit import attribute
from curator.store.codecs import decode_ids
from support.labeling import run_stage_fn, synthetic_frames, write_stage


def test_attribute_by_the_majority_of_the_mask():
    ids = np.zeros((4, 6), np.int32)
    ids[:, :2] = 1  # a chair (category 1)
    ids[:, 2:4] = 2  # a bookshelf (not a target)
    cats = {1: 1, 2: 0}
    left = np.zeros_like(ids, bool)
    left[:, :3] = True  # 8 px on the chair, 4 on the bookshelf
    assert attribute(left, ids, cats, label=1) == "target"
    assert attribute(left, ids, cats, label=2) == "target_mislabel"
    middle = np.zeros_like(ids, bool)
    middle[:, 1:4] = True  # 4 px chair, 8 px bookshelf
    assert attribute(middle, ids, cats, label=1) == "other_object"
    right = np.zeros_like(ids, bool)
    right[:, 3:] = True  # 4 px bookshelf, 8 px structure
    assert attribute(right, ids, cats, label=1) == "structure"


def _row(frame: dict, k: int, mask: np.ndarray, label: int, u: float) -> dict:
    probs = [0.0] * 7
    probs[label] = 0.9 - u
    probs[1 + label % 6] = u  # the runner-up category: u = second-largest category probability
    probs[0] = 1.0 - sum(probs)
    return {"scene_id": frame["scene_id"], "episode_index": frame["episode_index"], "frame_index": frame["frame_index"],
            "instance_index": k, "box": box_from_mask(mask).tolist(), "mask_rle": mask_to_rle(mask),
            "score": 0.9 - u, "label": label, "probs": probs, "model_id": "test"}


def test_shares_of_all_and_of_uncertain_detections(tmp_path):
    frames, instances = synthetic_frames(episodes=1, frames=2)
    category = {r["instance_id"]: r["category_id"] for r in instances}
    target = next(i for i, c in category.items() if c)
    distractor = next(i for i, c in category.items() if c == 0)
    rows = []
    for f in frames:
        ids = decode_ids(f["instance_ids"])
        wall = np.zeros(ids.shape, bool)
        wall[ids == 0] = True
        rows += [_row(f, 0, ids == target, category[target], u=0.4),  # on its target, uncertain
                 _row(f, 1, ids == distractor, 3, u=0.05),  # on other furniture, confident
                 _row(f, 2, wall, 2, u=0.35)]  # a blob on the background, uncertain
    collect = write_stage(tmp_path, "collect", "collect", {"frames": frames, "instances": instances})
    detect = write_stage(tmp_path, "detect", "detect", {"detections": rows})
    summary, stage = run_stage_fn(tmp_path, "audit", "audit_uncertainty", {"thresholds": [0.3]}, [collect, detect])

    table = pd.read_csv(stage.dir / "audit.csv").set_index("detections")
    assert table.loc["all", "count"] == 6
    assert table.loc["all", ["target", "other_object", "structure"]].tolist() == pytest.approx([1 / 3] * 3)
    assert table.loc["u>0.3", "count"] == 4
    assert table.loc["u>0.3", ["target", "target_mislabel", "other_object", "structure"]].tolist() == pytest.approx([0.5, 0, 0, 0.5])
    assert summary["share_on_targets"] == pytest.approx(1 / 3, abs=1e-3)
    text = (stage.dir / "audit.md").read_text()
    assert "| u>0.3 | 4 | 50 % | 0 % | 0 % | 50 % |" in text
    # the stamp: the inputs' manifests were written without a commit (as before manifests carried one)
    assert text.splitlines()[2].startswith("> ") and text.splitlines()[2].endswith("; measured by stages run at commit `unknown`")


def test_frames_without_ground_truth_are_a_clear_error(tmp_path):
    frames, instances = synthetic_frames(episodes=1, frames=2)
    for f in frames:
        f["instance_ids"] = None  # what a robot log gives
    collect = write_stage(tmp_path, "collect", "collect", {"frames": frames, "instances": instances})
    detect = write_stage(tmp_path, "detect", "detect", {"detections": []})
    with pytest.raises(StageFailed, match="no ground-truth instance ids .* simulated frames"):
        run_stage_fn(tmp_path, "audit", "audit_uncertainty", {}, [collect, detect])
