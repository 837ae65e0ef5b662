"""`curator run pipelines/label_studio_rounds.yaml` once for real, with people played by a script.

What it does, as a team would:

1. writes the two LeRobot datasets the pipeline names (simulator episodes, so the "people" know
   the truth: ``train-0001`` for the rounds, ``val-0000`` held out) and a torchvision
   Faster R-CNN state dict (random weights, the stand-in for the team's model; nothing is
   downloaded);
2. starts Label Studio on 127.0.0.1:8080 as data/README.md says (its own venv, a throw-away data
   dir, one user with a legacy token: curator.labeling.label_studio_server);
3. runs ``curator run pipelines/label_studio_rounds.yaml`` as a user types it, with
   ``LABEL_STUDIO_API_KEY`` exported, the paths set with ``-s`` and toy sizes for the CPU;
4. meanwhile an annotator opens every task that appears, through the HTTP calls Label Studio's
   UI makes, draws each object of the frame as a polygon from the simulator's ground truth
   (the model's random boxes are deleted), submits, and skips every 15th task;
5. runs the same command again (nothing new on the server: every stage must be cached);
6. stops the server (always), writes each stage's seconds and summary to OUT_DIR/summaries.json,
   checks the token is in no file curator wrote, and prints the outcome as JSON on its last line.

    python benchmarks/results/label_studio/run_rounds.py OUT_DIR
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pyarrow as pa
import requests

from curator.detectors.rle import rle_to_mask
from curator.labeling import label_studio_server as lss
from curator.labeling.oracle import instance_categories, oracle_frame_labels
from curator.labeling.polygons import mask_to_polygons
from curator.store.frames import FrameKey

REPO = Path(__file__).resolve().parents[3]
PIPELINE = REPO / "pipelines" / "label_studio_rounds.yaml"
PORT = 8080
SKIP_EVERY = 15
TOY = {"min_size": 96, "max_size": 128, "rois_per_image": 64, "proposals_per_image": 200}


def dataset(root: Path, scene_id: str, episodes: int, steps: int) -> tuple[dict[FrameKey, dict], dict]:
    """A LeRobot dataset of simulator episodes at ``root`` -> ({key: sim row}, {(key scene, instance): category})."""
    from curator.exploration.episodes import EpisodeSpec, instance_rows, run_episode
    from curator.sources.lerobot_write import write_lerobot

    rows = [r for e in range(episodes) for r in run_episode(EpisodeSpec(
        scene_id=scene_id, episode_index=e, seed=e, steps=steps, width=160, height=120, policy="random_goal"))]
    origin = write_lerobot(rows, root, version="v3.0", depth=False, pose=False, intrinsics=False)
    cats = instance_categories(pa.Table.from_pylist(instance_rows(scene_id)))
    return ({FrameKey(root.name, ep, f): row for (ep, f), row in origin.items()},
            {(root.name, inst): c for (_, inst), c in cats.items()})


def random_mobilenet(path: Path) -> Path:
    import torch
    import torchvision

    torch.manual_seed(0)
    model = torchvision.models.detection.fasterrcnn_mobilenet_v3_large_fpn(weights=None, weights_backbone=None, num_classes=7)
    torch.save(model.state_dict(), path)
    return path


def truth_regions(key: FrameKey, row: dict, cats: dict) -> list[dict[str, Any]]:
    """What a careful annotator draws on the frame: each object's outer outline as one polygon."""
    from curator.categories import category_name

    frame = {**row, "scene_id": key.scene_id, "episode_index": key.episode_index, "frame_index": key.frame_index}
    h, w = int(row["height"]), int(row["width"])
    regions = []
    for obj in oracle_frame_labels(frame, cats):
        if obj["category_id"] == 0:
            continue
        rings = mask_to_polygons(rle_to_mask(obj["mask_rle"], h, w))
        ring = max(rings, key=len)  # the largest piece: a person outlines the object once
        points = [[ring[i] / w * 100, ring[i + 1] / h * 100] for i in range(0, len(ring), 2)]
        regions.append({"id": f"drawn{len(regions)}", "from_name": "polygon", "to_name": "image", "type": "polygonlabels",
                        "original_width": w, "original_height": h,
                        "value": {"points": points, "closed": True, "polygonlabels": [category_name(obj["category_id"])]}})
    return regions


class Annotator(threading.Thread):
    """Opens every open task of every project, labels it from the truth (or skips it), submits."""

    def __init__(self, url: str, token: str, truth: dict, cats: dict):
        super().__init__(daemon=True)
        self.url, self.truth, self.cats = url, truth, cats
        self.s = requests.Session()
        self.s.headers["Authorization"] = f"Token {token}"
        self.stop = threading.Event()
        self.done = self.skipped = self.regions = 0
        self.errors: list[str] = []

    def tasks(self, project: int) -> list[dict]:
        out, page = [], 1
        while True:
            data = self.s.get(f"{self.url}/api/tasks", params={"project": project, "page": page, "page_size": 100,
                                                                "fields": "all"}, timeout=60).json()
            out += data["tasks"]
            if len(out) >= data["total"] or not data["tasks"]:
                return out
            page += 1

    def label(self, task: dict) -> None:
        d = task["data"]
        key = FrameKey(d["scene_id"], int(d["episode_index"]), int(d["frame_index"]))
        if (self.done + self.skipped + 1) % SKIP_EVERY == 0:
            body = {"result": [], "was_cancelled": True}
            self.skipped += 1
        else:
            result = truth_regions(key, self.truth[key], self.cats)
            body = {"result": result, "was_cancelled": False, "lead_time": 12.0}
            if task.get("predictions"):
                body["parent_prediction"] = task["predictions"][0]["id"]
            self.done += 1
            self.regions += len(result)
        self.s.post(f"{self.url}/api/tasks/{task['id']}/annotations", json=body, timeout=60).raise_for_status()

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                for project in self.s.get(f"{self.url}/api/projects", timeout=60).json()["results"]:
                    for task in self.tasks(project["id"]):
                        if not task.get("annotations"):
                            self.label(task)
            except (requests.RequestException, KeyError, ValueError) as e:
                self.errors.append(repr(e))
            self.stop.wait(3.0)


