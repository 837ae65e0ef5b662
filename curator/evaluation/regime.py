"""The regime report's own sections (pipelines/regime.yaml): the budget-aware ``auto`` row, the
targets of the paper's regime as measured, the fine-tune checks and every fine-tune's wall time.

``auto`` selects exactly the frames of one fixed rule at each budget (``spread`` below its
crossover, ``u`` from it on: curator.selection.rules.auto_choice), and its fine-tune would be the
same run, so its row is that rule's row, not a run of its own.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from curator.evaluation.curves import standard_error
from curator.evaluation.curves_report import PRETRAINED, _fmt

AUTO = "auto"
FIXED_RULES = ("random", "u", "spread")


def with_auto(points: pd.DataFrame, cover_below: int) -> pd.DataFrame:
    """``points`` plus rule ``auto``'s rows: at each budget, a copy of the rule auto stands for there."""
    from curator.selection.rules import auto_choice

    budgeted = points[points.kind == "budget"]
    rows = []
    for budget, cell in budgeted.groupby("budget"):
        stands_for = cell[cell.rule == auto_choice(int(budget), cover_below)]
        if len(stands_for):
            rows.append(stands_for.assign(rule=AUTO, model=f"{AUTO}@{int(budget)}"))
    return pd.concat([points, *rows], ignore_index=True) if rows else points


def _pair(points: pd.DataFrame, rule: str, budget: int, reference: str, reference_budget: int | None = None) -> np.ndarray:
    """Per seed both have: AP50 bbox of ``rule@budget`` minus ``reference@reference_budget`` (or the pre-trained model)."""
    mine = points[(points.rule == rule) & (points.budget == budget)].set_index("seed").ap50_bbox
    if reference == PRETRAINED:
        theirs = points[points.kind == "pretrained"].set_index("seed").ap50_bbox
    else:
        theirs = points[(points.rule == reference) & (points.budget == (reference_budget or budget))].set_index("seed").ap50_bbox
    seeds = sorted(set(mine.index) & set(theirs.index))
    return np.array([mine[s] - theirs[s] for s in seeds], dtype=np.float64)


def seeds_needed(se: float, seeds: int, target_se: float) -> int | None:
    """Seeds that would bring a paired SE measured as ``se`` over ``seeds`` to ``target_se`` (SE ~ 1/sqrt(n))."""
    if math.isnan(se) or seeds < 2:
        return None
    return max(seeds, math.ceil(seeds * (se / target_se) ** 2 - 1e-9))


def bootstrap_se(bootstrap: pd.DataFrame | None, model: str, reference: str) -> list[float]:
    """Each seed's bootstrap SE of AP50 bbox ``model`` − ``reference`` over the evaluation set (either
    order), once per seed: two evaluate stages of one seed can hold the same pair (u@2400 against
    random@2400 sits in the 2,400-label cell and in the EITS arm's)."""
    if bootstrap is None or bootstrap.empty:
        return []
    d = bootstrap[(bootstrap.task == "bbox") & (bootstrap.category == "average")]
    pair = d[((d.model == model) & (d.reference == reference)) | ((d.model == reference) & (d.reference == model))]
    return pair.dropna(subset=["se"]).drop_duplicates("seed").sort_values("seed").se.tolist()


def difference_target(label: str, diffs: np.ndarray, at_least: float, max_se: float | None,
                      boot_se: list[float] | None = None) -> str:
    """One target line: mean ± SE (n), per seed, each seed's bootstrap SE over the evaluation set
    where known, met or not, and the seeds a missed SE would need."""
    if len(diffs) == 0:
        return f"- {label} ≥ {at_least:+.1f}" + (f", SE ≤ {max_se}" if max_se else "") + ": not measured yet"
    mean, se = float(diffs.mean()), standard_error(diffs)
    met = mean >= at_least and (max_se is None or (not math.isnan(se) and se <= max_se))
    per_seed = ", ".join(f"{d:+.2f}" for d in diffs)
    boot = f"; bootstrap SE over the evaluation episodes {', '.join(f'{b:.2f}' for b in boot_se)}" if boot_se else ""
    seeds = f"{len(diffs)} seed" + ("" if len(diffs) == 1 else "s")
    line = (f"- {label} ≥ {at_least:+.1f}" + (f", SE ≤ {max_se}" if max_se else "")
            + f": {_fmt(mean, se)} (n = {seeds}; per seed {per_seed}{boot}) — {'met' if met else 'not met'}")
    if max_se and not met:
        need = seeds_needed(se, len(diffs), max_se)
        line += (f"; an SE of {max_se} would need about {need} seeds at this spread" if need
                 else "; one seed has no SE over seeds")
    return line


