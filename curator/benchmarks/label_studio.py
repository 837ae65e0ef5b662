"""Annotators in the loop, timed against a real Label Studio: push, push again, annotate, pull.

A throw-away server starts on loopback from ``.venv-label-studio``
(curator.labeling.label_studio_server: a fresh data dir, a random token) and is stopped when the
bench ends, whatever happens. A pipeline of curator's own stages runs in a temporary workdir:
``pretrain`` (the shipped detector), ``collect`` (1,000 simulator frames, 160x120: 8 houses x 125),
``detect``, then the timed part:

- ``push_s``: the ``annotate`` stage pushing every frame, its detections as predictions (images
  uploaded, one task per frame); ``push_tasks_per_s``; target: 1,000 tasks in 60 s on two cores;
- ``push_again_s``: a second ``annotate`` stage on the same frames, which must add 0 tasks
  (``push_again_new_tasks``);
- ``annotate_s``: a person accepting every task's pre-annotation through the HTTP calls the UI
  makes (as tests/test_label_studio.py does); not curator's time, reported to size the server;
- ``pull_s``: the ``collect_annotations`` stage pulling the 1,000 annotated tasks through the
  validated import; ``pull_plan_s``: the planner reading the project's content for the pull's
  cache key first (what ``curator run`` adds); target: the pull in 20 s.

Also the counts (tasks, prediction regions, pulled objects), the server's start, the CPU model,
the commit, the date and the load average (a shared machine's figures are pessimistic).
``--quick``: 5 frames (1 house), to check the bench works.

``curator bench label_studio --json``
"""

from __future__ import annotations

import datetime
import os
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from curator.provenance import code_commit, cpu_model

TOKEN_ENV = "CURATOR_BENCH_LABEL_STUDIO_TOKEN"
PROJECT = "curator bench"
PUSH_TARGET_S = 60.0
PULL_TARGET_S = 20.0


def pipeline_spec(workdir: Path, url: str, scenes: int, steps: int) -> dict[str, Any]:
    """The bench's pipeline: the shipped detector's detections on ``scenes * (steps + 1)``
    simulator frames as pre-annotations, pushed twice, pulled once."""
    ls = {"url": url, "token_env": TOKEN_ENV, "project": PROJECT}
    return {
        "workdir": str(workdir), "seed": 0, "settings": {"device": "cpu", "image_width": 160, "image_height": 120},
        "stages": [
            {"name": "pretrain", "type": "pretrain"},
            {"name": "collect", "type": "collect", "params": {"scenes": scenes, "steps": steps, "policy": "random_goal"}},
            {"name": "detect", "type": "detect", "inputs": ["collect", "pretrain"]},
            {"name": "push", "type": "annotate", "params": ls, "inputs": ["collect", "detect"]},
            {"name": "push_again", "type": "annotate", "params": ls, "inputs": ["collect", "detect"]},
            {"name": "pull", "type": "collect_annotations", "params": {**ls, "min_completed": 1.0}, "inputs": ["collect", "push"]},
        ],
    }


def run_to(pipeline, stage: str) -> tuple[dict[str, Any], float, float]:
    """Run ``pipeline`` up to ``stage`` -> (its summary, its seconds, the planner's seconds)."""
    from curator.pipeline.runner import plan, run_pipeline

    t0 = time.perf_counter()
    items = plan(pipeline, to_stage=stage)
    planned = time.perf_counter() - t0
    results = run_pipeline(pipeline, items)
    if failed := [r for r in results if r.status == "failed"]:
        raise RuntimeError(f"bench label_studio: {failed[0].error}")
    result = next(r for r in results if r.name == stage)
    if result.status not in ("ran", "resumed"):
        raise RuntimeError(f"bench label_studio: stage {stage!r} was {result.status}, not run (a stale workdir?)")
    return result.summary, result.seconds, planned


