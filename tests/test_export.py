"""COCO export: loads in pycocotools, ids from 1, exact polygons, file names = images; pre-annotations."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
from pycocotools.coco import COCO

from curator.categories import CATEGORIES
from curator.labeling.coco import segmentation_of
from curator.store.frames import frame_stem, key_of
from curator.detectors.rle import rle_to_mask
from curator.store.codecs import decode_rgb
from support.labeling import run_stage_fn, synthetic_frames, write_stage
from support.pipelines import read_table


def _coco(path) -> COCO:
    with contextlib.redirect_stdout(io.StringIO()):
        return COCO(str(path))


def _detections(frames, model_id="curator-fcn-test"):
    """Two predictions per frame: one good (the first object), one spurious."""
    from curator.detectors.rle import box_from_mask, mask_to_rle
    from curator.store.codecs import decode_ids

    rows = []
    for f in frames:
        ids = decode_ids(f["instance_ids"])
        inst = [i for i in np.unique(ids) if i][0]
        spur = np.zeros_like(ids, bool)
        spur[:5, :5] = True
        for k, (m, score, label) in enumerate([(ids == inst, 0.9, 1), (spur, 0.3, 6)]):
            probs = [0.0] * 7
            probs[label], probs[0] = score, 1 - score
            rows.append({"scene_id": f["scene_id"], "episode_index": f["episode_index"], "frame_index": f["frame_index"],
                         "instance_index": k, "box": box_from_mask(m).tolist(), "mask_rle": mask_to_rle(m),
                         "score": score, "label": label, "probs": probs, "model_id": model_id})
    return rows


@pytest.fixture
def exported(tmp_path):
    frames, instances = synthetic_frames(episodes=2, frames=3)
    collect = write_stage(tmp_path, "collect", "collect", {"frames": frames, "instances": instances})
    detect = write_stage(tmp_path, "detect", "detect", {"detections": _detections(frames)})
    _, label = run_stage_fn(tmp_path, "label", "label", {}, [collect])
    summary, _ = run_stage_fn(tmp_path, "export", "export", {}, [collect, label, detect])
    return tmp_path, frames, summary


def test_export_loads_in_pycocotools_with_ids_from_one(exported):
    tmp_path, frames, summary = exported
    out = tmp_path / "export" / "coco"
    coco = _coco(out / "annotations.json")
    data = json.loads((out / "annotations.json").read_text())
    assert set(data) >= {"info", "licenses", "categories", "images", "annotations"}
    assert [(c["id"], c["name"]) for c in data["categories"]] == [(i + 1, n) for i, n in enumerate(CATEGORIES)]
    assert [im["id"] for im in data["images"]] == list(range(1, len(frames) + 1))
    assert [a["id"] for a in data["annotations"]] == list(range(1, len(data["annotations"]) + 1))
    assert summary["images"] == len(frames) and summary["annotations"] == len(data["annotations"]) > 0
    by_key = {key_of(f): f for f in frames}
    for im in data["images"]:
        key = key_of(im)
        assert im["file_name"] == frame_stem(key) + ".png"  # relative to images/, named after the key
        f = by_key[key]
        assert (im["width"], im["height"]) == (f["width"], f["height"])
        np.testing.assert_array_equal(decode_rgb((out / "images" / im["file_name"]).read_bytes()), decode_rgb(f["rgb"]))
    assert sorted(p.name for p in (out / "images").iterdir()) == sorted(im["file_name"] for im in data["images"])


def test_polygons_decode_back_to_the_label_masks(exported):
    tmp_path, frames, _ = exported
    coco = _coco(tmp_path / "export" / "coco" / "annotations.json")
    labels = read_table(tmp_path, "label", "labels").to_pylist()
    images = {key_of(im): im for im in coco.dataset["images"]}
    anns = coco.dataset["annotations"]
    assert len(anns) == sum(1 for r in labels if r["category_id"])
    for ann, lab in zip(anns, [r for r in labels if r["category_id"]]):
        im = coco.imgs[ann["image_id"]]
        assert images[key_of(lab)]["id"] == ann["image_id"]
        assert isinstance(ann["segmentation"], list) and ann["iscrowd"] == 0
        decoded = coco.annToMask(ann).astype(bool)
        truth = rle_to_mask(lab["mask_rle"], im["height"], im["width"])
        iou = (decoded & truth).sum() / (decoded | truth).sum()
        assert iou > 0.99
        assert ann["category_id"] == lab["category_id"] and ann["area"] == lab["area"]
        x0, y0, x1, y1 = lab["box"]
        assert ann["bbox"] == [x0, y0, x1 - x0, y1 - y0]


def test_predictions_file_and_label_studio_tasks(exported):
    tmp_path, frames, _ = exported
    out = tmp_path / "export" / "coco"
    coco = _coco(out / "annotations.json")
    with contextlib.redirect_stdout(io.StringIO()):
        res = coco.loadRes(str(out / "predictions.json"))
    assert len(res.anns) == 2 * len(frames) and all("score" in a for a in res.anns.values())
    pre = _coco(out / "preannotations.json")
    assert len(pre.anns) == 2 * len(frames) and [a["id"] for a in pre.dataset["annotations"]] == list(range(1, 2 * len(frames) + 1))
    assert all(a["score"] in (0.9, 0.3) and len(a["segmentation"][0]) >= 6 for a in pre.dataset["annotations"])
    tasks = json.loads((out / "label_studio_tasks.json").read_text())
    assert len(tasks) == len(frames)
    for task in tasks:
        assert task["data"]["image"].startswith("/data/local-files/?d=images/") and task["data"]["image"].endswith(".png")
        (pred,) = task["predictions"]
        assert pred["model_version"] == "curator-fcn-test"
        assert pred["score"] == pytest.approx(0.6)
        types = [r["type"] for r in pred["result"]]
        assert types.count("rectanglelabels") == 2 and types.count("polygonlabels") >= 2
        for r in pred["result"]:
            assert 0 < r["score"] <= 1 and r["to_name"] == "image"
            v = r["value"]
            if r["type"] == "rectanglelabels":
                assert r["from_name"] == "bbox" and v["rectanglelabels"][0] in CATEGORIES
                assert 0 <= v["x"] <= 100 and 0 < v["width"] <= 100 and v["x"] + v["width"] <= 100 + 1e-9
            else:
                assert r["from_name"] == "polygon" and len(v["points"]) >= 3
                assert all(0 <= x <= 100 and 0 <= y <= 100 for x, y in v["points"])
    config = (out / "label_studio_config.xml").read_text()
    assert '<RectangleLabels name="bbox"' in config and all(f'value="{n}"' in config for n in CATEGORIES)


def test_export_without_labels_writes_images_and_pre_annotations_only(tmp_path):
    frames, instances = synthetic_frames(episodes=1, frames=4)
    for f in frames:  # a robot log: no ground truth
        f["instance_ids"] = None
        f["source"] = "rosbag"
    collect = write_stage(tmp_path, "ingest", "ingest", {"frames": frames})
    sel = [{"scene_id": "test-0000", "episode_index": 0, "frame_index": i, "rule": "u", "score": 1.0, "rank": i} for i in (1, 2)]
    select = write_stage(tmp_path, "select", "select", {"selections": sel})
    fr_with_ids, _ = synthetic_frames(episodes=1, frames=4)
    detect = write_stage(tmp_path, "detect", "detect", {"detections": _detections(fr_with_ids)})
    summary, _ = run_stage_fn(tmp_path, "export", "export", {"image_format": "jpeg"}, [collect, select, detect])
    out = tmp_path / "export" / "coco"
    coco = _coco(out / "annotations.json")
    assert len(coco.imgs) == 2 and not coco.dataset["annotations"] and summary["chosen_by"] == "selections"
    assert all(im["file_name"].endswith(".jpg") and (out / "images" / im["file_name"]).is_file() for im in coco.imgs.values())
    assert len(json.loads((out / "predictions.json").read_text())) == 4  # only the exported frames' predictions
    assert "COCO export: 2 images" in summary["report"] and str(out) in summary["report"]


def test_rle_segmentation_option_loads_in_pycocotools(tmp_path):
    frames, instances = synthetic_frames(episodes=1, frames=2)
    collect = write_stage(tmp_path, "collect", "collect", {"frames": frames, "instances": instances})
    _, label = run_stage_fn(tmp_path, "label", "label", {}, [collect])
    run_stage_fn(tmp_path, "export", "export", {"segmentation": "rle"}, [collect, label])
    coco = _coco(tmp_path / "export" / "coco" / "annotations.json")
    labels = [r for r in read_table(tmp_path, "label", "labels").to_pylist() if r["category_id"]]
    for ann, lab in zip(coco.dataset["annotations"], labels):
        assert isinstance(ann["segmentation"], dict)
        np.testing.assert_array_equal(coco.annToMask(ann).astype(bool), rle_to_mask(lab["mask_rle"], 48, 64))
    with pytest.raises(ValueError, match="unknown segmentation mode"):
        segmentation_of(np.zeros((2, 2), bool), "mask")


def test_map_labels_are_exported_as_pre_annotations_not_annotations(tmp_path):
    frames, instances = synthetic_frames(episodes=1, frames=4)
    collect = write_stage(tmp_path, "collect", "collect", {"frames": frames, "instances": instances})
    sel = [{"scene_id": "test-0000", "episode_index": 0, "frame_index": i, "rule": "u", "score": 1.0, "rank": i} for i in (1, 2)]
    select = write_stage(tmp_path, "select", "select", {"selections": sel})
    _, truth = run_stage_fn(tmp_path, "truth", "label", {}, [collect])  # stands in for the map's labels
    from support.pipelines import read_table

    rows = [{**r, "label_source": "map"} for r in read_table(tmp_path, "truth", "labels").to_pylist() if r["category_id"]]
    pseudo = write_stage(tmp_path, "pseudo", "pseudo_label", {"labels": rows})
    detect = write_stage(tmp_path, "detect", "detect", {"detections": _detections(frames)})
    summary, _ = run_stage_fn(tmp_path, "export", "export", {}, [collect, select, pseudo, detect])
    out = tmp_path / "export" / "coco"
    assert summary["chosen_by"] == "selections" and summary["annotations"] == 0
    predictions = json.loads((out / "predictions.json").read_text())
    expected = [r for r in rows if r["frame_index"] in (1, 2)]
    assert len(predictions) == len(expected) > 0
    assert sorted(p["category_id"] for p in predictions) == sorted(r["category_id"] for r in expected)


def test_propagated_frames_join_a_labeled_export_with_their_masks_as_pre_annotations(tmp_path):
    frames, instances = synthetic_frames(episodes=1, frames=4)
    collect = write_stage(tmp_path, "collect", "collect", {"frames": frames, "instances": instances})
    _, truth = run_stage_fn(tmp_path, "truth", "label", {}, [collect])
    rows = [r for r in read_table(tmp_path, "truth", "labels").to_pylist() if r["category_id"]]
    human = write_stage(tmp_path, "label", "label", {"labels": [r for r in rows if r["frame_index"] == 0]})
    spread = [{**r, "label_source": "propagated"} for r in rows if r["frame_index"] in (1, 2)]
    propagate = write_stage(tmp_path, "propagate", "propagate", {"labels": spread})
    summary, _ = run_stage_fn(tmp_path, "export", "export", {}, [collect, human, propagate])
    out = tmp_path / "export" / "coco"
    assert summary["chosen_by"] == "labels + propagate" and summary["images"] == 3  # frame 3: labeled by neither
    coco = _coco(out / "annotations.json")
    assert len(coco.dataset["annotations"]) == sum(r["frame_index"] == 0 for r in rows)  # the person's labels only
    predictions = json.loads((out / "predictions.json").read_text())
    assert len(predictions) == len(spread) > 0
    stems = {im["id"]: im["file_name"] for im in coco.dataset["images"]}
    assert {stems[p["image_id"]] for p in predictions} == {frame_stem(key_of(r)) + ".png" for r in spread}
