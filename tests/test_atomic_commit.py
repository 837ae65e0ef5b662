"""Atomic stage commit: a rerun builds beside the previous output and swaps it in only when
finished; a failing, killed or disk-full rerun keeps the previous output and manifest, and a
killed first run or rerun resumes."""

from __future__ import annotations

import errno
import math

import pytest
from pydantic import Field

from curator.pipeline import StageContext, StageParams, stage
from curator.pipeline import runner as runner_mod
from curator.pipeline.commit import finish_interrupted_swap, old_dir, rerun_dir
from curator.pipeline.runner import plan, run_pipeline
from support.pipelines import load_dict, read_table

KILL: dict[str, int | None] = {"at": None}  # unit at which the next run is "killed" (outside params)


class KillParams(StageParams):
    rows: int = Field(20, ge=0, description="Rows to write.")
    units: int = Field(5, ge=1, description="Units of work.")
    fail: bool = Field(False, description="Raise an error at the last unit.")


def kill_rows(ctx: StageContext, params: KillParams) -> dict:
    """Test stage: rows in units; KeyboardInterrupt at unit KILL['at'] stands for a SIGKILL."""
    per = math.ceil(params.rows / params.units)
    units = [f"u{i}" for i in range(params.units)]
    for unit in ctx.pending_units(units):
        i = units.index(unit)
        if KILL["at"] == i:
            raise KeyboardInterrupt
        if params.fail and i == params.units - 1:
            raise RuntimeError("told to fail")
        with ctx.unit(unit) as out:
            out.write("rows", [{"index": j, "value": float(j * j), "text": "r"} for j in range(i * per, min(params.rows, (i + 1) * per))])
    return {"rows": params.rows}


stage("kill_rows", params=KillParams, outputs=("rows",), version="1")(kill_rows)


@pytest.fixture(autouse=True)
def no_kill():
    yield
    KILL["at"] = None


def _pipeline(tmp_path, work: str = "work", **params):
    return load_dict({"workdir": str(tmp_path / work), "stages": [
        {"name": "rows", "type": "kill_rows", "params": params},
        {"name": "scale", "type": "transform_rows", "inputs": ["rows"]},
    ]}, tmp_path)


def _run(p):
    return {r.name: r for r in run_pipeline(p, plan(p))}


def _snapshot(p) -> dict[str, bytes]:
    d = p.workdir / "rows"
    return {str(f.relative_to(d)): f.read_bytes() for f in sorted(d.rglob("*")) if f.is_file()}


def test_a_failing_rerun_keeps_the_previous_output_and_manifest(tmp_path):
    p = _pipeline(tmp_path)
    _run(p)
    before = _snapshot(p)
    res = _run(_pipeline(tmp_path, rows=30, fail=True))
    assert res["rows"].status == "failed" and res["scale"].status == "not run"
    assert "previous output kept" in res["rows"].error
    assert _snapshot(p) == before
    assert read_table(p.workdir, "rows", "rows").num_rows == 20
    assert (rerun_dir(p.workdir / "rows") / "_progress.jsonl").exists()  # its finished units wait there
    assert {i.stage.name: i.action for i in plan(p)} == {"rows": "skip", "scale": "skip"}  # old params: still cached
    _run(p)
    assert not rerun_dir(p.workdir / "rows").exists()  # the abandoned attempt is dropped


def test_a_disk_full_rerun_keeps_the_previous_output(tmp_path, monkeypatch):
    p = _pipeline(tmp_path)
    _run(p)
    before = _snapshot(p)

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(runner_mod, "write_manifest", full)
    res = _run(_pipeline(tmp_path, rows=30))
    assert res["rows"].status == "failed" and "No space left" in res["rows"].error
    assert "previous output kept" in res["rows"].error and _snapshot(p) == before


def test_a_killed_first_run_resumes_to_the_same_table(tmp_path):
    p = _pipeline(tmp_path)
    KILL["at"] = 3
    with pytest.raises(KeyboardInterrupt):
        _run(p)
    KILL["at"] = None
    items = {i.stage.name: i for i in plan(p)}
    assert items["rows"].action == "resume" and "3 unit(s) done" in items["rows"].reason
    assert _run(p)["rows"].status == "resumed"
    ref = _pipeline(tmp_path, "ref")
    _run(ref)
    assert read_table(p.workdir, "rows", "rows").equals(read_table(ref.workdir, "rows", "rows"))


def test_a_killed_rerun_keeps_the_old_output_then_resumes_and_swaps(tmp_path):
    p = _pipeline(tmp_path)
    _run(p)
    before = _snapshot(p)
    p30 = _pipeline(tmp_path, rows=30)
    KILL["at"] = 2
    with pytest.raises(KeyboardInterrupt):
        _run(p30)
    KILL["at"] = None
    assert _snapshot(p) == before  # killed mid-rerun: the previous output is whole
    items = {i.stage.name: i for i in plan(p30)}
    assert items["rows"].action == "resume" and "interrupted rerun" in items["rows"].reason
    res = _run(p30)
    assert res["rows"].status == "resumed" and res["scale"].status == "ran"
    assert not rerun_dir(p.workdir / "rows").exists() and not old_dir(p.workdir / "rows").exists()
    ref = _pipeline(tmp_path, "ref", rows=30)
    _run(ref)
    for name in ("rows", "scale"):
        assert read_table(p.workdir, name, "rows").equals(read_table(ref.workdir, name, "rows"))


def test_a_swap_interrupted_between_its_renames_is_completed(tmp_path):
    p = _pipeline(tmp_path)
    _run(p)
    final = p.workdir / "rows"
    final.rename(old_dir(final))  # killed after the first rename: no stage folder
    (tmp_path / "built").mkdir()
    (tmp_path / "built" / "manifest.json").write_text("{}")
    (tmp_path / "built").rename(rerun_dir(final))
    finish_interrupted_swap(final)
    assert (final / "manifest.json").read_text() == "{}" and not old_dir(final).exists()