def accept_every_task(url: str, token: str, project_id: int) -> int:
    """Submit every task's first prediction as its annotation (an empty one where the detector
    found nothing), through the calls Label Studio's UI makes -> tasks annotated."""
    import requests

    s = requests.Session()
    s.headers["Authorization"] = f"Token {token}"
    done, page = 0, 1
    tasks: list[dict[str, Any]] = []
    while True:  # the task list as the UI pages through it, predictions included
        r = s.get(f"{url}/api/tasks", params={"project": project_id, "page": page, "page_size": 100, "fields": "all"}, timeout=60)
        r.raise_for_status()
        data = r.json()
        tasks += data["tasks"]
        if len(tasks) >= int(data["total"]) or not data["tasks"]:
            break
        page += 1
    for t in tasks:
        pred = (t.get("predictions") or [None])[0]
        body = {"result": pred["result"] if pred else [], "was_cancelled": False, "ground_truth": False, "lead_time": 2.0}
        if pred:
            body["parent_prediction"] = pred["id"]
        s.post(f"{url}/api/tasks/{t['id']}/annotations", json=body, timeout=60).raise_for_status()
        done += 1
    return done


@contextmanager
def token_in_env(token: str):
    """The server's token in ``TOKEN_ENV`` for the stages, removed afterwards."""
    before = os.environ.get(TOKEN_ENV)
    os.environ[TOKEN_ENV] = token
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(TOKEN_ENV, None)
        else:
            os.environ[TOKEN_ENV] = before


def figures(tasks: int, push: dict, push_s: float, again: dict, again_s: float, annotate_s: float,
            pull: dict, pull_s: float, pull_plan_s: float) -> dict[str, Any]:
    """The bench's figures from the stages' summaries and timings; raises when a count is off
    (a second push that added tasks, a pull that missed some)."""
    if push["new_tasks"] != tasks or again["new_tasks"] != 0 or pull["done"] != tasks:
        raise RuntimeError(f"bench label_studio: pushed {push['new_tasks']} new tasks of {tasks}, the second push added "
                           f"{again['new_tasks']} (must be 0), the pull found {pull['done']} done")
    return {
        "tasks": tasks,
        "prediction_regions": push["prediction_regions"],
        "push_s": round(push_s, 2),
        "push_tasks_per_s": round(tasks / push_s, 1),
        "push_target_s_per_1000": PUSH_TARGET_S,
        "push_s_per_1000": round(push_s * 1000 / tasks, 1),
        "push_again_s": round(again_s, 2),
        "push_again_new_tasks": again["new_tasks"],
        "annotate_s": round(annotate_s, 2),
        "pull_s": round(pull_s, 2),
        "pull_plan_s": round(pull_plan_s, 2),
        "pull_tasks_per_s": round(tasks / pull_s, 1),
        "pull_target_s_per_1000": PULL_TARGET_S,
        "pull_s_per_1000": round(pull_s * 1000 / tasks, 1),
        "pull_objects": pull["objects"],
        "pull_empty_frames": pull["empty_frames"],
        "pull_open": pull["open"],
    }


def run(quick: bool = False) -> dict:
    from curator.labeling import label_studio_server as lss
    from curator.pipeline import validate_pipeline

    if not lss.installed():
        raise RuntimeError(lss.missing_message())
    scenes, steps = (1, 4) if quick else (8, 124)
    out: dict[str, Any] = {"cpu_model": cpu_model(), "cpu_count": os.cpu_count(), "commit": code_commit(mark_dirty=True),
                           "date": datetime.datetime.now().isoformat(timespec="seconds")}
    with tempfile.TemporaryDirectory(prefix="curator-bench-ls-") as tmp:
        work = Path(tmp)
        server = None
        try:
            pipeline = validate_pipeline(pipeline_spec(work / "work", "http://127.0.0.1:1", scenes, steps))
            t0 = time.perf_counter()
            run_to(pipeline, "detect")  # frames and detections first, before the server runs
            collect_s = time.perf_counter() - t0
            server = lss.start(work / "label-studio")
            out["server_start_s"] = round(server.start_seconds, 1)
            pipeline = validate_pipeline(pipeline_spec(work / "work", server.url, scenes, steps))
            with token_in_env(server.token):
                push, push_s, _ = run_to(pipeline, "push")
                again, again_s, _ = run_to(pipeline, "push_again")
                t0 = time.perf_counter()
                accept_every_task(server.url, server.token, int(push["project_id"]))
                annotate_s = time.perf_counter() - t0
                pull, pull_s, pull_plan_s = run_to(pipeline, "pull")
            out["setup_collect_detect_s"] = round(collect_s, 1)
            out.update(figures(scenes * (steps + 1), push, push_s, again, again_s, annotate_s, pull, pull_s, pull_plan_s))
        finally:
            if server is not None:
                lss.stop(server)
    out["load_avg_1min"] = round(os.getloadavg()[0], 2)
    return out
