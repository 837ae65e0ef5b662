"""The benchmark report: paper-shaped (Table I) AP50 tables over seeds, paired with a reference.

Each evaluation is one seed; rows are grouped by model display name across them and reported as
mean ± standard deviation (sample std, ddof=1) of AP50. A difference to the reference row counts
as larger than the spread when |mean_a - mean_b| > std_a + std_b (curator.store.reports.
spread_verdict; a row of one seed has no spread, and is not judged). Evaluations that pair their
models with the reference (evaluate's ``ap50_differences``) add a paired section: each seed's
difference on the same frames, their mean with its SE over seeds, and the seeds' bootstrap SE.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from curator.categories import CATEGORIES
from curator.store.reports import new_figure, spread_verdict
from curator.strict_model import StrictModel

COLUMNS = [*CATEGORIES, "average"]


class ReportTable(StrictModel):
    """One table of the report: its title and the methods (metrics' model names) it shows."""

    title: str
    methods: list[str]
    bbox_only: bool = False


def summarize(metrics: pd.DataFrame) -> pd.DataFrame:
    """(model, task, category) -> mean, std, n over seeds."""
    g = metrics.groupby(["model", "task", "category"])["ap50"]
    return pd.DataFrame({"mean": g.mean(), "std": g.std(ddof=1).fillna(0.0), "n": g.count()}).reset_index()


def methods_of(tables: list[ReportTable]) -> list[str]:
    """Every method the tables show, once each, in order."""
    return list(dict.fromkeys(m for t in tables for m in t.methods))


def _cell(stats: pd.DataFrame, model: str, task: str, cat: str) -> str:
    row = stats[(stats.model == model) & (stats.task == task) & (stats.category == cat)]
    if row.empty or np.isnan(row["mean"].iloc[0]):
        return "-"
    return f"{row['mean'].iloc[0]:.2f} ± {row['std'].iloc[0]:.2f}"


def _average_row(stats: pd.DataFrame, model: str, task: str = "bbox") -> pd.DataFrame:
    return stats[(stats.model == model) & (stats.task == task) & (stats.category == "average")]


def _mean_std(stats: pd.DataFrame, model: str, task: str = "bbox") -> tuple[float, float]:
    row = _average_row(stats, model, task)
    return (float(row["mean"].iloc[0]), float(row["std"].iloc[0])) if not row.empty else (float("nan"), float("nan"))


def _seeds(stats: pd.DataFrame, model: str) -> int:
    row = _average_row(stats, model)
    return int(row["n"].iloc[0]) if not row.empty else 0


def markdown_table(stats: pd.DataFrame, table: ReportTable, counts: dict[str, list[int]],
                   columns: Sequence[str] = COLUMNS) -> str:
    """One table: a row per task and method, a column per category of the run (``columns``) and the average."""
    head = "| Task | Method | Images | " + " | ".join(columns) + " |\n|" + "---|" * (len(columns) + 3) + "\n"
    lines = []
    for task in ["bbox"] if table.bbox_only else ["bbox", "segm"]:
        for m in table.methods:
            n = counts.get(m)
            imgs = f"{np.mean(n):.0f}" if n else "-"
            lines.append(f"| {task} | {m} | {imgs} | " + " | ".join(_cell(stats, m, task, c) for c in columns) + " |")
    return f"### {table.title}\n\n{head}" + "\n".join(lines) + "\n"


def comparisons(stats: pd.DataFrame, reference: str, methods: list[str]) -> list[str]:
    """One line per method: its mean minus the reference's (the paired table's sign), both spreads."""
    ref_m, ref_s = _mean_std(stats, reference)
    out = []
    for m in methods:
        if m == reference:
            continue
        mm, ms = _mean_std(stats, m)
        if np.isnan(mm) or np.isnan(ref_m):
            continue
        out.append(f"- {m} vs {reference}: {mm - ref_m:+.2f} AP50 (bbox average; spreads ±{ms:.2f} / ±{ref_s:.2f}) — "
                   + spread_verdict(ref_m, ref_s, mm, ms, _seeds(stats, reference), _seeds(stats, m)))
    return out


def paired_rows(diffs: pd.DataFrame, reference: str, methods: list[str]) -> pd.DataFrame:
    """Per method and task (category 'average'): the paired difference to ``reference`` per seed
    (each evaluation's own, on the same frames), their mean, the SE over seeds (SD / sqrt(n); NaN for
    one seed), and the mean of the seeds' bootstrap SEs."""
    mine = diffs[(diffs.reference == reference) & (diffs.category == "average") & diffs.model.isin(methods)]
    rows = []
    for (model, task), g in mine.groupby(["model", "task"], sort=False):
        d = g["diff"].to_numpy(float)
        rows.append({"model": model, "task": task, "n": len(d), "mean": float(d.mean()),
                     "se_seeds": float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan"),
                     "se_bootstrap": float(g["se"].mean()), "per_seed": [round(float(x), 2) for x in d]})
    return pd.DataFrame(rows)


def paired_markdown(rows: pd.DataFrame, reference: str, methods: list[str]) -> str:
    if rows.empty:
        return ""
    lines = [f"### Paired with {reference}\n",
             f"Each seed's evaluation pairs every model with {reference} on the same frames (bootstrap over episodes); "
             "mean over seeds ± its standard error (SD over seeds / sqrt(n)), and the seeds' mean bootstrap SE.\n",
             "| Task | Method | seeds | difference | SE over seeds | bootstrap SE | per seed |", "|---|---|---|---|---|---|---|"]
    for task in ("bbox", "segm"):
        for m in methods:
            r = rows[(rows.model == m) & (rows.task == task)]
            if r.empty:
                continue
            r = r.iloc[0]
            se = "-" if np.isnan(r["se_seeds"]) else f"{r['se_seeds']:.2f}"
            lines.append(f"| {task} | {m} | {r['n']} | {r['mean']:+.2f} | {se} | {r['se_bootstrap']:.2f} | "
                         + ", ".join(f"{x:+.2f}" for x in r["per_seed"]) + " |")
    return "\n".join(lines) + "\n"


def seeds_per_row(stats: pd.DataFrame) -> int:
    """The most seeds any row has (0 for no rows)."""
    return int(stats["n"].max()) if len(stats) else 0


def benchmark_markdown(*, title: str, stamp: str, stats: pd.DataFrame, tables: list[ReportTable],
                       counts: dict[str, list[int]], budget: int | None = None, notes: Sequence[str] = (),
                       reference: str | None = None, paired: pd.DataFrame | None = None,
                       categories: Sequence[str] = CATEGORIES) -> str:
    """The whole report: heading, stamp, notes, the tables, the differences to ``reference`` (and the
    paired section when ``paired`` rows are given) and the two plots' links; a column per category
    of ``categories`` (the run's)."""
    parts = [f"# {title}\n",
             f"{stamp}, {seeds_per_row(stats)} seed(s) per row; AP50 in percent, "
             f"mean ± standard deviation over seeds, on the same held-out `test`-house frames for every row."
             + (f" Label budget: {budget} frames per method (except Table III)." if budget else "") + "\n",
             *(f"{note}\n" for note in notes)]
    parts += [markdown_table(stats, t, counts, [*categories, "average"]) for t in tables]
    methods = methods_of(tables)
    if reference:
        parts.append("### Differences to " + reference + "\n\n" + "\n".join(comparisons(stats, reference, methods)) + "\n")
        if paired is not None:
            parts.append(paired_markdown(paired, reference, methods))
    parts.append("![AP50 per method](ap50_by_method.png)\n\n![AP50 against labeled frames](ap50_vs_images.png)\n")
    return "\n".join(parts)


def plot_methods(stats: pd.DataFrame, methods: list[str]) -> Any:
    """Bars: AP50 bbox average per method, mean ± std over seeds (a matplotlib figure)."""
    ms = [_mean_std(stats, m) for m in methods]
    fig, ax = new_figure((max(6, 0.9 * len(methods)), 4))
    ax.bar(range(len(methods)), [m for m, _ in ms], yerr=[s for _, s in ms], capsize=4, color="#4c72b0")
    ax.set_xticks(range(len(methods)), methods, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("AP50 bbox, average (mean ± std over seeds)")
    ax.set_title("AP50 per method on held-out test houses")
    return fig


def plot_vs_images(stats: pd.DataFrame, counts: dict[str, list[int]]) -> Any:
    """Points: AP50 bbox average against the labeled frames of each method (a matplotlib figure)."""
    fig, ax = new_figure((6, 4))
    for m, n in counts.items():
        mean, std = _mean_std(stats, m)
        if n and not np.isnan(mean):
            ax.errorbar(np.mean(n), mean, yerr=std, fmt="o", capsize=3)
            ax.annotate(m, (np.mean(n), mean), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("labeled frames (mean over seeds)")
    ax.set_ylabel("AP50 bbox, average")
    ax.set_title("AP50 against the number of labeled frames")
    return fig
