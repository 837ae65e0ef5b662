"""Annotators in the loop against a REAL Label Studio server (curator/labeling/label_studio_server.py):
push frames with pre-annotations, annotate through the server's HTTP API as a person in the UI
would (accept, edit, delete, skip, leave open), pull, and check the labels are what was annotated."""

from __future__ import annotations

import http.server
import json
import threading

import numpy as np
import pytest
import requests
from support.labeling import run_stage_fn, synthetic_frames, write_stage
from support.pipelines import read_table

from curator.categories import category_name
from curator.detectors.rle import rle_to_mask
from curator.labeling.label_studio import LabelStudioError
from curator.pipeline.config import Pipeline, Settings
from curator.pipeline.manifest import cache_key
from curator.pipeline.runner import StageFailed

pytestmark = pytest.mark.timeout(600)
TOKEN_ENV = "CURATOR_TEST_LS_TOKEN"


def _selection(frames, n):
    return [{"scene_id": f["scene_id"], "episode_index": f["episode_index"], "frame_index": f["frame_index"],
             "rule": "test", "score": 1.0, "rank": i} for i, f in enumerate(frames[:n])]


@pytest.fixture(scope="module")
def run(tmp_path_factory, label_studio):
    """Six synthetic frames, their oracle labels as pseudo_label pre-annotations, selections of 4 and 6."""
    tmp = tmp_path_factory.mktemp("ls")
    frames, instances = synthetic_frames(episodes=2, frames=3)
    collect = write_stage(tmp, "collect", "collect", {"frames": frames, "instances": instances})
    run_stage_fn(tmp, "label", "label", {}, [collect])
    oracle = read_table(tmp, "label", "labels").to_pylist()
    pseudo = write_stage(tmp, "pseudo", "pseudo_label", {"labels": oracle})
    sel4 = write_stage(tmp, "sel4", "select", {"selections": _selection(frames, 4)})
    sel6 = write_stage(tmp, "sel6", "select", {"selections": _selection(frames, 6)})
    return {"tmp": tmp, "frames": frames, "oracle": oracle, "collect": collect, "pseudo": pseudo, "sel4": sel4, "sel6": sel6}


@pytest.fixture
def token(monkeypatch, label_studio):
    monkeypatch.setenv(TOKEN_ENV, label_studio.token)
    return label_studio.token


def _params(server, project, **kw):
    return {"url": server.url, "token_env": TOKEN_ENV, "project": project, **kw}


class Person:
    """An annotator in Label Studio's UI, through the HTTP calls the UI makes."""

    def __init__(self, server):
        self.url = server.url
        self.s = requests.Session()
        self.s.headers["Authorization"] = f"Token {server.token}"

    def task(self, tid):
        r = self.s.get(f"{self.url}/api/tasks/{tid}")
        r.raise_for_status()
        return r.json()

    def submit(self, tid, result, prediction=None):
        body = {"result": result, "was_cancelled": False, "ground_truth": False, "lead_time": 3.5}
        if prediction is not None:
            body["parent_prediction"] = prediction
        r = self.s.post(f"{self.url}/api/tasks/{tid}/annotations", json=body)
        r.raise_for_status()
        return r.json()["id"]

    def update(self, annotation_id, result):
        self.s.patch(f"{self.url}/api/annotations/{annotation_id}", json={"result": result}).raise_for_status()

    def skip(self, tid):
        self.s.post(f"{self.url}/api/tasks/{tid}/annotations", json={"result": [], "was_cancelled": True}).raise_for_status()


def _objects(rows, key):
    """(category, mask) of one frame's labels rows, in annotation order (the empty marker: none)."""
    rows = sorted((r for r in rows if (r["scene_id"], r["episode_index"], r["frame_index"]) == tuple(key)),
                  key=lambda r: r["annotation_index"])
    return [(r["category_id"], rle_to_mask(r["mask_rle"], 48, 64)) for r in rows if r["category_id"]]


def _filled(mask):
    from scipy.ndimage import binary_fill_holes

    return binary_fill_holes(mask)  # Label Studio pre-annotations are outer polygons (holes filled)


def _same(got, want):
    assert [c for c, _ in got] == [c for c, _ in want]
    for (_, a), (_, b) in zip(got, want):
        assert np.array_equal(a, b)


