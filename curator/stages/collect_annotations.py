"""``collect_annotations``: pull the finished annotations of a Label Studio project back as ``labels``.

Which tasks: those an ``annotate`` input pushed (its ``annotation_tasks``), else every curator
task of the project. A task is *done* (its latest submitted annotation is pulled), *skipped*
(the annotator pressed Skip: reported, not labeled) or *open* (no annotation yet: reported).
With ``min_completed`` (a count, or a share when a float such as 0.8) and ``wait_s``, the stage
waits, with a progress bar, until that many tasks are done or skipped; short of it when the wait
ends, it fails, saying how many are open, and keeps the previous pull.

Annotations go through the same validated import as a COCO file (curator.labeling.coco_import),
with ``label_source: label_studio``: every problem (an unknown label, a polygon outside the image,
a task whose frame is not in the frames input) is reported at once and nothing is half-imported.

Cache key: the content of the annotations of the tasks it reads (ids, states, results), read
from the server when the pipeline is planned, and again after the pull (the runner takes the
stage's ``_external``). A re-run after more annotation of them pulls again; with nothing new it is
cached, also when a later round added and annotated tasks of its own in the same project.

Stage folder: ``labels``, and ``tasks.json`` (each task's frame, state and annotation id).
"""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator

from curator.pipeline import StageContext, follows_categories, stage
from curator.stages.annotate import LabelStudioParams

TASKS_FILE = "tasks.json"
log = logging.getLogger("curator")


class CollectAnnotationsParams(LabelStudioParams):
    min_completed: int | float = Field(
        1, ge=0, description="Tasks that must be done or skipped before pulling: a count (10), or a share of the tasks (0.8, 1.0).",
    )
    wait_s: float = Field(
        0.0, ge=0, description="Wait up to this long for min_completed, with a progress bar (0: pull at once).",
        json_schema_extra={"cache": False},
    )
    poll_s: float = Field(10.0, gt=0, description="How often to ask the server while waiting.", json_schema_extra={"cache": False})
    box_only: Literal["error", "ignore", "fill"] = Field(
        "ignore", description="A rectangle drawn without a polygon: skip it and count it ('ignore'), refuse ('error'), or fill it as the mask."
    )
    label_source: str = Field("label_studio", min_length=1, description="Value of the labels table's label_source column.")

    @field_validator("min_completed")
    @classmethod
    def _share_at_most_one(cls, v: float) -> float:
        if isinstance(v, float) and v > 1:
            raise ValueError(f"{v} is a share (a float) above 1; write a count as an integer (e.g. {math.ceil(v)})")
        return v


def pushed_task_ids(inputs: dict[str, Path]) -> set[int] | None:
    """The task ids the annotate inputs recorded (their ``annotation_tasks`` tables), read from
    their folders; None without such an input (the pull then reads every curator task)."""
    from curator.pipeline.context import InputStage
    from curator.pipeline.manifest import read_manifest

    ids: set[int] | None = None
    for name, folder in inputs.items():
        m = read_manifest(folder)
        if m is not None and "annotation_tasks" in m.tables:
            table = InputStage(name=name, dir=folder, manifest=m).table("annotation_tasks").read(["task_id"])
            ids = (ids or set()) | {int(t) for t in table.column("task_id").to_pylist()}
    return ids


def pull_fingerprint(params: CollectAnnotationsParams, inputs: dict[str, Path]) -> str:
    """The content of the annotations of the tasks the pull reads, now; when the server cannot
    tell, a value that makes the stage run, so the run reports why (the previous pull is kept)."""
    from curator.labeling.label_studio import Client, LabelStudioError, content_digest, tasks_of_pull

    try:
        client = Client(params.url, params.token_env, timeout=10)
        project = client.find_project(params.project)
        if project is None:
            return "no such project"
        return content_digest(tasks_of_pull(client.tasks(int(project["id"])), pushed_task_ids(inputs)).values())
    except LabelStudioError:
        return f"unavailable at {time.time()}"


pull_fingerprint.reads_inputs = True  # type: ignore[attr-defined]  # given its inputs' folders (manifest.external_fingerprint)


@stage("collect_annotations", params=CollectAnnotationsParams, outputs=("labels",), version="1", needs=("frames",),
       fingerprint=pull_fingerprint, categories=follows_categories)
