"""The evaluate stage's Table I: the text report (a bbox and a segm block, one row per model, AP50
per category with its bootstrap interval, then each model's paired difference to the reference)
and the rows of the ``metrics`` and ``ap50_differences`` tables."""

from __future__ import annotations

import math

from curator.evaluation.ap import MEAN_KEY

SHORT = {"potted_plant": "plant", MEAN_KEY: "mean"}
"""Column labels of the text table (the category names elsewhere stay whole)."""
WIDTH = 80


def verdict(model: str, reference: str, diff) -> str:
    """One line in words: does the paired difference's 95 % interval exclude 0?"""
    words = ("its 95 % interval excludes 0" if diff.excludes_zero else "its 95 % interval holds 0: it cannot be told from 0 "
             "on this evaluation set")
    return f"{model} − {reference}: bbox {diff.value:+.2f} [{diff.low:+.2f}, {diff.high:+.2f}], {words}"


def _count(n: int, unit: str) -> str:
    return f"{n} {unit}{'' if n == 1 else 's'}"


def _two_tasks(model: str, bbox: str, segm: str) -> list[str]:
    """``  model: bbox ..., segm ...`` on one line, or segm on the next where one would pass 80 columns."""
    line = f"  {model}: bbox {bbox}, segm {segm}"
    return [line] if len(line) <= WIDTH else [f"  {model}: bbox {bbox},", f"    segm {segm}"]


def _wrapped(text: str, indent: str = "    ") -> list[str]:
    import textwrap

    return textwrap.wrap(text, WIDTH, subsequent_indent=indent, break_on_hyphens=False) or [""]


def _column_blocks(widths: list[int], room: int) -> list[list[int]]:
    """Column indices in blocks of at most ``room`` characters (one block when they fit): a run
    with many categories prints its table in several bands instead of wrapping every row."""
    blocks, current, used = [], [], 0
    for j, w in enumerate(widths):
        if current and used + w > room:
            blocks.append(current)
            current, used = [], 0
        current.append(j)
        used += w
    return [*blocks, current]


def format_report(results: dict, n_images: int, n_truth: dict[str, int], notes: dict[str, str] | None = None,
                  boot=None) -> str:
    """Table I in 80 columns: a bbox and a segm block, one row per model, AP50 (0-100) per category
    (the results', in id order; more than fit in 80 columns go in further bands) and their mean;
    with ``boot`` (curator.evaluation.intervals.BootstrapAP50) each mean's 95 % interval, the
    paired differences to the reference (± the bootstrap standard error, brackets the 95 %
    percentile interval) and a verdict line per model, then the notes (model, training data)."""
    names = [c for c in next(iter(results.values())).ap50["bbox"] if c != MEAN_KEY]
    cols = [*names, MEAN_KEY]
    labels = [SHORT.get(c, c) for c in cols]
    widths = [max(len(label) + 1, 7) for label in labels]
    name_w = max([len("AP50 bbox") + 1, *(len(m) + 1 for m in results)])
    rule = "-" * min(name_w + sum(widths), max(WIDTH, name_w + max(widths)))
    unit = f" ({_count(boot.n_units, boot.unit)})" if boot is not None and boot.unit == "episode" else ""
    lines = [f"AP50 on {n_images} evaluation frames{unit}", *_wrapped(
        "objects: " + ", ".join(f"{c} {n_truth.get(c, 0)}" for c in names))]
    for task in ("bbox", "segm"):
        for block in _column_blocks(widths, WIDTH - name_w):
            lines += [rule, f"{'AP50 ' + task:<{name_w}}" + "".join(f"{labels[j]:>{widths[j]}}" for j in block)]
            for model, res in results.items():
                cells = "".join(f"{'-':>{widths[j]}}" if math.isnan(v := res.ap50[task][cols[j]]) else f"{v:{widths[j]}.2f}"
                                for j in block)
                lines.append(f"{model:<{name_w}}{cells}")
    lines.append(rule)
    if boot is not None:
        lines.append(f"Mean AP50 with its 95 % interval ({boot.resamples} bootstrap resamples of the {_count(boot.n_units, boot.unit)}):")
        for model in results:
            iv = boot.ap50[model]
            lines += _two_tasks(model, str(iv["bbox"][MEAN_KEY]), str(iv["segm"][MEAN_KEY]))
        if boot.differences:
            lines.append(f"Paired difference to {boot.reference}: difference ± standard error [95 % interval]")
            for model, diff in boot.differences.items():
                lines += _two_tasks(model, diff["bbox"][MEAN_KEY].signed(), diff["segm"][MEAN_KEY].signed())
            lines.append(rule)
            for model, diff in boot.differences.items():
                lines += _wrapped(verdict(model, boot.reference, diff["bbox"][MEAN_KEY]))
        lines.append(rule)
    for model, note in (notes or {}).items():
        lines += _wrapped(f"{model}: {note}")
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
