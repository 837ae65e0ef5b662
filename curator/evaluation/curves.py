"""Label-efficiency curves: AP50 against the number of labeled frames, per selection rule.

Every rule is paired with the reference rule (random frames) at the same budget and seed: the
two fine-tunings start from the same model, see the same trajectories and differ only in which
frames were labeled, so the paired difference cancels what a seed shares (the fine-tuning draw,
the pool). Its mean and standard error over seeds say whether a rule beats random; a curve's
*labels needed* is the budget at which its mean AP50 reaches the reference's AP50 at the largest
budget, interpolated linearly in log(budget) between the two budgets around the crossing.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd


def standard_error(values: np.ndarray) -> float:
    """Sample standard deviation / sqrt(n); NaN for fewer than two values."""
    values = np.asarray(values, dtype=np.float64)
    return float(values.std(ddof=1) / math.sqrt(len(values))) if len(values) >= 2 else float("nan")


def paired_differences(points: pd.DataFrame, reference: str) -> pd.DataFrame:
    """``points`` (rule, budget, seed, ap50) -> per (rule, budget): seeds, mean, se of AP50, and
    the mean and se of ``ap50 - reference's ap50`` over the seeds both have."""
    ref = points[points.rule == reference].set_index(["budget", "seed"])["ap50"]
    rows = []
    for (rule, budget), g in points.groupby(["rule", "budget"], sort=False):
        ap = g["ap50"].to_numpy(dtype=np.float64)
        keys = [(budget, s) for s in g["seed"] if (budget, s) in ref.index]
        diff = np.array([float(g[g.seed == s]["ap50"].iloc[0]) - float(ref.loc[(budget, s)]) for _, s in keys])
        rows.append({"rule": rule, "budget": int(budget), "seeds": len(ap), "ap50_mean": float(ap.mean()),
                     "ap50_se": standard_error(ap), "paired_seeds": len(diff),
                     "diff_mean": float(diff.mean()) if len(diff) else float("nan"),
                     "diff_se": standard_error(diff)})
    return pd.DataFrame(rows)


def labels_needed(budgets: list[int], means: list[float], target: float) -> float:
    """Smallest budget at which the curve reaches ``target``, interpolated in log(budget).

    The curve is taken as it was measured (not made monotone): the first crossing counts. Returns
    the first budget when it already reaches the target and ``inf`` when no budget does.
    """
    order = np.argsort(budgets)
    b = np.asarray(budgets, dtype=np.float64)[order]
    m = np.asarray(means, dtype=np.float64)[order]
    if m[0] >= target:
        return float(b[0])
    for i in range(1, len(b)):
        if m[i] >= target:
            t = (target - m[i - 1]) / (m[i] - m[i - 1])
            return float(math.exp(math.log(b[i - 1]) + t * (math.log(b[i]) - math.log(b[i - 1]))))
    return math.inf
