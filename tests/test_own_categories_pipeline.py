"""pipelines/robot_log_categories.yaml end to end at toy sizes: a team's own categories (person,
mug as COCO's cup, door which COCO lacks) on a synthetic ROS 2 recording, a torchvision Faster
R-CNN with a COCO-sized head (random weights: nothing is downloaded) as the team's detector,
annotators played by the test, a fine-tune that gives the model a head for the three categories,
and AP50 per category on a held-out recording."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml

from curator.pipeline import PipelineError, load_pipeline
from curator.pipeline.manifest import read_manifest
from curator.pipeline.runner import plan, run_pipeline
from curator.sources.synthetic import SyntheticLogSpec, write_rosbag
from support.pipelines import read_table, write_pipeline
from test_finetune_torchvision import random_mobilenet

PIPELINE = Path(__file__).resolve().parents[1] / "pipelines" / "robot_log_categories.yaml"
TOY = {"min_size": 96, "max_size": 128, "rois_per_image": 64, "proposals_per_image": 200, "trainable_backbone_layers": 0}
NAMES = ["person", "mug", "door"]
FILE_CATEGORIES = [{"id": 3, "name": "person"}, {"id": 5, "name": "cup"}, {"id": 7, "name": "door"},
                   {"id": 9, "name": "lamp"}]  # COCO's spelling of mug, other ids than curator's, a label nobody used


def annotate(export: Path, out: Path) -> int:
    """Play the annotators: the same three objects drawn as polygons on every exported image (ids
    and the mug's name as an annotation tool would write them); the number of images."""
    images = json.loads((export / "coco" / "annotations.json").read_text())["images"]
    annotations = []
    for im in images:
        w, h = im["width"], im["height"]
        for cid, (x0, y0, x1, y1) in ((7, (0, 0, w // 3, h)), (3, (w // 2, h // 4, 3 * w // 4, h - 4)),
                                      (5, (3 * w // 4 + 2, h // 2, w - 2, 3 * h // 4))):
            annotations.append({"id": len(annotations) + 1, "image_id": im["id"], "category_id": cid, "iscrowd": 0,
                                "segmentation": [[x0, y0, x1, y0, x1, y1, x0, y1]], "bbox": [x0, y0, x1 - x0, y1 - y0]})
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"images": images, "annotations": annotations, "categories": FILE_CATEGORIES}))
    return len(images)


def _run(path: Path, overrides: list[str], to: list[str] | None = None):
    pipeline = load_pipeline(path, overrides, to=to or ())
    results = run_pipeline(pipeline, plan(pipeline, to_stage=to))
    failed = [r for r in results if r.status == "failed"]
    assert not failed, failed[0].error
    return {r.name: r for r in results}


def test_pipeline_file_names_its_categories_and_paths():
    with pytest.raises(PipelineError) as refused:  # every placeholder path, at its line
        load_pipeline(PIPELINE)
    for place in ("rosbag.path (line 31): no such file", "checkpoint (line 59): no such file",
                  "annotations (line 81): no such file"):
        assert place in str(refused.value)
    pipeline = load_pipeline(PIPELINE, check_paths=False)
    assert pipeline.settings.category_set.names == ("person", "mug", "door")
    assert pipeline.settings.category_set.coco_ids == (1, 47, None)


def test_own_categories_from_a_recording_to_a_fine_tuned_head(tmp_path):
    spec = yaml.safe_load(PIPELINE.read_text())
    spec["workdir"] = str(tmp_path / "work")
    path = write_pipeline(spec, tmp_path / "pipeline.yaml")
    train_bag, eval_bag = tmp_path / "run", tmp_path / "held_out"
    log = {"width": 128, "height": 96, "fx": 120.0, "fy": 120.0, "cx": 63.5, "cy": 47.5, "color": "jpeg"}
    write_rosbag(train_bag, SyntheticLogSpec(n_frames=30, **log), fmt="mcap")
    write_rosbag(eval_bag, SyntheticLogSpec(n_frames=20, **log, start_time=1_700_000_100.0), fmt="mcap")
    checkpoint = random_mobilenet(tmp_path / "coco_model.pt", num_classes=91)  # a COCO-sized head
    notes = tmp_path / "annotations"
    overrides = [f"collect.rosbag.path={train_bag}", f"collect_eval.rosbag.path={eval_bag}",
                 f"detect.checkpoint={checkpoint}", "detect.min_size=96", "detect.score_threshold=0.01",
                 "select.rules=[random]", "select.budget=4", "select.min_frame_gap=0",
                 f"import.annotations={notes / 'round1.json'}", f"import_eval.annotations={notes / 'eval.json'}",
                 f"finetune.checkpoint={checkpoint}", "finetune.epochs=1", "finetune.batch_size=4",
                 f"finetune.torchvision={json.dumps({**TOY, 'lr': 0.01})}",
                 f"evaluate.checkpoints={json.dumps({'coco': str(checkpoint)})}", "evaluate.min_size=96",
                 "evaluate.resamples=20"]
    torch.manual_seed(0)

    first = _run(path, overrides, to=["export", "export_eval"])  # the annotators' files are not needed yet
    work = tmp_path / "work"
    detections = read_table(work, "detect", "detections")
    assert detections.schema.field("probs").type.list_size == 4  # background + the three categories
    assert read_manifest(work / "detect").categories == NAMES
    assert "door" in first["detect"].summary["warning"]  # a COCO head has no door: never predicted yet
    assert read_table(work, "score", "scores").num_rows == first["collect"].summary["frames"]
    coco = json.loads((work / "export" / "coco" / "annotations.json").read_text())
    assert [c["name"] for c in coco["categories"]] == NAMES and len(coco["images"]) == 4
    config = (work / "export" / "coco" / "label_studio_config.xml").read_text()
    assert all(f'<Label value="{n}"/>' in config for n in NAMES) and "chair" not in config
    assert annotate(work / "export", notes / "round1.json") == 4
    assert annotate(work / "export_eval", notes / "eval.json") > 0

    done = _run(path, overrides)
    labels = read_table(work, "import", "labels").to_pandas()
    assert sorted(labels.category_id.unique()) == [1, 2, 3] and len(labels) == 3 * 4  # mapped by name, cup -> mug
    tuned = done["finetune"].summary
    assert tuned["new_head"] == {"from_classes": 91, "classes": 4, "started_from_scratch": ["door"]}
    assert tuned["objects_per_class"] == {"person": 4, "mug": 4, "door": 4}
    card = json.loads((work / "finetune" / "model_card.json").read_text())
    assert card["categories"] == NAMES and card["num_classes"] == 4 and card["class_map"] == {"1": 1, "2": 2, "3": 3}
    metrics = read_table(work, "evaluate", "metrics").to_pandas()
    assert set(metrics.category) == {*NAMES, "average"} and set(metrics.model) == {"COCO model", "Fine-tuned"}
    report = done["evaluate"].summary["report"]
    assert "person" in report and "door" in report and "chair" not in report
