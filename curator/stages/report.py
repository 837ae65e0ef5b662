"""``report``: the benchmark's Markdown report and plots from several seeds' ``metrics`` tables.

Each input ``evaluate`` stage is one seed; rows are grouped by model display name across them and
reported as mean +- standard deviation (sample std, ddof=1) of AP50. A difference to the reference
row counts as larger than the spread when |mean_a - mean_b| > std_a + std_b (a row of one seed has
no spread, and is not judged). Input ``select`` stages give the number of labeled frames per method (``images``).
Evaluations that pair their models with ``reference`` (evaluate's ``ap50_differences``) add a paired
section: each seed's difference on the same frames, their mean with its SE over seeds, and the
seeds' bootstrap SE. The statistics and the rendering are in curator.evaluation.report.

The report opens with its stamp (date, the commit rendering it, config hash, CPU, the commits of
the stages it measured); ``run_notes`` adds a hand-written note's text under ``## Notes``.
"""

from __future__ import annotations

import json

import pandas as pd
from pydantic import Field

from curator.evaluation.report import (
    ReportTable,
    benchmark_markdown,
    methods_of,
    paired_rows,
    plot_methods,
    plot_vs_images,
    seeds_per_row,
    summarize,
)
from curator.pipeline import StageContext, StageParams, follows_categories, stage
from curator.pipeline.manifest import path_params_fingerprint
from curator.store.reports import notes_section, publish, read_notes, save_figure, stamp

__all__ = ["ReportParams", "ReportTable", "report"]


class ReportParams(StageParams):
    title: str = Field("curator benchmark", description="Report heading.")
    tables: list[ReportTable] = Field(default_factory=list, description="Tables to write: a title and method display names.")
    images: dict[str, list[str]] = Field(default_factory=dict, description="Method -> its select stage per seed (labeled-frame counts).")
    budget: int | None = Field(None, ge=1, description="The label budget, for the text.")
    reference: str | None = Field(None, description="Row the others are compared with.")
    publish_dir: str | None = Field(None, description="Also copy report.md and the plots here (e.g. benchmarks/results).")
    notes: list[str] = Field(default_factory=list, description="Paragraphs under the heading: which detector and policies "
                             "the rows used, what a row stands for.", json_schema_extra={"cache": "when_set"})
    run_notes: str | None = Field(None, description="A Markdown file of hand-written notes on this run: its text goes under "
                                  "'## Notes' at the end of report.md (edit this file, never the report); its content "
                                  "enters the cache key.", json_schema_extra={"cache": "when_set"})


@stage("report", params=ReportParams, outputs=(), version="2", needs=("metrics",),
       fingerprint=path_params_fingerprint("run_notes"), categories=follows_categories)
def report(ctx: StageContext, params: ReportParams) -> dict:
    """Benchmark report: paper-shaped AP50 tables (mean ± std over seeds), comparisons, PNG plots."""
    metrics = pd.concat([t.read().to_pandas() for t in ctx.input_tables("metrics")], ignore_index=True)
    counts = {method: [ctx.inputs[s].manifest.rows("selections") for s in selects if s in ctx.inputs]
              for method, selects in params.images.items()}
    diffs = [inp.table("ap50_differences").read().to_pandas() for inp in ctx.inputs.values()
             if "ap50_differences" in inp.manifest.tables]
    notes = read_notes(params.run_notes)

    stats = summarize(metrics)
    methods = methods_of(params.tables)
    paired = paired_rows(pd.concat(diffs, ignore_index=True), params.reference, methods) if params.reference and diffs else None
    commit, line = stamp(ctx.cache_key, (inp.manifest.commit for inp in ctx.inputs.values()))
    text = benchmark_markdown(title=params.title, stamp=line, stats=stats, tables=params.tables, counts=counts,
                              budget=params.budget, notes=params.notes, reference=params.reference, paired=paired,
                              categories=ctx.categories.names)
    text += notes_section(notes)

    files = ["report.md", "ap50_by_method.png", "ap50_vs_images.png", "ap50_summary.csv", "counts.json"]
    (ctx.stage_dir / "report.md").write_text(text)
    save_figure(plot_methods(stats, methods), ctx.stage_dir / "ap50_by_method.png")
    save_figure(plot_vs_images(stats, counts), ctx.stage_dir / "ap50_vs_images.png")
    stats.to_csv(ctx.stage_dir / "ap50_summary.csv", index=False)
    (ctx.stage_dir / "counts.json").write_text(json.dumps(counts, indent=2))
    if paired is not None:
        paired.to_csv(ctx.stage_dir / "ap50_paired.csv", index=False)
        files.append("ap50_paired.csv")
    if params.publish_dir:
        publish(ctx.stage_dir, files, params.publish_dir)
    return {"report": text, "seeds": seeds_per_row(stats), "commit": commit}