def regime_targets(points: pd.DataFrame, bootstrap: pd.DataFrame, budgets: list[int], cover_below: int) -> list[str]:
    """The regime study's targets (issue table), each with its figures and met / not met."""
    top = max(budgets)
    def boot(model: str, reference: str) -> list[float]:
        return bootstrap_se(bootstrap, model, reference)

    out = [difference_target(f"random@{top:,} − pre-trained", _pair(points, "random", top, PRETRAINED), 8.0, None,
                             boot(PRETRAINED, f"random@{top}"))]
    if 600 in budgets and 150 in budgets:
        out.append(difference_target("random@600 − random@150", _pair(points, "random", 600, "random", 150), 3.0, 0.5))
    out.append(difference_target(f"u > 0.1 best first − random at {top:,}", _pair(points, "u", top, "random"), 1.5, 0.5,
                                 boot(f"u@{top}", f"random@{top}")))
    out.append(difference_target(f"EITS walks + u best first − random-goal walks + random frames at {top:,}",
                                 _pair(points, "eits_u", top, "random"), 2.0, 0.7, boot(f"eits_u@{top}", f"random@{top}")))
    out.append(difference_target(f"(what the walk buys) EITS walks + u best first − random-goal walks + u best first at {top:,}",
                                 _pair(points, "eits_u", top, "u"), 0.0, None))
    out += convergence_lines(bootstrap, budgets)
    out += auto_lines(points, budgets, cover_below)
    return out


def convergence_lines(bootstrap: pd.DataFrame, budgets: list[int]) -> list[str]:
    """Per budget checked: each seed's AP50 at two-thirds of the steps minus at the last, within 1 bootstrap SE?"""
    if bootstrap is None or bootstrap.empty:
        return ["- Converged (AP50 at 2/3 of the steps within 1 bootstrap SE of the last): not measured yet"]
    d = bootstrap[(bootstrap.task == "bbox") & (bootstrap.category == "average") & bootstrap.model.str.startswith("two_thirds@")]
    if d.empty:
        return ["- Converged (AP50 at 2/3 of the steps within 1 bootstrap SE of the last): not measured yet"]
    lines = []
    for model, g in d.groupby("model", sort=False):
        within = bool((g["diff"].abs() <= g["se"]).all())
        cells = ", ".join(f"seed {int(s)}: {x:+.2f} ± {se:.2f}" for s, x, se in zip(g.seed, g["diff"], g["se"]))
        budget = model.partition("@")[2]
        lines.append(f"- Converged at {int(budget):,} labels (AP50 at 2/3 of the steps − at the last, within 1 bootstrap SE): "
                     f"{cells} — {'met' if within else 'not met'}")
    return lines


def auto_lines(points: pd.DataFrame, budgets: list[int], cover_below: int) -> list[str]:
    """auto against the best fixed rule at each budget (within 1 paired SE over seeds?)."""
    from curator.selection.rules import auto_choice

    cells, met_all, measured, judged = [], True, False, True
    for b in budgets:
        means = {r: points[(points.rule == r) & (points.budget == b)].ap50_bbox.mean() for r in FIXED_RULES}
        means = {r: m for r, m in means.items() if not math.isnan(m)}
        if not means:
            continue
        measured = True
        best = max(means, key=means.get)
        chosen = auto_choice(b, cover_below)
        diffs = _pair(points, chosen, b, best)
        mean, se = (float(diffs.mean()), standard_error(diffs)) if len(diffs) else (float("nan"), float("nan"))
        ok = chosen == best or (not math.isnan(se) and abs(mean) <= se)
        judged &= chosen == best or not math.isnan(se)
        met_all &= ok
        cells.append(f"{b:,}: auto = {chosen}, best {best}, {_fmt(mean, se)}")
    if not measured:
        return ["- auto within 1 paired SE of the best fixed rule at every budget: not measured yet"]
    verdict = "met" if met_all else "not met" if judged else "not judged (one seed: no SE over seeds where auto is not the best)"
    line = (f"- auto (covering picks below {cover_below:,} labels) within 1 paired SE of the best fixed rule at every budget "
            f"measured ({'; '.join(cells)}) — {verdict}")
    return [line]


