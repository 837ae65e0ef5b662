"""``pseudo_label``: labels from the 3D semantic distribution map, no annotator needed.

Inputs: a collect stage (``frames``; ``instances`` too when the frames carry ground truth, for
the quality figures) and a detect stage (``detections``); optionally the score stage whose map
settings (voxel size, extent, EMA weight, depth range) to reuse. Per episode (one unit of work):
replay the frames through the map as ``score`` does, cut the confident voxels into 3D objects and
label every frame that sees one (curator.labeling.map_labels): a mask per object and frame from
the pixels whose depth lands in its voxels, so occluded views get no label.

Writes ``labels`` rows with ``label_source: map`` (``annotation_index`` is the object's id) for
frames showing at least one map object, and ``map_objects`` (one row per 3D object: category,
voxels, confidence, frames labeled). Where the frames have ground truth the summary gives
precision and recall per category at IoU 0.5 against it.

Frames without depth or pose are refused with the column named: the map needs both.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import torch
from pydantic import Field

from curator.pipeline import StageContext, StageInputError, StageParams, follows_categories, stage


class PseudoLabelParams(StageParams):
    """Defaults from 8 random-goal episodes of `train` houses 0-3 and the shipped detector (selection
    benchmark seed 0): at min_prob 0.7 and 60 voxels, precision 0.73 at recall 0.24 against the
    oracle (IoU 0.5); 20 voxels: 0.58 at 0.29; 0.8 and 60 voxels: 0.55 at 0.15. The detector's own
    consistency bounds what the map can confirm: most misses are objects it rarely finds at all."""

    min_prob: float = Field(0.7, gt=0, le=1, description="A voxel is confident when its fused probability of one category "
                                                         "is at least this.")
    min_voxels: int = Field(60, ge=1, description="Support: 3D objects with fewer confident voxels (0.1 m each by default) "
                                                  "are dropped as noise.")
    min_area: int = Field(25, ge=1, description="An object's mask in a frame needs this many pixels (as the oracle's).")


def replay(rows: list[dict], detections: dict[int, list[dict]], vmap) -> None:
    """Fuse one episode's detections into ``vmap`` (reset and centred on the first frame), as ``score`` does."""
    from curator.geometry import frame_pose
    from curator.scoring.episode import fuse_frame
    from curator.store.codecs import decode_depth

    first = frame_pose(rows[0])
    vmap.reset(origins_xy=torch.tensor([[first[0, 3], first[1, 3]]]))
    for row in rows:
        dets = sorted(detections.get(row["frame_index"], []), key=lambda d: d["instance_index"])
        probs = torch.tensor([d["probs"] for d in dets], dtype=torch.float32).reshape(len(dets), vmap.num_classes + 1)
        fuse_frame(row, dets, probs, decode_depth(row["depth"], (row["height"], row["width"])), vmap)


def _has_instance_ids(frames) -> bool:
    """Whether the frames carry ground-truth instance ids (simulator frames do, recordings do not)."""
    import pyarrow.compute as pc

    ids = frames.read(["instance_ids"]).column("instance_ids")
    return ids.null_count < len(ids) and bool(pc.any(pc.greater(pc.binary_length(ids), 0)).as_py())


def frame_voxel_rows(row: dict, vmap) -> np.ndarray:
    """The flat map row of every pixel of one frame (the trash row where depth is invalid)."""
    from curator.geometry import frame_pose
    from curator.store.codecs import decode_depth

    depth = torch.from_numpy(decode_depth(row["depth"], (row["height"], row["width"])))[None]
    rows, _ = vmap.voxel_rows(depth, torch.from_numpy(frame_pose(row)).float()[None], (row["fx"], row["fy"], row["cx"], row["cy"]))
    return rows.cpu().numpy()


CONFIDENCE_FLOORS = (0.7, 0.75, 0.8, 0.85, 0.9, 0.95)
"""Object confidences at which the summary gives the map labels' precision and recall (where the
frames have ground truth): what each ``min_confidence`` of a stacked fine-tune would keep."""


# version 2: the summary gains quality_by_confidence
@stage("pseudo_label", params=PseudoLabelParams, outputs=("labels", "map_objects"), version="2", needs=("frames", "detections"),
       categories=follows_categories)
