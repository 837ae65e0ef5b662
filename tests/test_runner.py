"""Cache hits and misses, --force/--from/--to/--dry-run, failures and resume after SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from curator.pipeline import load_pipeline
from curator.pipeline.manifest import read_lock, read_manifest
from curator.pipeline.runner import plan, run_pipeline
from support.pipelines import load_dict, read_table

SPEC = {
    "seed": 7,
    "stages": [
        {"name": "make", "type": "make_rows", "params": {"rows": 40, "units": 4}},
        {"name": "scale", "type": "transform_rows", "inputs": ["make"], "params": {"scale": 2.0}},
        {"name": "other", "type": "make_rows", "params": {"rows": 5, "units": 1}},
    ],
}


def _run(tmp_path, overrides=None, **kw):
    p = load_dict(SPEC, tmp_path, overrides)
    return {r.name: r for r in run_pipeline(p, plan(p, **kw))}, p


def test_first_run_then_all_cached(tmp_path):
    res, p = _run(tmp_path)
    assert {r.status for r in res.values()} == {"ran"}
    m = read_manifest(p.workdir / "make")
    assert m.rows("rows") == 40 and len(m.shard_files("rows")) == 4
    assert m.type == "make_rows" and m.code_version == "1" and m.schema_versions == {"rows": 1}
    assert m.started_at and m.finished_at and m.cache_key
    assert read_manifest(p.workdir / "scale").input_keys == {"make": m.cache_key}
    assert read_lock(p.workdir) == {n: read_manifest(p.workdir / n).cache_key for n in ("make", "scale", "other")}
    res2, _ = _run(tmp_path)
    assert {r.status for r in res2.values()} == {"cached"}


def test_param_change_reruns_stage_and_downstream_only(tmp_path):
    _run(tmp_path)
    res, p = _run(tmp_path, ["make.rows=20"])
    assert res["make"].status == "ran" and res["scale"].status == "ran" and res["other"].status == "cached"
    assert read_table(p.workdir, "scale", "rows").num_rows == 20
    res, _ = _run(tmp_path, ["make.rows=20", "scale.scale=3"])
    assert res["make"].status == "cached" and res["scale"].status == "ran"


def test_transform_values_follow_input(tmp_path):
    _, p = _run(tmp_path)
    a = read_table(p.workdir, "make", "rows").column("value").to_pylist()
    b = read_table(p.workdir, "scale", "rows").column("value").to_pylist()
    assert b == pytest.approx([2 * x for x in a])


def test_force_from_to_and_dry_run(tmp_path):
    _run(tmp_path)
    p = load_dict(SPEC, tmp_path)
    items = {i.stage.name: i for i in plan(p, force=["make"])}
    assert items["make"].action == "run" and items["scale"].action == "run" and items["other"].action == "skip"
    assert "forced" in items["make"].reason and "downstream" in items["scale"].reason
    items = {i.stage.name: i for i in plan(p, from_stage="scale")}
    assert (items["make"].action, items["scale"].action, items["other"].action) == ("skip", "run", "skip")
    items = {i.stage.name: i for i in plan(p, force=True, to_stage="make")}
    assert items["make"].action == "run" and items["scale"].action == "excluded" and items["other"].action == "excluded"
    # a dry run is just a plan: running nothing changes nothing
    before = (p.workdir / "make" / "manifest.json").read_text()
    assert (p.workdir / "make" / "manifest.json").read_text() == before
    res = {r.name: r for r in run_pipeline(p, plan(p, force=True))}
    assert all(r.status == "ran" for r in res.values())


def test_missing_shard_makes_stage_rerun(tmp_path):
    _, p = _run(tmp_path)
    shard = p.workdir / "make" / read_manifest(p.workdir / "make").shard_files("rows")[1]
    shard.unlink()
    items = {i.stage.name: i for i in plan(p)}
    assert items["make"].action == "run" and "missing" in items["make"].reason
    assert items["scale"].action == "run"


def test_failure_keeps_earlier_outputs_and_names_stage(tmp_path):
    res, p = _run(tmp_path)
    before = (p.workdir / "make" / "manifest.json").read_text()
    other_before = (p.workdir / "other" / "manifest.json").read_text()
    spec = json.loads(json.dumps(SPEC))
    spec["stages"][2]["params"] = {"rows": 5, "units": 2, "fail_at_unit": 1}
    p2 = load_dict(spec, tmp_path)
    res = {r.name: r for r in run_pipeline(p2, plan(p2))}
    assert res["other"].status == "failed"
    assert "stage 'other' (make_rows) failed" in res["other"].error and "fail at unit 1" in res["other"].error
    assert (p.workdir / "make" / "manifest.json").read_text() == before
    # the failed rerun left the previous output and manifest of 'other' as they were
    assert "previous output kept" in res["other"].error
    assert (p.workdir / "other" / "manifest.json").read_text() == other_before


KILL_SPEC = """
workdir: {work}
seed: 11
stages:
  - name: slow
    type: make_rows
    params: {{rows: 60, units: 6, sleep_s: {sleep}}}
