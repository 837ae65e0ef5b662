"""The label-efficiency report: AP50-versus-labels curves of every selection rule, paired with the
reference rule (random frames), as Markdown tables, the targets as measured, a CSV and a plot.

Each seed's metrics name the fine-tuned models ``<rule>@<budget>`` (budgeted rows) or by a display
name (the no-budget rows, e.g. every frame with u > 0.1), plus ``Pre-trained``. The statistics
(paired differences, labels needed) are curator.evaluation.curves'.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from curator.evaluation.curves import labels_needed, paired_differences
from curator.store.reports import new_figure

PRETRAINED = "Pre-trained"


@dataclass(frozen=True)
class CurveSpec:
    """What the report shows: rule key -> display name (models '<key>@<budget>'), the rule every
    other is paired with, the no-budget rows' names, and the two rules the targets compare."""

    rules: dict[str, str]
    reference: str = "random"
    no_budget: Sequence[str] = ()
    paper_rule: str | None = None
    own_rule: str | None = None


def points_table(metrics_per_seed: list[pd.DataFrame], spec: CurveSpec, frames: dict[str, list[int]]) -> pd.DataFrame:
    """One row per (model, seed): rule, budget (NaN for no-budget rows), frames, AP50 bbox and segm."""
    rows = []
    for seed, metrics in enumerate(metrics_per_seed):
        avg = metrics[metrics.category == "average"].pivot_table(index="model", columns="task", values="ap50")
        for model, ap in avg.iterrows():
            rule, _, budget = model.partition("@")
            if budget and rule in spec.rules:
                kind, budget_value = "budget", int(budget)
            elif model in spec.no_budget or model == PRETRAINED:
                kind, rule, budget_value = ("pretrained" if model == PRETRAINED else "no_budget"), model, None
            else:
                continue
            counts = frames.get(model, [])
            rows.append({"model": model, "kind": kind, "rule": rule, "budget": budget_value, "seed": seed,
                         "frames": counts[seed] if seed < len(counts) else (0 if kind == "pretrained" else None),
                         "ap50_bbox": float(ap.get("bbox", np.nan)), "ap50_segm": float(ap.get("segm", np.nan))})
    return pd.DataFrame(rows)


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


def _se(values: pd.Series) -> float:
    return float(values.std(ddof=1) / math.sqrt(len(values))) if len(values) > 1 else float("nan")


def curve_stats(points: pd.DataFrame, reference: str) -> pd.DataFrame:
    """The budgeted rows' curves: per (rule, budget), AP50 bbox and its paired difference to ``reference``."""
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


