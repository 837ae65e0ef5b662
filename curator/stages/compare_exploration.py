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
n - 1 degrees of freedom over the n paired episodes). The report opens with its stamp: date,
commit, config hash (the stage's cache key) and CPU.

Writes ``exploration.md`` (the table and the comparisons), ``exploration.csv`` (one row per policy,
seed and threshold) and ``uncertain_frames.png`` (frames per episode against the threshold), each
name prefixed by ``files_prefix``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import scipy.stats
from pydantic import Field

from curator.pipeline import StageContext, StageInputError, StageParams, stage
from curator.provenance import code_commit
from curator.stages.report import publish, spread_verdict
from curator.provenance import run_stamp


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


MEASURE_LABELS = {"explored_m2": "m² explored/episode", "inconsistency": "label inconsistency/episode",
                  "objects_seen": "objects seen/episode"}
"""Column headings of the measures that are not frame counts."""


def _label(measure: str) -> str:
    return f"frames/episode with {measure}" if measure.startswith("u>") else MEASURE_LABELS[measure]


def episode_measures(scores: pd.DataFrame, thresholds: list[float]) -> pd.DataFrame:
    """One row per (scene_id, episode_index) of a ``scores`` table: frames with u_max > each threshold,
    m² explored, label inconsistency gained (Semantic Curiosity's reward, when the column is read), frames."""
    episodes = scores.groupby(["scene_id", "episode_index"])
    out = pd.DataFrame({f"u>{t:g}": episodes["u_max"].apply(lambda u, t=t: int((u > t).sum())) for t in thresholds})
    out["explored_m2"] = episodes["coverage_gain_m2"].sum()
    if "label_inconsistency" in scores:
        out["inconsistency"] = episodes["label_inconsistency"].sum()
    out["frames"] = episodes.size()
    return out


def paired_differences(policy: list[pd.DataFrame], reference: list[pd.DataFrame], measure: str) -> dict | None:
    """Episode-by-episode differences policy - reference, seed k paired with seed k (see the module doc).

    Returns mean, standard error (ddof=1 over all paired episodes; 0 for one), the 95 % t interval
    (n - 1 degrees of freedom; NaN for one episode), the number of paired episodes, and the mean
    difference per seed; None when no episode pairs.
    """
    diffs, per_seed = [], []
    for mine, theirs in zip(policy, reference):
        d = (mine[measure] - theirs[measure]).dropna()  # index: (scene_id, episode_index)
        if len(d):
            diffs.append(d.to_numpy(float))
            per_seed.append(float(d.mean()))
    if not diffs:
        return None
    all_d = np.concatenate(diffs)
    sem = float(all_d.std(ddof=1) / np.sqrt(len(all_d))) if len(all_d) > 1 else 0.0
    half = float(scipy.stats.t.ppf(0.975, len(all_d) - 1) * sem) if len(all_d) > 1 else float("nan")
    return {"mean": float(all_d.mean()), "sem": sem, "ci95": (float(all_d.mean()) - half, float(all_d.mean()) + half),
            "episodes": len(all_d), "per_seed": per_seed}


def paired_lines(walks: dict[str, list[pd.DataFrame]], reference: str, measures: list[str]) -> list[str]:
    """Report lines of the paired comparison of every policy with ``reference`` (walks: per policy,
    per seed, the episode measures)."""
    out = []
    for p, tables in walks.items():
        if p == reference:
            continue
        for m in measures:
            r = paired_differences(tables, walks[reference], m)
            if r is None:
                out.append(f"- {p} vs {reference}, {m}: no common episodes to pair")
                continue
            verdict = "more than 2 standard errors" if abs(r["mean"]) > 2 * r["sem"] > 0 else "within 2 standard errors"
            seeds = ", ".join(f"{d:+.1f}" for d in r["per_seed"])
            lo, hi = r["ci95"]
            out.append(f"- {p} vs {reference}, {m}: {r['mean']:+.2f} ± {r['sem']:.2f} per episode, 95 % interval "
                       f"[{lo:+.2f}, {hi:+.2f}] ({r['episodes']} paired episodes; per seed {seeds}) — {verdict}")
    return out


def summarize(rows: pd.DataFrame) -> pd.DataFrame:
    """(policy, measure) -> mean, std (ddof=1, 0 for one seed), n over seeds."""
    long = rows.melt(id_vars=["policy", "seed_stage"], var_name="measure", value_name="value")
    g = long.groupby(["policy", "measure"], sort=False)["value"]
    return pd.DataFrame({"mean": g.mean(), "std": g.std(ddof=1).fillna(0.0), "n": g.count()}).reset_index()


def _stat(stats: pd.DataFrame, policy: str, measure: str) -> tuple[float, float]:
    row = stats[(stats.policy == policy) & (stats.measure == measure)].iloc[0]
    return float(row["mean"]), float(row["std"])


def _seeds(stats: pd.DataFrame, policy: str) -> int:
    return int(stats[stats.policy == policy]["n"].max())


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


def markdown(stats: pd.DataFrame, policies: list[str], measures: list[str]) -> str:
    header = "| policy | seeds | " + " | ".join(_label(m) for m in measures) + " |"
    lines = [header, "|" + "---|" * (len(measures) + 2)]
    for p in policies:
        n = _seeds(stats, p)
        cells = [f"{m:.1f} ± {s:.1f}" for m, s in (_stat(stats, p, x) for x in measures)]
        lines.append(f"| {p} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def comparisons(stats: pd.DataFrame, reference: str, policies: list[str], measures: list[str]) -> list[str]:
    out = []
    for p in policies:
        if p == reference:
            continue
        for m in measures:
            (ma, sa), (mb, sb) = _stat(stats, p, m), _stat(stats, reference, m)
            verdict = spread_verdict(ma, sa, mb, sb, _seeds(stats, p), _seeds(stats, reference))
            out.append(f"- {p} vs {reference}, {m}: {ma - mb:+.1f} (spreads ±{sa:.1f} / ±{sb:.1f}) — {verdict}")
    return out


def plot(stats: pd.DataFrame, policies: list[str], thresholds: list[float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for p in policies:
        ms = [_stat(stats, p, f"u>{t:g}") for t in thresholds]
        ax.errorbar(thresholds, [m for m, _ in ms], yerr=[s for _, s in ms], marker="o", capsize=3, label=p)
    ax.set_xlabel("delta (an object's second-largest class probability u > delta)")
    ax.set_ylabel("frames per episode (mean ± std over seeds)")
    ax.set_title("High-uncertainty frames gathered on held-out houses")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@stage("compare_exploration", params=CompareExplorationParams, outputs=(), version="3", needs=("scores",))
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
            means = {k: float(v) for k, v in measures_of_episodes.mean().items()}
            rows.append({"policy": policy, "seed_stage": name, **means, "episodes": float(len(measures_of_episodes))})
    table = pd.DataFrame(rows)
    policies = list(params.policies)
    measures = [f"u>{t:g}" for t in params.thresholds] + ["explored_m2", "inconsistency"] + (["objects_seen"] if params.collects else [])
    stats = summarize(table.drop(columns=["frames", "episodes"]))
    episodes = int(table["episodes"].min())
    frames = float(table["frames"].mean())
    text = (f"# {params.title}\n\n> {run_stamp(ctx.cache_key, code_commit())}\n\nPer seed: {episodes}+ episodes of {frames:.0f} frames on average; "
            "mean ± standard deviation over seeds.\n\n" + markdown(stats, policies, measures))
    if params.reference:
        if params.reference not in params.policies:
            raise StageInputError(f"stage {ctx.stage_name!r}: reference {params.reference!r} is not one of the policies {policies}")
        text += f"\n### Differences to {params.reference}\n\n" + "\n".join(comparisons(stats, params.reference, policies, measures)) + "\n"
        text += (f"\n### Paired with {params.reference}, episode by episode\n\nSeed k of each policy against seed k of "
                 f"{params.reference} (the same start poses); mean difference ± standard error over the paired episodes.\n\n"
                 + "\n".join(paired_lines(walks, params.reference, measures)) + "\n")
    md, csv, png = (f"{params.files_prefix}{n}" for n in ("exploration.md", "exploration.csv", "uncertain_frames.png"))
    text += f"\n![frames per episode against delta]({png})\n"
    (ctx.stage_dir / md).write_text(text)
    table.to_csv(ctx.stage_dir / csv, index=False)
    plot(stats, policies, params.thresholds, ctx.stage_dir / png)
    if params.publish_dir:
        publish(ctx.stage_dir, (md, csv, png), params.publish_dir)
    return {"report": text, "policies": len(policies), "seeds": int(stats["n"].max())}