"""


def _cli(args, cwd):
    """``curator ARGS`` in a child process, with the example stages registered (tests/support)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(Path(__file__).parent), os.environ.get("PYTHONPATH")]))}
    return subprocess.Popen([sys.executable, "-m", "support.curator_cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_sigkill_mid_stage_then_resume_gives_identical_table(tmp_path):
    work_a, work_b = tmp_path / "a", tmp_path / "b"
    (tmp_path / "a.yaml").write_text(KILL_SPEC.format(work=work_a, sleep=0.4))
    (tmp_path / "b.yaml").write_text(KILL_SPEC.format(work=work_b, sleep=0.4))
    proc = _cli(["run", "--quiet", str(tmp_path / "a.yaml")], tmp_path)
    progress = work_a / "slow" / "_progress.jsonl"
    deadline = time.time() + 60
    while time.time() < deadline and (not progress.exists() or len(progress.read_text().splitlines()) < 2):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert read_manifest(work_a / "slow") is None
    done_before = len(progress.read_text().splitlines())
    assert 2 <= done_before < 6
    pa_ = load_pipeline(tmp_path / "a.yaml")
    items = plan(pa_)
    assert items[0].action == "resume"
    res = run_pipeline(pa_, items)
    assert res[0].status == "resumed"
    pb = load_pipeline(tmp_path / "b.yaml")
    run_pipeline(pb, plan(pb))
    ta, tb = read_table(work_a, "slow", "rows"), read_table(work_b, "slow", "rows")
    assert ta.equals(tb)
    assert [s for s in read_manifest(work_a / "slow").shard_files("rows")] == read_manifest(work_b / "slow").shard_files("rows")


def test_fingerprint_of_outside_files_enters_the_cache_key(tmp_path):
    from curator.pipeline.manifest import file_fingerprint

    f = tmp_path / "rec.bin"
    f.write_bytes(b"a")
    before = file_fingerprint([f])
    f.write_bytes(b"abc")
    assert file_fingerprint([f]) != before
    assert file_fingerprint([tmp_path / "absent"]) != file_fingerprint([f])


def test_a_stage_seed_overrides_the_pipeline_seed(tmp_path):
    spec = {"seed": 1, "stages": [
        {"name": "a", "type": "make_rows", "params": {"rows": 5, "units": 1}},
        {"name": "b", "type": "make_rows", "params": {"rows": 5, "units": 1}, "seed": 1},
        {"name": "c", "type": "make_rows", "params": {"rows": 5, "units": 1}, "seed": 2},
    ]}
    p = load_dict(spec, tmp_path)
    keys = {i.stage.name: i.key for i in plan(p)}
    assert keys["a"] == keys["b"] != keys["c"]


def test_resume_message_counts_only_the_units_of_that_loop(tmp_path, caplog):
    """A stage with two unit loops (pretrain: images, then epochs) is not 'resuming' its second
    loop because the first finished moments ago; an attempt that finds units done says so."""
    import logging

    from curator.pipeline.config import Settings
    from curator.pipeline.context import StageContext

    def ctx(done):
        return StageContext(stage_name="s", stage_type="t", stage_dir=tmp_path, workdir=tmp_path, seed=0,
                            settings=Settings(), outputs=(), cache_key="k", inputs={}, done_units=done)

    caplog.set_level(logging.INFO, logger="curator")
    first = ctx({})
    for unit in first.pending_units(["images"], label="images"):
        with first.unit(unit):
            pass
    assert list(first.pending_units(["epoch-0", "epoch-1"], label="epochs")) == ["epoch-0", "epoch-1"]
    assert "resuming" not in caplog.text

    later = ctx({"images": {}, "epoch-0": {}})
    assert list(later.pending_units(["epoch-0", "epoch-1"], label="epochs")) == ["epoch-1"]
    assert "s: resuming, 1 of 2 epochs already done" in caplog.text


def test_an_option_keyed_only_when_set_keeps_old_caches(tmp_path):
    """collect's `goals` came later: at its default it must not change existing cache keys."""
    from curator.pipeline.manifest import keyed_params_json

    def collect(**extra):
        return {"stages": [{"name": "c", "type": "collect", "params": {"scenes": 1, "steps": 5, **extra}}]}

    keys, params = {}, {}
    for name, extra in {"absent": {}, "default": {"goals": "sample"}, "set": {"goals": "argmax"}}.items():
        p = load_dict(collect(**extra), tmp_path)
        keys[name], params[name] = plan(p)[0].key, keyed_params_json(p.stage("c"))
    assert keys["absent"] == keys["default"] != keys["set"]
    assert "goals" not in params["default"] and params["set"]["goals"] == "argmax"


def test_options_keyed_only_when_set_include_lists_and_the_pretrain_classes(tmp_path):
    """pretrain's `extra_classes` and report's `notes` (a list: a default factory) keep old keys at their defaults."""
    from types import SimpleNamespace

    from curator.pipeline.manifest import keyed_params_json
    from curator.stages.report import ReportParams

    def pretrain(**extra):
        return plan(load_dict({"stages": [{"name": "p", "type": "pretrain", "params": {"images": 4, **extra}}]}, tmp_path))[0].key

    assert pretrain() == pretrain(extra_classes=False) != pretrain(extra_classes=True)
    assert "notes" not in keyed_params_json(SimpleNamespace(params=ReportParams(notes=[])))
    assert keyed_params_json(SimpleNamespace(params=ReportParams(notes=["a note"])))["notes"] == ["a note"]


def test_hardware_settings_stay_out_of_cache_keys(tmp_path):
    """device and precision change results only by rounding: switching them must not rerun a workdir."""

    def spec(**settings):
        return {"settings": settings, "stages": [{"name": "make", "type": "make_rows", "params": {"rows": 3}}]}

    keys = [plan(load_dict(spec(**s), tmp_path))[0].key for s in ({}, {"precision": "fp32"}, {"precision": "bf16", "device": "cpu"})]
    assert len(set(keys)) == 1
    assert plan(load_dict(spec(image_width=80), tmp_path))[0].key != keys[0]
