"""COCO import: round trip with the export, every bad case rejected with a precise message, nothing half-imported."""

from __future__ import annotations

import json

import pytest

from curator.labeling.coco_import import CocoImportError, FrameInfo, import_coco
from curator.store.frames import frame_stem, key_of
from curator.pipeline.runner import StageFailed
from support.labeling import run_stage_fn, synthetic_frames, write_stage
from support.pipelines import read_table


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("import")
    frames, instances = synthetic_frames(episodes=2, frames=3)
    collect = write_stage(tmp, "collect", "collect", {"frames": frames, "instances": instances})
    _, label = run_stage_fn(tmp, "label", "label", {}, [collect])
    for seg in ("polygon", "rle"):
        run_stage_fn(tmp, f"export_{seg}", "export", {"segmentation": seg}, [collect, label])
    index = {frame_stem(key_of(f)): FrameInfo(key_of(f), f["width"], f["height"]) for f in frames}
    return tmp, collect, index


def _without_source(rows):
    return [{k: v for k, v in r.items() if k != "label_source"} for r in rows]


@pytest.mark.parametrize("seg", ["polygon", "rle"])
def test_export_import_round_trip_is_lossless(setup, seg):
    tmp, collect, _ = setup
    coco = tmp / f"export_{seg}" / "coco" / "annotations.json"
    summary, _ = run_stage_fn(tmp, f"import_{seg}", "import", {"annotations": str(coco)}, [collect])
    original = read_table(tmp, "label", "labels").to_pylist()
    imported = read_table(tmp, f"import_{seg}", "labels").to_pylist()
    assert _without_source(imported) == _without_source(original)
    assert {r["label_source"] for r in imported} == {"coco"}
    assert summary["images"] == 6 and len(summary["sha256"]) == 64


def _data(setup):
    tmp = setup[0]
    return json.loads((tmp / "export_polygon" / "coco" / "annotations.json").read_text())


def _problems(setup, data, **kw):
    with pytest.raises(CocoImportError) as e:
        import_coco(data, setup[2], **kw)
    return e.value.problems


def test_category_ids_are_mapped_by_name_and_paths_and_extensions_ignored(setup):
    data = _data(setup)
    # a tool that numbers labels its own way (tv first) and exports JPEGs inside a folder
    remap = {c["id"]: 7 - c["id"] for c in data["categories"]}
    for c in data["categories"]:
        c["id"] = remap[c["id"]]
        c["name"] = c["name"].replace("_", " ").title() if c["name"] == "potted_plant" else c["name"]
    data["categories"].append({"id": 99, "name": "lamp"})  # unused extra label: fine
    for a in data["annotations"]:
        a["category_id"] = remap[a["category_id"]]
    for im in data["images"]:
        im["file_name"] = "task_1/" + im["file_name"].replace(".png", ".jpg")
    rows = import_coco(data, setup[2]).rows
    original = import_coco(_data(setup), setup[2]).rows
    assert rows == original


