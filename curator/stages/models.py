"""What the stages that run or train a detector share: the model a stage starts from (the
``checkpoint`` param, else its one input stage that writes a detector: detect, finetune, evaluate
and train_policy), the labels a fine-tune trains on, and its resumable loop of epochs."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from curator.pipeline import StageContext, StageInputError

MODEL_STAGE_TYPES = ("pretrain", "finetune")
"""Stage types whose output ``model`` is a detector."""


def builtin_model_params(*names: str) -> Callable[[Any], str | None]:
    """A stage type's ``categories`` (curator.pipeline.registry): the stage follows settings.categories
    unless one of params ``names`` (a path, or a {name: path} dict) holds the built-in model, which
    knows the paper's six only. (A pretrain input is refused on its own.)"""

    def categories(params: Any) -> str | None:
        from curator.detectors.loading import is_builtin

        for name in names:
            value = getattr(params, name, None)
            for path in (value.values() if isinstance(value, dict) else [value] if value else []):
                if is_builtin(path):
                    return f"params.{name} {path} is the built-in detector"
        return None

    return categories


def detector_for(ctx: StageContext, path, **options):
    """The detector at ``path`` for this stage's device, precision and categories."""
    from curator.detectors.loading import load_detector

    return load_detector(path, device=ctx.device, precision=ctx.precision, categories=ctx.categories, **options)


def unpredicted_categories(detector) -> list[str]:
    """The run's categories the detector has no output for (a COCO head and a category COCO lacks):
    it never predicts them until a fine-tune gives it a head for them."""
    class_map = getattr(detector, "class_map", None)
    return [] if class_map is None else [detector.categories.name_of(c) for c in class_map.unmapped()]


def model_path(ctx: StageContext, checkpoint: str | None, what: str = "a model"):
    """``checkpoint`` when set, else the ``model`` file of the input stage of a MODEL_STAGE_TYPES type."""
    if checkpoint is not None:
        return checkpoint
    source = ctx.input_of_types(*MODEL_STAGE_TYPES)
    if source is None:
        raise StageInputError(
            f"stage {ctx.stage_name!r} needs {what}: set params.checkpoint or add a pretrain/finetune stage to its inputs"
        )
    return source.artifact("model")


@contextmanager
def input_errors() -> Iterator[None]:
    """A ValueError about the inputs' content (labels, frames, settings for them) raised as a
    StageInputError, its message as it is, without the traceback of the helper that found it."""
    try:
        yield
    except ValueError as e:
        raise StageInputError(str(e)) from None


def training_labels(ctx: StageContext, min_confidence: float | None, stacked: bool = False) -> list[dict]:
    """Every labels input's rows (rounds train together; ``stacked``: human, then propagated, then
    map labels, each on the frames the ones before left), less the map labels of unsure objects."""
    from curator.labeling.rounds import drop_unconfident, merge_rounds

    by_input = {name: s.table("labels").read().to_pylist() for name, s in ctx.inputs.items() if "labels" in s.manifest.tables}
    maps = [s for s in ctx.inputs.values() if "map_objects" in s.manifest.tables]
    map_objects = [r for s in maps for r in s.table("map_objects").read().to_pylist()] if maps else None
    with input_errors():
        return drop_unconfident(merge_rounds(by_input, ctx.stage_name, stacked), map_objects, min_confidence, ctx.stage_name)


def train_epochs(ctx: StageContext, run, epochs: int) -> None:
    """One unit per epoch: train the pending ones (a killed run resumes), write each one's loss rows."""
    units = [f"epoch-{e:03d}" for e in range(epochs)]
    with ctx.progress_task("fine-tuning", total=run.total_steps) as update:
        update(run.step)
        for unit in ctx.pending_units(units, label="epochs"):
            if run.done():
                break
            rows = run.epoch(units.index(unit), on_step=lambda step, total, losses: update(1, loss=losses["loss"]))
            with ctx.unit(unit) as out:
                out.write("loss_curve", rows)


def loss_curve_rows(ctx: StageContext) -> list[dict]:
    """The loss_curve rows the stage wrote, every unit's."""
    from curator.store.schemas import LOSS_CURVE
    from curator.store.tables import TableReader

    return TableReader(ctx.stage_dir, LOSS_CURVE).read().to_pylist()


def with_epochs(params, labeled_frames: int):
    """Fine-tune ``params`` with ``epochs`` set: as given, or by the number of labeled training
    frames (curator.detectors.builtin.finetune.default_epochs)."""
    from curator.detectors.builtin.finetune import default_epochs

    return params if params.epochs is not None else params.model_copy(update={"epochs": default_epochs(labeled_frames)})


def map_model(ctx: StageContext, stage) -> str | None:
    """The model stage whose detections built a pseudo_label input's map: its detect input's model input."""
    from curator.pipeline.manifest import read_manifest

    for name in stage.manifest.input_digests:
        detect = read_manifest(ctx.workdir / name)
        if detect is not None and detect.type == "detect":
            for model in detect.input_digests:
                found = read_manifest(ctx.workdir / model)
                if found is not None and found.type in MODEL_STAGE_TYPES:
                    return model
    return None


def check_second_round(ctx: StageContext, checkpoint: str | None) -> None:
    """A fine-tune that starts from another fine-tune and trains on map labels must start from the
    model whose detections rebuilt that map (a second round fine-tunes on from the first); refused
    by name otherwise. A checkpoint file, or map labels from the pre-trained model's map under a
    pretrain start, pass."""
    start = None if checkpoint is not None else ctx.input_of_types(*MODEL_STAGE_TYPES)
    if start is None or start.manifest.type != "finetune":
        return
    for s in ctx.inputs.values():
        if "map_objects" in s.manifest.tables and (model := map_model(ctx, s)) not in (None, start.name):
            raise StageInputError(
                f"stage {ctx.stage_name!r}: its map labels {s.name!r} come from the map of {model!r}'s detections, but it starts "
                f"from {start.name!r}; a second round fine-tunes on from the model that rebuilt the map: start from {model!r}, "
                f"or detect and pseudo_label again with {start.name!r}")
