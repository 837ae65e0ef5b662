"""COCO export of frames for annotators, with the detector's predictions as pre-annotations.

An export folder (see :func:`write_export`)::

    <export>/
        images/<scene_id>_e0003_f0042.png   the RGB frames, named after their frame keys
        annotations.json                    COCO instances: info, licenses, categories (the run's,
                                            ids 1..C; the paper's six by default),
                                            images (ids from 1; file_name relative to images/;
                                            scene_id, episode_index, frame_index as extra fields),
                                            annotations (ids from 1; bbox [x, y, w, h]; area =
                                            mask pixels; polygons or RLE; iscrowd 0)
        predictions.json                    COCO results file (image_id, category_id, bbox, score,
                                            RLE segmentation) - with a detections input only
        preannotations.json                 the same predictions as a COCO instances file (simplified
                                            outer polygons, a `score` per annotation), for tools such
                                            as CVAT that import annotations, not results - idem
        label_studio_tasks.json             Label Studio tasks with `predictions` - idem
        label_studio_config.xml             the matching Label Studio labeling config
        export.json                         what was exported, from which stages, with which options

With labels (oracle or imported) ``annotations.json`` holds them; without (robot logs), it holds
the images and no annotations, and annotators start from the pre-annotations.
Polygons are exact (see curator.labeling.polygons): importing the file back gives the same masks.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from curator import __version__
from curator.categories import PAPER_CATEGORIES, CategorySet
from curator.store.frames import FrameKey, frame_stem, key_of
from curator.labeling.polygons import mask_to_polygons, outer_polygons
from curator.detectors.rle import rle_to_mask, xyxy_to_xywh
from curator.store.codecs import decode_rgb, encode_rgb

IMAGES_DIR = "images"
ANNOTATIONS_FILE = "annotations.json"
PREDICTIONS_FILE = "predictions.json"
PREANNOTATIONS_FILE = "preannotations.json"
LABEL_STUDIO_TASKS_FILE = "label_studio_tasks.json"
LABEL_STUDIO_CONFIG_FILE = "label_studio_config.xml"
EXPORT_INFO_FILE = "export.json"
EXPORT_FORMAT_VERSION = 1

_EXTENSIONS = {"png": ".png", "jpeg": ".jpg", "jpg": ".jpg"}


def coco_categories(categories: CategorySet = PAPER_CATEGORIES) -> list[dict[str, Any]]:
    """The run's categories with their curator ids (1..C): what annotators label."""
    return [{"id": i + 1, "name": name, "supercategory": "object"} for i, name in enumerate(categories.names)]


@dataclass
class ExportedImage:
    """One exported frame and where it went."""

    id: int
    key: FrameKey
    file_name: str
    width: int
    height: int

    def coco(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "file_name": self.file_name,
            "width": self.width,
            "height": self.height,
            "license": 1,
            "scene_id": self.key.scene_id,
            "episode_index": self.key.episode_index,
            "frame_index": self.key.frame_index,
        }


def segmentation_of(mask: np.ndarray, mode: str, tolerance: float = 0.0) -> list[list[float]] | dict[str, Any]:
    """A mask as a COCO ``segmentation``: exact polygons (``mode='polygon'``) or compressed RLE."""
    if mode == "polygon":
        return mask_to_polygons(mask, tolerance)
    if mode == "rle":
        from pycocotools import mask as mask_utils

        rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
        return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": rle["counts"].decode("ascii")}
    raise ValueError(f"unknown segmentation mode {mode!r}; use 'polygon' or 'rle'")


def annotations_for_image(
    image: ExportedImage,
    labels: Sequence[Mapping[str, Any]],
    first_id: int,
    segmentation: str = "polygon",
    tolerance: float = 0.0,
) -> list[dict[str, Any]]:
    """COCO annotations (ids from ``first_id``) of one image's ``labels`` rows, in annotation order.

    The "labeled, empty" marker row (category 0) gives no annotation.
    """
    out = []
    for row in sorted(labels, key=lambda r: r["annotation_index"]):
        if int(row["category_id"]) == 0:
            continue
        mask = rle_to_mask(row["mask_rle"], image.height, image.width)
        out.append(
            {
                "id": first_id + len(out),
                "image_id": image.id,
                "category_id": int(row["category_id"]),
                "bbox": xyxy_to_xywh(row["box"]),
                "area": float(mask.sum()),
                "segmentation": segmentation_of(mask, segmentation, tolerance),
                "iscrowd": 0,
            }
        )
    return out


def coco_dataset(images: Sequence[ExportedImage], annotations: list[dict[str, Any]], description: str,
                 categories: CategorySet = PAPER_CATEGORIES) -> dict[str, Any]:
    """The whole COCO instances file."""
    return {
        "info": {
            "description": description,
            "version": str(EXPORT_FORMAT_VERSION),
            "contributor": f"curator {__version__}",
            "url": "",
        },
        "licenses": [{"id": 1, "name": "curator export (see the source's terms)", "url": ""}],
        "categories": coco_categories(categories),
        "images": [im.coco() for im in images],
        "annotations": annotations,
    }


