"""``export``: a COCO folder of chosen frames for annotators, with the detector's pre-annotations.

Which frames: the labeled ones when an input has a ``labels`` table (their labels become the
COCO annotations), else the selected ones when an input has ``selections``, else every frame of
the frames input (e.g. a robot log to label from scratch). With a ``detections`` input, the
detector's predictions for those frames are written as a COCO results file and as Label Studio
tasks, so annotators correct instead of draw; labels of a ``pseudo_label`` or ``propagate`` input
(the 3D map's) take the detections' place there, and are never written as annotations. The folder layout is in curator.labeling.coco;
how annotators use it is in data/README.md, "Annotator workflows".

Stage folder::

    export/
        coco/images/*.png, coco/annotations.json, coco/predictions.json, coco/preannotations.json,
        coco/label_studio_tasks.json, coco/label_studio_config.xml, coco/export.json
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pydantic import Field

from curator.pipeline import StageContext, StageParams, follows_categories, stage
from curator.store.frames import FrameKey

EXPORT_DIR = "coco"
MACHINE_LABEL_STAGES = ("pseudo_label", "propagate")
"""Stages whose labels an annotator should check: exported as pre-annotations, never as annotations."""


def as_preannotation(label: dict) -> dict:
    """A labels row of the map (pseudo_label) or of propagation as a pre-annotation row (the
    detections columns the export reads); its model id names where it came from."""
    return {**{k: label[k] for k in ("scene_id", "episode_index", "frame_index", "box", "mask_rle")},
            "instance_index": int(label["annotation_index"]), "label": int(label["category_id"]), "score": 1.0,
            "model_id": f"curator-{label['label_source']}"}


@dataclass
class ChosenFrames:
    """The frames to send to annotators, and what to send with them."""

    keys: set[FrameKey]
    chosen_by: str
    """'labels', 'selections' or 'all frames'."""
    labels: dict[FrameKey, list] | None
    """The labels rows of a labels input (not a machine's), by frame; None without one."""
    preannotations: dict[FrameKey, list] | None
    """Detections-like rows (curator.labeling.coco reads them) by frame: the map's or propagation's
    labels when an input has them, else the detections; None without either."""


def choose_frames(ctx: StageContext) -> ChosenFrames:
    """The labeled frames when an input has ``labels``, else the selected ones, else every frame;
    and their pre-annotations (shared by ``export`` and ``annotate``). Beside a labels input, the
    frames a ``propagate`` or ``pseudo_label`` input labeled join too, their machine labels as
    pre-annotations: an annotator checks what propagation drew instead of drawing it."""
    from curator.labeling.coco import group_by_key
    from curator.store.frames import frame_keys, keys_of_table

    machine = [inp for inp in ctx.inputs.values() if inp.manifest.type in MACHINE_LABEL_STAGES]
    labels_tables = [inp.table("labels") for inp in ctx.inputs.values()
                     if "labels" in inp.manifest.tables and inp.manifest.type not in MACHINE_LABEL_STAGES]
    selections = ctx.input_tables("selections")
    detections_tables = ctx.input_tables("detections")
    labels = None
    machine_rows = [r for inp in machine for r in inp.table("labels").read().to_pylist()]
    if labels_tables:
        labels = group_by_key(r for t in labels_tables for r in t.read().to_pylist())
        keys, chosen_by = set(labels), "labels"
        if machine:  # the frames only the map or propagation labeled join, for a person to check
            keys |= {(r["scene_id"], r["episode_index"], r["frame_index"]) for r in machine_rows}
            chosen_by = "labels + " + " + ".join(sorted({inp.manifest.type for inp in machine}))
    elif selections:
        keys = {k for t in selections for k in keys_of_table(t.read(["scene_id", "episode_index", "frame_index"]))}
        chosen_by = "selections"
    else:
        keys, chosen_by = set(frame_keys(ctx.input_table("frames"))), "all frames"
    detections = None
    if machine:  # the map's labels are better pre-annotations than single-frame detections
        detections = group_by_key(
            as_preannotation(r) for r in machine_rows
            if (r["scene_id"], r["episode_index"], r["frame_index"]) in keys and int(r["category_id"]) != 0  # not the "empty" marker
            and (labels is None or (r["scene_id"], r["episode_index"], r["frame_index"]) not in labels)  # a person's labels stand
        )
    elif detections_tables:
        detections = group_by_key(
            r for t in detections_tables for r in t.read().to_pylist()
            if (r["scene_id"], r["episode_index"], r["frame_index"]) in keys
        )
    return ChosenFrames(keys, chosen_by, labels, detections)


class ExportParams(StageParams):
    segmentation: Literal["polygon", "rle"] = Field(
        "polygon", description="Mask format: exact pixel-edge polygons (CVAT/Label Studio editable) or compressed RLE."
    )
    polygon_tolerance: float = Field(
        0.0, ge=0, description="Simplify polygons by this many pixels (Douglas-Peucker) for easier editing; 0 keeps them exact."
    )
    image_format: Literal["same", "png", "jpeg"] = Field(
        "same", description="Image files: the stored bytes unchanged ('same') or re-encoded as png / jpeg."
    )
    preannotation_min_score: float = Field(
        0.0, ge=0, le=1, description="Predictions scoring below this are left out of the pre-annotations."
    )
    label_studio_url_prefix: str = Field(
        "/data/local-files/?d=images/",
        description="Prefix of each Label Studio task's image URL (local-files serving rooted at the export folder).",
    )


@stage("export", params=ExportParams, outputs=(), version="2", needs=("frames",), categories=follows_categories)
def export(ctx: StageContext, params: ExportParams) -> dict:
    """COCO export (images/ + annotations.json) of the chosen frames, plus COCO-results and Label Studio pre-annotations."""
    from curator.labeling.coco import ExportOptions, write_export
    from curator.store.frames import iter_frames

    frames = ctx.input_table("frames")
    chosen = choose_frames(ctx)
    keys, chosen_by, labels, detections = chosen.keys, chosen.chosen_by, chosen.labels, chosen.preannotations
    rows = list(iter_frames(frames, keys))
    missing = len(keys) - len(rows)
    if missing:
        raise ValueError(f"{missing} chosen frame(s) are not in the frames input; give export the stage that produced them")
    options = ExportOptions(
        segmentation=params.segmentation,
        polygon_tolerance=params.polygon_tolerance,
        image_format=params.image_format,
        min_score=params.preannotation_min_score,
        label_studio_url_prefix=params.label_studio_url_prefix,
        description=f"curator export of stage {ctx.stage_name!r} ({chosen_by})",
    )
    out_dir = ctx.stage_dir / EXPORT_DIR
    summary = write_export(out_dir, rows, labels, detections, options,
                           provenance={"stage": ctx.stage_name, "inputs": sorted(ctx.inputs), "chosen_by": chosen_by},
                           categories=ctx.categories)
    what = "labels as annotations" if labels is not None else "no annotations (to be drawn)"
    pre = f", {summary.predictions} pre-annotations (COCO results + Label Studio tasks)" if detections is not None else ""
    report = (f"COCO export: {summary.images} images, {summary.annotations} annotations ({what}){pre}\n"
              f"  -> {out_dir.resolve()}  (how to annotate: data/README.md, section 'Annotator workflows')")
    return {
        "path": str(out_dir.resolve()),
        "images": summary.images,
        "annotations": summary.annotations,
        "predictions": summary.predictions,
        "chosen_by": chosen_by,
        "report": report,
    }
