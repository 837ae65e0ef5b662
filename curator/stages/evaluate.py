"""``evaluate``: AP50 (bbox and segm) per category and averaged, for one or several models, on one
labeled evaluation set - the paper's Table I.

Inputs: the evaluation set as a ``labels`` table (e.g. a label stage with ``sample_frames`` over a
collect stage on the ``test`` houses: frames drawn at random across episodes, fixed by the seed,
so every method is scored on the same frames) plus the ``frames`` table it refers to; the models
as input stages of type pretrain / finetune (each declares its output ``model``), and/or files
named in ``checkpoints`` (their content enters the cache key). Frames labeled empty count as
images with no object (false positives there cost precision). Metrics come from
curator.evaluation.ap (pycocotools COCOeval at IoU 0.5).

Writes the ``metrics`` table and ``report.txt`` (opening with its stamp: date, commit, config
hash, CPU, the commits of the runs it scored); the summary's ``report`` (printed by
``curator run``) is the text table: rows = models, columns = the run's categories and the average,
one block for bbox and one for segm, each AP50 with its 95 % bootstrap interval, then the paired
difference of every model to the ``reference`` (default: the first model) with its standard
error and interval (curator.evaluation.intervals). The intervals resample whole episodes by
default: consecutive frames of one walk are alike, so drawing frames one by one would give
intervals that are too narrow. Paired differences are in the ``ap50_differences`` table.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from curator.pipeline import StageContext, StageParams, stage
from curator.pipeline.manifest import path_params_fingerprint
from curator.stages.models import MODEL_STAGE_TYPES, builtin_model_params, detector_for
from curator.store.reports import stamp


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


def finetune_note(summary: dict, model_path) -> str:
    """What a fine-tuned model's row means: its training data (objects per class, a class with none
    named), its steps, and where its weights are."""
    s = summary
    replayed = f" + {s['replay_images']} replayed pre-training images" if s.get("replay_images") else ""
    kept = f", kept epoch {s['kept_epoch']}" if "kept_epoch" in s else ""
    by_source = s.get("frames_by_source", {})
    sources = f": {' + '.join(f'{n} {src}' for src, n in by_source.items())}" if len(by_source) > 1 else ""
    note = f"fine-tuned on {s['labeled_frames']} labeled frames{sources} ({s.get('objects', '?')} objects){replayed}, " \
           f"{s.get('steps', '?')} steps{kept}"
    if "objects_per_class" in s:
        per_class = s["objects_per_class"]
        note += "; labeled objects: " + ", ".join(f"{c} {n}" for c, n in per_class.items())
        note += f", {s['empty_frames']} frames with none" if s.get("empty_frames") else ""
        missing = [c for c, n in per_class.items() if n == 0]
        note += f" (no {', '.join(missing)} labeled: nothing new learned about {'it' if len(missing) == 1 else 'them'})" \
            if missing else ""
    return note + f"; weights: {model_path}"


@stage("evaluate", params=EvaluateParams, outputs=("metrics", "ap50_differences"), version="6", needs=("frames", "labels"),
       fingerprint=path_params_fingerprint("checkpoints"), categories=builtin_model_params("checkpoints"))
def evaluate(ctx: StageContext, params: EvaluateParams) -> dict:
    """AP50 bbox/segm per category and averaged on a labeled evaluation set, for each input model (Table I)."""
    from curator.detectors.detect import predict_frames
    from curator.detectors.loading import is_builtin
    from curator.evaluation.ap import EvalImage, evaluate_ap50, evaluation_set, objects_from_detections
    from curator.evaluation.intervals import bootstrap_ap50
    from curator.evaluation.table import difference_rows, format_report, metric_rows, reference_name, rounded

    models: dict[str, tuple[str, object]] = {}
    notes: dict[str, str] = {}
    for inp in ctx.inputs.values():
        if inp.manifest.type in MODEL_STAGE_TYPES:
            name = params.names.get(inp.name, inp.name)
            models[name] = (inp.name, inp.artifact("model"))
            s = inp.manifest.summary
            if inp.manifest.type == "finetune" and "labeled_frames" in s:
                notes[name] = finetune_note(s, inp.artifact("model"))
    for key, path in params.checkpoints.items():
        models[params.names.get(key, key)] = (key, path)
    unknown = set(params.names) - {src for src, _ in models.values()}
    if unknown:
        raise ValueError(f"names given for {sorted(unknown)}, which are neither model inputs nor checkpoints: {sorted(models)}")
    if not models:
        raise ValueError(f"stage {ctx.stage_name!r} has no model to evaluate: add pretrain/finetune stages to its inputs or set checkpoints")

    keys, rgbs, depths, heights, gts = evaluation_set(ctx.input_table("frames"), ctx.input_table("labels").read().to_pylist())

    reference = reference_name(params.reference, models)
    results, scored = {}, {}
    for name, (_, path) in models.items():
        options = {"min_size": params.min_size} if params.min_size is not None and not is_builtin(path) else {}
        detector = detector_for(ctx, path, **options)
        predictions = predict_frames(detector, rgbs, depths, params.batch_size, heights)
        scored[name] = [EvalImage(rgb.shape[0], rgb.shape[1], gt, objects_from_detections(p)) for rgb, gt, p in zip(rgbs, gts, predictions)]
        results[name] = evaluate_ap50(scored[name], min_area=params.min_area, names=ctx.categories.names)
        notes[name] = "; ".join(filter(None, [detector.model_id, notes.get(name)]))
    boot = None
    if params.resamples > 0:
        groups = [(k.scene_id, k.episode_index) for k in keys] if params.resample == "episode" else None
        boot = bootstrap_ap50(scored, reference, groups, params.resamples, ctx.seed, params.min_area, ctx.categories.names)
    ctx.write("metrics", metric_rows(results, boot))
    ctx.write("ap50_differences", difference_rows(boot))
    any_res = next(iter(results.values()))
    report = format_report(results, len(keys), any_res.n_truth, {name: notes[name] for name in results}, boot)
    if params.min_area:
        report += f"\nobjects under {params.min_area:g} px ignored (COCO area range)"
    _, stamp_line = stamp(ctx.cache_key, [i.manifest.commit for i in ctx.inputs.values()])
    (ctx.stage_dir / "report.txt").write_text(stamp_line + "\n\n" + report + "\n")
    return {
        "report": report,
        "frames": len(keys),
        "objects": sum(any_res.n_truth.values()),
        "min_area": params.min_area,
        "ap50": {name: {"bbox": rounded(res.bbox), "segm": rounded(res.segm)} for name, res in results.items()},
        **({} if boot is None else {
            "intervals": {"unit": boot.unit, "n_units": boot.n_units, "resamples": boot.resamples, "reference": boot.reference},
            "ap50_interval": {name: {t: [rounded(iv[t]["average"].low), rounded(iv[t]["average"].high)] for t in ("bbox", "segm")}
                              for name, iv in boot.ap50.items()},
            "paired_difference": {name: {t: {"diff": rounded(d[t]["average"].value), "se": rounded(d[t]["average"].se),
                                             "low": rounded(d[t]["average"].low), "high": rounded(d[t]["average"].high)}
                                         for t in ("bbox", "segm")} for name, d in boot.differences.items()},
        }),
    }