# -- pre-annotations -----------------------------------------------------------------------------


def prediction_results(image: ExportedImage, detections: Sequence[Mapping[str, Any]], min_score: float = 0.0) -> list[dict[str, Any]]:
    """One image's ``detections`` rows as COCO results entries (bbox, score, RLE segmentation)."""
    out = []
    for d in sorted(detections, key=lambda r: r["instance_index"]):
        if float(d["score"]) < min_score:
            continue
        out.append(
            {
                "image_id": image.id,
                "category_id": int(d["label"]),
                "bbox": xyxy_to_xywh(d["box"]),
                "score": round(float(d["score"]), 6),
                "segmentation": {"size": [image.height, image.width], "counts": d["mask_rle"]},
            }
        )
    return out


def preannotations_for_image(image: ExportedImage, detections: Sequence[Mapping[str, Any]], first_id: int,
                             min_score: float = 0.0, tolerance: float = 0.75) -> list[dict[str, Any]]:
    """One image's predictions as editable COCO annotations: outer polygons simplified by
    ``tolerance`` pixels (holes filled), bbox from the detector, and the ``score``."""
    out = []
    for d in sorted(detections, key=lambda r: r["instance_index"]):
        if float(d["score"]) < min_score:
            continue
        mask = rle_to_mask(d["mask_rle"], image.height, image.width)
        polygons = [ring.ravel().tolist() for ring in outer_polygons(mask, tolerance)]
        if not polygons:
            continue
        out.append({
            "id": first_id + len(out),
            "image_id": image.id,
            "category_id": int(d["label"]),
            "bbox": xyxy_to_xywh(d["box"]),
            "area": float(mask.sum()),
            "segmentation": polygons,
            "iscrowd": 0,
            "score": round(float(d["score"]), 6),
        })
    return out


def label_studio_task(
    image: ExportedImage,
    detections: Sequence[Mapping[str, Any]],
    url_prefix: str,
    min_score: float = 0.0,
    tolerance: float = 0.75,
    categories: CategorySet = PAPER_CATEGORIES,
) -> dict[str, Any]:
    """A Label Studio task: the image URL, the frame key, and the detector's predictions.

    Each detected object becomes a ``rectanglelabels`` and a ``polygonlabels`` region (percent
    coordinates of the image size, as Label Studio wants), each with the object's score; the
    prediction's ``score`` is the mean object score (Label Studio sorts tasks by it).
    """
    w, h = image.width, image.height
    results, scores, model = [], [], None
    for d in sorted(detections, key=lambda r: r["instance_index"]):
        score = float(d["score"])
        if score < min_score:
            continue
        model = d["model_id"]
        name = categories.name_of(int(d["label"]))
        x0, y0, x1, y1 = (float(v) for v in d["box"])
        common = {"to_name": "image", "original_width": w, "original_height": h,
                  "image_rotation": 0, "score": round(score, 6)}
        region = f"f{image.id}-o{int(d['instance_index'])}"
        results.append({**common, "id": f"{region}-box", "from_name": "bbox", "type": "rectanglelabels", "value": {
            "x": 100.0 * x0 / w, "y": 100.0 * y0 / h, "width": 100.0 * (x1 - x0) / w, "height": 100.0 * (y1 - y0) / h,
            "rotation": 0, "rectanglelabels": [name]}})
        mask = rle_to_mask(d["mask_rle"], h, w)
        for j, ring in enumerate(outer_polygons(mask, tolerance)):
            points = [[100.0 * x / w, 100.0 * y / h] for x, y in ring.tolist()]
            results.append({**common, "id": f"{region}-poly{j}", "from_name": "polygon", "type": "polygonlabels",
                            "value": {"points": points, "closed": True, "polygonlabels": [name]}})
        scores.append(score)
    task: dict[str, Any] = {
        "id": image.id,
        "data": {
            "image": url_prefix + image.file_name,
            "scene_id": image.key.scene_id,
            "episode_index": image.key.episode_index,
            "frame_index": image.key.frame_index,
        },
    }
    if model is not None:
        task["predictions"] = [{"model_version": model, "score": round(float(np.mean(scores)), 6), "result": results}]
    else:
        task["predictions"] = []
    return task


def label_studio_config(categories: CategorySet = PAPER_CATEGORIES) -> str:
    """Labeling config matching the tasks: boxes and polygons over the run's categories."""
    labels = "\n".join(f'    <Label value="{name}"/>' for name in categories.names)
    return (
        "<View>\n"
        '  <Image name="image" value="$image" zoom="true"/>\n'
        '  <RectangleLabels name="bbox" toName="image">\n' + labels + "\n  </RectangleLabels>\n"
        '  <PolygonLabels name="polygon" toName="image">\n' + labels + "\n  </PolygonLabels>\n"
        "</View>\n"
    )


