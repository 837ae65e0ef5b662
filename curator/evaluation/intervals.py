"""Bootstrap confidence intervals for AP50, and paired differences between models on the same frames.

An AP50 measured on a few hundred frames moves by points with the draw of those frames, so a
figure without its interval cannot say whether fine-tuning helped. pycocotools matches every
image's predictions to its ground truth once (``COCOeval.evaluate``); AP over any multiset of
those images then follows from the matches alone, so a bootstrap resample costs a weighted cumsum
instead of a new COCOeval:

- each detection keeps its score, whether it is a true positive, a false positive or ignored
  (COCO's ``dtIgnore``), and its image; each image keeps its count of non-ignored ground truth;
- a resample gives every image a weight (how often it was drawn); precision and recall are the
  weighted cumulative sums over the detections in descending score order, and AP is COCO's
  101-point interpolated precision. With every weight 1 this is exactly COCOeval's AP (tested);
  a weight of 2 is the image drawn twice (its copies' intermediate points never change the
  interpolated curve);
- resampling *episodes* (clusters) instead of frames draws whole trajectories: consecutive frames
  of one walk are alike, and the frame bootstrap's interval is then too narrow;
- a paired difference uses the same resamples for both models: what the draw of frames does to
  both cancels, which is why a +2 gain can be told from 0 on a set whose AP alone swings by 4.

Intervals are percentile intervals (2.5 % and 97.5 % of the resampled values, 95 %); the standard
error is the resampled values' standard deviation.
"""

from __future__ import annotations

import contextlib
import io
import math
import warnings
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from curator.categories import CATEGORIES
from curator.evaluation.ap import MEAN_KEY, TASKS, EvalImage, _coco_dicts

RECALL_THRESHOLDS = np.linspace(0.0, 1.0, 101)
"""COCO's recall points."""
CONFIDENCE = 0.95
MAX_DETECTIONS = 100


@dataclass(frozen=True)
class CategoryMatches:
    """One category's detections over an image set, in descending score order (COCO's mergesort)."""

    image: np.ndarray
    """(D,) int: image index of each detection."""
    true_positive: np.ndarray
    """(D,) bool: matched a non-ignored ground-truth object at IoU 0.5."""
    false_positive: np.ndarray
    """(D,) bool: matched nothing and is not ignored."""
    positives: np.ndarray
    """(I,) int: non-ignored ground-truth objects of this category per image."""


def image_matches(images: Sequence[EvalImage], task: str, min_area: float = 0.0,
                  names: Sequence[str] = CATEGORIES) -> dict[int, CategoryMatches]:
    """Per category id (of ``names``, in id order): pycocotools' matches of ``images`` at IoU 0.5
    (area range from ``min_area``)."""
    gt, results = _coco_dicts(images, names)
    n = len(images)
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = gt
        coco_gt.createIndex()
        if not results:
            return {k + 1: _no_detections(coco_gt, k + 1, n, min_area) for k in range(len(names))}
        coco_dt = coco_gt.loadRes([dict(r) for r in results])
        ev = COCOeval(coco_gt, coco_dt, iouType=task)
        ev.params.iouThrs = np.array([0.5])
        ev.params.areaRng = [[float(min_area), 1e10]]
        ev.params.areaRngLbl = ["all"]
        ev.params.maxDets = [MAX_DETECTIONS]
        ev.evaluate()
    out: dict[int, CategoryMatches] = {}
    for k, cat in enumerate(ev.params.catIds):
        scores, image, tp, fp = [], [], [], []
        positives = np.zeros(n, np.int64)
        for i in range(n):
            e = ev.evalImgs[k * n + i]  # one area range: index = k * A * I + 0 * I + i
            if e is None:
                continue
            positives[i] = int(np.count_nonzero(np.asarray(e["gtIgnore"]) == 0))
            d = len(e["dtScores"][:MAX_DETECTIONS])
            if d == 0:
                continue
            matched = np.asarray(e["dtMatches"])[0, :d] > 0
            ignored = np.asarray(e["dtIgnore"])[0, :d].astype(bool)
            scores.append(np.asarray(e["dtScores"][:d], np.float64))
            image.append(np.full(d, i, np.int64))
            tp.append(matched & ~ignored)
            fp.append(~matched & ~ignored)
        if scores:
            order = np.argsort(-np.concatenate(scores), kind="mergesort")
            out[cat] = CategoryMatches(np.concatenate(image)[order], np.concatenate(tp)[order], np.concatenate(fp)[order], positives)
        else:
            out[cat] = CategoryMatches(np.zeros(0, np.int64), np.zeros(0, bool), np.zeros(0, bool), positives)
    return out


def _no_detections(coco_gt: COCO, cat: int, n: int, min_area: float) -> CategoryMatches:
    positives = np.zeros(n, np.int64)
    for ann in coco_gt.loadAnns(coco_gt.getAnnIds(catIds=[cat], areaRng=[min_area, 1e10])):
        positives[ann["image_id"] - 1] += 1
    return CategoryMatches(np.zeros(0, np.int64), np.zeros(0, bool), np.zeros(0, bool), positives)


def ap50_from_weights(matches: CategoryMatches, weights: np.ndarray) -> np.ndarray:
    """(B, I) image weights -> (B,) AP50 (0-100); NaN where a resample holds no ground truth."""
    weights = np.atleast_2d(np.asarray(weights, np.float64))
    npig = weights @ matches.positives
    out = np.full(len(weights), np.nan)
    has_truth = npig > 0
    if not len(matches.image):
        out[has_truth] = 0.0
        return out
    w = weights[:, matches.image]  # (B, D)
    tp = np.cumsum(w * matches.true_positive, axis=1)
    fp = np.cumsum(w * matches.false_positive, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        recall = tp / npig[:, None]
    precision = tp / (tp + fp + np.spacing(1))
    precision = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]  # interpolated: best precision at >= recall
    d = precision.shape[1]
    for b in np.flatnonzero(has_truth):
        idx = np.searchsorted(recall[b], RECALL_THRESHOLDS, side="left")
        q = np.where(idx < d, precision[b, np.minimum(idx, d - 1)], 0.0)
        out[b] = 100.0 * float(q.mean())
    return out


