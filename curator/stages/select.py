"""``select``: choose the frames to label from ``scores`` by threshold rules, a budget and a gap.

See curator.scoring.select for the rules. An empty selection stops the pipeline here with a
message naming the rules, thresholds and the best values seen (set ``allow_empty: true`` to write
an empty ``selections`` table instead).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from curator.pipeline import StageContext, StageParams, stage
from curator.scoring.select import RuleName, resolve_rules, select_frames, with_random_key


class SelectParams(StageParams):
    rules: tuple[RuleName, ...] = Field(("u",), min_length=1, description="Rules to apply: u, entropy, disagreement, random (every frame, seeded random order).")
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
        "chosen frame shows yet, so a budget goes to distinct objects, not to many views of one (curator.scoring.select).",
        json_schema_extra={"cache": "when_set"},
    )


@stage("select", params=SelectParams, outputs=("selections",), version="1", needs=("scores",))
def select(ctx: StageContext, params: SelectParams) -> dict:
    """Choose frames to label: u > delta / entropy / disagreement rules, optional budget and frame gap."""
    scores = ctx.input_table("scores").read().to_pandas()
    scores = with_random_key(scores, ctx.unit_seed("random_key"))
    rules = resolve_rules(scores, params.rules, params.u_threshold, params.entropy_threshold, params.disagreement_quantile)
    table = select_frames(
        scores, rules, params.combine, params.rank_by, params.budget, params.min_frame_gap, params.allow_empty, params.spread
    )
    ctx.write("selections", table)
    rule = f" {params.combine} ".join(r.description for r in rules) + (" spread over places" if params.spread else "")
    summary = {"scored": len(scores), "selected": table.num_rows, "rule": rule,
               "report": f"{ctx.stage_name}: {table.num_rows:,} of {len(scores):,} frames chosen by {rule}"
                         + (f", budget {params.budget}" if params.budget is not None else "")}
    if table.num_rows == 0:
        summary["warning"] = "empty selection (allow_empty is set): nothing will be labeled"
    return summary
