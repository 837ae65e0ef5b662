"""``label_efficiency``: AP50-versus-labels curves of every selection rule, paired with random.

Each input ``evaluate`` stage is one seed (in the order of ``evaluations``). Its metrics name the
fine-tuned models ``<rule>@<budget>`` (budgeted rows) or by a display name (the no-budget rows,
e.g. every frame with u > 0.1), plus ``Pre-trained``. Input ``select`` stages give each model's
number of labeled frames. Statistics are in curator.evaluation.curves, the rendering in
curator.evaluation.curves_report. Writes ``label_efficiency.md`` (the tables, the targets as
measured, stamped with the commit rendering it, config hash, CPU and the commits of the stages it
measured; ``run_notes`` adds a hand-written note's text under ``## Notes``),
``label_efficiency.csv`` (one row per model and seed) and ``label_efficiency.png`` (one curve per
rule, mean ± standard error over seeds, log-scaled budget axis).
"""

from __future__ import annotations

import math
from typing import Literal

import pandas as pd
from pydantic import Field

from curator.evaluation.curves_report import (
    CurveSpec,
    categories_present,
    curve_stats,
    header,
    map_labels_table,
    markdown,
    metrics_per_seed,
    needed_table,
    plot,
    points_table,
)
from curator.pipeline import StageContext, StageInputError, StageParams, follows_categories, stage
from curator.pipeline.manifest import path_params_fingerprint
from curator.store.reports import notes_section, publish, read_notes, save_figure, stamp


class LabelEfficiencyParams(StageParams):
    title: str = Field("What a label buys", description="Report heading.")
    evaluations: list[str] = Field(min_length=1, description="The evaluate stage of each seed, in seed order.")
    rules: dict[str, str] = Field(min_length=1, description="Rule key -> display name; models are named '<key>@<budget>'.")
    budgets: list[int] = Field(min_length=1, description="Label budgets, frames.")
    reference: str = Field("random", description="The rule every other is paired with.")
    paper_rule: str | None = Field("u", description="The paper's hard-sample rule, for the targets.")
    own_rule: str | None = Field("spread", description="curator's own rule, for the targets.")
    no_budget: list[str] = Field(default_factory=list, description="Display names of the no-budget rows (e.g. 'u > 0.1, all').")
    frames: dict[str, list[str]] = Field(default_factory=dict, description="Model name -> its select stage per seed (labeled frames).")
    publish_dir: str | None = Field(None, description="Also copy the three files here (e.g. benchmarks/results).")
    finetunes: dict[str, list[str]] = Field(
        default_factory=dict, description="Model name -> its finetune stage per seed (inputs too): the report lists each one's "
        "wall time, epochs and steps.", json_schema_extra={"cache": "when_set"})
    targets: Literal["selection", "regime"] = Field(
        "selection", description="Which targets the report checks: 'selection' (curves separate at the middle budget, 2x label "
        "efficiency, curator's rule against the paper's) or 'regime' (pipelines/regime.yaml: random's gain at the largest "
        "budget, 600 against 150, u best first and the EITS walks against random at the largest, the fine-tune's convergence, "
        "auto against the best fixed rule).", json_schema_extra={"cache": "when_set"})
    evaluation_seeds: list[int] | None = Field(
        None, description="The seed of each entry of evaluations (several evaluate stages of one seed, e.g. one per budget, "
        "share a seed); default: their positions.", json_schema_extra={"cache": "when_set"})
    files_prefix: str = Field("label_efficiency", pattern=r"^[A-Za-z0-9_-]+$",
                              description="Name of the three files: <prefix>.md, .csv and .png.",
                              json_schema_extra={"cache": "when_set"})
    auto_cover_below: int | None = Field(
        None, ge=1, description="targets 'regime': the crossover of the auto row (default: the select stage's, "
        "curator.selection.rules.AUTO_COVER_BELOW).", json_schema_extra={"cache": "when_set"})
    map_labels: dict[str, int] = Field(
        default_factory=dict, description="pseudo_label stages (inputs too) -> their seed: the report tabulates their map labels' "
        "precision and recall by object confidence, where the frames had ground truth.", json_schema_extra={"cache": "when_set"})
    map_min_confidence: float | None = Field(
        None, gt=0, le=1, description="The object confidence the stacked fine-tunes keep (their min_confidence): the map "
        "labels' target line is read there.", json_schema_extra={"cache": "when_set"})
    run_notes: str | None = Field(None, description="A Markdown file of hand-written notes on this run: its text goes under "
                                  "'## Notes' at the end of <prefix>.md (edit this file, never the report); its content "
                                  "enters the cache key.", json_schema_extra={"cache": "when_set"})

    def seed_of(self) -> list[int]:
        seeds = self.evaluation_seeds if self.evaluation_seeds is not None else list(range(len(self.evaluations)))
        if len(seeds) != len(self.evaluations):
            raise ValueError(f"evaluation_seeds has {len(seeds)} entries for {len(self.evaluations)} evaluations")
        return seeds