def collect_annotations(ctx: StageContext, params: CollectAnnotationsParams) -> dict:
    """Pull a Label Studio project's finished annotations as labels (through the validated COCO import); waits for min_completed."""
    from curator.labeling.coco_import import CocoImportError, FrameInfo, import_coco
    from curator.labeling.label_studio import (
        Client,
        LabelStudioError,
        annotations_coco,
        check_project_config,
        content_digest,
        finished_count,
        sort_pull,
        state_counts,
        tasks_needed,
        tasks_of_pull,
    )
    from curator.store.frames import FrameKey, frame_stem, iter_frames, key_of

    client = Client(params.url, params.token_env)
    project = client.find_project(params.project)
    if project is None:
        raise LabelStudioError(f"Label Studio at {client.url} has no project titled {params.project!r}: "
                               "run the annotate stage first (it creates the project), or fix `project`")
    check_project_config(project, client.url, ctx.categories)
    pid, project_url = int(project["id"]), client.project_url(int(project["id"]))
    pushed: dict[int, FrameKey] = {}
    for t in ctx.input_tables("annotation_tasks"):
        for r in t.read().to_pylist():
            if int(r["project_id"]) != pid:
                raise ValueError(f"the annotate input pushed to project {r['project_id']}, but {params.project!r} at "
                                 f"{client.url} is project {pid}; give both stages the same url and project")
            pushed[int(r["task_id"])] = key_of(r)

    reads = set(pushed) if ctx.input_tables("annotation_tasks") else None  # as pull_fingerprint reads them

    def fetch() -> dict[int, dict[str, Any]]:
        return tasks_of_pull(client.tasks(pid), reads)

    mine = fetch()
    total = len(mine)  # tasks deleted on the server are reported, not waited for
    need = tasks_needed(params.min_completed, total)
    deadline = time.monotonic() + params.wait_s

    with ctx.progress_task(f"waiting for annotators ({need} of {total} tasks)", total=need) as advance:
        shown = min(finished_count(mine.values()), need)
        advance(shown)
        while finished_count(mine.values()) < need and time.monotonic() < deadline:
            time.sleep(max(0.0, min(params.poll_s, deadline - time.monotonic())))
            mine = fetch()
            now = min(finished_count(mine.values()), need)
            advance(now - shown)
            shown = now

    counts = state_counts(mine.values())
    deleted = sorted(set(pushed) - set(mine))
    if deleted:
        log.warning("%s: %d pushed task(s) are no longer in project %r (deleted on the server), e.g. task %d",
                    ctx.stage_name, len(deleted), params.project, deleted[0])
    if counts["done"] + counts["skipped"] < need:
        raise RuntimeError(
            f"{counts['done'] + counts['skipped']} of {total} tasks finished ({counts['done']} done, {counts['skipped']} skipped, "
            f"{counts['open']} open) after waiting {params.wait_s:g} s; min_completed needs {need}: annotate more at "
            f"{project_url}, or lower min_completed / raise wait_s, and run again (the previous pull is kept)")

    frames = {key_of(r): FrameInfo(key_of(r), int(r["width"]), int(r["height"]))
              for r in iter_frames(ctx.input_table("frames"), columns=("width", "height"))}
    sorted_pull = sort_pull(mine, pushed, frames)
    pulled = annotations_coco(sorted_pull.done, ctx.categories)
    where = f"Label Studio project {params.project!r} (id {pid}) at {client.url} (image id = task id)"
    try:
        if sorted_pull.problems or pulled.problems:
            raise CocoImportError(where, sorted_pull.problems + pulled.problems)
        result = import_coco(pulled.coco, {frame_stem(f.key): f for f in frames.values()}, None, params.box_only, params.label_source,
                             ctx.categories)
    except CocoImportError as e:
        raise CocoImportError(where, e.problems) from None
    ctx.write("labels", result.rows)
    (ctx.stage_dir / TASKS_FILE).write_text(json.dumps(sorted_pull.report, indent=1) + "\n")
    skipped = [r["frame"] for r in sorted_pull.report if r["state"] == "skipped"]
    lone = f"; {pulled.lone_boxes} rectangle(s) without a polygon ignored (box_only: ignore)" if pulled.lone_boxes and \
        params.box_only == "ignore" else ""
    return {
        "url": client.url,
        "project": params.project,
        "project_id": pid,
        "project_url": project_url,
        "tasks": total,
        **counts,
        "skipped_frames": skipped,
        "deleted_tasks": deleted,
        "labeled_frames": result.images,
        "objects": result.annotations,
        "empty_frames": result.empty_images,
        "lone_boxes": pulled.lone_boxes,
        "content_sha256": content_digest(mine.values()),
        "_external": content_digest(mine.values()),  # what pull_fingerprint computes from the same tasks
        "report": f"Label Studio: {counts['done']} task(s) done ({result.annotations} objects), {counts['skipped']} skipped, "
                  f"{counts['open']} still open" + (f", {len(deleted)} deleted on the server" if deleted else "") + lone
                  + f"  ({project_url})",
    }
