"""``evaluate``: AP50 (bbox and segm) per category and averaged, for one or several models, on one
labeled evaluation set - the paper's Table I.

Inputs: the evaluation set as a ``labels`` table (e.g. a label stage with ``sample_frames`` over a
collect stage on the ``test`` houses: frames drawn at random across episodes, fixed by the seed,
so every method is scored on the same frames) plus the ``frames`` table it refers to; the models
as input stages of type pretrain / finetune (each declares its output ``model``), and/or files
named in ``checkpoints`` (their content enters the cache key). Frames labeled empty count as
images with no object (false positives there cost precision). Metrics come from
curator.evaluation.ap (pycocotools COCOeval at IoU 0.5).

Writes the ``metrics`` table and ``report.txt``; the summary's ``report`` (printed by
``curator run``) is the text table: rows = models, columns = the six categories and the average,
one block for bbox and one for segm, each AP50 with its 95 % bootstrap interval, then the paired
difference of every model to the ``reference`` (default: the first model) with its standard
error and interval (curator.evaluation.intervals). The intervals resample whole episodes by
default: consecutive frames of one walk are alike, so drawing frames one by one would give
intervals that are too narrow. Paired differences are in the ``ap50_differences`` table.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from curator.pipeline import StageContext, StageParams, stage
from curator.pipeline.manifest import path_params_fingerprint

MODEL_STAGE_TYPES = ("pretrain", "finetune")


class EvaluateParams(StageParams):
    names: dict[str, str] = Field(
        default_factory=dict, description="Display name per model (input stage name or checkpoints key), e.g. {pretrain: Pre-trained}."
    )
    checkpoints: dict[str, str] = Field(
        default_factory=dict, description="Extra models to score: {name: path} (stage folder, .safetensors or torchvision .pt)."
    )
    batch_size: int = Field(32, ge=1, description="Frames per forward pass.")
    min_size: int | None = Field(
        None, ge=16, description="torchvision models: resize the shorter side to this (default: the model card's, written "
        "by finetune, else torchvision's 800); the built-in model ignores it.", json_schema_extra={"cache": "when_set"})
    min_area: float = Field(
        0.0, ge=0,
        description="Objects smaller than this many pixels are ignored, as COCO's area ranges do: missing one costs "
                    "nothing, and a prediction that matches nothing and is this small is not a false positive. "
                    "0 scores every labeled object.",
    )
    reference: str | None = Field(
        None, description="The model every other is paired with (input stage name, checkpoints key or display name); "
        "default: the first model.")
    resamples: int = Field(
        1000, ge=0, description="Bootstrap resamples for the intervals and paired differences (0: none). 1,000 draws "
        "put the 95 % bounds within about 0.2 AP50 of where 10,000 put them.")
    resample: Literal["episode", "frame"] = Field(
        "episode", description="What a resample draws: whole episodes (frames of one walk are alike, so this is the honest "
        "interval) or single frames (narrower; only for frames drawn independently).")


def format_report(results: dict, n_images: int, n_truth: dict[str, int], notes: dict[str, str] | None = None,
                  boot=None) -> str:
    """Table I: a bbox block and a segm block, one row per model, AP50 (0-100) per category; with
    ``boot`` (curator.evaluation.intervals.BootstrapAP50) each mean's interval and the paired
    differences to the reference follow.

    Columns are as narrow as their names allow, so the table fits 80 characters with short model names.
    """
    from curator.categories import CATEGORIES
    from curator.evaluation.ap import MEAN_KEY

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


@stage("evaluate", params=EvaluateParams, outputs=("metrics", "ap50_differences"), version="5", needs=("frames", "labels"),
       fingerprint=path_params_fingerprint("checkpoints"))
def evaluate(ctx: StageContext, params: EvaluateParams) -> dict:
    """AP50 bbox/segm per category and averaged on a labeled evaluation set, for each input model (Table I)."""
    from curator.store.frames import iter_frames, key_of
    from curator.detectors.detect import POSE_COLUMNS, frame_height, predict_frames
    from curator.detectors.loading import is_builtin, load_detector
    from curator.store.codecs import decode_depth, decode_rgb
    from curator.evaluation.ap import EvalImage, evaluate_ap50, objects_from_detections, objects_from_rows
    from curator.evaluation.intervals import bootstrap_ap50

    models: dict[str, tuple[str, object]] = {}
    notes: dict[str, str] = {}
    for inp in ctx.inputs.values():
        if inp.manifest.type in MODEL_STAGE_TYPES:
            name = params.names.get(inp.name, inp.name)
            models[name] = (inp.name, inp.artifact("model"))
            s = inp.manifest.summary
            if inp.manifest.type == "finetune" and "labeled_frames" in s:
                replayed = f" + {s['replay_images']} replayed pre-training images" if s.get("replay_images") else ""
                kept = f", kept epoch {s['kept_epoch']}" if "kept_epoch" in s else ""
                notes[name] = f"fine-tuned on {s['labeled_frames']} labeled frames ({s.get('objects', '?')} objects){replayed}, " \
                              f"{s.get('steps', '?')} steps{kept}"
    for key, path in params.checkpoints.items():
        models[params.names.get(key, key)] = (key, path)
    unknown = set(params.names) - {src for src, _ in models.values()}
    if unknown:
        raise ValueError(f"names given for {sorted(unknown)}, which are neither model inputs nor checkpoints: {sorted(models)}")
    if not models:
        raise ValueError(f"stage {ctx.stage_name!r} has no model to evaluate: add pretrain/finetune stages to its inputs or set checkpoints")

    truth: dict = {}
    for r in ctx.input_table("labels").read().to_pylist():
        truth.setdefault(key_of(r), []).append(r)
    keys = sorted(truth)
    columns = ("width", "height", "rgb", "depth", *POSE_COLUMNS)
    frames = {key_of(f): f for f in iter_frames(ctx.input_table("frames"), set(keys), columns=columns)}
    missing = set(keys) - set(frames)
    if missing:
        raise ValueError(f"{len(missing)} labeled frame(s) are not in the frames input, e.g. {sorted(missing)[0]}")
    rgbs = [decode_rgb(frames[k]["rgb"]) for k in keys]
    depths = [decode_depth(frames[k]["depth"], (frames[k]["height"], frames[k]["width"])) for k in keys]
    heights = [frame_height(frames[k], d) for k, d in zip(keys, depths)]
    gts = [objects_from_rows(truth[k]) for k in keys]

    reference = _reference_name(params, models)
    results, scored = {}, {}
    for name, (_, path) in models.items():
        options = {"min_size": params.min_size} if params.min_size is not None and not is_builtin(path) else {}
        detector = load_detector(path, device=ctx.device, precision=ctx.precision, **options)
        predictions = predict_frames(detector, rgbs, depths, params.batch_size, heights)
        scored[name] = [EvalImage(rgb.shape[0], rgb.shape[1], gt, objects_from_detections(p)) for rgb, gt, p in zip(rgbs, gts, predictions)]
        results[name] = evaluate_ap50(scored[name], min_area=params.min_area)
        notes[name] = "; ".join(filter(None, [detector.model_id, notes.get(name)]))
    boot = None
    if params.resamples > 0:
        groups = [(k.scene_id, k.episode_index) for k in keys] if params.resample == "episode" else None
        boot = bootstrap_ap50(scored, reference, groups, params.resamples, ctx.seed, params.min_area)
    ctx.write("metrics", metric_rows(results, boot))
    ctx.write("ap50_differences", difference_rows(boot))
    any_res = next(iter(results.values()))
    report = format_report(results, len(keys), any_res.n_truth, {name: notes[name] for name in results}, boot)
    if params.min_area:
        report += f"\nobjects under {params.min_area:g} px ignored (COCO area range)"
    (ctx.stage_dir / "report.txt").write_text(report + "\n")
    return {
        "report": report,
        "frames": len(keys),
        "objects": sum(any_res.n_truth.values()),
        "min_area": params.min_area,
        "ap50": {name: {"bbox": _r(res.bbox), "segm": _r(res.segm)} for name, res in results.items()},
        **({} if boot is None else {
            "intervals": {"unit": boot.unit, "n_units": boot.n_units, "resamples": boot.resamples, "reference": boot.reference},
            "ap50_interval": {name: {t: [_r(iv[t]["average"].low), _r(iv[t]["average"].high)] for t in ("bbox", "segm")}
                              for name, iv in boot.ap50.items()},
            "paired_difference": {name: {t: {"diff": _r(d[t]["average"].value), "se": _r(d[t]["average"].se),
                                             "low": _r(d[t]["average"].low), "high": _r(d[t]["average"].high)}
                                         for t in ("bbox", "segm")} for name, d in boot.differences.items()},
        }),
    }


def _reference_name(params: EvaluateParams, models: dict[str, tuple[str, object]]) -> str:
    """The display name of the reference model (given by display name, input stage or checkpoints key)."""
    if params.reference is None:
        return next(iter(models))
    for name, (source, _) in models.items():
        if params.reference in (name, source):
            return name
    raise ValueError(f"reference {params.reference!r} is not an evaluated model; give one of {sorted(models)} "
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


def _r(v: float) -> float | None:
    return None if math.isnan(v) else round(v, 2)
