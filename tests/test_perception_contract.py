"""The detector contract: distributions over C + 1 that sum to one and keep background;
masks, boxes and RLE that agree; empty and tiny inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from curator.categories import NUM_CLASSES_WITH_BG
from curator.detectors import BuiltinDetector, DenseDetectorNet, DetectionError, FrameDetections, PostprocessConfig
from curator.detectors.detect import detections_to_rows
from curator.detectors.builtin.postprocess import instances_from_dense, most_likely_class
from curator.detectors.rle import box_from_mask, mask_to_rle, masks_to_rles, rle_to_mask

H, W = 40, 60


def _dense(regions: list[tuple[slice, slice, int, float]]) -> np.ndarray:
    """A (C+1, H, W) softmax: background 0.9 everywhere, each region its category at `conf`."""
    probs = np.full((NUM_CLASSES_WITH_BG, H, W), 0.1 / (NUM_CLASSES_WITH_BG - 1), np.float32)
    probs[0] = 0.9
    for ys, xs, cat, conf in regions:
        probs[:, ys, xs] = (1 - conf) / (NUM_CLASSES_WITH_BG - 1)
        probs[cat, ys, xs] = conf
    return probs


@pytest.fixture(scope="module")
def untrained():
    torch.manual_seed(0)
    return BuiltinDetector(DenseDetectorNet())


def test_most_likely_class_is_numpys_argmax_with_the_first_maximum_on_ties():
    rng = np.random.default_rng(0)
    probs = rng.dirichlet(np.ones(NUM_CLASSES_WITH_BG), size=(H, W)).transpose(2, 0, 1).astype(np.float32)
    probs[:, 0, :3] = 1 / NUM_CLASSES_WITH_BG  # all tied: class 0
    probs[:, 1, 0] = [0.1, 0.3, 0.3, 0.1, 0.1, 0.05, 0.05]  # a tie between 1 and 2: class 1
    classes = most_likely_class(probs)
    assert np.array_equal(classes, probs.argmax(axis=0))
    assert classes[0, 0] == 0 and classes[1, 0] == 1


def test_two_touching_objects_split_at_the_predicted_seam():
    # a chair (id 1) and a couch (id 2) side by side, and a second chair below the first that
    # only the boundary head tells apart from it
    probs = _dense([(slice(5, 20), slice(5, 20), 1, 0.8), (slice(5, 20), slice(20, 40), 2, 0.7),
                    (slice(20, 35), slice(5, 20), 1, 0.6)])
    boundary = np.zeros((H, W), np.float32)
    boundary[18:22, 5:20] = 0.9  # seam between the two chairs
    boundary[5:20, 19:21] = 0.9  # seam between chair and couch
    det = instances_from_dense(probs, boundary, PostprocessConfig(min_area=4, min_seed_area=2)).validate()
    assert len(det) == 3
    assert sorted(det.labels.tolist()) == [1, 1, 2]
    # every foreground pixel went back to an instance: masks tile the three regions exactly
    union = det.masks.any(0)
    assert union.sum() == 15 * 35 + 15 * 15 and not (det.masks.sum(0) > 1).any()
    # distributions: C + 1 entries, sum to one, background kept, score = probability of the label
    assert det.probs.shape == (3, NUM_CLASSES_WITH_BG)
    np.testing.assert_allclose(det.probs.sum(1), 1.0, atol=1e-5)
    assert (det.probs[:, 0] > 0).all()  # background probability is kept, not dropped
    np.testing.assert_allclose(det.scores, det.probs[np.arange(3), det.labels])
    assert np.all(np.diff(det.scores) <= 0)  # best first


def test_touching_regions_of_different_classes_are_different_instances_without_a_seam():
    # a chair region and a couch region share an edge; the boundary head sees nothing there
    probs = _dense([(slice(5, 20), slice(5, 20), 1, 0.8), (slice(5, 20), slice(20, 40), 2, 0.7)])
    det = instances_from_dense(probs, np.zeros((H, W), np.float32)).validate()
    assert sorted(det.labels.tolist()) == [1, 2]
    chair = det.masks[det.labels.tolist().index(1)]
    assert chair.sum() == 15 * 15 and chair[5:20, 5:20].all()
    # each instance's distribution is its own region's, not a mix of the two
    np.testing.assert_allclose(det.probs[det.labels == 1][0, 1], 0.8, atol=1e-5)


def test_a_speck_beside_another_class_is_not_merged_into_it():
    # a couch with a thin seam band inside it, and beside it a 2x2 chair speck (below min_seed_area):
    # the speck must not join the couch (that would stretch the couch's box), and the band's pixels
    # go back to the couch, not to the speck
    probs = _dense([(slice(5, 25), slice(10, 40), 2, 0.8), (slice(5, 7), slice(8, 10), 1, 0.7)])
    boundary = np.zeros((H, W), np.float32)
    boundary[14:16, 10:40] = 0.9  # a predicted seam across one object: seeds on both sides
    det = instances_from_dense(probs, boundary, PostprocessConfig(min_area=3, min_seed_area=6)).validate()
    couch = [m for m, lab in zip(det.masks, det.labels) if lab == 2]
    assert det.boxes[det.labels == 2].tolist() != [[8, 5, 40, 25]]  # not stretched over the speck
    assert not any(m[5:7, 8:10].any() for m in couch)
    assert sum(m.sum() for m in couch) == 20 * 30  # band pixels returned to the couch's pieces
    chair = det.masks[det.labels == 1]
    assert len(chair) == 1 and chair[0].sum() == 4  # the speck is its own (small) instance


def test_masks_boxes_and_rle_agree():
    probs = _dense([(slice(3, 11), slice(7, 30), 4, 0.9), (slice(25, 39), slice(40, 59), 6, 0.8)])
    det = instances_from_dense(probs, np.zeros((H, W), np.float32)).validate()
    assert len(det) == 2
    for box, mask in zip(det.boxes, det.masks):
        np.testing.assert_array_equal(box, box_from_mask(mask))
    np.testing.assert_array_equal(det.boxes[0], [7, 3, 30, 11])  # x1, y1 exclusive
    for rle, mask in zip(masks_to_rles(det.masks), det.masks):
        assert isinstance(rle, str)
        np.testing.assert_array_equal(rle_to_mask(rle, H, W), mask)
        assert rle == mask_to_rle(mask)
    rows = detections_to_rows({"scene_id": "s", "episode_index": 0, "frame_index": 3}, det, "m")
    for row, mask, box in zip(rows, det.masks, det.boxes):
        np.testing.assert_array_equal(rle_to_mask(row["mask_rle"], H, W), mask)
        assert row["box"] == box.tolist() and len(row["probs"]) == NUM_CLASSES_WITH_BG
        assert row["label"] == int(np.argmax(row["probs"][1:]) + 1)


def test_dense_distribution_is_passed_through_and_sums_to_one(untrained):
    frames = np.random.default_rng(0).integers(0, 256, (3, 48, 64, 3), dtype=np.uint8)
    results = untrained.predict(frames)
    assert len(results) == 3
    for r in results:
        r.validate()
        assert r.dense_probs.shape == (NUM_CLASSES_WITH_BG, 48, 64)
        np.testing.assert_allclose(r.dense_probs.sum(0), 1.0, atol=1e-4)
        if len(r):
            np.testing.assert_allclose(r.probs.sum(1), 1.0, atol=1e-4)


def test_empty_image_and_tiny_input(untrained):
    det = instances_from_dense(_dense([]), np.zeros((H, W), np.float32)).validate()
    assert len(det) == 0 and det.masks.shape == (0, H, W) and det.probs.shape == (0, NUM_CLASSES_WITH_BG)
    assert detections_to_rows({}, det, "m") == []
    for r in untrained.predict(np.zeros((2, 16, 16, 3), np.uint8)):  # smaller than the network's stride
        r.validate()
    single = untrained.predict(np.zeros((16, 16, 3), np.uint8))  # one (H, W, 3) frame
    assert len(single) == 1


def test_validate_names_the_broken_field():
    det = FrameDetections.empty(H, W)
    bad = FrameDetections(
        boxes=np.zeros((1, 4), np.float32), masks=np.zeros((1, H, W), bool), scores=np.ones(1, np.float32),
        labels=np.ones(1, np.int32), probs=np.full((1, NUM_CLASSES_WITH_BG), 0.5, np.float32),
        dense_probs=det.dense_probs,
    )
    with pytest.raises(DetectionError, match="sum to 1"):
        bad.validate()
    with pytest.raises(DetectionError, match="uint8"):
        BuiltinDetector().predict(np.zeros((1, 8, 8, 3), np.float32))


def test_components_per_class_equal_full_frame_labelling():
    """Labelling each class inside its seeds' bounding box gives the components (and numbering)
    that labelling it on the whole frame gives."""
    from scipy import ndimage

    from curator.detectors.builtin.postprocess import _components_per_class

    rng = np.random.default_rng(5)
    eight = np.ones((3, 3), bool)
    for _ in range(20):
        classes = ndimage.zoom(rng.integers(0, 4, (6, 8)), 4, order=0)[:23, :29]
        seeds = (classes > 0) & (rng.random(classes.shape) < 0.8)
        expected, n = np.zeros(classes.shape, np.int32), 0
        for k in np.unique(classes[seeds]):
            labels, count = ndimage.label(seeds & (classes == k), structure=eight)
            expected[labels > 0] = labels[labels > 0] + n
            n += count
        got, m = _components_per_class(seeds, classes)
        assert m == n and np.array_equal(got, expected)