def variance_split(points: pd.DataFrame, bootstrap: pd.DataFrame | None) -> str:
    """Where a cell's spread over seeds comes from, at each budget with repeated fine-tunes
    (``repeat<k>@<budget>``: random frames, the same labels, other fine-tune seeds): the fine-tune
    seed (SD within a seed's repeats, pooled), the pool (houses, walks and frames: what is left of
    the SD over seeds), and the evaluation frames (bootstrap SE of a paired difference, shared by
    every seed, so more seeds do not shrink it)."""
    repeats = points[points.rule.str.match(r"^repeat\d+$")]
    if repeats.empty:
        return ""
    lines = ["### Where the spread comes from (random frames; AP50 bbox SD, points)\n",
             ("| budget | seeds | SD over seeds | fine-tune seed (within a seed, pooled) | pool: houses, walks, frames (the rest) "
              "| evaluation frames (mean bootstrap SE of a paired difference) |"),
             "|---|---|---|---|---|---|"]
    for budget, rep in repeats.groupby("budget"):
        base = points[(points.rule == "random") & (points.budget == budget)]
        within = pd.concat([base, rep]).groupby("seed").ap50_bbox.var(ddof=1).dropna()
        ft_sd = math.sqrt(within.mean()) if len(within) else float("nan")
        total = base.ap50_bbox.std(ddof=1) if len(base) > 1 else float("nan")
        pool = math.sqrt(max(0.0, total ** 2 - ft_sd ** 2)) if not (math.isnan(total) or math.isnan(ft_sd)) else float("nan")
        boot = float("nan")
        if bootstrap is not None and len(bootstrap):
            d = bootstrap[(bootstrap.task == "bbox") & (bootstrap.category == "average")
                          & bootstrap.model.str.endswith(f"@{int(budget)}") & (bootstrap.model != f"random@{int(budget)}")]
            boot = float(d.se.mean()) if len(d) else float("nan")
        lines.append(f"| {int(budget):,} | {base.seed.nunique()} | {total:.2f} | {ft_sd:.2f} | {pool:.2f} | {boot:.2f} |")
    return "\n".join(lines) + "\n"


def per_category(metrics: list[pd.DataFrame], budgets: list[int], rules: tuple[str, ...] = FIXED_RULES) -> str:
    """AP50 bbox per category (mean over seeds) of the pre-trained model and each fixed rule at each
    budget: which categories a label budget buys, and which it does not."""
    rows = pd.concat([m.assign(seed=i) for i, m in enumerate(metrics)], ignore_index=True)
    rows = rows[(rows.task == "bbox")]
    models = [PRETRAINED, *[f"{r}@{b}" for b in budgets for r in rules]]
    table = rows[rows.model.isin(models)].pivot_table(index="model", columns="category", values="ap50", aggfunc="mean")
    if table.empty:
        return ""
    from curator.categories import CATEGORIES

    columns = [c for c in (*CATEGORIES, "average") if c in table.columns]
    lines = ["### AP50 bbox per category (mean over seeds)\n", "| model | " + " | ".join(columns) + " |",
             "|---|" + "---|" * len(columns)]
    for model in (m for m in models if m in table.index):
        lines.append(f"| {model} | " + " | ".join("-" if pd.isna(table.loc[model, c]) else f"{table.loc[model, c]:.2f}"
                                                 for c in columns) + " |")
    return "\n".join(lines) + "\n"


def finetune_times(rows: pd.DataFrame) -> str:
    """The fine-tunes' wall time, epochs and steps: ``rows`` (model, seed, seconds, epochs, steps, frames)."""
    if rows.empty:
        return ""
    lines = ["### Every fine-tune: labeled frames, epochs, steps and wall time\n",
             "| model | seed | labeled frames | epochs | steps | wall time (s) |",
             "|---|---|---|---|---|---|"]
    for r in rows.sort_values(["model", "seed"]).itertuples():
        lines.append(f"| {r.model} | {int(r.seed)} | {int(r.frames):,} | {int(r.epochs)} | {int(r.steps):,} | {r.seconds:,.0f} |")
    return "\n".join(lines) + "\n"
