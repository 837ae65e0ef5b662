"""``select``: choose the frames to label from ``scores`` by threshold rules, a budget and a gap.

See curator.selection.rules for the rules. An empty selection stops the pipeline here with a
message naming the rules, thresholds and the best values seen (set ``allow_empty: true`` to write
an empty ``selections`` table instead).

Rounds: label / import stages among the inputs are earlier rounds; their frames are never chosen
again (and ``min_frame_gap`` keeps new frames that far from them). Frames are matched by
(scene_id, episode_index, frame_index), which name one frame only within one frames table, so an
earlier round must have labeled frames of the collect stage these scores come from; one that
did not is an error naming both.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from curator.pipeline import StageContext, StageInputError, StageParams, follows_categories, stage
from curator.pipeline.context import InputStage
from curator.pipeline.manifest import read_manifest
from curator.selection.rules import (
    AUTO_COVER_BELOW,
    RuleName,
    auto_choice,
    choose_frames,
    missing_columns,
    resolve_rules,
    with_random_key,
)
from curator.selection.walk import class_cap


class SelectParams(StageParams):
    rules: tuple[RuleName, ...] = Field(("u",), min_length=1, description="Rules to apply: u, entropy, disagreement, random (every "
                                        "frame, seeded random order), or auto alone: by the budget, u > u_threshold spread over places "
                                        "below auto_cover_below labels and u best first from it on.")
    combine: Literal["any", "all"] = Field("any", description="A frame passes when any / all of the rules pass.")
    u_threshold: float = Field(0.1, ge=0, le=1, description="delta of rule u: u_max > delta (paper: 0.1).")
    entropy_threshold: float = Field(0.4, ge=0, description="Rule entropy: entropy_max > this, nats (paper: 0.4).")
    disagreement_quantile: float = Field(0.9, ge=0, le=1, description="Rule disagreement: above this quantile of all frames.")
    rank_by: Literal["u_max", "u_mean", "entropy_max", "margin_max", "least_confidence_max", "disagreement", "random_key"] | None = Field(
        None, description="Column that ranks the chosen frames (default: the first rule's column)."
    )
    budget: int | None = Field(None, ge=1, description="Keep at most this many frames (top-k by rank).")
    min_frame_gap: int = Field(0, ge=0, description="Chosen frames of one episode lie at least this many frames apart (0: off).")
    allow_empty: bool = Field(False, description="Write an empty selection instead of failing when nothing passes.")
    spread: bool = Field(
        False, description="Rank greedily by new places: a frame gains the u of its uncertain objects at world cells no "
        "chosen frame shows yet, so a budget goes to distinct objects, not to many views of one (curator.selection.rules).",
        json_schema_extra={"cache": "when_set"},
    )
    max_class_share: float | None = Field(
        None, gt=0, le=1,
        description="Cap on the share of the budget given to frames whose uncertain objects are of one predicted class "
        "(e.g. 0.4: at most 40 of 100); needs budget. A cap can leave the budget unfilled (curator.selection.rules).",
        json_schema_extra={"cache": "when_set"},
    )

    cover: bool = Field(
        False, description="Cover first: spend the budget on distinct 3D objects of the map (a pseudo_label input: its "
        "map_objects), one well-visible view each, class by class, ranked by the views each object would propagate to; then "
        "on the rules' ranking (curator.selection.cover).", json_schema_extra={"cache": "when_set"})
    cover_min_area: int = Field(
        100, ge=1, description="cover: an object counts as shown by a frame when its map mask there has this many pixels "
        "(4x the oracle label's 25-pixel floor: a view a person can draw).", json_schema_extra={"cache": "when_set"})
    auto_cover_below: int = Field(
        AUTO_COVER_BELOW, ge=1, description=f"Rule auto: budgets below this take covering picks (spread), the rest uncertain "
        f"ones (u best first); {AUTO_COVER_BELOW} is where the regime study's curves cross (benchmarks/results/regime/regime.md).",
        json_schema_extra={"cache": "when_set"})

    @model_validator(mode="after")
    def _share_needs_a_budget(self):
        if self.max_class_share is not None and self.budget is None:
            raise ValueError("max_class_share caps a share of the budget: set budget too")
        if self.cover and self.spread:
            raise ValueError("cover and spread are two orders of the same budget: choose one")
        if "auto" in self.rules and (len(self.rules) > 1 or self.spread or self.budget is None):
            raise ValueError("rule auto picks u or u spread over places by the label budget: use it alone (no other rule, no "
                             "spread) and set budget")
        return self

    def resolved(self) -> tuple[tuple[str, ...], bool]:
        """(rules, spread) with auto replaced by what it stands for at the budget."""
        if self.rules == ("auto",):
            return ("u",), auto_choice(self.budget, self.auto_cover_below) == "spread"
        return self.rules, self.spread


def frames_sources(stage: InputStage) -> set[str]:
    """Output digests of the stages among ``stage``'s own inputs that hold a frames table (empty
    when its manifest records no lineage)."""
    out = set()
    for name, digest in stage.manifest.input_digests.items():
        manifest = read_manifest(stage.dir.parent / name)
        if manifest is not None and "frames" in manifest.tables:
            out.add(digest)
    return out


def map_objects(ctx: StageContext, min_area: int) -> dict:
    """cover: frame key -> the map objects it shows, from the pseudo_label input."""
    from curator.selection.cover import frame_objects

    found = [s for s in ctx.inputs.values() if "map_objects" in s.manifest.tables]
    if len(found) != 1:
        raise StageInputError(f"stage {ctx.stage_name!r}: cover needs the map's 3D objects: give it exactly one pseudo_label "
                              f"stage of the scored frames as an input (found {len(found)}: {[s.name for s in found]})")
    labels = found[0].table("labels").read(["scene_id", "episode_index", "frame_index", "annotation_index", "area"]).to_pandas()
    return frame_objects(labels, found[0].table("map_objects").read().to_pandas(), min_area)


def earlier_rounds(ctx: StageContext) -> dict[str, set[tuple[str, int, int]]]:
    """Frame keys labeled by each label / import input, checked to be frames these scores scored."""
    from curator.store.frames import keys_of_table

    scores = next(s for s in ctx.inputs.values() if "scores" in s.manifest.tables)
    scored_from = frames_sources(scores)
    rounds = {}
    for name, s in ctx.inputs.items():
        if "labels" not in s.manifest.tables or "map_objects" in s.manifest.tables:  # a pseudo_label input: the map's objects
            continue
        labeled_from = frames_sources(s)
        if scored_from and labeled_from and not scored_from & labeled_from:
            raise StageInputError(
                f"stage {ctx.stage_name!r}: earlier round {name!r} labeled frames of another frames table than the one "
                f"{scores.name!r} scored; frame keys only name the same frame within one table, so give {name!r} the "
                f"collect stage {scores.name!r} scored (or drop it from the inputs)"
            )
        keys = keys_of_table(s.table("labels").read(["scene_id", "episode_index", "frame_index"]))
        rounds[name] = {(k.scene_id, k.episode_index, k.frame_index) for k in keys}
    return rounds


@stage("select", params=SelectParams, outputs=("selections",), version="1", needs=("scores",), categories=follows_categories)
def select(ctx: StageContext, params: SelectParams) -> dict:
    """Choose frames to label: u > delta / entropy / disagreement rules, optional budget and frame gap."""
    scores = ctx.input_table("scores").read().to_pandas()
    scores = with_random_key(scores, ctx.unit_seed("random_key"))
    names, spread = params.resolved()
    missing = sorted({c for name in names for c in missing_columns(scores, name, spread)})
    if missing:
        raise StageInputError(f"stage {ctx.stage_name!r}: rule(s) {', '.join(params.rules)}"
                              + (" (here u spread over places)" if params.rules == ("auto",) and spread else "")
                              + f" need the scores column(s) {', '.join(missing)}, which its scores input lacks: re-run "
                              "that score stage with this curator (it writes them)")
    rules = resolve_rules(scores, names, params.u_threshold, params.entropy_threshold, params.disagreement_quantile)
    rounds = earlier_rounds(ctx)
    exclude = set().union(*rounds.values()) if rounds else set()
    candidates = len(scores) - len(exclude)
    if params.budget is not None and params.budget > candidates:
        earlier = f" ({len(exclude):,} of them labeled in earlier rounds)" if exclude else ""
        raise ValueError(f"stage {ctx.stage_name!r}, params.budget: {params.budget:,} frames asked for, but the scores input "
                         f"holds {len(scores):,} frames{earlier}, {max(candidates, 0):,} to choose from: lower budget or "
                         "collect more episodes")
    chosen = choose_frames(
        scores, rules, combine=params.combine, rank_by=params.rank_by, budget=params.budget,
        min_frame_gap=params.min_frame_gap, allow_empty=params.allow_empty, spread=spread, exclude=exclude,
        max_class_share=params.max_class_share, cover=map_objects(ctx, params.cover_min_area) if params.cover else None,
    )
    table = chosen.table
    ctx.write("selections", table)
    rule = f" {params.combine} ".join(r.description for r in rules) + (" spread over places" if spread else "")
    if params.rules == ("auto",):
        rule = f"auto at budget {params.budget} (cover below {params.auto_cover_below}): {rule}"
    summary = {"scored": len(scores), "selected": table.num_rows, "rule": rule,
               "report": f"{ctx.stage_name}: {table.num_rows:,} of {len(scores):,} frames chosen by {rule}"
                         + (f", budget {params.budget}" if params.budget is not None else "")
                         + (f", {chosen.excluded:,} labeled in earlier rounds left out" if rounds else "")}
    if chosen.covered_objects is not None:
        summary["covered_objects"] = chosen.covered_objects
        summary["report"] += f", {chosen.covered_objects:,} map objects covered first"
    if rounds:
        summary["earlier_rounds"] = {name: len(keys) for name, keys in rounds.items()}
        summary["excluded"] = chosen.excluded
    if params.max_class_share is not None:
        summary["class_cap"] = class_cap(params.max_class_share, params.budget)
        summary["capped"] = {ctx.categories.name_of(c): n for c, n in sorted(chosen.capped.items())}
        if table.num_rows < params.budget and chosen.capped:
            summary["warning"] = (f"the class cap left the budget unfilled ({table.num_rows} of {params.budget}): "
                                  f"frames passed over {summary['capped']}; raise max_class_share to fill it")
    elif params.budget is not None and table.num_rows < params.budget:
        summary["warning"] = (f"budget unfilled: {table.num_rows:,} of {params.budget:,} frames pass {rule}"
                              + (f" with min_frame_gap {params.min_frame_gap}" if params.min_frame_gap else "")
                              + "; a comparison at equal labels needs a lower threshold or more episodes")
    if table.num_rows == 0:
        summary["warning"] = "empty selection (allow_empty is set): nothing will be labeled"
    return summary
