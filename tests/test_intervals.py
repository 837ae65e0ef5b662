"""Bootstrap AP50 intervals and paired differences (curator.evaluation.intervals)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from curator.categories import CATEGORIES
from curator.detectors.rle import mask_to_rle
from curator.evaluation.ap import MEAN_KEY, EvalImage, EvalObject, evaluate_ap50
from curator.evaluation.intervals import ap50_from_weights, bootstrap_ap50, image_matches, resample_weights

H = W = 32


def _box_object(cat: int, x: int, y: int, size: int, score: float = 1.0) -> EvalObject:
    mask = np.zeros((H, W), bool)
    mask[y : y + size, x : x + size] = True
    return EvalObject(cat, (x, y, x + size, y + size), mask_to_rle(mask), score)


def _random_images(seed: int, n: int = 40, skill: float = 0.6) -> list[EvalImage]:
    """Images with 0-3 objects; predictions hit each with probability ``skill`` (sometimes with the
    wrong class or a shifted box) and add false positives, with random scores."""
    rng = np.random.default_rng(seed)
    truth_rng = np.random.default_rng(1234)  # the same ground truth for every seed
    images = []
    for _ in range(n):
        truth, preds = [], []
        for _ in range(truth_rng.integers(0, 4)):
            cat, x, y, s = int(truth_rng.integers(1, 7)), *(int(v) for v in truth_rng.integers(0, 20, 2)), int(truth_rng.integers(4, 12))
            truth.append(_box_object(cat, x, y, s))
            if rng.random() < skill:
                wrong = rng.random() < 0.15
                shift = int(rng.integers(0, 3)) if rng.random() < 0.8 else 6
                preds.append(_box_object((cat % 6) + 1 if wrong else cat, min(x + shift, W - s), y, s, float(rng.random())))
        for _ in range(rng.integers(0, 3)):
            preds.append(_box_object(int(rng.integers(1, 7)), *(int(v) for v in rng.integers(0, 24, 2)), 6, float(rng.random() * 0.7)))
        images.append(EvalImage(H, W, tuple(truth), tuple(preds)))
    return images


@pytest.mark.parametrize("task", ["bbox", "segm"])
@pytest.mark.parametrize("min_area", [0.0, 40.0])
def test_unit_weights_give_cocoeval_ap_exactly(task, min_area):
    images = _random_images(0)
    reference = evaluate_ap50(images, min_area=min_area).ap50[task]
    matches = image_matches(images, task, min_area)
    for cat, m in matches.items():
        ours = float(ap50_from_weights(m, np.ones(len(images)))[0])
        theirs = reference[CATEGORIES[cat - 1]]
        assert (math.isnan(ours) and math.isnan(theirs)) or ours == pytest.approx(theirs, abs=1e-9), CATEGORIES[cat - 1]


def test_integer_weights_equal_cocoeval_on_the_duplicated_set():
    images = _random_images(1, n=25)
    rng = np.random.default_rng(5)
    counts = rng.integers(0, 3, len(images))
    duplicated = [im for im, c in zip(images, counts) for _ in range(c)]
    reference = evaluate_ap50(duplicated).ap50["bbox"]
    for cat, m in image_matches(images, "bbox").items():
        ours = float(ap50_from_weights(m, counts[None].astype(float))[0])
        theirs = reference[CATEGORIES[cat - 1]]
        assert (math.isnan(ours) and math.isnan(theirs)) or ours == pytest.approx(theirs, abs=1e-6)


def test_intervals_contain_the_estimate_and_paired_difference_of_a_model_with_itself_is_zero():
    images = _random_images(2)
    result = bootstrap_ap50({"a": images, "a again": images}, resamples=200, seed=0)
    iv = result.ap50["a"]["bbox"][MEAN_KEY]
    assert iv.low <= iv.value <= iv.high and iv.se > 0
    assert iv.value == pytest.approx(evaluate_ap50(images).bbox, abs=1e-9)
    d = result.differences["a again"]["bbox"][MEAN_KEY]
    assert d.value == 0 and d.low == 0 and d.high == 0 and not d.excludes_zero


def test_a_better_model_differs_beyond_its_interval_and_pairing_narrows_it():
    weak = _random_images(3, skill=0.5)
    # the same predictions, plus a confident hit on every object of every other image
    better = [EvalImage(im.height, im.width, im.truth, (im.truth if i % 2 else ()) + im.predictions) for i, im in enumerate(weak)]
    result = bootstrap_ap50({"weak": weak, "strong": better}, resamples=300, seed=1)
    d = result.differences["strong"]["bbox"][MEAN_KEY]
    assert d.value > 0 and d.excludes_zero
    # the paired SE is below what two independent intervals would give
    a, b = result.ap50["weak"]["bbox"][MEAN_KEY], result.ap50["strong"]["bbox"][MEAN_KEY]
    assert d.se < math.hypot(a.se, b.se)


def test_episode_resampling_draws_whole_groups_and_is_seeded():
    groups = ["e0"] * 3 + ["e1"] * 2 + ["e2"] * 4
    w = resample_weights(groups, len(groups), 50, seed=4)
    assert w.shape == (50, 9)
    for row in w:  # every frame of an episode carries the same weight
        assert len(set(row[:3])) == 1 and len(set(row[3:5])) == 1 and len(set(row[5:])) == 1
        # a group's weight is how often it was drawn: a whole count, the three draws shared out among the groups
        assert set(row[[0, 3, 5]]) <= {0.0, 1.0, 2.0, 3.0} and row[[0, 3, 5]].sum() == 3
    assert (w[:, [0, 3, 5]] != 1).any(axis=1).sum() > 10  # drawn with replacement: often a group twice, another not at all
    assert np.array_equal(w, resample_weights(groups, 9, 50, seed=4))
    assert not np.array_equal(w, resample_weights(groups, 9, 50, seed=5))


def test_bad_input_is_refused():
    images = _random_images(4, n=5)
    with pytest.raises(ValueError, match="reference model 'nope'"):
        bootstrap_ap50({"a": images}, reference="nope")
    with pytest.raises(ValueError, match="same images"):
        bootstrap_ap50({"a": images, "b": images[:3]})
