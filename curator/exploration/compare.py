"""Comparing exploration policies by what their walks gather: uncertain frames, area, objects.

Per policy (several seeds, each a ``score`` table over episodes collected on held-out houses with
the same detector): the number of frames per episode in which some object has u = second-largest
class probability above each threshold, and the area explored per episode. Rows are mean ± sample
std over seeds; a difference to the reference row counts as larger than the spread when
|Δ| > std_a + std_b (curator.store.reports.spread_verdict; rows of one seed are not judged).

Paired comparison. Seed k of every policy walks the same episodes (a collect stage's start poses
depend on its seed, scene and episode index, not on the policy), so the k-th score table of a
policy is paired with the k-th of the reference, episode by episode: the mean difference over all
paired episodes, its standard error, its 95 % interval (Student's t with n - 1 degrees of freedom
over the n paired episodes) and the mean difference per seed. Episodes present in only one of the
two tables are not paired; tables with no common episode are reported as unpaired.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
import scipy.stats

from curator.store.reports import new_figure, spread_verdict

MEASURE_LABELS = {"explored_m2": "m² explored/episode", "inconsistency": "label inconsistency/episode",
                  "objects_seen": "objects seen/episode"}
"""Column headings of the measures that are not frame counts."""


def _label(measure: str) -> str:
    return f"frames/episode with {measure}" if measure.startswith("u>") else MEASURE_LABELS[measure]


def measures_of(thresholds: list[float], objects_seen: bool) -> list[str]:
    """The report's columns: frames with u > each threshold, area, inconsistency (and objects seen)."""
    return [f"u>{t:g}" for t in thresholds] + ["explored_m2", "inconsistency"] + (["objects_seen"] if objects_seen else [])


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


def seed_row(policy: str, seed_stage: str, episodes: pd.DataFrame) -> dict:
    """One row of the CSV: a policy's seed, the mean of each episode measure, its episode count."""
    means = {k: float(v) for k, v in episodes.mean().items()}
    return {"policy": policy, "seed_stage": seed_stage, **means, "episodes": float(len(episodes))}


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


def exploration_markdown(*, title: str, stamp: str, table: pd.DataFrame, stats: pd.DataFrame, policies: list[str],
                         measures: list[str], walks: dict[str, list[pd.DataFrame]], reference: str | None, png: str) -> str:
    """The whole report: heading, stamp, the table of ``stats``, the differences to ``reference`` (by
    spread and paired episode by episode) and the plot's link. ``table``: the CSV's rows (seed_row)."""
    text = (f"# {title}\n\n> {stamp}\n\nPer seed: {int(table['episodes'].min())}+ episodes of "
            f"{float(table['frames'].mean()):.0f} frames on average; "
            "mean ± standard deviation over seeds.\n\n" + markdown(stats, policies, measures))
    if reference:
        text += f"\n### Differences to {reference}\n\n" + "\n".join(comparisons(stats, reference, policies, measures)) + "\n"
        text += (f"\n### Paired with {reference}, episode by episode\n\nSeed k of each policy against seed k of "
                 f"{reference} (the same start poses); mean difference ± standard error over the paired episodes.\n\n"
                 + "\n".join(paired_lines(walks, reference, measures)) + "\n")
    return text + f"\n![frames per episode against delta]({png})\n"


def plot(stats: pd.DataFrame, policies: list[str], thresholds: list[float]) -> Any:
    """Frames per episode with u > delta against delta, one curve per policy (a matplotlib figure)."""
    fig, ax = new_figure((6, 4))
    for p in policies:
        ms = [_stat(stats, p, f"u>{t:g}") for t in thresholds]
        ax.errorbar(thresholds, [m for m, _ in ms], yerr=[s for _, s in ms], marker="o", capsize=3, label=p)
    ax.set_xlabel("delta (an object's second-largest class probability u > delta)")
    ax.set_ylabel("frames per episode (mean ± std over seeds)")
    ax.set_title("High-uncertainty frames gathered on held-out houses")
    ax.legend(fontsize=8)
    return fig
