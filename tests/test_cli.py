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
    assert all(s["state"] == "done" and isinstance(s["seconds"], float) and s["commit"] for s in status["stages"])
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


def test_flags_are_shown_as_flags_in_help():
    """typer prints a type after every option; a flag's `<bool>` read as if it took a value."""
    for args in (["--help"], ["run", "--help"], ["status", "--help"], ["inspect", "--help"]):
        r = runner.invoke(app, args)
        assert r.exit_code == 0 and "<bool>" not in r.output, r.output
    r = runner.invoke(app, ["run", "--help"])
    assert "--dry-run" in r.output and "<path>" in r.output  # options that take a value keep their type


def test_several_to_stages_run_what_each_needs(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text(PIPE.format(work=tmp_path / "work") + "  - name: extra\n    type: make_rows\n    params: {rows: 2, units: 1}\n")
    r = runner.invoke(app, ["--quiet", "run", str(p), "--to", "make", "--to", "extra", "--dry-run"])
    assert r.exit_code == 0 and "not needed for --to make, extra" in " ".join(r.output.split()), r.output
    r = runner.invoke(app, ["--quiet", "run", str(p), "--to", "make", "--to", "extra"])
    assert r.exit_code == 0, r.output
    work = tmp_path / "work"
    assert (work / "make" / "manifest.json").exists() and (work / "extra" / "manifest.json").exists()
    assert not (work / "scale").exists()
    r = runner.invoke(app, ["--quiet", "run", str(p), "--to", "make", "--to", "nope"])
    assert r.exit_code == 1 and "no stage named 'nope'" in r.output


def test_a_refused_run_names_the_line_and_keeps_what_was_written(tmp_path, wide_cli_output):
    p = _file(tmp_path)
    assert runner.invoke(app, ["--quiet", "run", str(p)]).exit_code == 0
    manifest = tmp_path / "work" / "make" / "manifest.json"
    before = manifest.read_bytes(), manifest.stat().st_mtime_ns
    bad = tmp_path / "bad.yaml"
    bad.write_text(p.read_text() + "  - name: rec\n    type: collect\n    params:\n      source: rosbag\n"
                   "      rosbag: {path: absent.bag}\n")
    for cmd in (["validate", str(bad)], ["--quiet", "run", str(bad)], ["--quiet", "run", str(bad), "--dry-run"]):
        r = runner.invoke(app, cmd)
        assert r.exit_code == 2 and "stages[2].params.rosbag.path (line 14): no such file or folder: absent.bag" in r.output, r.output
    assert (manifest.read_bytes(), manifest.stat().st_mtime_ns) == before and not (tmp_path / "work" / "rec").exists()
    r = runner.invoke(app, ["validate", str(bad), "--to", "scale"])  # what scale needs names no outside file
    assert r.exit_code == 0, r.output


def test_verify_and_status_refuse_a_folder_that_is_not_a_workdir(tmp_path, wide_cli_output):
    plain = tmp_path / "plain"
    (plain / "sub").mkdir(parents=True)
    for cmd in ("verify", "status"):
        r = runner.invoke(app, [cmd, str(plain)])
        assert r.exit_code == 2 and f"{plain} is not a workdir" in r.output and "`workdir:`" in r.output, r.output
    p = _file(tmp_path)
    runner.invoke(app, ["--quiet", "run", str(p)])
    r = runner.invoke(app, ["verify", str(tmp_path / "work" / "make")])
    assert r.exit_code == 2 and f"is a stage folder, not a workdir: pass its workdir, {tmp_path / 'work'}" in r.output
    assert runner.invoke(app, ["verify", str(tmp_path / "work")]).exit_code == 0
    (tmp_path / "fresh").mkdir()
    r = runner.invoke(app, ["status", str(tmp_path / "fresh"), "-p", str(p)])
    assert r.exit_code == 0 and "missing" in r.output  # against a pipeline file, a workdir not yet run into is fine


def test_status_counts_the_files_a_stage_writes(tmp_path, wide_cli_output):
    from curator.pipeline.manifest import Manifest, write_manifest
    from curator.store.digests import sha256_file

    d = tmp_path / "work" / "pretrain"
    d.mkdir(parents=True)
    (d / "model.safetensors").write_bytes(b"x" * 3 * 1024 * 1024)
    write_manifest(d, Manifest(stage="pretrain", type="pretrain", params={}, cache_key="k", input_keys={}, code_version="1",
                               curator_version="test", schema_versions={}, tables={}, files=["model.safetensors"],
                               file_digests={"model.safetensors": sha256_file(d / "model.safetensors")},
                               summary={}, started_at="", finished_at="", seconds=0))
    r = runner.invoke(app, ["status", str(tmp_path / "work")])
    assert r.exit_code == 0 and "3.0 MB" in r.output and "0 B" not in r.output, r.output
    r = runner.invoke(app, ["status", str(tmp_path / "work"), "--json"])
    assert json.loads(r.output)["stages"][0]["bytes"] == 3 * 1024 * 1024
