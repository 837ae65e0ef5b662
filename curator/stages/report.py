"""``report``: the benchmark's Markdown report and plots from several seeds' ``metrics`` tables.

Each input ``evaluate`` stage is one seed; rows are grouped by model display name across them and
reported as mean +- standard deviation (sample std, ddof=1) of AP50. A difference to the reference
row counts as larger than the spread when |mean_a - mean_b| > std_a + std_b (a row of one seed has
no spread, and is not judged). Input ``select`` stages give the number of labeled frames per method (``images``).
Evaluations that pair their models with ``reference`` (evaluate's ``ap50_differences``) add a paired
section: each seed's difference on the same frames, their mean with its SE over seeds, and the
seeds' bootstrap SE.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import Field

from curator.provenance import code_commit, run_stamp
from curator.categories import CATEGORIES
from curator.pipeline import StageContext, StageParams, stage
from curator.strict_model import StrictModel

COLUMNS = [*CATEGORIES, "average"]


class ReportTable(StrictModel):
    """One table of the report: its title and the methods (metrics' model names) it shows."""

    title: str
    methods: list[str]
    bbox_only: bool = False


class ReportParams(StageParams):
    title: str = Field("curator benchmark", description="Report heading.")
    tables: list[ReportTable] = Field(default_factory=list, description="Tables to write: a title and method display names.")
    images: dict[str, list[str]] = Field(default_factory=dict, description="Method -> its select stage per seed (labeled-frame counts).")
    budget: int | None = Field(None, ge=1, description="The label budget, for the text.")
    reference: str | None = Field(None, description="Row the others are compared with.")
    publish_dir: str | None = Field(None, description="Also copy report.md and the plots here (e.g. benchmarks/results).")
    notes: list[str] = Field(default_factory=list, description="Paragraphs under the heading: which detector and policies "
                             "the rows used, what a row stands for.", json_schema_extra={"cache": "when_set"})


def summarize(metrics: pd.DataFrame) -> pd.DataFrame:
    """(model, task, category) -> mean, std, n over seeds."""
    g = metrics.groupby(["model", "task", "category"])["ap50"]
    return pd.DataFrame({"mean": g.mean(), "std": g.std(ddof=1).fillna(0.0), "n": g.count()}).reset_index()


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


def markdown_table(stats: pd.DataFrame, table: ReportTable, counts: dict[str, list[int]]) -> str:
    head = "| Task | Method | Images | " + " | ".join(COLUMNS) + " |\n|" + "---|" * (len(COLUMNS) + 3) + "\n"
    lines = []
    for task in ["bbox"] if table.bbox_only else ["bbox", "segm"]:
        for m in table.methods:
            n = counts.get(m)
            imgs = f"{np.mean(n):.0f}" if n else "-"
            lines.append(f"| {task} | {m} | {imgs} | " + " | ".join(_cell(stats, m, task, c) for c in COLUMNS) + " |")
    return f"### {table.title}\n\n{head}" + "\n".join(lines) + "\n"


def spread_verdict(mean_a: float, std_a: float, mean_b: float, std_b: float, seeds_a: int, seeds_b: int) -> str:
    """The comparison rule of every curator report: a difference counts when |Δ| > std_a + std_b.

    A row measured on one seed has no spread (its std is 0), so no difference to it can be judged.
    """
    if min(seeds_a, seeds_b) < 2:
        return "one seed: no spread to judge it by"
    return "larger than the spread" if abs(mean_a - mean_b) > std_a + std_b else "within the spread"


def publish(stage_dir: Path, names: tuple[str, ...], dest: str | Path) -> None:
    """Copy a report's files out of the stage folder (e.g. into benchmarks/results)."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for name in names:
        shutil.copy2(stage_dir / name, dest / name)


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


def plot_methods(stats: pd.DataFrame, methods: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ms = [_mean_std(stats, m) for m in methods]
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(methods)), 4))
    ax.bar(range(len(methods)), [m for m, _ in ms], yerr=[s for _, s in ms], capsize=4, color="#4c72b0")
    ax.set_xticks(range(len(methods)), methods, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("AP50 bbox, average (mean ± std over seeds)")
    ax.set_title("AP50 per method on held-out test houses")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_vs_images(stats: pd.DataFrame, counts: dict[str, list[int]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for m, n in counts.items():
        mean, std = _mean_std(stats, m)
        if n and not np.isnan(mean):
            ax.errorbar(np.mean(n), mean, yerr=std, fmt="o", capsize=3)
            ax.annotate(m, (np.mean(n), mean), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("labeled frames (mean over seeds)")
    ax.set_ylabel("AP50 bbox, average")
    ax.set_title("AP50 against the number of labeled frames")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@stage("report", params=ReportParams, outputs=(), version="2", needs=("metrics",))
def report(ctx: StageContext, params: ReportParams) -> dict:
    """Benchmark report: paper-shaped AP50 tables (mean ± std over seeds), comparisons, PNG plots."""
    metrics = pd.concat([t.read().to_pandas() for t in ctx.input_tables("metrics")], ignore_index=True)
    stats = summarize(metrics)
    counts: dict[str, list[int]] = {}
    for method, selects in params.images.items():
        counts[method] = [ctx.inputs[s].manifest.rows("selections") for s in selects if s in ctx.inputs]
    n_seeds = int(stats["n"].max()) if len(stats) else 0
    commit = code_commit()
    parts = [f"# {params.title}\n",
             f"{run_stamp(ctx.cache_key, commit)}, {n_seeds} seed(s) per row; AP50 in percent, "
             f"mean ± standard deviation over seeds, on the same held-out `test`-house frames for every row."
             + (f" Label budget: {params.budget} frames per method (except Table III)." if params.budget else "") + "\n",
             *(f"{note}\n" for note in params.notes)]
    for t in params.tables:
        parts.append(markdown_table(stats, t, counts))
    all_methods = list(dict.fromkeys(m for t in params.tables for m in t.methods))
    if params.reference:
        parts.append("### Differences to " + params.reference + "\n\n" + "\n".join(comparisons(stats, params.reference, all_methods)) + "\n")
        diffs = [inp.table("ap50_differences").read().to_pandas() for inp in ctx.inputs.values()
                 if "ap50_differences" in inp.manifest.tables]
        if diffs:
            paired = paired_rows(pd.concat(diffs, ignore_index=True), params.reference, all_methods)
            parts.append(paired_markdown(paired, params.reference, all_methods))
            paired.to_csv(ctx.stage_dir / "ap50_paired.csv", index=False)
    parts.append("![AP50 per method](ap50_by_method.png)\n\n![AP50 against labeled frames](ap50_vs_images.png)\n")
    text = "\n".join(parts)
    (ctx.stage_dir / "report.md").write_text(text)
    plot_methods(stats, all_methods, ctx.stage_dir / "ap50_by_method.png")
    plot_vs_images(stats, counts, ctx.stage_dir / "ap50_vs_images.png")
    stats.to_csv(ctx.stage_dir / "ap50_summary.csv", index=False)
    (ctx.stage_dir / "counts.json").write_text(json.dumps(counts, indent=2))
    if params.publish_dir:
        files = ("report.md", "ap50_by_method.png", "ap50_vs_images.png", "ap50_summary.csv", "counts.json")
        publish(ctx.stage_dir, files + (("ap50_paired.csv",) if (ctx.stage_dir / "ap50_paired.csv").exists() else ()), params.publish_dir)
    return {"report": text, "seeds": n_seeds, "commit": commit}
