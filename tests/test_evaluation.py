"""AP50 helper: perfect, empty, wrong-class and partial predictions; NaN for absent categories."""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa

from curator.categories import CATEGORIES
from curator.detectors import FrameDetections
from curator.detectors.rle import mask_to_rle
from curator.store.schemas import METRICS
from curator.evaluation.ap import (
    MEAN_KEY,
    EvalImage,
    evaluate_ap50,
    format_table,
    objects_from_detections,
    objects_from_instance_ids,
    objects_from_masks,
    objects_from_rows,
)

H, W = 48, 64


def _masks() -> np.ndarray:
    m = np.zeros((3, H, W), bool)
    m[0, 4:20, 4:24] = True
    m[1, 25:45, 10:40] = True
    m[2, 5:15, 40:60] = True
    return m


def _truth():
    return objects_from_masks(_masks(), [1, 2, 1])  # chair, couch, chair


def test_perfect_predictions_score_100_and_absent_categories_are_nan():
    res = evaluate_ap50([EvalImage(H, W, _truth(), _truth())])
    for task in ("bbox", "segm"):
        assert math.isclose(res.ap50[task]["chair"], 100.0) and math.isclose(res.ap50[task]["couch"], 100.0)
        assert all(math.isnan(res.ap50[task][c]) for c in CATEGORIES[2:])
        assert math.isclose(res.ap50[task][MEAN_KEY], 100.0)  # mean over categories with ground truth
    assert res.n_truth["chair"] == 2 and res.n_images == 1


def test_empty_prediction_set_scores_zero():
    res = evaluate_ap50([EvalImage(H, W, _truth(), []), EvalImage(H, W, [], [])])
    assert res.bbox == 0.0 and res.segm == 0.0 and res.ap50["bbox"]["couch"] == 0.0
    assert math.isnan(res.ap50["bbox"]["tv"])
    nothing = evaluate_ap50([EvalImage(H, W, [], [])])
    assert math.isnan(nothing.bbox)


def test_wrong_class_and_partial_hits():
    m = _masks()
    # chair predicted as couch; couch found; the second chair missed
    preds = objects_from_masks(m[:2], [2, 2], [0.9, 0.8])
    res = evaluate_ap50([EvalImage(H, W, _truth(), preds)])
    assert res.ap50["bbox"]["chair"] == 0.0
    assert 40 < res.ap50["bbox"]["couch"] <= 100  # one true and one false couch, the false one first
    # a box that overlaps less than IoU 0.5 does not count
    shifted = np.zeros_like(m[:1])
    shifted[0, 4:20, 16:36] = True
    res = evaluate_ap50([EvalImage(H, W, objects_from_masks(m[:1], [1]), objects_from_masks(shifted, [1]))])
    assert res.bbox == 0.0 and res.segm == 0.0


def test_builders_from_ids_detections_and_rows():
    m = _masks()
    ids = np.zeros((H, W), np.int32)
    for k in range(3):
        ids[m[k]] = k + 5
    ids[0:2, 0:2] = 99  # a distractor: not in the categories mapping
    truth = objects_from_instance_ids(ids, {5: 1, 6: 2, 7: 1})
    assert [o.category_id for o in truth] == [1, 2, 1]
    probs = np.zeros((3, 7), np.float32)
    probs[:, 0] = 0.2
    probs[[0, 1, 2], [1, 2, 1]] = 0.8
    det = FrameDetections(
        boxes=np.array([o.box for o in truth], np.float32), masks=m, scores=np.full(3, 0.8, np.float32),
        labels=np.array([1, 2, 1], np.int32), probs=probs, dense_probs=FrameDetections.empty(H, W).dense_probs,
    ).validate()
    assert math.isclose(evaluate_ap50([EvalImage(H, W, truth, objects_from_detections(det))]).bbox, 100.0)
    label_rows = [{"category_id": o.category_id, "box": list(o.box), "mask_rle": o.mask_rle} for o in truth]
    label_rows.append({"category_id": 0, "box": [0, 0, 0, 0], "mask_rle": mask_to_rle(np.zeros((H, W), bool))})
    det_rows = [{"label": o.category_id, "box": list(o.box), "mask_rle": o.mask_rle, "score": 0.5} for o in truth]
    assert len(objects_from_rows(label_rows)) == 3  # "labeled, empty" rows are skipped
    res = evaluate_ap50([EvalImage(H, W, objects_from_rows(label_rows), objects_from_rows(det_rows))])
    assert math.isclose(res.segm, 100.0)
    table = pa.Table.from_pylist(res.rows("pretrained"), schema=METRICS.schema)
    assert table.num_rows == 2 * (len(CATEGORIES) + 1)
    assert "pretrained" in format_table({"pretrained": res})


def test_min_area_ignores_small_objects_instead_of_counting_misses():
    m = _masks()
    tiny = np.zeros((1, H, W), bool)
    tiny[0, 40:43, 50:53] = True  # 9 pixels, never predicted
    truth = objects_from_masks(np.concatenate([m[:1], tiny]), [1, 1])
    preds = objects_from_masks(m[:1], [1])
    assert evaluate_ap50([EvalImage(H, W, truth, preds)]).bbox < 60  # the tiny chair is a miss
    res = evaluate_ap50([EvalImage(H, W, truth, preds)], min_area=50)
    assert math.isclose(res.bbox, 100.0) and res.n_truth["chair"] == 1