def resample_weights(groups: Sequence[Hashable] | None, n_images: int, resamples: int, seed: int) -> np.ndarray:
    """(resamples, n_images) bootstrap weights: frames drawn with replacement, or whole groups
    (episodes) when ``groups`` gives each image's group."""
    rng = np.random.default_rng([seed, 0xB007])
    if groups is None:
        draws = rng.integers(0, n_images, size=(resamples, n_images))
        return np.stack([np.bincount(row, minlength=n_images) for row in draws]).astype(np.float64)
    labels = {g: j for j, g in enumerate(dict.fromkeys(groups))}
    member = np.array([labels[g] for g in groups])
    n_groups = len(labels)
    draws = rng.integers(0, n_groups, size=(resamples, n_groups))
    counts = np.stack([np.bincount(row, minlength=n_groups) for row in draws]).astype(np.float64)
    return counts[:, member]


def mean_over_categories(per_category: Mapping[int, np.ndarray]) -> np.ndarray:
    """(B,) mean AP over the categories with ground truth in each resample."""
    stacked = np.stack(list(per_category.values()))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a resample without any ground truth: NaN
        return np.nanmean(stacked, axis=0)


@dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap standard error and 95 % percentile interval."""

    value: float
    se: float
    low: float
    high: float

    def __str__(self) -> str:
        if math.isnan(self.value):
            return "-"
        return f"{self.value:.2f} [{self.low:.2f}, {self.high:.2f}]"

    def signed(self) -> str:
        """E.g. ``+2.95 ± 0.81 [+1.37, +4.55]`` (difference ± SE [95 % interval])."""
        if math.isnan(self.value):
            return "-"
        return f"{self.value:+.2f} ± {self.se:.2f} [{self.low:+.2f}, {self.high:+.2f}]"

    @property
    def excludes_zero(self) -> bool:
        return self.low > 0 or self.high < 0


def interval(point: float, resampled: np.ndarray) -> Interval:
    values = resampled[~np.isnan(resampled)]
    if math.isnan(point) or len(values) < 2:
        return Interval(point, math.nan, math.nan, math.nan)
    alpha = (1 - CONFIDENCE) / 2
    low, high = np.quantile(values, [alpha, 1 - alpha])
    return Interval(float(point), float(values.std(ddof=1)), float(low), float(high))


@dataclass(frozen=True)
class BootstrapAP50:
    """Per model, task and category name (plus 'average'): AP50 with its interval; per model
    other than the reference, the paired difference to the reference with its interval."""

    ap50: dict[str, dict[str, dict[str, Interval]]]
    differences: dict[str, dict[str, dict[str, Interval]]]
    reference: str
    resamples: int
    unit: str
    """'frame' or 'episode': what a resample draws."""
    n_units: int


def bootstrap_ap50(
    predictions: Mapping[str, Sequence[EvalImage]],
    reference: str | None = None,
    groups: Sequence[Hashable] | None = None,
    resamples: int = 1000,
    seed: int = 0,
    min_area: float = 0.0,
    category_names: Sequence[str] = CATEGORIES,
) -> BootstrapAP50:
    """AP50 intervals for every model and paired differences to ``reference`` (default: the first).

    ``predictions``: per model the same images (same truth, in the same order) with that model's
    predictions. ``groups``: each image's episode, to resample episodes instead of frames.
    ``category_names``: the categories in id order.
    """
    names = list(predictions)
    if not names:
        raise ValueError("no model to bootstrap")
    reference = names[0] if reference is None else reference
    if reference not in predictions:
        raise ValueError(f"reference model {reference!r} is not among the evaluated models {names}")
    n = len(predictions[reference])
    if any(len(v) != n for v in predictions.values()):
        raise ValueError("every model must be scored on the same images")
    if groups is not None and len(groups) != n:
        raise ValueError(f"{len(groups)} groups for {n} images")
    weights = resample_weights(groups, n, resamples, seed)
    ones = np.ones((1, n))
    point: dict[str, dict[str, dict[str, float]]] = {m: {} for m in names}
    draws: dict[str, dict[str, dict[str, np.ndarray]]] = {m: {} for m in names}
    for model in names:
        for task in TASKS:
            matches = image_matches(predictions[model], task, min_area, category_names)
            full = {c: ap50_from_weights(m, ones) for c, m in matches.items()}
            boot = {c: ap50_from_weights(m, weights) for c, m in matches.items()}
            point[model][task] = {category_names[c - 1]: float(v[0]) for c, v in full.items()}
            point[model][task][MEAN_KEY] = float(mean_over_categories(full)[0])
            draws[model][task] = {category_names[c - 1]: v for c, v in boot.items()}
            draws[model][task][MEAN_KEY] = mean_over_categories(boot)
    ap50 = {m: {t: {c: interval(point[m][t][c], draws[m][t][c]) for c in point[m][t]} for t in TASKS} for m in names}
    differences = {
        m: {t: {c: interval(point[m][t][c] - point[reference][t][c], draws[m][t][c] - draws[reference][t][c])
                for c in point[m][t]} for t in TASKS}
        for m in names if m != reference
    }
    unit = "frame" if groups is None else "episode"
    n_units = n if groups is None else len(set(groups))
    return BootstrapAP50(ap50, differences, reference, resamples, unit, n_units)
