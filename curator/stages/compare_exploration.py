"""``compare_exploration``: how many high-uncertainty frames each exploration policy gathers.

The paper's first claim is that the EITS policy *goes where the detector is confused*. This stage
measures it directly, without any labeling or fine-tuning noise: per policy (several seeds, each a
``score`` stage over episodes collected on held-out houses with the same detector), the number of
frames per episode in which some object has u = second-largest class probability above each
threshold, and the area explored per episode. Rows are reported as mean ± sample std over seeds; a
difference to the reference row counts as larger than the spread when |Δ| > std_a + std_b (rows of
one seed have no spread and are not judged).

Paired comparison. Seed k of every policy walks the same episodes (a collect stage's start poses
depend on its seed, scene and episode index, not on the policy), so the k-th score stage of a policy
is paired with the k-th of the reference, episode by episode: the mean difference over all paired
episodes, its standard error, and the mean difference per seed. Pairing removes what the start pose
and the house contribute to both walks, which is most of an episode's count; the per-seed means
show whether a gain holds across trainings (one lucky seed looks significant on its own episodes).
Episodes present in only one of the two stages are not paired; stages with no common episode are
reported as unpaired.

The paired mean difference comes with its standard error and a 95 % interval (Student's t with
n - 1 degrees of freedom over the n paired episodes). The statistics and the rendering are in
curator.exploration.compare. The report opens with its stamp: date, the commit rendering it,
config hash (the stage's cache key), CPU and the commits of the stages it measured; ``run_notes``
adds a hand-written note's text under ``## Notes``.

Writes ``exploration.md`` (the table and the comparisons), ``exploration.csv`` (one row per policy,
seed and threshold) and ``uncertain_frames.png`` (frames per episode against the threshold), each
name prefixed by ``files_prefix``.
"""

from __future__ import annotations

import pandas as pd
from pydantic import Field

from curator.exploration.compare import episode_measures, exploration_markdown, measures_of, plot, seed_row, summarize
from curator.pipeline import StageContext, StageInputError, StageParams, stage
from curator.pipeline.manifest import path_params_fingerprint
from curator.store.reports import notes_section, publish, read_notes, save_figure, stamp

class CompareExplorationParams(StageParams):
    policies: dict[str, list[str]] = Field(
        ..., description="Display name -> its score stages, one per seed (e.g. {Random: [score_random_s0, ...]})."
    )
    thresholds: list[float] = Field([0.1, 0.2, 0.25, 0.3], min_length=1, description="Values of delta to count frames with u > delta at.")
    reference: str | None = Field(None, description="Row the others are compared with (e.g. Random).")
    title: str = Field("Uncertain frames gathered per exploration policy", description="Report heading.")
    publish_dir: str | None = Field(None, description="Also copy the report, CSV and plot here (e.g. benchmarks/results).")
    files_prefix: str = Field("", pattern=r"^[A-Za-z0-9_-]*$", description="Prefix of the published files' names "
                              "(shipped_ -> shipped_exploration.md), so two studies can publish to one folder.",
                              json_schema_extra={"cache": "when_set"})
    collects: dict[str, str] = Field(
        {}, description="Score stage -> the collect stage whose frames it scored (an input too). Given for every score stage, "
                        "the report adds the distinct target objects seen per episode (ground-truth instance masks, >= 25 pixels).",
        json_schema_extra={"cache": "when_set"},
    )
    run_notes: str | None = Field(None, description="A Markdown file of hand-written notes on this run: its text goes under "
                                  "'## Notes' at the end of the report (edit this file, never the report); its content "
                                  "enters the cache key.", json_schema_extra={"cache": "when_set"})


def _objects_seen(ctx: StageContext, params: CompareExplorationParams, score_stage: str, episodes: pd.Index) -> pd.Series:
    """Distinct target objects seen per episode of ``score_stage``, from its collect stage's frames."""
    from curator.labeling.oracle import instance_categories, objects_seen

    collect = params.collects.get(score_stage)
    if collect is None or collect not in ctx.inputs:
        raise StageInputError(f"stage {ctx.stage_name!r}: params.collects must name, for score stage {score_stage!r}, "
                              f"a collect stage among the inputs (got {collect!r})")
    source = ctx.inputs[collect]
    categories = instance_categories(source.table("instances").read())
    frames = source.table("frames").iter_batches(["scene_id", "episode_index", "frame_index", "instance_ids"])
    counts = objects_seen((row for batch in frames for row in batch.to_pylist()), categories)
    return pd.Series([counts.get(k, 0) for k in episodes], index=episodes, dtype=float)


@stage("compare_exploration", params=CompareExplorationParams, outputs=(), version="3", needs=("scores",),
       fingerprint=path_params_fingerprint("run_notes"))
def compare_exploration(ctx: StageContext, params: CompareExplorationParams) -> dict:
    """Frames per episode with u > delta and area explored, per policy, mean ± std over seeds."""
    rows, walks = [], {}
    for policy, stage_names in params.policies.items():
        walks[policy] = []
        for name in stage_names:
            if name not in ctx.inputs:
                raise StageInputError(f"stage {ctx.stage_name!r}: policy {policy!r} names {name!r}, which is not among its inputs")
            scores = ctx.inputs[name].table("scores").read(
                ["scene_id", "episode_index", "u_max", "coverage_gain_m2", "label_inconsistency"]).to_pandas()
            if scores.empty:
                raise StageInputError(f"stage {ctx.stage_name!r}: score stage {name!r} has no frames")
            measures_of_episodes = episode_measures(scores, params.thresholds)
            if params.collects:
                measures_of_episodes["objects_seen"] = _objects_seen(ctx, params, name, measures_of_episodes.index)
            walks[policy].append(measures_of_episodes)
            rows.append(seed_row(policy, name, measures_of_episodes))
    policies = list(params.policies)
    if params.reference and params.reference not in params.policies:
        raise StageInputError(f"stage {ctx.stage_name!r}: reference {params.reference!r} is not one of the policies {policies}")
    notes = read_notes(params.run_notes)

    table = pd.DataFrame(rows)
    stats = summarize(table.drop(columns=["frames", "episodes"]))
    md, csv, png = (f"{params.files_prefix}{n}" for n in ("exploration.md", "exploration.csv", "uncertain_frames.png"))
    _, line = stamp(ctx.cache_key, (inp.manifest.commit for inp in ctx.inputs.values()))
    text = exploration_markdown(title=params.title, stamp=line, table=table, stats=stats, policies=policies,
                                measures=measures_of(params.thresholds, bool(params.collects)), walks=walks,
                                reference=params.reference, png=png) + notes_section(notes)

    (ctx.stage_dir / md).write_text(text)
    table.to_csv(ctx.stage_dir / csv, index=False)
    save_figure(plot(stats, policies, params.thresholds), ctx.stage_dir / png)
    if params.publish_dir:
        publish(ctx.stage_dir, (md, csv, png), params.publish_dir)
    return {"report": text, "policies": len(policies), "seeds": int(stats["n"].max())}