def pseudo_label(ctx: StageContext, params: PseudoLabelParams) -> dict:
    """Labels from the 3D map: confident voxels -> 3D objects -> a mask in every frame that sees each."""
    from curator.labeling.map_labels import frame_label_rows, map_objects, object_of_rows, pixel_objects
    from curator.scoring.episode import DETECTION_COLUMNS, FRAME_COLUMNS, ScoreSettings, make_map, map_input_flags
    from curator.stages.score import ScoreParams

    frames, detections = ctx.input_table("frames"), ctx.input_table("detections")
    score_input = ctx.input_of_types("score")
    settings = ScoreParams(**score_input.manifest.params).settings() if score_input is not None else ScoreSettings()
    no_depth, no_pose, _ = map_input_flags(frames.read(["depth", "pose_x", "fx", "fy"]))
    for missing, column in ((no_depth, "depth"), (no_pose, "pose_x / pose_matrix")):
        if missing.any():
            raise StageInputError(f"stage {ctx.stage_name!r}: {int(missing.sum())} of {len(missing)} frames have no {column}; "
                                  "labels from the 3D map need depth and pose in every frame (a recording without them "
                                  "can only be labeled by annotators: export and import)")
    has_truth = any("instances" in inp.manifest.tables for inp in ctx.inputs.values()) and _has_instance_ids(frames)
    keys = ["scene_id", "episode_index"]
    frame_slices, detection_slices = frames.slices_by(keys), detections.slices_by(keys)
    vmap = make_map(settings, ctx.device, ctx.categories.num_classes)
    units = {f"{s}/episode-{e:05d}": (s, e) for s, e in frame_slices}
    for unit in ctx.pending_units(list(units), label="episodes"):
        key = units[unit]
        rows = sorted(frame_slices[key].read(FRAME_COLUMNS).to_pylist(), key=lambda r: r["frame_index"])
        dets: dict[int, list[dict]] = defaultdict(list)
        if key in detection_slices:
            for d in detection_slices[key].read(DETECTION_COLUMNS).to_pylist():
                dets[d["frame_index"]].append(d)
        replay(rows, dets, vmap)
        grid, objects = map_objects(vmap.classes(0).float().cpu().numpy(), vmap.explored(0).cpu().numpy(),
                                    params.min_prob, params.min_voxels)
        by_id = {o.object_id: o for o in objects}
        lookup = object_of_rows(grid)
        label_rows, seen = [], defaultdict(int)
        for row in rows:
            ids = pixel_objects(lookup, frame_voxel_rows(row, vmap), row["height"], row["width"])
            frame_rows = frame_label_rows((row["scene_id"], row["episode_index"], row["frame_index"]), ids, by_id, params.min_area)
            for r in frame_rows:
                seen[r["annotation_index"]] += 1
            label_rows += frame_rows
        with ctx.unit(unit) as out:
            out.write("labels", label_rows)
            out.write("map_objects", [{"scene_id": key[0], "episode_index": int(key[1]), "object_id": o.object_id,
                                       "category_id": o.category_id, "voxels": o.voxels, "confidence": o.confidence,
                                       "frames": seen.get(o.object_id, 0)} for o in objects])
    labels = _written(ctx, "labels")
    objects_table = _written(ctx, "map_objects")
    per_episode = objects_table.groupby(["scene_id", "episode_index"]).size() if len(objects_table) else {}
    empty = [u for u, k in units.items() if k not in per_episode]
    summary = {"episodes": len(units), "objects": len(objects_table), "labels": len(labels),
               "frames_labeled": len(labels.drop_duplicates(["scene_id", "episode_index", "frame_index"])) if len(labels) else 0,
               "min_prob": params.min_prob, "min_voxels": params.min_voxels}
    summary["report"] = (f"{ctx.stage_name}: {summary['objects']} 3D objects, {summary['labels']} labels in "
                         f"{summary['frames_labeled']} frames")
    if has_truth:
        confidence = {(o["scene_id"], o["episode_index"], o["object_id"]): o["confidence"] for o in objects_table.to_dict("records")}
        by_floor = label_quality(ctx, frames, labels, params.min_area, confidence=confidence, floors=CONFIDENCE_FLOORS)
        summary["quality"] = by_floor[0.0].table(ctx.categories.names)
        summary["quality_by_confidence"] = [{"min_confidence": f, **by_floor[f].table(ctx.categories.names)["all"]}
                                            for f in CONFIDENCE_FLOORS]
        q = summary["quality"]["all"]
        summary["report"] += f"; against ground truth (IoU 0.5) precision {q['precision']}, recall {q['recall']}"
    if empty:
        summary["warning"] = (f"{len(empty)} episode(s) hold no confident 3D object (e.g. {empty[0]}): no labels from them; "
                              "lower min_prob or min_voxels to get some")
    return summary


def _written(ctx: StageContext, table: str):
    """What this stage has written of ``table`` so far (every unit, a resumed run's earlier ones too), as pandas."""
    from curator.store.schemas import get_table
    from curator.store.tables import TableReader

    shards = [s["file"] for rec in ctx.done_units.values() for s in rec["shards"].get(table, [])]
    return TableReader(ctx.stage_dir, get_table(table), shards).read().to_pandas()


def label_quality(ctx: StageContext, frames, labels, min_area: int, only_labeled: bool = False,
                  confidence: dict[tuple, float] | None = None, floors: tuple[float, ...] = ()):
    """Precision and recall of written labels against the oracle's, over every frame (or, with
    ``only_labeled``, the frames the labels cover: propagation never claims to label the rest).

    With ``confidence`` (a map object's, by (scene_id, episode_index, object_id)) and ``floors``:
    {floor: Quality of the labels whose object's confidence is at least floor} (0.0 every label),
    what a fine-tune's ``min_confidence`` keeps, from one pass over the frames."""
    from curator.store.frames import iter_frames, key_of
    from curator.labeling.map_labels import Quality
    from curator.labeling.oracle import instance_categories, oracle_frame_labels
    from curator.detectors.rle import rle_to_mask

    categories = instance_categories(ctx.input_table("instances").read(["scene_id", "instance_id", "category_id"]))
    by_key = defaultdict(list)
    for r in labels.to_dict("records"):
        by_key[key_of(r)].append(r)
    qualities = {f: Quality.empty() for f in (0.0, *floors)}
    for row in iter_frames(frames, set(by_key) if only_labeled else None, columns=("source", "width", "height", "instance_ids")):
        h, w = row["height"], row["width"]
        truth = [(t["category_id"], rle_to_mask(t["mask_rle"], h, w)) for t in oracle_frame_labels(row, categories, min_area)
                 if t["category_id"]]
        written = [(r, rle_to_mask(r["mask_rle"], h, w)) for r in by_key.get(key_of(row), [])]
        for floor, quality in qualities.items():
            kept = written if floor == 0.0 else [
                (r, m) for r, m in written if confidence.get((r["scene_id"], r["episode_index"], r["annotation_index"]), 0.0) >= floor]
            quality.add([(r["category_id"], m) for r, m in kept], truth)
    return qualities if floors else qualities[0.0]
