"""The CLI through typer's CliRunner: run, cache, dry-run, validate, stages, status, errors."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from curator.cli import app

runner = CliRunner()

PIPE = """\
workdir: {work}
seed: 2
stages:
  - name: make
    type: make_rows
    params: {{rows: 12, units: 3}}
  - name: scale
    type: transform_rows
    inputs: [make]
"""


def _file(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text(PIPE.format(work=tmp_path / "work"))
    return p


def test_run_then_cached_then_override(tmp_path):
    p = _file(tmp_path)
    r = runner.invoke(app, ["--quiet", "run", str(p)])
    assert r.exit_code == 0, r.output
    assert "ran" in r.output and "rows: 12" in r.output
    r = runner.invoke(app, ["--quiet", "run", str(p)])
    assert r.exit_code == 0 and "cached" in r.output and " ran " not in r.output
    r = runner.invoke(app, ["--quiet", "run", str(p), "-s", "scale.scale=5", "--dry-run"])
    assert r.exit_code == 0 and "params changed: scale" in r.output
    other = tmp_path / "elsewhere"
    r = runner.invoke(app, ["--quiet", "run", str(p), "--workdir", str(other), "--to", "make"])
    assert r.exit_code == 0 and (other / "make" / "manifest.json").exists() and not (other / "scale").exists()


def test_validate_and_errors(tmp_path):
    p = _file(tmp_path)
    r = runner.invoke(app, ["validate", str(p)])
    assert r.exit_code == 0 and "make -> scale" in r.output
    bad = tmp_path / "bad.yaml"
    bad.write_text(PIPE.format(work=tmp_path / "w").replace("rows: 12", "rows: -1"))
    r = runner.invoke(app, ["validate", str(bad)])
    assert r.exit_code == 2 and "stages[0].params.rows" in r.output


def test_stages_status_and_version(tmp_path):
    r = runner.invoke(app, ["stages"])
    assert r.exit_code == 0 and "make_rows" in r.output and "transform_rows" in r.output
    p = _file(tmp_path)
    runner.invoke(app, ["--quiet", "run", str(p)])
    r = runner.invoke(app, ["status", str(tmp_path / "work")])
    assert r.exit_code == 0 and "done" in r.output
    r = runner.invoke(app, ["status", str(tmp_path / "work"), "-p", str(p)])
    assert r.exit_code == 0 and "done" in r.output
    r = runner.invoke(app, ["status", str(tmp_path / "work"), "--json"])
    status = json.loads(r.output)
    assert r.exit_code == 0 and [s["stage"] for s in status["stages"]] == ["make", "scale"]
    assert all(s["state"] == "done" and s["seconds"] >= 0 and s["commit"] for s in status["stages"])
    assert status["stages"][0]["rows"] == {"rows": 12}
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and "curator" in r.output


def test_failed_stage_exit_code_and_message(tmp_path):
    p = tmp_path / "f.yaml"
    p.write_text(PIPE.format(work=tmp_path / "work").replace("units: 3}", "units: 3, fail_at_unit: 2}"))
    r = runner.invoke(app, ["--quiet", "run", str(p)])
    assert r.exit_code == 1
    assert "stage 'make' (make_rows) failed" in r.output


def test_bench_prints_one_json_object_last(tmp_path):
    r = runner.invoke(app, ["bench", "store", "--quick", "--json"])
    assert r.exit_code == 0, r.output
    last = r.output.strip().splitlines()[-1]
    data = json.loads(last)
    assert data["frames"] == 300 and data["write_rows_per_s_160x120"] > 0 and "peak_rss_mb" in data
    r = runner.invoke(app, ["bench", "nope"])
    assert r.exit_code == 1 and "available" in r.output
