"""Labels from the 3D map (curator.labeling.map_labels, the pseudo_label stage): objects from
confident voxels, the depth test, quality against ground truth, refusals."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from curator.labeling.map_labels import Quality, frame_label_rows, map_objects, object_of_rows, pixel_objects, propagation_grid
from curator.pipeline.runner import StageFailed
from curator.stages.pseudo_label import CONFIDENCE_FLOORS
from support.labeling import run_stage_fn, write_stage
from support.pipelines import read_table, run_pipeline


def _grid(shape=(12, 10, 6), c=6):
    return np.zeros((*shape, c), np.float32), np.zeros(shape, bool)


def test_confident_touching_voxels_of_one_category_form_one_object_and_small_ones_are_noise():
    classes, explored = _grid()
    classes[1:4, 1:4, 0:3, 0] = 0.9  # a 27-voxel chair
    classes[6:8, 6:8, 0:2, 2] = 0.95  # an 8-voxel plant
    classes[9, 0, 0, 2] = 0.95  # a lone plant voxel: noise
    classes[1:4, 5:7, 0:2, 0] = 0.5  # an unsure chair: not confident
    explored[:] = True
    explored[6, 6, 0] = False  # an unexplored voxel is never part of an object
    grid, objects = map_objects(classes, explored, min_prob=0.7, min_voxels=5)
    assert [(o.category_id, o.voxels) for o in objects] == [(1, 27), (3, 7)]
    assert objects[0].confidence == pytest.approx(0.9)
    assert (grid == 1).sum() == 27 and (grid == 2).sum() == 7 and grid[9, 0, 0] == 0 and grid[1, 5, 0] == 0


def test_pixels_take_the_object_of_their_own_voxel_so_occluded_parts_get_no_label():
    grid = np.zeros((4, 1, 1), np.int32)
    grid[2, 0, 0] = 1  # the object's only voxel
    lookup = object_of_rows(grid)
    trash = len(lookup) - 1
    # a 2x2 frame: two pixels see the object's voxel, one sees a wall voxel in front of it, one no depth
    rows = np.array([2, 2, 1, trash])
    ids = pixel_objects(lookup, rows, 2, 2)
    assert ids.tolist() == [[1, 1], [0, 0]]
    from curator.labeling.map_labels import MapObject

    labels = frame_label_rows(("s", 0, 3), ids, {1: MapObject(1, 5, 1, 0.9)}, min_area=2)
    assert len(labels) == 1 and labels[0]["category_id"] == 5 and labels[0]["area"] == 2 and labels[0]["label_source"] == "map"
    assert frame_label_rows(("s", 0, 3), ids, {1: MapObject(1, 5, 1, 0.9)}, min_area=3) == []


def test_propagation_merges_views_of_one_object_and_leaves_contested_voxels_out():
    # voxels 0-2 and 4 of a 6-voxel row; two views of one plant (3) touching, a tv (6) apart, voxel 2 contested
    grid, objects = propagation_grid((6, 1, 1), [(np.array([0, 1, 1]), 3), (np.array([1, 2]), 3), (np.array([2, 4]), 6)],
                                     num_categories=6, min_share=0.6)
    assert grid.ravel().tolist() == [1, 1, 0, 0, 2, 0]
    assert [(o.category_id, o.voxels) for o in objects] == [(3, 2), (6, 1)]


def test_quality_matches_by_category_at_iou_half():
    a = np.zeros((4, 4), bool)
    a[:2, :2] = True
    b = np.zeros((4, 4), bool)
    b[:2, :3] = True  # IoU with a: 4/6
    q = Quality.empty()
    q.add([(1, a), (2, a)], [(1, b), (3, b)])
    t = q.table(["chair", "couch", "plant"])
    assert t["chair"] == {"labels": 1, "truth": 1, "precision": 1.0, "recall": 1.0}
    assert t["couch"]["precision"] == 0.0 and t["plant"]["recall"] == 0.0 and t["all"]["precision"] == 0.5


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """One simulated episode and a perfect detector: its 'detections' are the oracle's objects."""
    tmp = tmp_path_factory.mktemp("pseudo")
    spec = {"seed": 0, "settings": {"device": "cpu", "image_width": 64, "image_height": 48}, "stages": [
        {"name": "collect", "type": "collect", "params": {"scene_set": "test", "scenes": 1, "steps": 24, "policy": "random_goal"}},
        {"name": "truth", "type": "label", "inputs": ["collect"]}]}
    run_pipeline(spec, tmp)
    work = tmp / "work"
    detections = []
    for i, r in enumerate(read_table(work, "truth", "labels").to_pylist()):
        if r["category_id"] == 0:
            continue
        probs = [0.02] * 7
        probs[r["category_id"]] = 0.88
        detections.append({"scene_id": r["scene_id"], "episode_index": r["episode_index"], "frame_index": r["frame_index"],
                           "instance_index": r["annotation_index"], "box": r["box"], "mask_rle": r["mask_rle"], "score": 0.88,
                           "label": r["category_id"], "probs": probs, "model_id": "oracle"})
    from curator.pipeline.manifest import read_manifest
    from support.labeling import InputStage

    detect = write_stage(work, "detect", "detect", {"detections": detections})
    collect = InputStage("collect", work / "collect", read_manifest(work / "collect"))
    return work, collect, detect


