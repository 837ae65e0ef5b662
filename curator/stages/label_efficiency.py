"""``label_efficiency``: AP50-versus-labels curves of every selection rule, paired with random.

Each input ``evaluate`` stage is one seed (in the order of ``evaluations``). Its metrics name the
fine-tuned models ``<rule>@<budget>`` (budgeted rows) or by a display name (the no-budget rows,
e.g. every frame with u > 0.1), plus ``Pre-trained``. Input ``select`` stages give each model's
number of labeled frames. Statistics are in curator.evaluation.curves. Writes
``label_efficiency.md`` (the tables, the targets as measured, stamped with commit, config hash
and CPU), ``label_efficiency.csv`` (one row per model and seed) and ``label_efficiency.png``
(one curve per rule, mean ± standard error over seeds, log-scaled budget axis).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import Field

from curator.provenance import code_commit
from curator.pipeline import StageContext, StageInputError, StageParams, stage
from curator.stages.report import publish
from curator.provenance import run_stamp
from curator.evaluation.curves import labels_needed, paired_differences

PRETRAINED = "Pre-trained"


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
    evaluation_seeds: list[int] | None = Field(
        None, description="The seed of each entry of evaluations (several evaluate stages of one seed, e.g. one per budget, "
        "share a seed); default: their positions.", json_schema_extra={"cache": "when_set"})
    files_prefix: str = Field("label_efficiency", pattern=r"^[A-Za-z0-9_-]+$",
                              description="Name of the three files: <prefix>.md, .csv and .png.",
                              json_schema_extra={"cache": "when_set"})

    def seed_of(self) -> list[int]:
        seeds = self.evaluation_seeds if self.evaluation_seeds is not None else list(range(len(self.evaluations)))
        if len(seeds) != len(self.evaluations):
            raise ValueError(f"evaluation_seeds has {len(seeds)} entries for {len(self.evaluations)} evaluations")
        return seeds


def points_table(metrics_per_seed: list[pd.DataFrame], params: LabelEfficiencyParams,
                 frames: dict[str, list[int]]) -> pd.DataFrame:
    """One row per (model, seed): rule, budget (NaN for no-budget rows), frames, AP50 bbox and segm."""
    rows = []
    for seed, metrics in enumerate(metrics_per_seed):
        avg = metrics[metrics.category == "average"].pivot_table(index="model", columns="task", values="ap50")
        for model, ap in avg.iterrows():
            rule, _, budget = model.partition("@")
            if budget and rule in params.rules:
                kind, budget_value = "budget", int(budget)
            elif model in params.no_budget or model == PRETRAINED:
                kind, rule, budget_value = ("pretrained" if model == PRETRAINED else "no_budget"), model, None
            else:
                continue
            counts = frames.get(model, [])
            rows.append({"model": model, "kind": kind, "rule": rule, "budget": budget_value, "seed": seed,
                         "frames": counts[seed] if seed < len(counts) else (0 if kind == "pretrained" else None),
                         "ap50_bbox": float(ap.get("bbox", np.nan)), "ap50_segm": float(ap.get("segm", np.nan))})
    return pd.DataFrame(rows)


def bootstrap_differences(ctx: StageContext, params: LabelEfficiencyParams) -> pd.DataFrame:
    """The evaluations' ap50_differences rows (evaluate v5 and later) with their seed; empty when none has them."""
    tables = []
    for name, seed in zip(params.evaluations, params.seed_of()):
        inp = ctx.inputs[name]
        if "ap50_differences" in inp.manifest.tables:
            tables.append(inp.table("ap50_differences").read().to_pandas().assign(seed=seed))
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()


def metrics_per_seed(tables: list[pd.DataFrame], seeds: list[int]) -> list[pd.DataFrame]:
    """Metrics of several evaluations per seed (e.g. one per budget) -> one table per seed, in
    seed order; a model scored by two evaluations of one seed (the pre-trained one) is kept once."""
    merged: dict[int, pd.DataFrame] = {}
    for seed, table in zip(seeds, tables):
        merged[seed] = table if seed not in merged else pd.concat([merged[seed], table[~table.model.isin(merged[seed].model)]],
                                                                  ignore_index=True)
    return [merged[s] for s in sorted(merged)]