BAD_CASES = [
    # (description, mutate(data), expected fragment)
    ("unknown category", lambda d: (d["categories"].append({"id": 9, "name": "lamp"}), d["annotations"][0].update(category_id=9)),
     "annotation id 1 (image 1): category 9 ('lamp') is not a curator category"),
    ("category id missing", lambda d: d["annotations"][1].update(category_id=42),
     "annotation id 2 (image 1): category_id 42 is not a category of the file"),
    ("negative annotation id", lambda d: d["annotations"][0].update(id=-1), "annotation id -1: id must be an integer >= 0 (got -1)"),
    ("non-integer annotation id", lambda d: d["annotations"][0].update(id="a1"), "annotations[0]: id must be an integer >= 0 (got 'a1')"),
    ("duplicate annotation id", lambda d: d["annotations"][2].update(id=1), "annotation id 1: id used twice"),
    ("unknown image id", lambda d: d["annotations"][0].update(image_id=77), "annotation id 1: image_id 77 is not an image of the file"),
    ("negative image id", lambda d: d["images"][0].update(id=-2), "image id -2: id must be an integer >= 0 (got -2)"),
    ("duplicate image id", lambda d: d["images"][1].update(id=1), "image id 1: listed twice"),
    ("unmatched file name", lambda d: d["images"][1].update(file_name="IMG_0001.png"),
     "image id 2 ('IMG_0001.png'): matches no frame of the input"),
    ("two images one frame", lambda d: d["images"][1].update(file_name=d["images"][0]["file_name"]),
     "image id 2 ('test-0000_e0000_f0000.png'): same frame as image id 1"),
    ("image size", lambda d: d["images"][0].update(width=100), "image id 1 ('test-0000_e0000_f0000.png'): size 100x48 differs from the frame's 64x48"),
    ("key field", lambda d: d["images"][0].update(frame_index=5), "image id 1 ('test-0000_e0000_f0000.png'): frame_index 5 disagrees with the file name (0)"),
    ("bbox outside", lambda d: d["annotations"][0].update(bbox=[50.0, 10.0, 20.0, 5.0]),
     "annotation id 1 (image 1): bbox [50.0, 10.0, 20.0, 5.0] extends outside the 64x48 image"),
    ("bbox empty", lambda d: d["annotations"][0].update(bbox=[5.0, 5.0, 0.0, 3.0]), "annotation id 1 (image 1): bbox [5.0, 5.0, 0.0, 3.0] has width or height <= 0"),
    ("bbox malformed", lambda d: d["annotations"][0].update(bbox=[1, 2, 3]), "annotation id 1 (image 1): bbox must be 4 finite numbers"),
    ("odd polygon", lambda d: d["annotations"][0].update(segmentation=[[1, 1, 5, 1, 5, 5, 1]]),
     "annotation id 1 (image 1): polygon 0 has 7 coordinates; a polygon needs an even number >= 6"),
    ("short polygon", lambda d: d["annotations"][0].update(segmentation=[[1, 1, 5, 5]]), "annotation id 1 (image 1): polygon 0 has 4 coordinates"),
    ("polygon outside", lambda d: d["annotations"][0].update(segmentation=[[1, 1, 90, 1, 5, 5]]), "annotation id 1 (image 1): polygon 0 has points outside the 64x48 image"),
    ("degenerate polygon", lambda d: d["annotations"][0].update(segmentation=[[1, 1, 1, 1, 1, 1]]), "annotation id 1 (image 1): segmentation covers no pixel"),
    ("rle size", lambda d: d["annotations"][0].update(segmentation={"size": [10, 10], "counts": "PP"}),
     "annotation id 1 (image 1): RLE size [10, 10] differs from the image's [height, width] [48, 64]"),
    ("no segmentation", lambda d: d["annotations"][0].pop("segmentation"), "annotation id 1 (image 1): no segmentation"),
    ("iscrowd", lambda d: d["annotations"][0].update(iscrowd=2), "annotation id 1 (image 1): iscrowd must be 0 or 1 (got 2)"),
    ("missing section", lambda d: d.pop("categories"), "top level: 'categories' must be a list"),
    # ill-typed fields: each a message, never a bare TypeError
    ("annotation id a list", lambda d: d["annotations"][0].update(id=[1]), "annotations[0]: id must be an integer >= 0 (got [1])"),
    ("image id a list", lambda d: d["images"][0].update(id=[1]), "images[0]: id must be an integer >= 0 (got [1])"),
    ("image_id a list", lambda d: d["annotations"][0].update(image_id=[1]), "annotation id 1: image_id [1] is not an image of the file"),
    ("category_id a list", lambda d: d["annotations"][0].update(category_id=[1]),
     "annotation id 1 (image 1): category_id [1] is not a category of the file"),
    ("iscrowd a list", lambda d: d["annotations"][0].update(iscrowd=[0]), "annotation id 1 (image 1): iscrowd must be 0 or 1 (got [0])"),
    ("rle size an integer", lambda d: d["annotations"][0].update(segmentation={"size": 48, "counts": "PP"}),
     "annotation id 1 (image 1): RLE size must be a list [height, width] of integers (got 48)"),
]


@pytest.mark.parametrize("name,mutate,expected", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_each_bad_case_is_rejected_with_a_precise_message(setup, name, mutate, expected):
    data = _data(setup)
    mutate(data)
    problems = _problems(setup, data)
    assert any(expected in p for p in problems), problems


def test_every_problem_is_reported_at_once_and_nothing_is_imported(setup):
    tmp, collect, _ = setup
    data = _data(setup)
    data["annotations"][0]["bbox"] = [60.0, 0.0, 10.0, 10.0]
    data["annotations"][3]["segmentation"] = [[0, 0, 1]]
    data["images"][2]["file_name"] = "nope.png"
    path = tmp / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(StageFailed) as e:
        run_stage_fn(tmp, "import_bad", "import", {"annotations": str(path)}, [collect])
    err = e.value.error
    assert isinstance(err, CocoImportError) and len(err.problems) == 3, err.problems
    assert "3 problem(s), nothing imported" in str(err)
    assert not (tmp / "import_bad" / "labels").exists() and not (tmp / "import_bad" / "manifest.json").exists()


def test_box_only_annotations_need_the_option(setup):
    data = _data(setup)
    for a in data["annotations"]:
        a["segmentation"] = []
    assert len(_problems(setup, data)) == len(data["annotations"])
    rows = import_coco(data, setup[2], box_only="fill").rows
    first = data["annotations"][0]
    x, y, w, h = first["bbox"]
    assert rows[0]["area"] == w * h and rows[0]["box"] == [x, y, x + w, y + h]
    assert {r["category_id"] for r in import_coco(data, setup[2], box_only="ignore").rows} == {0}  # all empty


def test_label_studio_style_export_ids_from_zero_and_box_duplicates(setup):
    """Label Studio's COCO export: image, annotation and category ids from 0; each object as a
    polygon annotation plus a box-only one."""
    data = _data(setup)
    for im in data["images"]:
        im["id"] -= 1
        im["file_name"] = "/data/local-files/?d=images/" + im["file_name"]
    for c in data["categories"]:
        c["id"] -= 1
    boxes = []
    for a in data["annotations"]:
        a["id"] -= 1
        a["image_id"] -= 1
        a["category_id"] -= 1
        boxes.append({**a, "id": 1000 + a["id"], "segmentation": []})
    data["annotations"] += boxes
    assert import_coco(data, setup[2], box_only="ignore").rows == import_coco(_data(setup), setup[2]).rows


def test_missing_image_files_are_reported(setup, tmp_path):
    (tmp_path / "images").mkdir()
    problems = _problems(setup, _data(setup), images_dir=tmp_path / "images")
    assert len(problems) == 6 and all("no such file in" in p for p in problems)


def test_unreadable_json_is_reported(tmp_path, setup):
    p = tmp_path / "a.json"
    p.write_text("{not json")
    with pytest.raises(CocoImportError, match="not valid JSON"):
        import_coco(p, setup[2])
