"""Lineage by content: digests in manifests, content-keyed outside files, declared outputs,
`curator status` and `curator verify`, and a manifest of an older format read as stale."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from pydantic import Field
from typer.testing import CliRunner

from curator import cli
from curator.cli import app
from curator.pipeline import StageContext, StageParams, stage
from curator.store import digests
from curator.store.digests import sha256_file
from curator.pipeline.manifest import MANIFEST_FORMAT, path_params_fingerprint, read_manifest
from curator.pipeline.runner import plan, run_pipeline
from support.pipelines import load_dict

runner = CliRunner()


class ModelParams(StageParams):
    size: int = Field(64, ge=1, description="Bytes of fake weights.")


def write_model(ctx: StageContext, params: ModelParams) -> dict:
    """Test stage: a fake weights file, declared as output ``model``."""
    (ctx.stage_dir / "model.safetensors").write_bytes(bytes(range(256))[: params.size])
    ctx.declare_output("model", "model.safetensors")
    return {}


class ReadParams(StageParams):
    path: str = Field(description="An outside file whose bytes become one row per byte.")


def read_file(ctx: StageContext, params: ReadParams) -> dict:
    """Test stage: one row per byte of an outside file (and of the input's declared model)."""
    data = Path(params.path).read_bytes()
    for inp in ctx.inputs.values():
        data += inp.artifact("model").read_bytes()
    ctx.write("rows", [{"index": i, "value": float(b), "text": "b"} for i, b in enumerate(data)])
    return {"bytes": len(data)}


stage("lineage_model", params=ModelParams, outputs=(), version="1")(write_model)
stage("lineage_read", params=ReadParams, outputs=("rows",), version="1",
      fingerprint=path_params_fingerprint("path"))(read_file)


def _spec(rec: Path) -> dict:
    return {"seed": 3, "stages": [
        {"name": "make", "type": "make_rows", "params": {"rows": 12, "units": 3}},
        {"name": "model", "type": "lineage_model"},
        {"name": "read", "type": "lineage_read", "inputs": ["model"], "params": {"path": str(rec)}},
    ]}


def _run(tmp_path: Path):
    rec = tmp_path / "recording.bin"
    if not rec.exists():
        rec.write_bytes(b"0123456789")
    p = load_dict(_spec(rec), tmp_path)
    return {r.name: r for r in run_pipeline(p, plan(p))}, p, rec


@pytest.fixture(autouse=True)
def wide_output(wide_cli_output):
    """Whole messages on one line (tests/conftest.py)."""


def _flip_byte(path: Path, offset: int = -20) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def test_manifest_records_a_digest_of_every_output_and_inputs_output_digests(tmp_path):
    res, p, _ = _run(tmp_path)
    assert {r.status for r in res.values()} == {"ran"}
    make = read_manifest(p.workdir / "make")
    assert make.format == MANIFEST_FORMAT
    for s in make.tables["rows"]["shards"]:
        assert s["sha256"] == sha256_file(p.workdir / "make" / s["file"])
    model = read_manifest(p.workdir / "model")
    assert model.artifacts == {"model": "model.safetensors"}
    assert model.file_digests["model.safetensors"] == sha256_file(p.workdir / "model" / "model.safetensors")
    read = read_manifest(p.workdir / "read")
    assert read.input_digests == {"model": model.output_digest} and len(model.output_digest) == 64
    assert read.external  # the outside file's content
    assert {i.stage.name: i.action for i in plan(p)} == {"make": "skip", "model": "skip", "read": "skip"}


def test_an_outside_file_replaced_with_same_size_and_mtime_makes_its_stage_stale(tmp_path, monkeypatch):
    monkeypatch.setattr(digests, "RACY_NS", 0)  # trust the digest cache at once (no clock tick to wait for)
    _, p, rec = _run(tmp_path)
    reads: list[str] = []
    real = digests.sha256_file
    monkeypatch.setattr(digests, "sha256_file", lambda path: reads.append(str(path)) or real(path))
    assert [i.action for i in plan(p)] == ["skip"] * 3
    assert str(rec.absolute()) not in reads  # unchanged: its digest came from the cache
    assert (p.workdir / ".curator-digests.json").exists()

    st = rec.stat()
    tmp = rec.with_name("new.bin")
    tmp.write_bytes(b"0123456780")  # same size, other content
    os.utime(tmp, ns=(st.st_atime_ns, st.st_mtime_ns))
    os.replace(tmp, rec)
    assert rec.stat().st_size == st.st_size and rec.stat().st_mtime_ns == st.st_mtime_ns
    items = {i.stage.name: i for i in plan(p)}
    assert items["read"].action == "run" and "outside files" in items["read"].reason
    assert items["model"].action == "skip"


def test_verify_and_status_name_a_flipped_byte_in_a_shard_and_in_model_weights(tmp_path):
    _, p, _ = _run(tmp_path)
    work = str(p.workdir)
    r = runner.invoke(app, ["verify", work])
    assert r.exit_code == 0, r.output
    assert "match their manifests" in r.output

    shard = p.workdir / "make" / read_manifest(p.workdir / "make").shard_files("rows")[1]
    _flip_byte(shard)
    r = runner.invoke(app, ["verify", work])
    assert r.exit_code == 1 and str(shard) in r.output and "content changed" in r.output
    r = runner.invoke(app, ["status", work])
    assert r.exit_code == 0 and "modified" in r.output and str(shard) in r.output
    _flip_byte(shard)  # back as it was

    weights = p.workdir / "model" / "model.safetensors"
    _flip_byte(weights, 3)
    r = runner.invoke(app, ["verify", work])
    assert r.exit_code == 1 and str(weights) in r.output and str(shard) not in r.output
    assert "Traceback" not in r.output


def test_status_says_which_stages_are_stale(tmp_path):
    _, p, _ = _run(tmp_path)
    (p.workdir / "model" / "manifest.json").write_text(
        json.dumps({**json.loads((p.workdir / "model" / "manifest.json").read_text()), "output_digest": "0" * 64}))
    r = runner.invoke(app, ["status", str(p.workdir)])
    assert r.exit_code == 0
    assert "stale: input 'model' changed" in r.output


def test_a_manifest_of_an_older_format_reads_as_stale_not_as_an_error(tmp_path):
    _, p, _ = _run(tmp_path)
    path = p.workdir / "make" / "manifest.json"
    old = json.loads(path.read_text())
    old["format"] = 1
    for key in ("input_digests", "file_digests", "artifacts", "external", "output_digest"):
        old.pop(key)
    for s in old["tables"]["rows"]["shards"]:
        s.pop("sha256")
    path.write_text(json.dumps(old))
    items = {i.stage.name: i for i in plan(p)}
    assert items["make"].action == "run" and "manifest format 1" in items["make"].reason
    r = runner.invoke(app, ["status", str(p.workdir)])
    assert r.exit_code == 0 and "stale: manifest format 1" in r.output
    r = runner.invoke(app, ["verify", str(p.workdir)])
    assert r.exit_code == 1 and "manifest format 1" in r.output
    res = {r.name: r for r in run_pipeline(p, plan(p))}
    assert res["make"].status == "ran" and read_manifest(p.workdir / "make").format == MANIFEST_FORMAT


def test_an_undeclared_output_is_a_clear_error(tmp_path):
    from curator.pipeline.context import InputStage, StageInputError

    _, p, _ = _run(tmp_path)
    inp = InputStage("model", p.workdir / "model", read_manifest(p.workdir / "model"))
    assert inp.artifact("model") == p.workdir / "model" / "model.safetensors"
    with pytest.raises(StageInputError, match="declares no output 'policy'"):
        inp.artifact("policy")
