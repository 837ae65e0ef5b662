"""``annotate``: push the chosen frames to a running Label Studio, with pre-annotations, for people to label.

Frames are chosen as ``export`` chooses them (labeled, else selected, else all) and so are the
pre-annotations (the map's or propagation's labels, else the detections): each becomes a
``polygon`` and a ``bbox`` region of a prediction carrying the model's id as ``model_version``
and its scores. The project (found by ``project`` title, or created with curator's labeling
config) accumulates rounds: a frame already in it is never pushed twice. Images are uploaded
through the API, so the server needs no access to this machine's files.

The token is read from the environment variable ``token_env``; it never enters the pipeline file,
the manifest or any table. ``collect_annotations`` pulls the finished work back.

Stage folder: the ``annotation_tasks`` table (frame key <-> project and task id).
"""

from __future__ import annotations

import time
from typing import Any

from pydantic import Field

from curator.pipeline import StageContext, StageParams, follows_categories, stage
from curator.stages.export import choose_frames


class LabelStudioParams(StageParams):
    url: str = Field("http://127.0.0.1:8080", description="The Label Studio server (plain http off loopback warns).")
    token_env: str = Field(
        "LABEL_STUDIO_API_KEY",
        description="Environment variable holding the access token (never the token itself: it stays out of pipeline files).",
    )
    project: str = Field("curator", min_length=1, description="Project title: found on the server, or created with curator's config.")


class AnnotateParams(LabelStudioParams):
    preannotation_min_score: float = Field(0.0, ge=0, le=1, description="Pre-annotations scoring below this are not sent.")
    polygon_tolerance: float = Field(
        0.75, ge=0, description="Simplify pre-annotation polygons by this many pixels, so annotators drag fewer points."
    )
    batch: int = Field(50, ge=1, le=1000, description="Images per upload request.", json_schema_extra={"cache": False})


@stage("annotate", params=AnnotateParams, outputs=("annotation_tasks",), version="1", needs=("frames",),
       categories=follows_categories)
def annotate(ctx: StageContext, params: AnnotateParams) -> dict:
    """Push the chosen frames, with pre-annotations as predictions, to a Label Studio project (no frame twice)."""
    from curator.labeling.coco import ExportedImage, _image_bytes, label_studio_task
    from curator.labeling.label_studio import Client, check_project_config, task_key
    from curator.store.frames import frame_stem, iter_frames, key_of

    t0 = time.perf_counter()
    chosen = choose_frames(ctx)
    client = Client(params.url, params.token_env)
    project = client.find_project(params.project) or client.create_project(params.project, ctx.categories)
    check_project_config(project, client.url, ctx.categories)
    pid = int(project["id"])
    existing = {task_key(t): int(t["id"]) for t in client.tasks(pid) if task_key(t) is not None}
    todo = sorted(chosen.keys - set(existing))
    rows = {key_of(r): r for r in iter_frames(ctx.input_table("frames"), set(todo))}
    if missing := [k for k in todo if k not in rows]:
        raise ValueError(f"{len(missing)} chosen frame(s) (e.g. {frame_stem(missing[0])}) are not in the frames input; "
                         "give annotate the stage that produced them")
    created: dict[Any, int] = {}
    regions = 0
    with ctx.progress_task("pushing frames to Label Studio", total=len(todo)) as advance:
        for start in range(0, len(todo), params.batch):
            batch = todo[start:start + params.batch]
            images = []
            for k in batch:
                data, ext = _image_bytes(rows[k], "same")
                images.append((ExportedImage(0, k, frame_stem(k) + ext, int(rows[k]["width"]), int(rows[k]["height"])), data))
            urls = client.upload_images(pid, [(im.file_name, data) for im, data in images])
            tasks = []
            for im, _ in images:
                task = label_studio_task(im, (chosen.preannotations or {}).get(im.key, ()), "",
                                         params.preannotation_min_score, params.polygon_tolerance, ctx.categories)
                del task["id"]  # the server numbers tasks
                task["data"]["image"] = urls[im.file_name]
                regions += sum(len(p["result"]) for p in task["predictions"])
                tasks.append(task)
            created.update(zip([im.key for im, _ in images], client.import_tasks(pid, tasks)))
            advance(len(batch))
    mapping = {**{k: existing[k] for k in chosen.keys if k in existing}, **created}
    ctx.write("annotation_tasks", [{"scene_id": k.scene_id, "episode_index": k.episode_index, "frame_index": k.frame_index,
                                    "project_id": pid, "task_id": mapping[k]} for k in sorted(mapping)])
    url = client.project_url(pid)
    return {
        "url": client.url,
        "project": params.project,
        "project_id": pid,
        "project_url": url,
        "tasks": len(mapping),
        "new_tasks": len(created),
        "already_in_project": len(mapping) - len(created),
        "prediction_regions": regions,
        "chosen_by": chosen.chosen_by,
        "push_seconds": round(time.perf_counter() - t0, 2),
        "report": f"Label Studio: {len(created)} new task(s), {len(mapping) - len(created)} already in project "
                  f"{params.project!r} (id {pid}); annotate at {url}",
    }
