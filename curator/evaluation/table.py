"""The evaluate stage's Table I: the text report (a bbox and a segm block, one row per model, AP50
per category with its bootstrap interval, then each model's paired difference to the reference)
and the rows of the ``metrics`` and ``ap50_differences`` tables."""

from __future__ import annotations

import math

from curator.categories import CATEGORIES
from curator.evaluation.ap import MEAN_KEY


def format_report(results: dict, n_images: int, n_truth: dict[str, int], notes: dict[str, str] | None = None,
                  boot=None) -> str:
    """Table I: a bbox block and a segm block, one row per model, AP50 (0-100) per category; with
    ``boot`` (curator.evaluation.intervals.BootstrapAP50) each mean's interval and the paired
    differences to the reference follow.

    Columns are as narrow as their names allow, so the table fits 80 characters with short model names.
    """
    cols = [*CATEGORIES, MEAN_KEY]
    widths = [max(len(c) + 1, 7) for c in cols]
    name_w = max([len("Method") + 2, *(len(m) + 1 for m in results)])
    header = f"{'Task':<5}{'Method':<{name_w}}" + "".join(f"{c:>{w}}" for c, w in zip(cols, widths))
    if boot is not None:
        header += "  95 % interval"
    rule = "-" * len(header)
    lines = [f"AP50 on {n_images} evaluation frames; objects: " + ", ".join(f"{c} {n_truth.get(c, 0)}" for c in CATEGORIES),
             rule, header]
    for task in ("bbox", "segm"):
        lines.append(rule)
        for i, (model, res) in enumerate(results.items()):
            cells = "".join(
                f"{'-':>{w}}" if math.isnan(res.ap50[task][c]) else f"{res.ap50[task][c]:{w}.2f}" for c, w in zip(cols, widths)
            )
            if boot is not None:
                iv = boot.ap50[model][task][MEAN_KEY]
                cells += f"  [{iv.low:.2f}, {iv.high:.2f}]" if not math.isnan(iv.low) else "  -"
            lines.append(f"{(task.capitalize() if i == 0 else ''):<5}{model:<{name_w}}{cells}")
    lines.append(rule)
    if boot is not None and boot.differences:
        lines.append(f"Paired difference to {boot.reference}, mean AP50: difference ± SE [95 % interval], "
                     f"{boot.resamples} resamples of {boot.n_units} {boot.unit}s")
        for model, diff in boot.differences.items():
            lines.append(f"  {model}: bbox {diff['bbox'][MEAN_KEY].signed()}, segm {diff['segm'][MEAN_KEY].signed()}")
        lines.append(rule)
    for model, note in (notes or {}).items():
        lines.append(f"{model}: {note}")
    return "\n".join(lines)


def reference_name(reference: str | None, models: dict[str, tuple[str, object]]) -> str:
    """The display name of the reference model (given by display name, input stage or checkpoints key;
    None: the first model). ``models``: display name -> (input stage or checkpoints key, path)."""
    if reference is None:
        return next(iter(models))
    for name, (source, _) in models.items():
        if reference in (name, source):
            return name
    raise ValueError(f"reference {reference!r} is not an evaluated model; give one of {sorted(models)} "
                     f"(or their input stages {sorted(src for src, _ in models.values())})")


def metric_rows(results: dict, boot) -> list[dict]:
    """Rows of the ``metrics`` table: AP50 per model, task and category, with the bootstrap interval when resampled."""
    rows = [row for name, res in results.items() for row in res.rows(name)]
    for row in rows:
        iv = None if boot is None else boot.ap50[row["model"]][row["task"]].get(row["category"])
        row.update({"ap50_se": _nan_none(iv.se), "ap50_low": _nan_none(iv.low), "ap50_high": _nan_none(iv.high)}
                   if iv is not None else {"ap50_se": None, "ap50_low": None, "ap50_high": None})
    return rows


def difference_rows(boot) -> list[dict]:
    """Rows of the ``ap50_differences`` table (none without resampling or with one model)."""
    if boot is None:
        return []
    return [{"model": model, "reference": boot.reference, "task": task, "category": cat, "diff": iv.value,
             "se": _nan_none(iv.se), "low": _nan_none(iv.low), "high": _nan_none(iv.high),
             "unit": boot.unit, "n_units": boot.n_units, "resamples": boot.resamples}
            for model, per_task in boot.differences.items() for task, per_cat in per_task.items()
            for cat, iv in per_cat.items() if not math.isnan(iv.value)]


def _nan_none(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def rounded(v: float) -> float | None:
    """A figure for a stage summary: two decimals, NaN as None."""
    return None if math.isnan(v) else round(v, 2)
