"""``propagate``: one human label spread to every view of its object, through the 3D map's geometry.

Inputs: a collect stage (``frames``, with depth and pose; ``instances`` too for the quality
figures) and one or more ``labels`` inputs (label or import stages: the human or oracle labels).
Per episode: every labeled mask is lifted into the map's voxels through its frame's depth and
pose; a voxel takes the category that put most of its labeled pixels there, and touching voxels
of one category are one object (curator.labeling.map_labels.propagation_grid), so the same couch
labeled in three frames is one object; every other frame of the episode then gets, per
object, the pixels whose depth lands in that object's voxels (the depth test: what another
object hides in a view is not labeled there). Frames the inputs labeled are not written again.

Writes ``labels`` rows with ``label_source: propagated``; ``annotation_index`` numbers the
episode's lifted objects. Where the frames carry ground truth the summary gives precision and
recall per category at IoU 0.5 against it, over the frames it labeled.
"""

from __future__ import annotations

from collections import defaultdict

import torch
from pydantic import Field

from curator.pipeline import StageContext, StageInputError, StageParams, follows_categories, stage


class PropagateParams(StageParams):
    min_share: float = Field(0.5, gt=0, le=1, description="A voxel joins a labeled object when at least this share of the "
                                                          "labeled pixels landing in it are that object's.")
    min_area: int = Field(25, ge=1, description="A propagated mask needs this many pixels (as the oracle's).")


@stage("propagate", params=PropagateParams, outputs=("labels",), version="1", needs=("frames", "labels"),
       categories=follows_categories)
def propagate(ctx: StageContext, params: PropagateParams) -> dict:
    """Spread every labeled object to the other frames of its episode that see it."""
    from curator.geometry import frame_pose
    from curator.store.frames import key_of
    from curator.labeling.map_labels import frame_label_rows, object_of_rows, pixel_objects, propagation_grid
    from curator.detectors.rle import rle_to_mask
    from curator.scoring.episode import FRAME_COLUMNS, ScoreSettings, make_map, map_input_flags
    from curator.stages.pseudo_label import _has_instance_ids, _written, frame_voxel_rows, label_quality

    frames = ctx.input_table("frames")
    human = [r for t in ctx.input_tables("labels") for r in t.read().to_pylist()]
    if not human:
        raise StageInputError(f"stage {ctx.stage_name!r}: the labels inputs are empty: nothing to propagate")
    by_episode: dict[tuple, list[dict]] = defaultdict(list)
    for r in human:
        by_episode[(r["scene_id"], r["episode_index"])].append(r)
    no_depth, no_pose, _ = map_input_flags(frames.read(["depth", "pose_x", "fx", "fy"]))
    for missing, column in ((no_depth, "depth"), (no_pose, "pose_x / pose_matrix")):
        if missing.any():
            raise StageInputError(f"stage {ctx.stage_name!r}: {int(missing.sum())} of {len(missing)} frames have no {column}; "
                                  "propagating labels needs depth and pose in every frame")
    vmap = make_map(ScoreSettings(), ctx.device, ctx.categories.num_classes)
    slices = frames.slices_by(["scene_id", "episode_index"])
    units = {f"{s}/episode-{e:05d}": (s, e) for (s, e) in slices if (s, e) in by_episode}
    for unit in ctx.pending_units(list(units), label="episodes"):
        key = units[unit]
        rows = sorted(slices[key].read(FRAME_COLUMNS).to_pylist(), key=lambda r: r["frame_index"])
        first = frame_pose(rows[0])
        vmap.reset(origins_xy=torch.tensor([[first[0, 3], first[1, 3]]]))
        voxel_rows = {r["frame_index"]: frame_voxel_rows(r, vmap) for r in rows}
        labeled_frames = {r["frame_index"] for r in by_episode[key]}
        lifted = []
        for lab in by_episode[key]:
            if lab["category_id"] == 0 or lab["frame_index"] not in voxel_rows:
                continue
            frame = next(r for r in rows if r["frame_index"] == lab["frame_index"])
            mask = rle_to_mask(lab["mask_rle"], frame["height"], frame["width"]).ravel()
            pixel_rows = voxel_rows[lab["frame_index"]][mask]
            lifted.append((pixel_rows[pixel_rows < vmap.grid.num_voxels], int(lab["category_id"])))
        grid, objects = propagation_grid((vmap.grid.length, vmap.grid.width, vmap.grid.layers), lifted, ctx.categories.num_classes,
                                         params.min_share)
        by_id = {o.object_id: o for o in objects if o.voxels}
        lookup = object_of_rows(grid)
        out_rows = []
        for r in rows:
            if r["frame_index"] in labeled_frames:
                continue
            ids = pixel_objects(lookup, voxel_rows[r["frame_index"]], r["height"], r["width"])
            out_rows += frame_label_rows((r["scene_id"], r["episode_index"], r["frame_index"]), ids, by_id, params.min_area,
                                         source="propagated")
        with ctx.unit(unit) as out:
            out.write("labels", out_rows)
    labels = _written(ctx, "labels")
    frames_labeled = len(labels.drop_duplicates(["scene_id", "episode_index", "frame_index"])) if len(labels) else 0
    human_frames = len({key_of(r) for r in human})
    summary = {"human_frames": human_frames, "human_objects": sum(r["category_id"] != 0 for r in human),
               "labels": len(labels), "frames_labeled": frames_labeled,
               "report": f"{ctx.stage_name}: labels of {human_frames} frames spread to {frames_labeled} more ({len(labels)} labels)"}
    if any("instances" in inp.manifest.tables for inp in ctx.inputs.values()) and _has_instance_ids(frames):
        summary["quality"] = label_quality(ctx, frames, labels, params.min_area, only_labeled=True).table(ctx.categories.names)
        q = summary["quality"]["all"]
        summary["report"] += f"; against ground truth (IoU 0.5) precision {q['precision']}, recall {q['recall']}"
    return summary