def categories_present(metrics: pd.DataFrame) -> tuple[list[str], list[str]]:
    """(categories the evaluation set has, those it lacks), from the pre-trained model's bbox AP:
    evaluate writes NaN for a category without a single ground-truth object."""
    rows = metrics[(metrics.model == PRETRAINED) & (metrics.task == "bbox") & (metrics.category != "average")]
    return rows[rows.ap50.notna()].category.tolist(), rows[rows.ap50.isna()].category.tolist()


def _fmt(mean: float, se: float) -> str:
    return "-" if np.isnan(mean) else (f"{mean:.2f}" if np.isnan(se) else f"{mean:.2f} ± {se:.2f}")


def curve_stats(points: pd.DataFrame, reference: str) -> pd.DataFrame:
    budgeted = points[points.kind == "budget"].rename(columns={"ap50_bbox": "ap50"})
    return paired_differences(budgeted[["rule", "budget", "seed", "ap50"]], reference)


def needed_table(stats: pd.DataFrame, reference: str) -> tuple[float, dict[str, float]]:
    """Random's AP50 at the largest budget, and per rule the labels its curve needs to reach it."""
    top = stats.budget.max()
    target = float(stats[(stats.rule == reference) & (stats.budget == top)]["ap50_mean"].iloc[0])
    needed = {}
    for rule in dict.fromkeys(stats.rule):
        g = stats[stats.rule == rule].sort_values("budget")
        needed[rule] = labels_needed(g.budget.tolist(), g.ap50_mean.tolist(), target)
    return target, needed