def bootstrap_differences(ctx: StageContext, params: LabelEfficiencyParams) -> pd.DataFrame:
    """The evaluations' ap50_differences rows (evaluate v5 and later) with their seed, one per pair
    and seed: two evaluate stages of a seed can score the same pair (the regime's u@2400 against
    random@2400 is in its 2,400-label cell and its EITS arm), and a pair counts once in every
    table and mean. Empty when none has them."""
    tables = []
    for name, seed in zip(params.evaluations, params.seed_of()):
        inp = ctx.inputs[name]
        if "ap50_differences" in inp.manifest.tables:
            tables.append(inp.table("ap50_differences").read().to_pandas().assign(seed=seed))
    if not tables:
        return pd.DataFrame()
    rows = pd.concat(tables, ignore_index=True)
    return rows.drop_duplicates(["seed", "model", "reference", "task", "category"], ignore_index=True)


def finetune_rows(ctx: StageContext, finetunes: dict[str, list[str]]) -> pd.DataFrame:
    """Per model and seed (position): labeled frames, epochs, steps and wall time of its finetune stage."""
    rows = []
    for model, names in finetunes.items():
        for seed, name in enumerate(names):
            if name in ctx.inputs:
                m = ctx.inputs[name].manifest
                rows.append({"model": model, "seed": seed, "seconds": m.seconds, "epochs": m.summary.get("epochs_run", 0),
                             "steps": m.summary.get("steps", 0), "frames": m.summary.get("labeled_frames", 0)})
    return pd.DataFrame(rows)


def regime_sections(ctx: StageContext, params: LabelEfficiencyParams, spec: CurveSpec, points: pd.DataFrame,
                    bootstrap: pd.DataFrame, metrics: list[pd.DataFrame]) -> tuple[CurveSpec, pd.DataFrame, list[str], list[str]]:
    """targets 'regime': the auto row added, the regime's targets, the fine-tunes' times (curator.evaluation.regime)."""
    from dataclasses import replace

    from curator.evaluation.regime import AUTO, finetune_times, per_category, regime_targets, variance_split, with_auto
    from curator.selection.rules import AUTO_COVER_BELOW

    cover = params.auto_cover_below or AUTO_COVER_BELOW
    spec = replace(spec, rules={**spec.rules, AUTO: f"auto: spread below {cover:,}, u best first from it (same frames)"})
    points = with_auto(points, cover)
    extra = [per_category(metrics, params.budgets), variance_split(points, bootstrap),
             finetune_times(finetune_rows(ctx, params.finetunes))]
    return spec, points, regime_targets(points, bootstrap, params.budgets, cover), [e for e in extra if e]


# version 4: the regime targets list each seed's bootstrap SE of a pair once
# version 5: a pair two evaluate stages of a seed both score counts once everywhere (bootstrap_differences)
@stage("label_efficiency", params=LabelEfficiencyParams, outputs=(), version="5", needs=("metrics",),
       fingerprint=path_params_fingerprint("run_notes"), categories=follows_categories)
def label_efficiency(ctx: StageContext, params: LabelEfficiencyParams) -> dict:
    """AP50-versus-labels curves per selection rule, paired with random: tables, targets, a plot."""
    missing = [e for e in params.evaluations if e not in ctx.inputs]
    if missing:
        raise StageInputError(f"stage {ctx.stage_name!r}: evaluations {missing} are not among its inputs")
    metrics = metrics_per_seed([ctx.inputs[e].table("metrics").read().to_pandas() for e in params.evaluations], params.seed_of())
    frames = {m: [ctx.inputs[s].manifest.rows("selections") for s in sel if s in ctx.inputs] for m, sel in params.frames.items()}
    bootstrap = bootstrap_differences(ctx, params)

    spec = CurveSpec(rules=params.rules, reference=params.reference, no_budget=params.no_budget,
                     paper_rule=params.paper_rule, own_rule=params.own_rule)
    points = points_table(metrics, spec, frames)
    target_lines, extra = None, []
    if params.targets == "regime":
        spec, points, target_lines, extra = regime_sections(ctx, params, spec, points, bootstrap, metrics)
    if params.map_labels:
        rows = [{"stage": n, "seed": seed, **ctx.inputs[n].manifest.summary} for n, seed in params.map_labels.items()]
        extra.append(map_labels_table(rows, params.map_min_confidence))
    stats = curve_stats(points, params.reference)
    if stats.empty or params.reference not in set(stats.rule):
        raise StageInputError(f"stage {ctx.stage_name!r}: no '<rule>@<budget>' models of the reference rule "
                              f"{params.reference!r} in the metrics of {params.evaluations}")
    notes = read_notes(params.run_notes)
    commit, line = stamp(ctx.cache_key, (inp.manifest.commit for inp in ctx.inputs.values()))
    prefix = params.files_prefix
    text = markdown(stats, points, spec, header(params.title, line, len(metrics), *categories_present(metrics[0])),
                    bootstrap, png=f"{prefix}.png", target_lines=target_lines, extra=extra) + notes_section(notes)

    (ctx.stage_dir / f"{prefix}.md").write_text(text)
    points.to_csv(ctx.stage_dir / f"{prefix}.csv", index=False)
    save_figure(plot(stats, points, spec), ctx.stage_dir / f"{prefix}.png")
    if params.publish_dir:
        publish(ctx.stage_dir, tuple(f"{prefix}{ext}" for ext in (".md", ".csv", ".png")), params.publish_dir)
    _, needed = needed_table(stats, params.reference)
    return {"seeds": len(metrics), "commit": commit,
            "labels_needed": {r: (None if math.isinf(n) else round(n, 1)) for r, n in needed.items()}}