def targets(stats: pd.DataFrame, points: pd.DataFrame, spec: CurveSpec, needed: dict[str, float]) -> list[str]:
    """The issue's three targets, each with its measured figures and a yes/no."""
    out = []
    budgets = sorted(stats.budget.unique())
    at = 100 if 100 in budgets else budgets[len(budgets) // 2]
    others = stats[(stats.budget == at) & (stats.rule != spec.reference)]
    if len(others):
        best = others.sort_values("diff_mean", ascending=False).iloc[0]
        met = best.diff_mean > 2 * best.diff_se
        out.append(f"- Curves separate at {at} labels (best rule beats {spec.rules.get(spec.reference)} by > 2 SE of the paired "
                   f"difference): best {spec.rules.get(best.rule, best.rule)} {best.diff_mean:+.2f} ± {best.diff_se:.2f} — "
                   f"{'yes' if met else 'no'}")
    top = max(budgets)
    finite = {r: n for r, n in needed.items() if r != spec.reference}
    if finite:
        rule = min(finite, key=finite.get)
        met = finite[rule] <= top / 2
        shown = "never" if math.isinf(finite[rule]) else f"{finite[rule]:.0f}"
        out.append(f"- Label efficiency ≥ 2× (a rule reaches the AP50 of {spec.rules.get(spec.reference)} at {top} labels "
                   f"with ≤ {top // 2}): "
                   f"best {spec.rules.get(rule, rule)} needs {shown} — {'yes' if met else 'no'}")
    if spec.own_rule and spec.paper_rule:
        own = points[(points.kind == "budget") & (points.rule.isin([spec.own_rule, spec.paper_rule]))]
        versus = paired_differences(own.rename(columns={"ap50_bbox": "ap50"})[["rule", "budget", "seed", "ap50"]],
                                    spec.paper_rule)
        versus = versus[versus.rule == spec.own_rule].sort_values("budget")
        if len(versus):
            never_worse = bool((versus.diff_mean >= -2 * versus.diff_se.fillna(0)).all())
            better_somewhere = bool((versus.diff_mean > 2 * versus.diff_se).any())
            cells = ", ".join(f"{b}: {_fmt(m, s)}" for b, m, s in zip(versus.budget, versus.diff_mean, versus.diff_se))
            out.append(f"- {spec.rules.get(spec.own_rule)} against {spec.rules.get(spec.paper_rule)} (paired, per budget: "
                       f"{cells}): never worse by more than 2 SE — {'yes' if never_worse else 'no'}; better by more than "
                       f"2 SE at one budget or more — {'yes' if better_somewhere else 'no'}")
    return out


def bootstrap_table(diffs: pd.DataFrame) -> str:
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


def header(title: str, stamp: str, seeds: int, present: list[str], missing: list[str]) -> str:
    """The report's heading, stamp, seed count and which categories the evaluation set has."""
    return (f"# {title}\n\n{stamp}, "
            f"{seeds} seed(s); AP50 in percent on the same held-out `test`-house frames for every row. "
            + (f"The evaluation set has all {len(present)} categories.\n" if not missing and present else
               f"The evaluation set lacks {', '.join(missing) or 'per-category rows'}: its average is over "
               f"{', '.join(present) or 'nothing'} only.\n"))


def markdown(stats: pd.DataFrame, points: pd.DataFrame, spec: CurveSpec, header: str,
             bootstrap: pd.DataFrame | None = None, png: str = "label_efficiency.png",
             target_lines: list[str] | None = None, extra: Sequence[str] = ()) -> str:
    """The whole report under ``header``: the curves and paired differences by budget, the labels
    needed, the no-budget rows, the spread over seeds, each seed's bootstrap, the targets
    (``target_lines``; default: the selection study's), ``extra`` sections, the plot's link."""
    budgets = sorted(stats.budget.unique())
    head = "| rule | " + " | ".join(str(b) for b in budgets) + " |\n|---|" + "---|" * len(budgets) + "\n"

    def grid(value: str, se: str) -> str:
        lines = []
        for rule, name in spec.rules.items():
            cells = []
            for b in budgets:
                row = stats[(stats.rule == rule) & (stats.budget == b)]
                cells.append(_fmt(float(row[value].iloc[0]), float(row[se].iloc[0])) if len(row) else "-")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        return head + "\n".join(lines) + "\n"

    target, needed = needed_table(stats, spec.reference)
    pre = points[points.kind == "pretrained"]["ap50_bbox"]
    parts = [header,
             f"Pre-trained: {_fmt(float(pre.mean()), _se(pre))} AP50 bbox.\n",
             "### AP50 bbox after fine-tuning (mean ± standard error over seeds), by label budget\n\n" + grid("ap50_mean", "ap50_se"),
             f"### Paired difference to {spec.rules.get(spec.reference, spec.reference)} (same budget and seed)\n\n"
             + grid("diff_mean", "diff_se"),
             f"### Labels needed to reach the AP50 of {spec.rules.get(spec.reference)} at {max(budgets)} labels ({target:.2f})\n\n"
             "| rule | labels needed |\n|---|---|\n"
             + "\n".join(f"| {name} | {'not reached' if math.isinf(needed[r]) else f'{needed[r]:.0f}'} |"
                         for r, name in spec.rules.items() if r in needed) + "\n"]
    if spec.no_budget:
        nb = points[points.kind == "no_budget"].groupby("model")
        parts.append("### No budget: every frame that passes (the paper's Table III)\n\n| row | frames | AP50 bbox |\n|---|---|---|\n"
                     + "\n".join(f"| {m} | {'-' if g.frames.isna().all() else f'{g.frames.mean():.0f}'} | "
                                 f"{_fmt(g.ap50_bbox.mean(), _se(g.ap50_bbox))} |" for m, g in nb) + "\n")
    budgeted = points[points.kind == "budget"]
    sd = budgeted.groupby(["rule", "budget"]).ap50_bbox.agg(lambda v: v.std(ddof=1) if len(v) > 1 else float("nan"))
    sd_rows = [f"| {name} | " + " | ".join(_fmt(sd.get((rule, b), float("nan")), float("nan")) for b in budgets) + " |"
               for rule, name in spec.rules.items()]
    parts.append("### Standard deviation of AP50 bbox over seeds (each seed: its own houses, walks, frames and "
                 "fine-tuning seed)\n\n" + head + "\n".join(sd_rows) + "\n")
    if bootstrap is not None and len(bootstrap):
        parts.append(bootstrap_table(bootstrap))
    lines = target_lines if target_lines is not None else targets(stats, points, spec, needed)
    parts.append("### Targets, as measured\n\n" + "\n".join(lines) + "\n")
    parts.extend(extra)
    parts.append(f"![AP50 against labeled frames]({png})\n")
    return "\n".join(parts)


def plot(stats: pd.DataFrame, points: pd.DataFrame, spec: CurveSpec) -> Any:
    """One curve per rule (mean ± SE over seeds, log-scaled budget axis), the no-budget rows as
    points and the pre-trained AP50 as a line (a matplotlib figure)."""
    fig, ax = new_figure((7, 4.5))
    for rule, name in spec.rules.items():
        g = stats[stats.rule == rule].sort_values("budget")
        if len(g):
            ax.errorbar(g.budget, g.ap50_mean, yerr=g.ap50_se.fillna(0), marker="o", capsize=3, label=name,
                        linestyle="--" if rule == spec.reference else "-")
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
    return fig


MAP_LABEL_TARGET = (0.8, 0.4)
"""(precision, recall) the kept map labels should reach against the simulator's ground truth."""


def map_labels_table(rows: list[dict[str, Any]], kept: float | None) -> str:
    """Map labels' precision and recall by object-confidence floor: ``rows`` (stage, seed, and a
    pseudo_label summary's ``quality_by_confidence`` entries); ``kept``, the floor the fine-tunes
    keep, gets the target line. Empty when no row has ground truth."""
    rows = [r for r in rows if r.get("quality_by_confidence")]
    if not rows:
        return ""
    floors = [q["min_confidence"] for q in rows[0]["quality_by_confidence"]]
    lines = ["### Map labels against the simulator's ground truth (IoU 0.5), by the object confidence kept\n",
             ("Precision / recall of every map label of the pool whose 3D object is at least that confident "
              "(a stacked fine-tune uses them only on frames no person labeled); each cell: precision / recall (labels).\n"),
             "| stage | seed | " + " | ".join(f"≥ {f:g}" for f in floors) + " |", "|---|---|" + "---|" * len(floors)]
    for r in rows:
        by = {q["min_confidence"]: q for q in r["quality_by_confidence"]}
        cells = [f"{by[f]['precision'] if by[f]['precision'] is not None else '-'} / {by[f]['recall']} ({by[f]['labels']:,})"
                 for f in floors]
        lines.append(f"| {r['stage']} | {r['seed']} | " + " | ".join(cells) + " |")
    if kept is not None and kept in floors:
        want_p, want_r = MAP_LABEL_TARGET
        got = [{q["min_confidence"]: q for q in r["quality_by_confidence"]}[kept] for r in rows]
        met = all((q["precision"] or 0) >= want_p and (q["recall"] or 0) >= want_r for q in got)
        lines.append(f"\n- kept map labels (confidence ≥ {kept:g}): precision ≥ {want_p} at recall ≥ {want_r} in every stage: "
                     + ", ".join(f"{q['precision']} at {q['recall']}" for q in got) + f" — {'met' if met else 'not met'}")
    return "\n".join(lines) + "\n"