# -- writing an export ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ExportOptions:
    segmentation: str = "polygon"
    """'polygon' (exact pixel-edge polygons, holes kept via slits) or 'rle' (compressed RLE)."""
    polygon_tolerance: float = 0.0
    """Douglas-Peucker simplification of polygons in pixels (0 = exact)."""
    image_format: str = "same"
    """'same' writes the stored bytes unchanged; 'png' / 'jpeg' re-encode."""
    min_score: float = 0.0
    """Pre-annotations below this score are left out."""
    label_studio_url_prefix: str = "/data/local-files/?d=images/"
    """Prefix of each task's image URL (Label Studio local-files serving; see data/README.md, "Annotator workflows")."""
    description: str = "curator export"


@dataclass
class ExportSummary:
    path: Path
    images: int = 0
    annotations: int = 0
    predictions: int = 0
    files: list[str] = field(default_factory=list)


def _image_bytes(frame: Mapping[str, Any], image_format: str) -> tuple[bytes, str]:
    stored = str(frame["rgb_format"]).lower()
    if image_format == "same" or _EXTENSIONS.get(image_format) == _EXTENSIONS.get(stored):
        return frame["rgb"], _EXTENSIONS.get(stored, ".png")
    return encode_rgb(decode_rgb(frame["rgb"]), image_format), _EXTENSIONS[image_format]


def write_export(
    out_dir: str | Path,
    frames: Iterable[Mapping[str, Any]],
    labels: Mapping[FrameKey, Sequence[Mapping[str, Any]]] | None = None,
    detections: Mapping[FrameKey, Sequence[Mapping[str, Any]]] | None = None,
    options: ExportOptions = ExportOptions(),
    provenance: Mapping[str, Any] | None = None,
    categories: CategorySet = PAPER_CATEGORIES,
) -> ExportSummary:
    """Write an export folder (layout in the module docstring) for ``frames``, in key order.

    ``frames`` are rows with the key columns, width, height, rgb and rgb_format. ``labels`` and
    ``detections`` map frame keys to their rows in the ``labels`` / ``detections`` tables (a frame
    missing from ``detections`` simply has no prediction); their category ids are ``categories``'.
    """
    out = Path(out_dir)
    (out / IMAGES_DIR).mkdir(parents=True, exist_ok=True)
    summary = ExportSummary(path=out)
    images: list[ExportedImage] = []
    annotations: list[dict[str, Any]] = []
    results: list[dict[str, Any]] = []
    pre: list[dict[str, Any]] = []
    tasks: list[dict[str, Any]] = []
    for frame in sorted(frames, key=key_of):
        key = key_of(frame)
        data, ext = _image_bytes(frame, options.image_format)
        image = ExportedImage(id=len(images) + 1, key=key, file_name=frame_stem(key) + ext,
                              width=int(frame["width"]), height=int(frame["height"]))
        (out / IMAGES_DIR / image.file_name).write_bytes(data)
        images.append(image)
        if labels is not None:
            annotations += annotations_for_image(image, labels.get(key, ()), len(annotations) + 1,
                                                 options.segmentation, options.polygon_tolerance)
        if detections is not None:
            dets = detections.get(key, ())
            results += prediction_results(image, dets, options.min_score)
            pre += preannotations_for_image(image, dets, len(pre) + 1, options.min_score)
            tasks.append(label_studio_task(image, dets, options.label_studio_url_prefix, options.min_score,
                                           categories=categories))

    def dump(name: str, obj: Any) -> None:
        (out / name).write_text(json.dumps(obj, separators=(",", ":")) + "\n")
        summary.files.append(name)

    dump(ANNOTATIONS_FILE, coco_dataset(images, annotations, options.description, categories))
    if detections is not None:
        dump(PREDICTIONS_FILE, results)
        dump(PREANNOTATIONS_FILE, coco_dataset(images, pre, options.description + " (detector pre-annotations)", categories))
        dump(LABEL_STUDIO_TASKS_FILE, tasks)
        (out / LABEL_STUDIO_CONFIG_FILE).write_text(label_studio_config(categories))
        summary.files.append(LABEL_STUDIO_CONFIG_FILE)
    info = {
        "format": "curator-coco-export",
        "format_version": EXPORT_FORMAT_VERSION,
        "images": len(images),
        "annotations": len(annotations),
        "predictions": len(results),
        "has_labels": labels is not None,
        "categories": list(categories.names),
        "options": options.__dict__,
        **dict(provenance or {}),
    }
    (out / EXPORT_INFO_FILE).write_text(json.dumps(info, indent=2, default=str) + "\n")
    summary.files.append(EXPORT_INFO_FILE)
    summary.images, summary.annotations, summary.predictions = len(images), len(annotations), len(results)
    return summary


def group_by_key(rows: Iterable[Mapping[str, Any]]) -> dict[FrameKey, list[Mapping[str, Any]]]:
    """Rows of a per-object table grouped by frame key."""
    out: dict[FrameKey, list[Mapping[str, Any]]] = {}
    for r in rows:
        out.setdefault(key_of(r), []).append(r)
    return out