def targets(stats: pd.DataFrame, points: pd.DataFrame, params: LabelEfficiencyParams, needed: dict[str, float]) -> list[str]:
    """The issue's three targets, each with its measured figures and a yes/no."""
    out = []
    budgets = sorted(stats.budget.unique())
    at = 100 if 100 in budgets else budgets[len(budgets) // 2]
    others = stats[(stats.budget == at) & (stats.rule != params.reference)]
    if len(others):
        best = others.sort_values("diff_mean", ascending=False).iloc[0]
        met = best.diff_mean > 2 * best.diff_se
        out.append(f"- Curves separate at {at} labels (best rule beats {params.rules.get(params.reference)} by > 2 SE of the paired "
                   f"difference): best {params.rules.get(best.rule, best.rule)} {best.diff_mean:+.2f} ± {best.diff_se:.2f} — "
                   f"{'yes' if met else 'no'}")
    top = max(budgets)
    finite = {r: n for r, n in needed.items() if r != params.reference}
    if finite:
        rule = min(finite, key=finite.get)
        met = finite[rule] <= top / 2
        shown = "never" if math.isinf(finite[rule]) else f"{finite[rule]:.0f}"
        out.append(f"- Label efficiency ≥ 2× (a rule reaches the AP50 of {params.rules.get(params.reference)} at {top} labels "
                   f"with ≤ {top // 2}): "
                   f"best {params.rules.get(rule, rule)} needs {shown} — {'yes' if met else 'no'}")
    if params.own_rule and params.paper_rule:
        own = points[(points.kind == "budget") & (points.rule.isin([params.own_rule, params.paper_rule]))]
        versus = paired_differences(own.rename(columns={"ap50_bbox": "ap50"})[["rule", "budget", "seed", "ap50"]],
                                    params.paper_rule)
        versus = versus[versus.rule == params.own_rule].sort_values("budget")
        if len(versus):
            never_worse = bool((versus.diff_mean >= -2 * versus.diff_se.fillna(0)).all())
            better_somewhere = bool((versus.diff_mean > 2 * versus.diff_se).any())
            cells = ", ".join(f"{b}: {_fmt(m, s)}" for b, m, s in zip(versus.budget, versus.diff_mean, versus.diff_se))
            out.append(f"- {params.rules.get(params.own_rule)} against {params.rules.get(params.paper_rule)} (paired, per budget: "
                       f"{cells}): never worse by more than 2 SE — {'yes' if never_worse else 'no'}; better by more than "
                       f"2 SE at one budget or more — {'yes' if better_somewhere else 'no'}")
    return out


def bootstrap_table(diffs: pd.DataFrame, params: LabelEfficiencyParams) -> str:
    """Per seed, each rule's paired difference to the reference on that seed's evaluation, with
    its bootstrap SE and 95 % interval over the evaluation set (the evaluate stage's ap50_differences)."""
    d = diffs[(diffs.task == "bbox") & (diffs.category == "average")]
    models = list(dict.fromkeys(d.model))
    unit = f"{int(d.n_units.iloc[0])} {d.unit.iloc[0]}s, {int(d.resamples.iloc[0])} resamples"
    lines = [f"### Each seed's paired difference in AP50 bbox, with its bootstrap SE and 95 % interval over the "
             f"evaluation set ({unit})\n", "| seed | " + " | ".join(models) + " |", "|---|" + "---|" * len(models)]
    for seed, g in d.groupby("seed"):
        cells = []
        for m in models:
            row = g[g.model == m]
            cells.append("-" if row.empty else f"{row['diff'].iloc[0]:+.2f} ± {row['se'].iloc[0]:.2f} "
                                                f"[{row['low'].iloc[0]:+.2f}, {row['high'].iloc[0]:+.2f}]")
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def markdown(stats: pd.DataFrame, points: pd.DataFrame, params: LabelEfficiencyParams, header: str,
             bootstrap: pd.DataFrame | None = None) -> str:
    budgets = sorted(stats.budget.unique())
    head = "| rule | " + " | ".join(str(b) for b in budgets) + " |\n|---|" + "---|" * len(budgets) + "\n"

    def grid(value: str, se: str) -> str:
        lines = []
        for rule, name in params.rules.items():
            cells = []
            for b in budgets:
                row = stats[(stats.rule == rule) & (stats.budget == b)]
                cells.append(_fmt(float(row[value].iloc[0]), float(row[se].iloc[0])) if len(row) else "-")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        return head + "\n".join(lines) + "\n"

    target, needed = needed_table(stats, params.reference)
    pre = points[points.kind == "pretrained"]["ap50_bbox"]
    parts = [header,
             f"Pre-trained: {_fmt(float(pre.mean()), float(pre.std(ddof=1) / math.sqrt(len(pre))) if len(pre) > 1 else float('nan'))} AP50 bbox.\n",
             "### AP50 bbox after fine-tuning (mean ± standard error over seeds), by label budget\n\n" + grid("ap50_mean", "ap50_se"),
             f"### Paired difference to {params.rules.get(params.reference, params.reference)} (same budget and seed)\n\n"
             + grid("diff_mean", "diff_se"),
             f"### Labels needed to reach the AP50 of {params.rules.get(params.reference)} at {max(budgets)} labels ({target:.2f})\n\n"
             "| rule | labels needed |\n|---|---|\n"
             + "\n".join(f"| {name} | {'not reached' if math.isinf(needed[r]) else f'{needed[r]:.0f}'} |"
                         for r, name in params.rules.items() if r in needed) + "\n"]
    if params.no_budget:
        nb = points[points.kind == "no_budget"].groupby("model")
        parts.append("### No budget: every frame that passes (the paper's Table III)\n\n| row | frames | AP50 bbox |\n|---|---|---|\n"
                     + "\n".join(f"| {m} | {'-' if g.frames.isna().all() else f'{g.frames.mean():.0f}'} | {_fmt(g.ap50_bbox.mean(), g.ap50_bbox.std(ddof=1) / math.sqrt(len(g)) if len(g) > 1 else float('nan'))} |"
                                 for m, g in nb) + "\n")
    budgeted = points[points.kind == "budget"]
    sd = budgeted.groupby(["rule", "budget"]).ap50_bbox.agg(lambda v: v.std(ddof=1) if len(v) > 1 else float("nan"))
    sd_rows = [f"| {name} | " + " | ".join(f"{sd.get((rule, b), float('nan')):.2f}" for b in budgets) + " |"
               for rule, name in params.rules.items()]
    parts.append("### Standard deviation of AP50 bbox over seeds (each seed: its own houses, walks, frames and "
                 "fine-tuning seed)\n\n" + head + "\n".join(sd_rows) + "\n")
    if bootstrap is not None and len(bootstrap):
        parts.append(bootstrap_table(bootstrap, params))
    parts.append("### Targets, as measured\n\n" + "\n".join(targets(stats, points, params, needed)) + "\n")
    parts.append("![AP50 against labeled frames](label_efficiency.png)\n")
    return "\n".join(parts)


def plot(stats: pd.DataFrame, points: pd.DataFrame, params: LabelEfficiencyParams, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for rule, name in params.rules.items():
        g = stats[stats.rule == rule].sort_values("budget")
        if len(g):
            ax.errorbar(g.budget, g.ap50_mean, yerr=g.ap50_se.fillna(0), marker="o", capsize=3, label=name,
                        linestyle="--" if rule == params.reference else "-")
    for model, g in points[points.kind == "no_budget"].groupby("model"):
        ax.errorbar(g.frames.mean(), g.ap50_bbox.mean(), yerr=(g.ap50_bbox.std(ddof=1) / math.sqrt(len(g))) if len(g) > 1 else 0,
                    marker="s", capsize=3, linestyle="none", label=model)
    pre = points[points.kind == "pretrained"]["ap50_bbox"]
    if len(pre):
        ax.axhline(pre.mean(), color="grey", linewidth=0.8, linestyle=":", label=PRETRAINED)
    ax.set_xscale("log")
    ax.set_xlabel("labeled frames")
    ax.set_ylabel("AP50 bbox (mean ± SE over seeds)")
    ax.set_title("AP50 against labeled frames, per selection rule")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@stage("label_efficiency", params=LabelEfficiencyParams, outputs=(), version="3", needs=("metrics",))
def label_efficiency(ctx: StageContext, params: LabelEfficiencyParams) -> dict:
    """AP50-versus-labels curves per selection rule, paired with random: tables, targets, a plot."""
    missing = [e for e in params.evaluations if e not in ctx.inputs]
    if missing:
        raise StageInputError(f"stage {ctx.stage_name!r}: evaluations {missing} are not among its inputs")
    metrics = metrics_per_seed([ctx.inputs[e].table("metrics").read().to_pandas() for e in params.evaluations], params.seed_of())
    frames = {m: [ctx.inputs[s].manifest.rows("selections") for s in sel if s in ctx.inputs] for m, sel in params.frames.items()}
    points = points_table(metrics, params, frames)
    stats = curve_stats(points, params.reference)
    if stats.empty or params.reference not in set(stats.rule):
        raise StageInputError(f"stage {ctx.stage_name!r}: no '<rule>@<budget>' models of the reference rule "
                              f"{params.reference!r} in the metrics of {params.evaluations}")
    commit = code_commit()
    present, missing = categories_present(metrics[0])
    header = (f"# {params.title}\n\n{run_stamp(ctx.cache_key, commit)}, "
              f"{len(metrics)} seed(s); AP50 in percent on the same held-out `test`-house frames for every row. "
              + (f"The evaluation set has all {len(present)} categories.\n" if not missing and present else
                 f"The evaluation set lacks {', '.join(missing) or 'per-category rows'}: its average is over "
                 f"{', '.join(present) or 'nothing'} only.\n"))
    prefix = params.files_prefix
    bootstrap = bootstrap_differences(ctx, params)
    text = markdown(stats, points, params, header, bootstrap).replace("(label_efficiency.png)", f"({prefix}.png)")
    (ctx.stage_dir / f"{prefix}.md").write_text(text)
    points.to_csv(ctx.stage_dir / f"{prefix}.csv", index=False)
    plot(stats, points, params, ctx.stage_dir / f"{prefix}.png")
    if params.publish_dir:
        publish(ctx.stage_dir, tuple(f"{prefix}{ext}" for ext in (".md", ".csv", ".png")), params.publish_dir)
    _, needed = needed_table(stats, params.reference)
    return {"seeds": len(metrics), "commit": commit,
            "labels_needed": {r: (None if math.isinf(n) else round(n, 1)) for r, n in needed.items()}}
