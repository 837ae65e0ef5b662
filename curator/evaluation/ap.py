"""AP50 for bbox and segm, per category and averaged, with pycocotools' COCOeval.

Input is a list of ``EvalImage``: per image its size, its ground-truth objects and the predicted
objects (each an ``EvalObject``: category id 1..C, box, mask RLE, score); ``names`` are the run's
categories in id order (default: the paper's six). Builders make them from
masks, from a detector's ``FrameDetections`` or from ``labels`` / ``detections`` table rows.

Rules (the paper's metric, AP at IoU 0.5, made robust):

- image ids and category ids start at 1 (curator's category ids are COCO's ids);
- a category with no ground-truth object in the set is excluded from the mean and reported as NaN;
- an empty prediction set scores 0 for every category that has ground truth (pycocotools'
  ``loadRes`` would crash on it);
- AP50 is reported on a 0-100 scale, like the paper's Table I, with COCO's 101-point interpolated
  precision, area range "all" and at most 100 detections per image.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from curator.categories import CATEGORIES
from curator.detectors.interface import FrameDetections
from curator.detectors.rle import box_from_mask, masks_to_rles, rle_object, xyxy_to_xywh

TASKS = ("bbox", "segm")
MEAN_KEY = "average"
"""Key of the mean over categories (the ``metrics`` table's category column uses it too)."""


@dataclass(frozen=True)
class EvalObject:
    """One ground-truth or predicted object of one image."""

    category_id: int
    """1..C (curator.categories)."""
    box: tuple[float, float, float, float]
    """Pixel [x0, y0, x1, y1], x1/y1 exclusive."""
    mask_rle: str
    """Compressed COCO RLE counts at the image's full size (curator.detectors.rle)."""
    score: float = 1.0
    """Confidence (predictions only)."""


@dataclass(frozen=True)
class EvalImage:
    height: int
    width: int
    truth: Sequence[EvalObject] = ()
    predictions: Sequence[EvalObject] = ()


@dataclass(frozen=True)
class AP50Result:
    """AP50 (0-100) per task ('bbox', 'segm') and category name, plus the mean under 'average'."""

    ap50: dict[str, dict[str, float]]
    n_images: int
    n_truth: dict[str, int] = field(default_factory=dict)
    """Ground-truth objects per category name."""

    @property
    def bbox(self) -> float:
        return self.ap50["bbox"][MEAN_KEY]

    @property
    def segm(self) -> float:
        return self.ap50["segm"][MEAN_KEY]

    def rows(self, model: str) -> list[dict]:
        """Rows of the ``metrics`` table (curator.store.schemas.METRICS)."""
        return [
            {"model": model, "task": task, "category": cat, "ap50": float(v), "n_images": self.n_images}
            for task in TASKS
            for cat, v in self.ap50[task].items()
        ]


# -- builders ----------------------------------------------------------------------------------


def objects_from_masks(
    masks: np.ndarray, category_ids: Iterable[int], scores: Iterable[float] | None = None
) -> list[EvalObject]:
    """(K, H, W) bool masks + K category ids (+ K scores) -> EvalObjects (boxes from the masks)."""
    masks = np.asarray(masks, bool)
    cats = [int(c) for c in category_ids]
    scores = [1.0] * len(cats) if scores is None else [float(s) for s in scores]
    rles = masks_to_rles(masks)
    return [
        EvalObject(c, tuple(float(v) for v in box_from_mask(m)), r, s)
        for m, c, r, s in zip(masks, cats, rles, scores)
        if c != 0 and m.any()
    ]


def objects_from_instance_ids(instance_ids: np.ndarray, categories: Mapping[int, int]) -> list[EvalObject]:
    """(H, W) instance-id image + {instance id: category id} -> ground-truth EvalObjects.

    Ids absent from ``categories`` (distractors, background) are skipped.
    """
    ids = [i for i in sorted(categories) if i != 0 and categories[i] != 0]
    if not ids:
        return []
    masks = np.stack([instance_ids == i for i in ids])
    return objects_from_masks(masks, [categories[i] for i in ids])


def objects_from_detections(detections: FrameDetections) -> list[EvalObject]:
    """A detector's predictions for one frame -> EvalObjects."""
    rles = masks_to_rles(detections.masks)
    return [
        EvalObject(int(l), tuple(float(v) for v in b), r, float(s))
        for b, r, s, l in zip(detections.boxes, rles, detections.scores, detections.labels)
    ]


def objects_from_rows(rows: Iterable[Mapping]) -> list[EvalObject]:
    """Rows of a ``labels`` table (category_id) or ``detections`` table (label, score) -> EvalObjects.

    Label rows with category_id 0 ("labeled, no object") are skipped.
    """
    out = []
    for r in rows:
        cat = int(r["category_id"] if "category_id" in r else r["label"])
        if cat == 0:
            continue
        out.append(EvalObject(cat, tuple(float(v) for v in r["box"]), str(r["mask_rle"]), float(r.get("score", 1.0))))
    return out


# -- evaluation --------------------------------------------------------------------------------


def _coco_dicts(images: Sequence[EvalImage], names: Sequence[str] = CATEGORIES) -> tuple[dict, list[dict]]:
    """Ground truth as a COCO dataset dict and predictions as a COCO results list (ids from 1)."""
    gt = {
        "images": [{"id": i + 1, "height": im.height, "width": im.width} for i, im in enumerate(images)],
        "categories": [{"id": k + 1, "name": name} for k, name in enumerate(names)],
        "annotations": [],
    }
    results = []
    for i, im in enumerate(images):
        for obj in im.truth:
            rle = rle_object(obj.mask_rle, im.height, im.width)
            area = float(mask_utils.area(rle))
            gt["annotations"].append(
                {
                    "id": len(gt["annotations"]) + 1,
                    "image_id": i + 1,
                    "category_id": obj.category_id,
                    "bbox": xyxy_to_xywh(obj.box),
                    "segmentation": rle,
                    "area": area,
                    "iscrowd": 0,
                }
            )
        for obj in im.predictions:
            results.append(
                {
                    "image_id": i + 1,
                    "category_id": obj.category_id,
                    "bbox": xyxy_to_xywh(obj.box),
                    "segmentation": rle_object(obj.mask_rle, im.height, im.width),
                    "score": obj.score,
                }
            )
    return gt, results


def _per_category_ap50(coco_gt: COCO, results: list[dict], task: str, min_area: float = 0.0) -> dict[int, float]:
    """AP at IoU 0.5 for every category id with ground truth (0 for all when no prediction)."""
    with_truth = {c for c in coco_gt.getCatIds() if coco_gt.getAnnIds(catIds=[c], areaRng=[min_area, 1e10])}
    if not results:
        return {c: 0.0 for c in with_truth}
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints progress
        coco_dt = coco_gt.loadRes([dict(r) for r in results])
        ev = COCOeval(coco_gt, coco_dt, iouType=task)
        ev.params.iouThrs = np.array([0.5])
        ev.params.areaRng = [[float(min_area), 1e10]]  # smaller objects: ignored, neither hit nor miss
        ev.params.areaRngLbl = ["all"]
        ev.evaluate()
        ev.accumulate()
    # precision: [T iou thresholds, R recall points, K categories, A area ranges, M max dets]
    precision = ev.eval["precision"][0, :, :, 0, -1]
    out = {}
    for k, cat in enumerate(ev.params.catIds):
        if cat in with_truth:
            p = precision[:, k]
            out[cat] = float(np.mean(p[p > -1])) if (p > -1).any() else 0.0
    return out


def evaluate_ap50(images: Sequence[EvalImage], min_area: float = 0.0, names: Sequence[str] = CATEGORIES) -> AP50Result:
    """AP50 (0-100) for bbox and segm per category (``names``, in id order) and averaged over
    categories with ground truth.

    ``min_area`` (pixels, default 0 = every object): COCO's area range. Ground-truth objects
    smaller than this are ignored (missing them costs nothing) and so are unmatched predictions
    smaller than this, like COCO's AP_small / AP_medium / AP_large split.
    """
    gt, results = _coco_dicts(images, names)
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = gt
        coco_gt.createIndex()
    ap50: dict[str, dict[str, float]] = {}
    for task in TASKS:
        per_cat = _per_category_ap50(coco_gt, results, task, min_area)
        table = {name: 100.0 * per_cat[k + 1] if k + 1 in per_cat else math.nan for k, name in enumerate(names)}
        present = [v for v in table.values() if not math.isnan(v)]
        table[MEAN_KEY] = float(np.mean(present)) if present else math.nan
        ap50[task] = table
    counts = {name: len(coco_gt.getAnnIds(catIds=[k + 1], areaRng=[min_area, 1e10])) for k, name in enumerate(names)}
    return AP50Result(ap50=ap50, n_images=len(images), n_truth=counts)


def evaluate_detector(
    detector, rgbs: np.ndarray, truths: Sequence[Sequence[EvalObject]], min_area: float = 0.0,
    depths: np.ndarray | None = None, heights: np.ndarray | None = None,
) -> AP50Result:
    """Run the detector on (N, H, W, 3) frames (+ (N, H, W) depth and height above the floor)
    and score it against per-frame ground truth."""
    from curator.detectors.interface import predict_with_depth

    predictions = predict_with_depth(detector, rgbs, depths, heights)
    h, w = rgbs.shape[1:3]
    images = [EvalImage(h, w, truth, objects_from_detections(p)) for truth, p in zip(truths, predictions)]
    return evaluate_ap50(images, min_area=min_area)


def format_table(results: Mapping[str, AP50Result], task: str = "bbox") -> str:
    """Plain-text table shaped like the paper's Table I: one row per model, one column per category."""
    columns = list(next(iter(results.values())).ap50[task]) if results else [*CATEGORIES, MEAN_KEY]
    lines = [" | ".join(f"{h:>12}" for h in ["model", *columns])]
    for model, res in results.items():
        vals = [res.ap50[task][c] for c in columns]
        lines.append(" | ".join([f"{model:>12}", *(f"{v:12.2f}" for v in vals)]))
    return "\n".join(lines)


def catalog_ap50(detector, images: int, seed: int, width: int, height: int, context: float, homes: float) -> dict[str, float]:
    """AP50 bbox and segm of ``detector`` on ``images`` held-out catalog images (split 'val'): the
    pre-trained model card's figure (the shipped detector's is 38.7 bbox)."""
    from curator.detectors.builtin.data import sample_height
    from curator.sim.catalog import catalog_samples

    val = list(catalog_samples(images, seed, width=width, height=height, split="val", context=context, homes=homes))
    truths = [objects_from_instance_ids(s.instance_ids, s.categories) for s in val]
    heights = np.stack([sample_height(s) for s in val])
    ap = evaluate_detector(detector, np.stack([s.rgb for s in val]), truths, depths=np.stack([s.depth for s in val]), heights=heights)
    return {"catalog_val_ap50_bbox": ap.bbox, "catalog_val_ap50_segm": ap.segm, "catalog_val_images": len(val)}


def evaluation_set(frames, labels: Sequence[Mapping]) -> tuple[list, list, list, list, list]:
    """An evaluation set's labels rows + the frames table (a TableReader) -> (keys, RGB, depth,
    height above the floor, ground-truth objects), one entry per labeled frame in key order."""
    from curator.detectors.detect import POSE_COLUMNS, frame_height
    from curator.store.codecs import decode_depth, decode_rgb
    from curator.store.frames import iter_frames, key_of

    truth: dict = {}
    for r in labels:
        truth.setdefault(key_of(r), []).append(r)
    keys = sorted(truth)
    columns = ("width", "height", "rgb", "depth", *POSE_COLUMNS)
    frames = {key_of(f): f for f in iter_frames(frames, set(keys), columns=columns)}
    missing = set(keys) - set(frames)
    if missing:
        raise ValueError(f"{len(missing)} labeled frame(s) are not in the frames input, e.g. {sorted(missing)[0]}")
    rgbs = [decode_rgb(frames[k]["rgb"]) for k in keys]
    depths = [decode_depth(frames[k]["depth"], (frames[k]["height"], frames[k]["width"])) for k in keys]
    heights = [frame_height(frames[k], d) for k, d in zip(keys, depths)]
    return keys, rgbs, depths, heights, [objects_from_rows(truth[k]) for k in keys]