def _pull_is_cached(tmp, params, inputs, name="pull") -> bool:
    """Whether the planner would skip the pull stage ``name`` now: its cache key (with the
    server's content now) equals the one its manifest recorded."""
    from curator.pipeline.config import Stage, StageSpec
    from curator.pipeline.manifest import read_manifest
    from curator.pipeline.registry import get_stage_type

    st = get_stage_type("collect_annotations")
    spec = StageSpec(name=name, type=st.name, params=params, inputs=[i.name for i in inputs])
    stage = Stage(spec=spec, type=st, params=st.params.model_validate(params))
    pipeline = Pipeline(path=None, workdir=tmp, seed=0, settings=Settings(device="cpu"), stages=[stage])
    key = cache_key(stage, {i.name: i.manifest.output_digest for i in inputs}, pipeline)
    return key == read_manifest(tmp / name).cache_key


def test_push_annotate_pull_round_trip(run, label_studio, token):
    tmp, server = run["tmp"], label_studio
    print(f"\nLabel Studio started in {server.start_seconds:.1f} s")
    inputs4 = [run["collect"], run["pseudo"], run["sel4"]]
    s1, _ = run_stage_fn(tmp, "push1", "annotate", _params(server, "round trip", polygon_tolerance=0.0), inputs4)
    assert (s1["new_tasks"], s1["tasks"]) == (4, 4) and s1["project_url"].startswith(server.url)
    s2, _ = run_stage_fn(tmp, "push2", "annotate", _params(server, "round trip", polygon_tolerance=0.0), inputs4)
    assert (s2["new_tasks"], s2["already_in_project"], s2["project_id"]) == (0, 4, s1["project_id"])
    s3, push3 = run_stage_fn(tmp, "push3", "annotate", _params(server, "round trip", polygon_tolerance=0.0),
                             [run["collect"], run["pseudo"], run["sel6"]])
    assert (s3["new_tasks"], s3["already_in_project"], s3["tasks"]) == (2, 4, 6)
    tasks = {tuple(r[k] for k in ("scene_id", "episode_index", "frame_index")): r["task_id"]
             for r in read_table(tmp, "push3", "annotation_tasks").to_pylist()}
    assert len(set(tasks.values())) == 6
    assert sorted(tasks.items())[:4] == sorted({tuple(r[k] for k in ("scene_id", "episode_index", "frame_index")): r["task_id"]
                                                for r in read_table(tmp, "push1", "annotation_tasks").to_pylist()}.items())
    keys = sorted(tasks)
    person, oracle = Person(server), run["oracle"]
    want = {}

    # task 1: the pre-annotation is right; the annotator accepts it
    t = person.task(tasks[keys[0]])
    pred = t["predictions"][0]
    assert pred["model_version"] == "curator-simulator" and all(r["score"] == 1.0 for r in pred["result"])
    person.submit(t["id"], pred["result"], prediction=pred["id"])
    want[keys[0]] = [(c, _filled(m)) for c, m in _objects(oracle, keys[0])]

    # task 2: accepted, then edited: the first object becomes a 20x10 'tv' rectangle drawn as a polygon
    t = person.task(tasks[keys[1]])
    aid = person.submit(t["id"], t["predictions"][0]["result"])
    result = [dict(r) for r in t["predictions"][0]["result"]]
    first = result[0]["id"].rsplit("-", 1)[0]
    result = [r for r in result if not r["id"].startswith(first + "-")]
    square = [[10 / 64 * 100, 20 / 48 * 100], [30 / 64 * 100, 20 / 48 * 100], [30 / 64 * 100, 30 / 48 * 100], [10 / 64 * 100, 30 / 48 * 100]]
    result.insert(0, {"id": "edited1", "from_name": "polygon", "to_name": "image", "type": "polygonlabels",
                      "original_width": 64, "original_height": 48,
                      "value": {"points": square, "closed": True, "polygonlabels": ["tv"]}})
    person.update(aid, result)
    mask = np.zeros((48, 64), bool)
    mask[20:30, 10:30] = True
    want[keys[1]] = [(6, mask)] + [(c, _filled(m)) for c, m in _objects(oracle, keys[1])[1:]]
    assert category_name(6) == "tv"

    # task 3: the second object is not there; the annotator deletes its regions
    t = person.task(tasks[keys[2]])
    result = t["predictions"][0]["result"]
    second = sorted({r["id"].rsplit("-", 1)[0] for r in result})[1]
    person.submit(t["id"], [r for r in result if not r["id"].startswith(second + "-")])
    objs = _objects(oracle, keys[2])
    want[keys[2]] = [(c, _filled(m)) for i, (c, m) in enumerate(objs) if i != 1]

    person.skip(tasks[keys[3]])  # task 4: skipped
    person.submit(tasks[keys[4]], [])  # task 5: nothing to label: "labeled, empty"
    want[keys[4]] = []
    # task 6: left open

    inputs = [run["collect"], push3]
    params = _params(server, "round trip", min_completed=5)
    summary, _ = run_stage_fn(tmp, "pull", "collect_annotations", params, inputs)
    assert (summary["done"], summary["skipped"], summary["open"], summary["tasks"]) == (4, 1, 1, 6)
    labels = read_table(tmp, "pull", "labels").to_pylist()
    assert {r["label_source"] for r in labels} == {"label_studio"}
    labeled = {(r["scene_id"], r["episode_index"], r["frame_index"]) for r in labels}
    assert labeled == set(want)  # the skipped and the open frame stay unlabeled
    for key, objects in want.items():
        _same(_objects(labels, key), objects)
    assert _pull_is_cached(tmp, params, inputs)  # nothing new on the server: the planner skips the pull

    person.submit(tasks[keys[5]], [])  # more annotation: the pull is stale, and pulls it
    assert not _pull_is_cached(tmp, params, inputs)
    summary, _ = run_stage_fn(tmp, "pull", "collect_annotations", params, inputs)
    assert (summary["done"], summary["open"]) == (5, 0)
    assert _pull_is_cached(tmp, params, inputs)

    # the token is nowhere in the workdir (manifests, tables, task lists)
    for f in tmp.rglob("*"):
        if f.is_file():
            assert server.token.encode() not in f.read_bytes(), f