def overrides(data: Path) -> list[str]:
    """The pipeline's placeholders set (``-s``), and sizes a shared 2-core CPU runs in minutes."""
    ckpt = data / "models" / "my_maskrcnn.pt"
    tv = json.dumps({"optimizer": "sgd", "lr": 0.01, **TOY})
    s = [f"collect.lerobot.path={data / 'lerobot' / 'my_dataset'}", "collect.lerobot.max_fps=null",
         f"collect_eval.lerobot.path={data / 'lerobot' / 'my_eval_dataset'}", "collect_eval.lerobot.max_fps=null",
         f"evaluate.checkpoints={json.dumps({'pretrained': str(ckpt)})}", "evaluate.min_size=96", "evaluate.batch_size=8"]
    for r in ("r1", "r2"):
        s += [f"detect_{r}.batch_size=8", f"detect_{r}.score_threshold=0.01", f"detect_{r}.min_size=96",
              f"select_{r}.budget=20", f"select_{r}.min_frame_gap=2", f"select_{r}.max_class_share=0.5",
              f"labels_{r}.poll_s=5", f"finetune_{r}.epochs=2", f"finetune_{r}.batch_size=3", f"finetune_{r}.torchvision={tv}"]
    return s + [f"detect_r1.checkpoint={ckpt}", f"finetune_r1.checkpoint={ckpt}", "labels_eval.poll_s=5"]


def stage_summaries(work: Path) -> dict[str, dict[str, Any]]:
    """Each finished stage's seconds and summary, from its manifest."""
    out = {}
    for manifest in sorted(work.glob("*/manifest.json")):
        m = json.loads(manifest.read_text())
        out[m["stage"]] = {"type": m["type"], "seconds": m["seconds"], "summary": m["summary"]}
    return out


def run_statuses(log: str) -> dict[str, int]:
    """How many stages the run table of ``curator run`` shows as ran / cached / failed."""
    return {s: log.count(f"│ {s} ") for s in ("ran", "cached", "failed")}


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    data = out / "data"
    (data / "models").mkdir(parents=True, exist_ok=True)
    truth, cats = dataset(data / "lerobot" / "my_dataset", "train-0001", episodes=3, steps=49)
    eval_truth, eval_cats = dataset(data / "lerobot" / "my_eval_dataset", "val-0000", episodes=1, steps=29)
    random_mobilenet(data / "models" / "my_maskrcnn.pt")
    server = lss.start(out / "label-studio", port=PORT)
    person = Annotator(server.url, server.token, {**truth, **eval_truth}, {**cats, **eval_cats})
    try:
        print(f"Label Studio at {server.url} started in {server.start_seconds:.1f} s", flush=True)
        person.start()
        env = {**os.environ, "LABEL_STUDIO_API_KEY": server.token, "PYTHONPATH": str(REPO)}
        cmd = [sys.executable, "-c", "from curator.cli import app; app()", "run", str(PIPELINE), "--workdir", str(out / "work"),
               "-q", *[a for o in overrides(data) for a in ("-s", o)]]
        t0 = time.perf_counter()
        run = subprocess.run(cmd, check=False, env=env, cwd=REPO, capture_output=True, text=True)
        seconds = time.perf_counter() - t0
        (out / "curator_run.log").write_text(run.stdout + run.stderr)
        again = subprocess.run(cmd, check=False, env=env, cwd=REPO, capture_output=True, text=True)  # nothing new: all cached
        (out / "curator_run_again.log").write_text(again.stdout + again.stderr)
    finally:
        person.stop.set()
        lss.stop(server)
    summaries = stage_summaries(out / "work")
    (out / "summaries.json").write_text(json.dumps(summaries, indent=1, default=str) + "\n")
    written = [*(out / "work").rglob("*"), *out.glob("*.log")]  # not the server's own data dir
    token_files = [str(f) for f in written if f.is_file() and server.token.encode() in f.read_bytes()]
    print(json.dumps({"returncode": run.returncode, "run_s": round(seconds, 1), "server_start_s": round(server.start_seconds, 1),
                      "second_run": {"returncode": again.returncode, "statuses": run_statuses(again.stdout + again.stderr)},
                      "annotator": {"done": person.done, "skipped": person.skipped, "regions": person.regions,
                                    "errors": person.errors[:5]},
                      "files_with_token": token_files}))


if __name__ == "__main__":
    main(Path(sys.argv[1]).resolve())