def test_stage_on_a_perfect_detector_labels_objects_precisely(simulated):
    work, collect, detect = simulated
    summary, _ = run_stage_fn(work, "pseudo", "pseudo_label", {"min_prob": 0.7, "min_voxels": 3}, [collect, detect])
    labels = read_table(work, "pseudo", "labels").to_pylist()
    objects = read_table(work, "pseudo", "map_objects").to_pylist()
    assert summary["objects"] == len(objects) > 0 and summary["labels"] == len(labels) > 0
    assert {r["label_source"] for r in labels} == {"map"}
    assert {r["annotation_index"] for r in labels} <= {o["object_id"] for o in objects}
    # each object's frame count is the number of frames labeled with it (one label per object and frame)
    per_object = Counter((r["scene_id"], r["episode_index"], r["annotation_index"]) for r in labels)
    assert {(o["scene_id"], o["episode_index"], o["object_id"]): o["frames"] for o in objects if o["frames"]} == per_object
    assert sum(o["frames"] for o in objects) == len(labels)
    quality = summary["quality"]["all"]
    assert quality["precision"] >= 0.8 and quality["recall"] >= 0.3, summary["quality"]
    assert "precision" in summary["report"]
    # by confidence floor: the labels of the objects at least that confident, what min_confidence keeps
    by_floor = {q["min_confidence"]: q for q in summary["quality_by_confidence"]}
    assert sorted(by_floor) == list(CONFIDENCE_FLOORS)
    for floor, q in by_floor.items():
        assert q["labels"] == sum(o["frames"] for o in objects if o["confidence"] >= floor), (floor, q, objects)
        assert q["truth"] == quality["truth"]
    top = max(o["confidence"] for o in objects)
    assert all(q["labels"] == 0 and q["recall"] == 0 for f, q in by_floor.items() if f > top)


def test_stage_refuses_frames_without_depth_and_warns_on_episodes_without_objects(simulated, tmp_path):
    work, collect, detect = simulated
    summary, _ = run_stage_fn(work, "pseudo_none", "pseudo_label", {"min_prob": 1.0}, [collect, detect])
    assert summary["objects"] == 0 and summary["labels"] == 0 and "no confident 3D object" in summary["warning"]
    frames = read_table(work, "collect", "frames").to_pylist()
    for f in frames:
        f["depth"] = b""
    blind = write_stage(tmp_path, "blind", "collect", {"frames": frames})
    det = write_stage(tmp_path, "detect", "detect", {"detections": read_table(work, "detect", "detections").to_pylist()})
    with pytest.raises(StageFailed, match="frames have no depth"):
        run_stage_fn(tmp_path, "pseudo", "pseudo_label", {}, [blind, det])
    assert not (tmp_path / "pseudo" / "labels").exists()


def test_propagate_spreads_a_few_labeled_frames_to_the_other_views(simulated):
    work, collect, _ = simulated
    truth = read_table(work, "truth", "labels").to_pylist()
    frames = sorted({r["frame_index"] for r in truth if r["category_id"]})
    human = [r for r in truth if r["frame_index"] in frames[::6]]  # every sixth frame with an object
    few = write_stage(work, "human", "import", {"labels": human})
    summary, _ = run_stage_fn(work, "propagated", "propagate", {}, [collect, few])
    labels = read_table(work, "propagated", "labels").to_pylist()
    assert {r["label_source"] for r in labels} == {"propagated"} and summary["frames_labeled"] > len(frames[::6])
    assert not {r["frame_index"] for r in labels} & set(frames[::6])  # labeled frames are not written again
    assert summary["quality"]["all"]["precision"] >= 0.8, summary["quality"]
    with pytest.raises(StageFailed, match="labels inputs are empty"):
        run_stage_fn(work, "propagated_none", "propagate", {}, [collect, write_stage(work, "nobody", "import", {"labels": []})])