def test_pull_waits_for_min_completed_then_says_how_many_are_open(run, label_studio, token):
    tmp, server = run["tmp"], label_studio
    run_stage_fn(tmp, "wpush", "annotate", _params(server, "waiting"), [run["collect"], run["pseudo"], run["sel4"]])
    with pytest.raises(StageFailed, match=r"0 of 4 tasks finished \(0 done, 0 skipped, 4 open\) after waiting 1 s"):
        run_stage_fn(tmp, "wpull", "collect_annotations", _params(server, "waiting", min_completed=0.5, wait_s=1.0, poll_s=0.5),
                     [run["collect"]])


def test_a_later_round_in_the_same_project_leaves_the_earlier_pull_cached(run, label_studio, token):
    """Round 2 pushes to round 1's project and its tasks get annotated: round 1's pull (and so its
    fine-tune and everything after) stays cached; more annotation of round 1's tasks reruns it."""
    tmp, server = run["tmp"], label_studio
    person = Person(server)
    _, push1 = run_stage_fn(tmp, "rpush1", "annotate", _params(server, "rounds"), [run["collect"], run["pseudo"], run["sel4"]])
    ids1 = [r["task_id"] for r in read_table(tmp, "rpush1", "annotation_tasks").to_pylist()]
    for tid in ids1[:3]:
        person.submit(tid, [])
    params, inputs = _params(server, "rounds", min_completed=3), [run["collect"], push1]
    run_stage_fn(tmp, "rpull1", "collect_annotations", params, inputs)
    s2, _ = run_stage_fn(tmp, "rpush2", "annotate", _params(server, "rounds"), [run["collect"], run["pseudo"], run["sel6"]])
    assert s2["new_tasks"] == 2
    for r in read_table(tmp, "rpush2", "annotation_tasks").to_pylist():
        if r["task_id"] not in ids1:
            person.submit(r["task_id"], [])  # round 2's own tasks annotated
    assert _pull_is_cached(tmp, params, inputs, "rpull1")
    person.submit(ids1[3], [])  # round 1's last task annotated: its pull is stale
    assert not _pull_is_cached(tmp, params, inputs, "rpull1")


def test_project_with_other_labels_is_refused_by_name(run, label_studio, token):
    s = requests.Session()
    s.headers["Authorization"] = f"Token {label_studio.token}"
    config = '<View><Image name="image" value="$image"/><PolygonLabels name="polygon" toName="image">' \
             '<Label value="chair"/><Label value="robot"/></PolygonLabels></View>'
    s.post(f"{label_studio.url}/api/projects", json={"title": "foreign", "label_config": config}).raise_for_status()
    with pytest.raises(StageFailed, match=r"labels curator does not know: robot.*lacks curator's categories: couch"):
        run_stage_fn(run["tmp"], "fpush", "annotate", _params(label_studio, "foreign"), [run["collect"], run["sel4"]])


