"""``label``: ground-truth labels for chosen frames, from the simulator oracle.

Which frames: those in the ``selections`` table of an input (a select stage), joined with the
frames table by (scene_id, episode_index, frame_index); with no selections input, every frame of
the frames input, or ``sample_frames`` of them drawn at random by the pipeline seed across all
episodes (an evaluation set shared by every method). The real work is
curator.labeling.oracle.oracle_labels; one unit of work per episode.

Frames without ground truth (robot logs) cannot be labeled here: export them (``export``) and
import the annotators' COCO file (``import``).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from curator.pipeline import StageContext, StageParams, stage


class LabelParams(StageParams):
    source: Literal["simulator"] = Field(
        "simulator", description="Where labels come from: 'simulator' (oracle ground truth). Human labels use the import stage."
    )
    min_area: int = Field(
        25, ge=1, description="Objects with fewer visible pixels than this are dropped (slivers no annotator would draw)."
    )
    sample_frames: int | None = Field(
        None, ge=1,
        description="Without a selections input: label this many frames drawn at random (seeded) across all episodes; "
        "default all frames.",
    )
    min_instances_per_class: int | None = Field(
        None, ge=1,
        description="With sample_frames: draw the frames so that every category has at least this many labeled objects "
        "(rarest category first, then at random; curator.labeling.sampling). An evaluation set needs about 30 per class "
        "for a per-class AP50 that a few frames do not decide; fewer in the candidates is an error.",
        json_schema_extra={"cache": "when_set"},
    )


def chosen_keys(ctx: StageContext, params: LabelParams, all_keys: list) -> tuple[list, str]:
    """The frame keys to label (in frames-table order) and how they were chosen."""
    from curator.store.frames import keys_of_table

    selections = ctx.input_tables("selections")
    if selections:
        chosen = {k for t in selections for k in keys_of_table(t.read(["scene_id", "episode_index", "frame_index"]))}
        missing = chosen - set(all_keys)
        if missing:
            raise ValueError(
                f"{len(missing)} selected frame(s) are not in the frames input, e.g. {sorted(missing)[0]}; "
                "give the label stage the collect stage the selection was made from"
            )
        return [k for k in all_keys if k in chosen], "selections"
    if params.min_instances_per_class is not None:
        if params.sample_frames is None:
            raise ValueError("min_instances_per_class needs sample_frames (the size of the evaluation set to draw)")
        return _balanced_keys(ctx, params, all_keys)
    if params.sample_frames is not None and params.sample_frames < len(all_keys):
        rng = np.random.default_rng([ctx.seed, 0x1ABE1])
        idx = np.sort(rng.choice(len(all_keys), size=params.sample_frames, replace=False))
        return [all_keys[i] for i in idx], f"random sample of {params.sample_frames}"
    return list(all_keys), "all frames"


def _balanced_keys(ctx: StageContext, params: LabelParams, all_keys: list) -> tuple[list, str]:
    """``sample_frames`` keys holding ``min_instances_per_class`` objects of every category."""
    from curator.store.frames import iter_frames, key_of
    from curator.labeling.oracle import instance_categories, object_counts
    from curator.labeling.sampling import ClassMinimumError, balanced_sample

    categories = instance_categories(ctx.input_table("instances").read(["scene_id", "instance_id", "category_id"]))
    counts = {key_of(f): object_counts(f, categories, params.min_area)
              for f in iter_frames(ctx.input_table("frames"), None, columns=("instance_ids",))}
    matrix = np.stack([counts[k] for k in all_keys])
    rng = np.random.default_rng([ctx.seed, 0x1ABE1])
    try:
        idx = balanced_sample(matrix, min(params.sample_frames, len(all_keys)), params.min_instances_per_class, rng)
    except ClassMinimumError as e:
        raise ValueError(f"stage {ctx.stage_name!r}, params.min_instances_per_class: {e}") from None
    return [all_keys[i] for i in idx], f"sample of {len(idx)} with >= {params.min_instances_per_class} objects per class"


@stage("label", params=LabelParams, outputs=("labels",), version="1", needs=("frames", "instances"),
       categories=lambda params: "oracle labels are the simulator's ground truth, which holds the paper's six")
def label(ctx: StageContext, params: LabelParams) -> dict:
    """Oracle labels (masks, boxes, categories) for the selected frames, from the simulator's ground truth."""
    from curator.store.frames import frame_keys, iter_frames
    from curator.labeling.oracle import instance_categories, oracle_frame_labels

    frames = ctx.input_table("frames")
    categories = instance_categories(ctx.input_table("instances").read(["scene_id", "instance_id", "category_id"]))
    keys, how = chosen_keys(ctx, params, frame_keys(frames))
    episodes: dict[str, set] = {}
    for k in keys:
        episodes.setdefault(f"{k.scene_id}/episode-{k.episode_index:05d}", set()).add(k)
    for unit in ctx.pending_units(list(episodes), label="episodes"):
        rows = []
        for frame in iter_frames(frames, episodes[unit], columns=("source", "width", "height", "instance_ids")):
            rows += oracle_frame_labels(frame, categories, params.min_area)
        with ctx.unit(unit) as out:
            out.write("labels", rows)
    objects, empty = _count(ctx)  # from what was written, a resumed run's earlier units included
    return {"frames": len(keys), "objects": objects, "empty_frames": empty, "chosen_by": how, "min_area": params.min_area}


def _count(ctx: StageContext) -> tuple[int, int]:
    """(objects, frames labeled empty) in the labels written so far."""
    from curator.store.schemas import LABELS
    from curator.store.tables import TableReader

    shards = [s["file"] for rec in ctx.done_units.values() for s in rec["shards"].get("labels", [])]
    cats = TableReader(ctx.stage_dir, LABELS, shards).read(["category_id"]).column("category_id").to_numpy()
    return int((cats != 0).sum()), int((cats == 0).sum())
