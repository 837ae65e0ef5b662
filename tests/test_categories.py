"""Categories as data: the category set and its COCO classes, settings.categories, the refusals
at validate time (the simulator and the built-in detector know the paper's six), the refusal of an
input made with other categories, and the pieces that follow the set (tables, class maps, heads,
import, Label Studio config, the AP table)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
import torchvision

from curator.categories import (
    CATEGORIES,
    CATEGORY_COLORS,
    COCO_2017,
    COCO_NAMES,
    NUM_CLASSES_WITH_BG,
    PAPER_CATEGORIES,
    CategoryError,
    category_set,
)
from curator.pipeline import PipelineError, Settings
from curator.pipeline.runner import StageFailed
from support.labeling import run_stage_fn, synthetic_frames, write_stage
from support.pipelines import load_dict

OWN = ["person", {"name": "mug", "coco": "cup"}, "door"]


# -- the category set ------------------------------------------------------------------------------


def test_the_paper_set_keeps_the_module_constants():
    assert PAPER_CATEGORIES.names == CATEGORIES == ("chair", "couch", "potted_plant", "bed", "toilet", "tv")
    assert PAPER_CATEGORIES.is_paper and NUM_CLASSES_WITH_BG == 7
    assert PAPER_CATEGORIES.coco_ids == (62, 63, 64, 65, 70, 72)
    assert COCO_NAMES["potted_plant"] == "potted plant"
    assert CATEGORY_COLORS[1] == (230, 25, 75) and CATEGORY_COLORS[0] == (0, 0, 0)


def test_coco_names_are_torchvisions_output_order():
    from torchvision.models._meta import _COCO_CATEGORIES

    assert tuple(_COCO_CATEGORIES) == COCO_2017


def test_a_set_of_ones_own_maps_names_onto_coco_classes():
    cs = category_set(["person", {"name": "mug", "coco": "cup"}, "Dining_Table", {"name": "plant", "coco": 64}, "door"])
    assert cs.names == ("person", "mug", "Dining_Table", "plant", "door") and not cs.is_paper
    assert cs.coco_ids == (1, 47, 67, 64, None)  # by name, by COCO name, any case with '_', by id; door: no COCO class
    assert cs.num_classes_with_bg == 6 and cs.id_of("door") == 5 and cs.name_of(0) == "background"
    assert cs.not_in_coco() == ("door",) and cs.coco_name("mug") == "cup"
    assert cs.lookup()["cup"] == 2 and cs.lookup()["potted plant"] == 4  # annotation files may use COCO's spelling
    assert len(set(category_set([f"c{i}" for i in range(40)]).colors)) == 41
    with pytest.raises(KeyError, match="this run's categories: person, mug"):
        cs.id_of("chair")


@pytest.mark.parametrize("entries, message", [
    ([], "the list is empty"),
    (["mug", "Mug"], r"categories\[1\]: 'Mug' is listed twice"),
    (["background"], "is reserved"),
    (["average"], "is reserved"),
    (["potted plant"], "no spaces: write potted_plant"),
    ([{"name": "mug", "coco": "mugg"}], r"categories\[0\]\.coco: 'mugg' is not a COCO 2017 class name"),
    ([{"name": "x", "coco": 12}], "12 is not a COCO 2017 class id"),
    ([{"name": "x", "coco": True}], "must be a COCO 2017 id"),
    (["cup", {"name": "mug", "coco": "cup"}], "COCO class.* cup given to several categories"),
])
def test_bad_category_lists_are_refused_naming_the_entry(entries, message):
    with pytest.raises(CategoryError, match=message):
        category_set(entries)


def test_settings_keep_the_default_cache_key_and_normalise_entries():
    assert Settings().model_dump(mode="json")["categories"] == list(CATEGORIES)  # the paper runs' cache keys stay
    s = Settings(categories=[{"name": "person"}, {"name": "mug", "coco": "cup"}, "door"])
    assert s.model_dump(mode="json")["categories"] == ["person", {"name": "mug", "coco": "cup"}, "door"]
    assert s.category_set.names == ("person", "mug", "door")


# -- validate time ---------------------------------------------------------------------------------


def test_a_bad_category_list_is_refused_at_its_line(tmp_path):
    spec = {"settings": {"categories": ["mug", {"name": "door", "coco": "doorr"}]},
            "stages": [{"name": "collect", "type": "collect"}]}
    with pytest.raises(PipelineError, match=r"settings\.categories \(line \d+\): categories\[1\]\.coco: 'doorr'"):
        load_dict(spec, tmp_path)


def test_the_simulator_and_the_built_in_detector_are_refused_with_other_categories(tmp_path):
    builtin = tmp_path / "model.safetensors"
    builtin.write_bytes(b"")  # its name says built-in: that is what the check reads
    spec = {"settings": {"categories": OWN}, "stages": [
        {"name": "collect", "type": "collect", "params": {"scenes": 1, "steps": 5}},
        {"name": "pretrain", "type": "pretrain"},
        {"name": "detect", "type": "detect", "params": {"checkpoint": str(builtin)}, "inputs": ["collect"]},
        {"name": "score", "type": "score", "inputs": ["collect", "detect"]},
        {"name": "select", "type": "select", "inputs": ["score"]},
        {"name": "label", "type": "label", "inputs": ["collect", "select"]},
        {"name": "annotate", "type": "annotate", "params": {"project": "p"}, "inputs": ["collect", "select"]},
        {"name": "train_policy", "type": "train_policy"},
    ]}
    with pytest.raises(PipelineError) as refused:
        load_dict(spec, tmp_path)
    text = str(refused.value)
    assert len(refused.value.problems) == 5  # score and select follow the categories
    for i in (0, 1, 2, 5, 7):
        assert f"stages[{i}].type (line" in text
    assert "source 'sim': the simulator's houses hold the paper's six" in text
    assert f"params.checkpoint {builtin} is the built-in detector" in text
    assert "oracle labels are the simulator's ground truth" in text
    assert "stage 'train_policy' (train_policy) works with the paper's six categories only" in text
    assert "stages[6]" not in text  # annotate pushes the run's categories to Label Studio
    assert "settings.categories (line 2) names [person, mug, door]" in text and "data/README.md" in text


def test_the_paper_set_or_recordings_pass(tmp_path):
    bag = tmp_path / "run.bag"
    bag.write_bytes(b"")
    spec = {"settings": {"categories": OWN}, "stages": [
        {"name": "collect", "type": "collect", "params": {"source": "rosbag", "rosbag": {"path": str(bag)}}}]}
    assert load_dict(spec, tmp_path).settings.category_set.names == ("person", "mug", "door")
    spec = {"settings": {"categories": list(CATEGORIES)}, "stages": [{"name": "collect", "type": "collect"}]}
    assert load_dict(spec, tmp_path).settings.category_set.is_paper


def test_the_built_in_detector_refuses_other_categories(tmp_path):
    from curator.detectors.builtin.detector import ModelLoadError
    from curator.detectors.loading import load_detector

    path = tmp_path / "model.safetensors"
    path.write_bytes(b"")
    with pytest.raises(ModelLoadError, match=r"paper's six categories only, this run's are \[person, mug, door\]"):
        load_detector(path, categories=category_set(OWN))


# -- an input made with other categories -----------------------------------------------------------


def test_an_input_made_with_other_categories_is_refused(tmp_path):
    frames, _ = synthetic_frames(episodes=1, frames=2)
    paper = write_stage(tmp_path, "collect", "collect", {"frames": frames})  # no record: the paper's six
    own = Settings(device="cpu", categories=OWN)
    with pytest.raises(StageFailed, match=r"stage 'export' \(export\) failed: CategoryMismatch: input stage 'collect' was "
                                          r"made with categories \[chair, .*, tv\] instead of \[person, mug, door\].*--force collect"):
        run_stage_fn(tmp_path, "export", "export", {}, [paper], settings=own)
    same = write_stage(tmp_path, "collect_own", "collect", {"frames": frames}, categories=["person", "mug", "door"])
    summary, done = run_stage_fn(tmp_path, "export", "export", {}, [same], settings=own)
    assert summary["images"] == 2 and done.manifest.categories == ["person", "mug", "door"]
    coco = json.loads((tmp_path / "export" / "coco" / "annotations.json").read_text())
    assert [c["name"] for c in coco["categories"]] == ["person", "mug", "door"]


def test_detections_are_sized_by_the_categories_they_were_made_with(tmp_path):
    from curator.store.schemas import get_table
    from curator.store.tables import SchemaMismatchError, TableReader

    row = {"scene_id": "s", "episode_index": 0, "frame_index": 0, "instance_index": 0, "box": [0, 0, 2, 2], "mask_rle": "",
           "score": 0.5, "label": 2, "probs": [0.2, 0.3, 0.5, 0.0], "model_id": "m"}
    stage = write_stage(tmp_path, "detect", "detect", {"detections": [row]}, categories=["person", "mug", "door"])
    assert stage.table("detections").read()["probs"].to_pylist() == [pytest.approx([0.2, 0.3, 0.5, 0.0])]
    with pytest.raises(SchemaMismatchError, match=r"column 'probs' has type fixed_size_list<\w+: float>\[4\], expected .*\[7\]"):
        TableReader(stage.dir, get_table("detections"), stage.manifest.shard_files("detections")).read()


# -- torchvision: class maps and a head for new categories -----------------------------------------


@pytest.fixture(scope="module")
def coco_model():
    torch.manual_seed(0)
    return torchvision.models.detection.fasterrcnn_mobilenet_v3_large_fpn(weights=None, weights_backbone=None, num_classes=91)


def test_a_coco_head_maps_onto_the_categories_it_has_and_gets_a_head_for_the_rest(coco_model):
    from curator.detectors.torchvision.adapter import TorchvisionDetector, needs_new_head, new_category_head

    cs = category_set(OWN)
    old = coco_model.roi_heads.box_predictor
    old_w, old_b = old.cls_score.weight.detach().clone(), old.bbox_pred.weight.detach().clone()
    detector = TorchvisionDetector(coco_model, categories=cs, min_size=64, max_size=96)
    assert dict(detector.class_map.to_curator) == {1: 1, 47: 2} and detector.class_map.unmapped() == [3]
    assert detector.class_map.matrix().shape == (91, 4)
    frame = np.random.default_rng(0).integers(0, 255, (1, 48, 64, 3), dtype=np.uint8)
    before = detector.predict(frame)[0].validate(4)
    assert before.probs.shape[1] == 4 and (before.probs[:, 3] == 0).all()  # a COCO head never says door
    assert needs_new_head(detector)
    assert new_category_head(detector) == ["door"]
    new = detector.model.roi_heads.box_predictor
    assert new.cls_score.out_features == 4 and not needs_new_head(detector)
    assert torch.equal(new.cls_score.weight[1], old_w[1]) and torch.equal(new.cls_score.weight[2], old_w[47])
    assert torch.equal(new.bbox_pred.weight[8:12], old_b[4 * 47 : 4 * 47 + 4])
    assert dict(detector.class_map.to_curator) == {1: 1, 2: 2, 3: 3}
    detector.predict(frame)[0].validate(4)


def test_a_card_written_for_one_set_serves_another_by_name():
    from curator.detectors.torchvision.adapter import ClassMap, card_class_map

    card = {"class_map": {"1": 1, "2": 2, "3": 3}, "categories": ["person", "mug", "door"]}
    subset = category_set(["door", "person"])
    mapping = card_class_map(card, subset)
    assert mapping == {1: "person", 3: "door"}  # mug folds into background
    assert dict(ClassMap.for_model(4, mapping, subset).to_curator) == {1: 2, 3: 1}
    old = {"class_map": {"62": 1, "72": 6}}  # a card from before categories were recorded: the paper's six
    assert card_class_map(old, PAPER_CATEGORIES) == {62: "chair", 72: "tv"}


def test_class_map_errors_name_the_categories():
    from curator.detectors.builtin.detector import ModelLoadError
    from curator.detectors.torchvision.adapter import ClassMap

    cs = category_set(OWN)
    with pytest.raises(ModelLoadError, match=r"neither COCO \(91\) nor this run's categories \(4: background, person"):
        ClassMap.for_model(12, None, cs)
    with pytest.raises(ModelLoadError, match="unknown category 'chair'"):
        ClassMap.for_model(12, {3: "chair"}, cs)
    assert dict(ClassMap.for_model(12, {3: "door", 5: 1}, cs).to_curator) == {3: 3, 5: 1}


# -- import, Label Studio, the AP table ------------------------------------------------------------


def test_import_maps_names_onto_the_run_and_names_it_for_an_unknown_one():
    from curator.labeling.coco_import import CocoImportError, FrameInfo, import_coco
    from curator.store.frames import FrameKey

    frames = {"s_e0000_f0000": FrameInfo(FrameKey("s", 0, 0), 16, 12)}
    square = [[2, 2, 8, 2, 8, 8, 2, 8]]
    coco = {"images": [{"id": 1, "file_name": "s_e0000_f0000.png", "width": 16, "height": 12}],
            "categories": [{"id": 1, "name": "cup"}, {"id": 2, "name": "Door"}, {"id": 3, "name": "chair"}],
            "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "segmentation": square},
                            {"id": 2, "image_id": 1, "category_id": 2, "segmentation": square}]}
    rows = import_coco(coco, frames, categories=category_set(OWN)).rows
    assert [r["category_id"] for r in rows] == [2, 3]
    coco["annotations"].append({"id": 3, "image_id": 1, "category_id": 3, "segmentation": square})
    with pytest.raises(CocoImportError, match=r"category 3 \('chair'\) is not a curator category of this run "
                                              r"\(person, mug, door: settings.categories\); rename it"):
        import_coco(coco, frames, categories=category_set(OWN))


def test_label_studio_config_follows_the_categories():
    from curator.labeling.coco import label_studio_config
    from curator.labeling.label_studio import LabelStudioError, check_project_config

    cs = category_set(OWN)
    project = {"title": "p", "id": 1, "label_config": label_studio_config(cs)}
    check_project_config(project, "http://127.0.0.1:8080", cs)
    with pytest.raises(LabelStudioError, match="lacks curator's categories: chair"):
        check_project_config(project, "http://127.0.0.1:8080")  # the paper's six


def test_the_ap_table_of_many_categories_stays_in_80_columns():
    from curator.evaluation.ap import AP50Result
    from curator.evaluation.table import format_report

    names = [f"category_{i}" for i in range(14)]
    ap = {t: {**{n: float(i) for i, n in enumerate(names)}, "average": 6.5} for t in ("bbox", "segm")}
    ap["bbox"]["category_3"] = math.nan
    report = format_report({"pretrained": AP50Result(ap, 10), "finetuned": AP50Result(ap, 10)}, 10, {n: 1 for n in names})
    assert max(len(line) for line in report.splitlines()) <= 80
    assert all(n in report for n in names) and report.count("AP50 bbox") > 1  # bands of columns, not wrapped rows