def test_unknown_label_and_vanished_frame_are_reported(run, label_studio, token):
    tmp, server = run["tmp"], label_studio
    _, push = run_stage_fn(tmp, "upush", "annotate", _params(server, "bad input"), [run["collect"], run["pseudo"], run["sel4"]])
    ids = [r["task_id"] for r in read_table(tmp, "upush", "annotation_tasks").to_pylist()]
    person = Person(server)
    t = person.task(ids[0])
    result = [dict(r) for r in t["predictions"][0]["result"]]
    result[1] = {**result[1], "value": {**result[1]["value"], "polygonlabels": ["robot"]}}
    person.submit(ids[0], result)
    with pytest.raises(StageFailed, match=r"'robot'\) is not a curator category"):
        run_stage_fn(tmp, "upull", "collect_annotations", _params(server, "bad input"), [run["collect"], push])
    # frames input without the pushed frames (another collect)
    other_frames, _ = synthetic_frames(episodes=1, frames=2, scene_id="other")
    other = write_stage(tmp, "other", "collect", {"frames": other_frames})
    with pytest.raises(StageFailed, match=r"not a frame of the frames input"):
        run_stage_fn(tmp, "upull", "collect_annotations", _params(server, "bad input"), [other, push])


def test_wrong_token_names_the_variable(run, label_studio, monkeypatch):
    monkeypatch.setenv(TOKEN_ENV, "not-the-token")
    with pytest.raises(StageFailed, match=rf"refused the token in \${TOKEN_ENV} \(HTTP 401"):
        run_stage_fn(run["tmp"], "tpush", "annotate", _params(label_studio, "x"), [run["collect"], run["sel4"]])
    monkeypatch.delenv(TOKEN_ENV)
    with pytest.raises(StageFailed, match=rf"environment variable {TOKEN_ENV} is not set"):
        run_stage_fn(run["tmp"], "tpush", "annotate", _params(label_studio, "x"), [run["collect"], run["sel4"]])


def _label_studio_pids() -> set[int]:
    """Every running Label Studio server process (its command line names label-studio)."""
    import psutil

    pids = set()
    for p in psutil.process_iter(["pid", "cmdline"]):
        if any("label-studio" in part for part in p.info["cmdline"] or []):
            pids.add(p.info["pid"])
    return pids


def test_bench_label_studio_quick_stops_its_server(label_studio):
    """`curator bench label_studio --quick` (tests/test_benchmarks_quick.py runs the other benches):
    it starts a server of its own (the session's fixture only waits for the venv), pushes 5 frames
    twice (the second adds none), annotates them, pulls them, and leaves no server running."""
    from typer.testing import CliRunner

    from curator.cli import app

    before = _label_studio_pids()
    res = CliRunner().invoke(app, ["bench", "label_studio", "--json", "--quick"])
    assert res.exit_code == 0, res.output
    result = json.loads(res.output.strip().splitlines()[-1])
    assert (result["tasks"], result["push_again_new_tasks"], result["pull_open"]) == (5, 0, 0)
    assert result["push_s"] > 0 and result["pull_s"] > 0 and result["prediction_regions"] > 0
    assert result["cpu_model"] and result["commit"] and result["date"]
    assert _label_studio_pids() <= before  # the bench's own server is gone


# -- error paths without the real server --------------------------------------------------------


def test_server_down_names_the_url(tmp_path, monkeypatch):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    monkeypatch.setenv(TOKEN_ENV, "x" * 40)
    from curator.labeling.label_studio import Client

    with pytest.raises(LabelStudioError, match=rf"cannot reach Label Studio at http://127.0.0.1:{port}"):
        Client(f"http://127.0.0.1:{port}", TOKEN_ENV).find_project("p")


class _Failing(http.server.BaseHTTPRequestHandler):
    """Recorded answers of a server that breaks mid-pull: the project list, then a 500 on the tasks."""

    def do_GET(self):
        if self.path.startswith("/api/projects"):
            from curator.labeling.coco import label_studio_config

            project = {"id": 3, "title": "p", "label_config": label_studio_config()}
            body = json.dumps({"count": 1, "next": None, "results": [project]}).encode()
            self.send_response(200)
        else:
            body = b'{"detail": "database is locked"}'
            self.send_response(500)
        self.send_header("Content-Type", "application/json")
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


def test_server_error_mid_pull_is_reported_and_keeps_nothing_half_done(tmp_path, monkeypatch):
    server = http.server.HTTPServer(("127.0.0.1", 0), _Failing)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        monkeypatch.setenv(TOKEN_ENV, "x" * 40)
        frames, _ = synthetic_frames(episodes=1, frames=2)
        collect = write_stage(tmp_path, "collect", "collect", {"frames": frames})
        url = f"http://127.0.0.1:{server.server_port}"
        with pytest.raises(StageFailed, match=rf"Label Studio at {url} answered HTTP 500 to GET {url}/api/tasks.*database is locked"):
            run_stage_fn(tmp_path, "pull", "collect_annotations", _params(type("S", (), {"url": url}), "p"), [collect])
        assert not (tmp_path / "pull" / "manifest.json").exists()
    finally:
        server.shutdown()


