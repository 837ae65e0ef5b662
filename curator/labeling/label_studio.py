"""Label Studio over its REST API: a project from curator's labeling config, one task per frame
with pre-annotations, and the finished annotations back as a COCO dict for the validated import.

Why the REST API and not ``label-studio-sdk``: every 2.x SDK pins ``opencv-python-headless<4.13``
(and through it ``numpy<2.3``) and pulls in nltk, black and a code generator; curator runs on
opencv 5 and numpy 2.4, and needs five endpoints. ``requests`` talks to them directly:

- ``GET/POST /api/projects``: find a project by title, or create it;
- ``POST /api/projects/{id}/import?commit_to_project=false``: upload images (no task yet);
- ``POST /api/projects/{id}/import?return_task_ids=true``: tasks with ``predictions``;
- ``GET /api/tasks?project={id}&fields=all``: tasks with their annotations (paged).

The token comes from an environment variable (named by the stage's ``token_env``); it is sent in
the Authorization header and never stored, logged or put in an error message. A legacy token is
sent as ``Token <key>``; a personal access token (a JWT) is exchanged for an access token first.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlparse

from curator.categories import PAPER_CATEGORIES, CategorySet
from curator.labeling.coco import coco_categories, label_studio_config
from curator.labeling.coco_import import FrameInfo
from curator.store.frames import FrameKey, frame_stem

log = logging.getLogger("curator")

DEFAULT_URL = "http://127.0.0.1:8080"
DEFAULT_TOKEN_ENV = "LABEL_STUDIO_API_KEY"
TOOL = "label_studio"
"""The ``label_source`` of labels pulled from Label Studio."""
PAGE_SIZE = 100
LOOPBACK = {"127.0.0.1", "localhost", "::1"}
_warned: set[str] = set()


class LabelStudioError(RuntimeError):
    """Label Studio is unreachable, refused the token, or answered with an error; the message
    names the URL (and the token's variable, never its value) and what to do."""


def api_token(token_env: str) -> str:
    """The access token from the environment variable ``token_env``."""
    token = os.environ.get(token_env, "").strip()
    if not token:
        raise LabelStudioError(
            f"the environment variable {token_env} is not set: export it with your Label Studio access token "
            f"(Label Studio: Account & Settings > Legacy Token or Personal Access Token); never put the token in a pipeline file"
        )
    return token


def check_url(url: str) -> str:
    """``url`` without a trailing slash; warns (once) when it is plain http off loopback, where the
    token and the images would cross the network unencrypted."""
    parsed = urlparse(url)
    if parsed.scheme not in ("http", "https") or not parsed.hostname:
        raise LabelStudioError(f"url {url!r} is not an http(s) URL such as {DEFAULT_URL}")
    if parsed.scheme == "http" and parsed.hostname not in LOOPBACK and url not in _warned:
        _warned.add(url)
        log.warning("Label Studio at %s is plain http off loopback: the token and the images travel unencrypted; use https", url)
    return url.rstrip("/")


def _is_jwt(token: str) -> bool:
    return token.count(".") == 2 and token.startswith("ey")


class Client:
    """The few Label Studio endpoints curator uses, with errors that say what to fix."""

    def __init__(self, url: str, token_env: str = DEFAULT_TOKEN_ENV, timeout: float = 60.0):
        import requests

        self.url = check_url(url)
        self.token_env = token_env
        self.timeout = timeout
        self.session = requests.Session()
        token = api_token(token_env)
        if _is_jwt(token):  # a personal access token: a refresh token, exchanged for a short-lived access token
            access = self._call("POST", "/api/token/refresh", json={"refresh": token}, auth=False)["access"]
            self.session.headers["Authorization"] = f"Bearer {access}"
        else:
            self.session.headers["Authorization"] = f"Token {token}"

    def _call(self, method: str, path: str, auth: bool = True, **kwargs: Any) -> Any:
        import requests

        where = f"{method} {self.url}{path}"
        try:
            r = (self.session if auth else requests).request(method, self.url + path, timeout=self.timeout, **kwargs)
        except requests.ConnectionError:
            raise LabelStudioError(f"cannot reach Label Studio at {self.url} ({where}): is the server running there? "
                                   f"(e.g. `label-studio start`; or set the stage's url)") from None
        except requests.Timeout:
            raise LabelStudioError(f"Label Studio at {self.url} did not answer {where} within {self.timeout:.0f} s") from None
        if r.status_code in (401, 403):
            raise LabelStudioError(f"Label Studio at {self.url} refused the token in ${self.token_env} (HTTP {r.status_code} "
                                   f"to {where}): set {self.token_env} to a valid access token of that server")
        if r.status_code >= 400:
            raise LabelStudioError(f"Label Studio at {self.url} answered HTTP {r.status_code} to {where}: {r.text[:500]}")
        try:
            return r.json() if r.content else None
        except ValueError:
            raise LabelStudioError(f"Label Studio at {self.url} answered {where} with something that is not JSON "
                                   f"(is {self.url} a Label Studio server?): {r.text[:200]!r}") from None

    # -- projects ------------------------------------------------------------------------------

    def find_project(self, title: str) -> dict[str, Any] | None:
        """The project titled ``title`` (the lowest id when there are several), or None."""
        found, page = [], 1
        while True:
            data = self._call("GET", "/api/projects", params={"page": page, "page_size": PAGE_SIZE})
            found += [p for p in data["results"] if p.get("title") == title]
            if not data.get("next"):
                break
            page += 1
        return min(found, key=lambda p: p["id"]) if found else None

    def create_project(self, title: str, categories: CategorySet = PAPER_CATEGORIES) -> dict[str, Any]:
        """A new project labeling ``categories`` (the run's) with curator's config."""
        return self._call("POST", "/api/projects", json={"title": title, "label_config": label_studio_config(categories),
                                                         "show_skip_button": True})

    def project_url(self, project_id: int) -> str:
        return f"{self.url}/projects/{project_id}/data"

    # -- tasks -----------------------------------------------------------------------------------

    def tasks(self, project_id: int) -> list[dict[str, Any]]:
        """Every task of the project with its annotations, in id order."""
        out: list[dict[str, Any]] = []
        page = 1
        while True:
            data = self._call("GET", "/api/tasks", params={"project": project_id, "page": page, "page_size": PAGE_SIZE,
                                                           "fields": "all"})
            out += data["tasks"]
            if len(out) >= int(data["total"]) or not data["tasks"]:
                break
            page += 1
        return sorted(out, key=lambda t: t["id"])

    def upload_images(self, project_id: int, images: Sequence[tuple[str, bytes]]) -> dict[str, str]:
        """Upload image files (no task yet) -> {file name: the URL a task's data points at}."""
        files = [(f"file{i}", (name, data, "application/octet-stream")) for i, (name, data) in enumerate(images)]
        ids = self._call("POST", f"/api/projects/{project_id}/import", params={"commit_to_project": "false"},
                         files=files)["file_upload_ids"]
        uploads = self._call("GET", f"/api/projects/{project_id}/file-uploads", params={"ids": json.dumps(ids)})
        out = {}
        for u in uploads:  # stored as upload/<project>/<8 hex>-<name>
            stored = u["file"].rsplit("/", 1)[-1]
            out[stored.split("-", 1)[1] if "-" in stored else stored] = "/data/" + u["file"]
        missing = [n for n, _ in images if n not in out]
        if missing:
            raise LabelStudioError(f"Label Studio at {self.url} did not store {len(missing)} uploaded image(s), e.g. {missing[0]}")
        return out

    def import_tasks(self, project_id: int, tasks: Sequence[Mapping[str, Any]]) -> list[int]:
        """Create tasks (with their predictions) -> their ids, in order."""
        data = self._call("POST", f"/api/projects/{project_id}/import", params={"return_task_ids": "true"}, json=list(tasks))
        ids = data.get("task_ids") or []
        if len(ids) != len(tasks):
            raise LabelStudioError(f"Label Studio at {self.url} created {len(ids)} of {len(tasks)} tasks in project {project_id}")
        return [int(i) for i in ids]


# -- the labeling config -------------------------------------------------------------------------

LABEL_CONTROLS = {"polygon": "PolygonLabels", "bbox": "RectangleLabels"}
"""The controls of curator's config (curator.labeling.coco.label_studio_config) by name."""


def check_project_config(project: Mapping[str, Any], url: str, categories: CategorySet = PAPER_CATEGORIES) -> None:
    """Raise unless the project labels the run's ``categories`` with curator's polygon and box controls."""
    where = f"Label Studio project {project.get('title')!r} (id {project.get('id')}) at {url}"
    try:
        root = ET.fromstring(project.get("label_config") or "<View/>")
    except ET.ParseError as e:
        raise LabelStudioError(f"{where}: its labeling config is not XML ({e})") from None
    controls = {el.get("name"): el for el in root.iter() if el.tag.endswith("Labels")}
    problems = []
    for name, tag in LABEL_CONTROLS.items():
        el = controls.get(name)
        if el is None or el.tag != tag:
            problems.append(f"no <{tag} name=\"{name}\"> control")
            continue
        labels = {lab.get("value") for lab in el.iter("Label")}
        if unknown := sorted(labels - set(categories.names)):
            problems.append(f"{name}: labels curator does not know: {', '.join(unknown)}")
        if missing := [c for c in categories.names if c not in labels]:
            problems.append(f"{name}: lacks curator's categories: {', '.join(missing)}")
    if problems:
        raise LabelStudioError(f"{where} does not match curator's categories ({categories.describe()}): "
                               + "; ".join(problems) + ". Name another project (a new one gets curator's config), "
                               "or paste curator's config (label_studio_config.xml of an export) into its Labeling Interface")


# -- pulling -------------------------------------------------------------------------------------


def task_key(task: Mapping[str, Any]) -> FrameKey | None:
    """The frame key a curator task carries in its data, or None (a task added by hand)."""
    d = task.get("data") or {}
    try:
        return FrameKey(str(d["scene_id"]), int(d["episode_index"]), int(d["frame_index"]))
    except (KeyError, TypeError, ValueError):
        return None


def task_state(task: Mapping[str, Any]) -> tuple[str, dict[str, Any] | None]:
    """('done', the latest submitted annotation), ('skipped', None) when every annotation was
    cancelled (the annotator pressed Skip), or ('open', None) when there is none yet."""
    annotations = list(task.get("annotations") or [])
    submitted = [a for a in annotations if not a.get("was_cancelled")]
    if submitted:
        return "done", max(submitted, key=lambda a: (str(a.get("updated_at") or a.get("created_at") or ""), a["id"]))
    return ("skipped" if annotations else "open"), None


def content_digest(tasks: Iterable[Mapping[str, Any]]) -> str:
    """SHA-256 of what a pull reads from the tasks: ids, frame keys, states and annotation results.

    Times and counters are left out, so it changes exactly when the annotations do."""
    content = []
    for t in sorted(tasks, key=lambda t: t["id"]):
        state, ann = task_state(t)
        content.append([t["id"], task_key(t), state, ann and ann["id"], ann and ann.get("result")])
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()


def tasks_of_pull(every: list[dict[str, Any]], pushed: set[int] | None) -> dict[int, dict[str, Any]]:
    """The tasks a pull reads: those its annotate inputs pushed, else every curator task of the
    project. Only these enter its cache key, so a later round's tasks in the same project leave
    an earlier round's pull (and what depends on it) cached."""
    return {int(t["id"]): t for t in every if (int(t["id"]) in pushed if pushed is not None else task_key(t) is not None)}


def tasks_needed(min_completed: float, tasks: int) -> int:
    """The tasks a pull waits for: a count as it is; a share of the tasks, rounded up."""
    return math.ceil(min_completed * tasks) if isinstance(min_completed, float) else int(min_completed)


def finished_count(tasks: Iterable[Mapping[str, Any]]) -> int:
    """Tasks done or skipped: an annotator has finished with them."""
    return sum(task_state(t)[0] != "open" for t in tasks)


def state_counts(tasks: Iterable[Mapping[str, Any]]) -> dict[str, int]:
    """How many tasks are done, skipped and open (task_state)."""
    states = [task_state(t)[0] for t in tasks]
    return {s: states.count(s) for s in ("done", "skipped", "open")}


@dataclass
class SortedPull:
    """A pull's tasks sorted for the import; every list in task id order."""

    report: list[dict[str, Any]]
    """Each task's frame, state and annotation (the stage's tasks.json)."""
    done: list[tuple[int, FrameKey, int, int, Mapping[str, Any]]]
    """Done tasks of frames the frames input has, as annotations_coco takes them."""
    problems: list[str]
    """Done tasks whose frame the frames input lacks (reported with the import's problems)."""


def sort_pull(tasks: Mapping[int, Mapping[str, Any]], pushed: Mapping[int, FrameKey],
              frames: Mapping[FrameKey, FrameInfo]) -> SortedPull:
    """Report every task and keep the done ones whose frame is in ``frames``. A task's frame is
    the one its annotate input pushed it for, else the frame key in its data."""
    out = SortedPull([], [], [])
    for tid in sorted(tasks):
        state, ann = task_state(tasks[tid])
        key = pushed.get(tid) or task_key(tasks[tid])
        out.report.append({"task_id": tid, "frame": frame_stem(key), "state": state, "annotation_id": ann and ann["id"],
                           "completed_by": ann and ann.get("completed_by")})
        if state != "done":
            continue
        info = frames.get(key)
        if info is None:
            out.problems.append(f"task {tid} ({frame_stem(key)}): not a frame of the frames input; give collect_annotations "
                                "the frames stage that the annotate stage pushed")
            continue
        out.done.append((tid, key, info.width, info.height, ann))
    return out


def _object_of(region_id: str) -> str:
    """Regions of one object share an id prefix in curator's pre-annotations (``f3-o1-poly0``,
    ``f3-o1-poly1``, ``f3-o1-box``); a region drawn by a person is an object of its own."""
    for sep in ("-poly", "-box"):
        if sep in region_id:
            return region_id.rsplit(sep, 1)[0]
    return region_id


@dataclass
class CocoPull:
    coco: dict[str, Any]
    lone_boxes: int
    """Rectangles drawn without a polygon of the same object (kept only with box_only 'fill')."""
    problems: list[str]
    """Regions of a kind curator cannot import (brushes, keypoints: not in curator's config)."""


def annotations_coco(done: Sequence[tuple[int, FrameKey, int, int, Mapping[str, Any]]],
                     run: CategorySet = PAPER_CATEGORIES) -> CocoPull:
    """A COCO instances dict of finished tasks ``(task id, frame key, width, height, annotation)``,
    for curator.labeling.coco_import: image ids are task ids; each object's polygons become one
    annotation, a rectangle a box-only one; labels the run's categories do not name get categories
    of their own, so the import reports them by name."""
    categories = coco_categories(run)
    ids = {c["name"]: c["id"] for c in categories}
    images, annotations = [], []
    lone, problems = 0, []
    for task_id, key, width, height, ann in done:
        images.append({"id": task_id, "file_name": frame_stem(key) + ".png", "width": width, "height": height})
        objects: dict[str, dict[str, Any]] = {}
        boxes: list[tuple[str, dict[str, Any]]] = []
        for region in ann.get("result") or []:
            kind, value = region.get("type"), region.get("value") or {}
            w = float(region.get("original_width") or width)
            h = float(region.get("original_height") or height)
            names = value.get(kind) if isinstance(value.get(kind), list) else []
            name = names[0] if len(names) == 1 else ("/".join(map(str, names)) or "(no label)")
            if name not in ids:
                ids[name] = len(ids) + 1
                categories.append({"id": ids[name], "name": name, "supercategory": "object"})
            obj = _object_of(str(region.get("id", len(objects))))
            if kind == "polygonlabels":
                ring = [c for x, y in value.get("points") or [] for c in (x * w / 100.0, y * h / 100.0)]
                entry = objects.setdefault(obj, {"category_id": ids[name], "segmentation": []})
                entry["segmentation"].append(ring)
            elif kind == "rectanglelabels":
                boxes.append((obj, {"category_id": ids[name], "bbox": [value.get("x", 0) * w / 100, value.get("y", 0) * h / 100,
                                                                    value.get("width", 0) * w / 100, value.get("height", 0) * h / 100]}))
            else:
                problems.append(f"task {task_id}: region {region.get('id')!r} is a {kind} region; curator imports "
                                "polygons (and rectangles): redraw it as a polygon")
        for obj, box in boxes:  # a rectangle beside its object's polygons repeats them; its mask comes from them
            if obj not in objects:
                lone += 1
                objects[obj + "-box"] = box
        for entry in objects.values():
            annotations.append({"id": len(annotations) + 1, "image_id": task_id, "iscrowd": 0, **entry})
    coco = {"images": images, "annotations": annotations, "categories": categories}
    return CocoPull(coco=coco, lone_boxes=lone, problems=problems)