def test_http_off_loopback_warns_and_loopback_does_not(caplog):
    from curator.labeling.label_studio import check_url

    with caplog.at_level("WARNING", logger="curator"):
        assert check_url("http://127.0.0.1:8080/") == "http://127.0.0.1:8080"
        assert check_url("https://labels.example.org") == "https://labels.example.org"
        assert not caplog.records
        check_url("http://10.1.2.3:8080")
    assert "plain http off loopback" in caplog.text and "10.1.2.3" in caplog.text


def test_pipeline_file_is_valid():
    from pathlib import Path

    from curator.pipeline import load_pipeline

    pipeline = load_pipeline(Path(__file__).resolve().parents[1] / "pipelines" / "label_studio_rounds.yaml", check_paths=False)
    pulls = [s for s in pipeline.stages if s.type.name == "collect_annotations"]
    assert [s.name for s in pulls] == ["labels_r1", "labels_r2", "labels_eval"]
    assert pulls[0].params.min_completed == 0.9 and isinstance(pulls[0].params.min_completed, float)
    assert {s.params.token_env for s in pipeline.stages if s.type.name in ("annotate", "collect_annotations")} == {"LABEL_STUDIO_API_KEY"}
    assert {"labels_r1", "score_r2"} <= set(pipeline.stage("select_r2").spec.inputs)


def test_server_environment_has_no_network_and_none_of_the_users_settings(tmp_path):
    from curator.labeling.label_studio_server import server_env

    env = server_env({"PATH": "/bin", "LABEL_STUDIO_HOST": "https://x.org", "DJANGO_DEBUG": "1"}, tmp_path, "t0ken")
    assert env["PATH"] == "/bin" and "LABEL_STUDIO_HOST" not in env and "DJANGO_DEBUG" not in env
    assert (env["LABEL_STUDIO_USER_TOKEN"], env["LABEL_STUDIO_BASE_DATA_DIR"]) == ("t0ken", str(tmp_path))
    assert env["LATEST_VERSION_CHECK"] == "false" and env["SENTRY_DSN"] == ""  # no call to pypi.org or sentry


def test_a_background_install_is_waited_for_and_its_failure_shows_its_log(tmp_path):
    from curator.labeling.label_studio_server import install_state, wait_for_install

    status = tmp_path / "status"
    assert install_state(None) == ("running", "")
    with pytest.raises(RuntimeError, match=r"did not finish within 0 s \(its status file .*status is not written yet\)"):
        wait_for_install(status, timeout_s=0, poll_s=0.01)
    log = tmp_path / "install.log"
    log.write_text("Collecting label-studio\nERROR: No matching distribution found for label-studio==1.23.*\n")
    status.write_text(f"failed {log}\n")
    with pytest.raises(RuntimeError, match=r"(?s)install running in the background failed.*No matching distribution.*to install it: bash install.sh"):
        wait_for_install(status, poll_s=0.01)
    status.write_text("ok\n")
    assert wait_for_install(status, poll_s=0.01) < 1


def test_a_run_with_its_own_categories_pushes_a_project_that_labels_them(run, label_studio, token):
    """settings.categories reach Label Studio: the project curator creates labels the run's list,
    and a run with the paper's six refuses that project by name."""
    own = Settings(device="cpu", categories=["person", {"name": "mug", "coco": "cup"}, "door"])
    tmp = run["tmp"]
    collect = write_stage(tmp, "collect_own", "collect", {"frames": run["frames"]}, categories=["person", "mug", "door"])
    sel = write_stage(tmp, "sel_own", "select", {"selections": _selection(run["frames"], 2)}, categories=["person", "mug", "door"])
    summary, _ = run_stage_fn(tmp, "push_own", "annotate", _params(label_studio, "own categories"), [collect, sel], settings=own)
    assert summary["new_tasks"] == 2
    s = requests.Session()
    s.headers["Authorization"] = f"Token {label_studio.token}"
    config = s.get(f"{label_studio.url}/api/projects/{summary['project_id']}").json()["label_config"]
    assert all(f'value="{name}"' in config for name in ("person", "mug", "door")) and 'value="chair"' not in config
    with pytest.raises(StageFailed, match="lacks curator's categories: chair"):
        run_stage_fn(tmp, "push_paper", "annotate", _params(label_studio, "own categories"), [run["collect"], run["sel4"]])
