"""Fault injection: a tiny pipeline with every stage type, each stage SIGKILLed at seeded points
(mid-unit as a file is opened for writing, between a file's write and its rename, right after a
rename, before the manifest; see tests/support/faults.py) and resumed, and a forced rerun killed
mid-build and mid-swap, ends with the uninterrupted run's tables row for row and its model and
policy weights; `curator verify` names a corrupted shard and weight file; a disk-full rerun fails
cleanly and keeps the previous output. Run with ``-s`` for the kills-per-stage-type table."""

from __future__ import annotations

import errno
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import torch
import yaml
from safetensors.torch import load_file
from typer.testing import CliRunner

from curator.cli import app
from curator.pipeline.manifest import read_manifest
from curator.pipeline.registry import load_stages
from support import faults
from support.pipelines import read_table

SEED = 26
TINY_POLICY = {"env_steps": 100, "num_envs": 2, "width": 32, "height": 32, "episode_steps": 25, "local_steps": 5,
               "num_steps": 5, "num_minibatches": 1, "update_epochs": 1, "map_size_m": 6.0, "voxel_m": 0.2,
               "goal_grid": 3, "scenes": 1, "learning_rate": 1e-3, "reward": "coverage"}


def spec(workdir: Path, annotations: Path) -> dict:
    """Every stage type once, at sizes that take seconds (stage name = stage type)."""
    return {"workdir": str(workdir), "seed": 4, "settings": {"device": "cpu", "image_width": 48, "image_height": 48},
            "stages": [
        {"name": "pretrain", "type": "pretrain", "params": {"images": 8, "val_images": 0, "epochs": 2, "batch_size": 8}},
        {"name": "train_policy", "type": "train_policy", "params": TINY_POLICY},
        {"name": "collect", "type": "collect", "inputs": ["train_policy"],
         "params": {"scenes": 1, "episodes_per_scene": 2, "steps": 6, "policy": "learned"}},
        {"name": "detect", "type": "detect", "inputs": ["collect", "pretrain"], "params": {"batch_size": 8}},
        {"name": "score", "type": "score", "inputs": ["collect", "detect"], "params": {"map_size_m": 8.0, "voxel_m": 0.2}},
        {"name": "select", "type": "select", "inputs": ["score"], "params": {"rules": ["random"], "budget": 6}},
        {"name": "label", "type": "label", "inputs": ["collect", "select"], "params": {"min_area": 4}},
        {"name": "pseudo_label", "type": "pseudo_label", "inputs": ["collect", "detect", "score"],
         "params": {"min_prob": 0.2, "min_voxels": 1, "min_area": 4}},
        {"name": "propagate", "type": "propagate", "inputs": ["collect", "label"], "params": {"min_area": 4}},
        {"name": "export", "type": "export", "inputs": ["collect", "label", "detect"]},
        {"name": "import", "type": "import", "inputs": ["collect"], "params": {"annotations": str(annotations)}},
        {"name": "finetune", "type": "finetune", "inputs": ["collect", "import", "pretrain"],
         "params": {"epochs": 2, "batch_size": 4, "replay": 0.0, "warmup_steps": 1}},
        {"name": "evaluate", "type": "evaluate", "inputs": ["collect", "label", "pretrain", "finetune"],
         "params": {"batch_size": 8, "names": {"pretrain": "Pre-trained", "finetune": "random@6"}}},
        {"name": "report", "type": "report", "inputs": ["evaluate"], "params": {"tables": [{"title": "T", "methods": ["Pre-trained", "random@6"]}]}},
        {"name": "label_efficiency", "type": "label_efficiency", "inputs": ["evaluate", "select"],
         "params": {"evaluations": ["evaluate"], "rules": {"random": "Random frames"}, "budgets": [6], "paper_rule": None,
                    "own_rule": None, "frames": {"random@6": ["select"]}}},
        {"name": "compare_exploration", "type": "compare_exploration", "inputs": ["score"], "params": {"policies": {"Learned": ["score"]}}},
        {"name": "audit_uncertainty", "type": "audit_uncertainty", "inputs": ["collect", "detect"]},
    ]}


STAGE_TYPES = [s["type"] for s in spec(Path("."), Path("."))["stages"]]
SERVER_STAGE_TYPES = {"annotate", "collect_annotations"}
"""Stage types that need a running Label Studio (tests/test_label_studio.py). A killed push leaves
its tasks on the server and no output; the rerun finds them by frame key and adds none."""


def test_the_pipeline_has_every_stage_type():
    assert set(STAGE_TYPES) | SERVER_STAGE_TYPES == {n for n, t in load_stages().items() if t.fn.__module__.startswith("curator.")}


def write_spec(path: Path, workdir: Path, annotations: Path) -> Path:
    path.write_text(yaml.safe_dump(spec(workdir, annotations), sort_keys=False))
    return path


def event_counts(events: list[tuple[str, str]]) -> dict[tuple[str, str], int]:
    """Events per (stage, kind) in an event log."""
    counts: dict[tuple[str, str], int] = {}
    for event in events:
        counts[event] = counts.get(event, 0) + 1
    return counts


CLOCK_COLUMNS = {"steps_per_s", "wall_s"}  # measured speed: differs between any two runs


def same_rows(a: pa.Table, b: pa.Table) -> bool:
    """Equal row for row (NaN equals NaN), clock columns aside."""
    cols = [c for c in a.column_names if c not in CLOCK_COLUMNS]
    return a.column_names == b.column_names and a.select(cols).to_pandas().equals(b.select(cols).to_pandas())


def same_file(a: Path, b: Path) -> bool:
    """Equal bytes, or for safetensors equal tensors (the metadata's model card has run times)."""
    if a.read_bytes() == b.read_bytes():
        return True
    if a.suffix != ".safetensors":
        return False
    x, y = load_file(a), load_file(b)
    return x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x)


def differences(ref: Path, work: Path, stage: str) -> list[str]:
    """Each table (row for row) or declared output file of ``stage`` that differs between runs."""
    a, b = read_manifest(ref / stage), read_manifest(work / stage)
    if b is None:
        return [f"{stage}: no manifest"]
    problems = [f"{stage}.{t}" for t in a.tables if not same_rows(read_table(ref, stage, t), read_table(work, stage, t))]
    problems += [f"{stage}/{f}" for f in a.artifacts.values() if not same_file(ref / stage / f, work / stage / f)]
    return problems


def kill_table(rows: list[tuple[str, int, int]]) -> str:
    """The summary: per stage type, kills injected and survived."""
    lines = ["| stage type | kills survived / injected |", "|---|---|"]
    lines += [f"| {t} | {s}/{k} |" for t, k, s in rows]
    total_k, total_s = sum(r[1] for r in rows), sum(r[2] for r in rows)
    return "\n".join([*lines, f"| all | {total_s}/{total_k} |"])


def kill_every_stage(ctx, pipeline_file: Path, events: Path, ref_counts: dict, rng) -> dict[str, list[faults.Fault]]:
    """Kill each stage, in pipeline order, once at every kill point it has, at a seeded event
    among those its uninterrupted run had left; each next run resumes it. The kills that hit."""
    injected: dict[str, list[faults.Fault]] = {}
    for stage in STAGE_TYPES:
        for point in faults.POINTS:
            kind = faults.event_kind(point)
            left = ref_counts.get((stage, kind), 0) - event_counts(faults.read_events(events)).get((stage, kind), 0)
            if kind != "manifest" and left < 1:
                continue  # no such event left in this stage (e.g. a stage that renames no output)
            n = 1 if kind == "manifest" else int(rng.integers(1, (left + 1) // 2 + 1))
            fault = faults.Fault(stage, point, n)
            code = faults.run(ctx, pipeline_file, events, fault, to_stage=stage)
            assert code in (0, -9), f"{fault}: exit code {code}"
            if code == -9:
                injected.setdefault(stage, []).append(fault)
    return injected


RERUN = "select"
RERUN_FAULTS = (faults.Fault(RERUN, "rename", 1), faults.Fault(RERUN, "swap", 2), faults.Fault(RERUN, "swap", 1))
"""A forced rerun of a finished stage killed mid-build, after the swap's second rename (old output
not yet deleted), after its first (the stage folder moved aside, the new one not in place)."""


def kill_a_rerun(ctx, pipeline_file: Path, events: Path, ref: Path, work: Path) -> tuple[int, bool]:
    """Kills that hit forced reruns of ``RERUN``; whether the kill mid-build kept the old output."""
    hit, kept = 0, False
    for fault in RERUN_FAULTS:
        code = faults.run(ctx, pipeline_file, events, fault, to_stage=RERUN, force=(RERUN,))
        assert code in (0, -9), f"{fault}: exit code {code}"
        hit += code == -9
        final, new, old = work / RERUN, work / f".{RERUN}.new", work / f".{RERUN}.old"
        if fault.point == "rename":
            kept = not differences(ref, work, RERUN) and new.is_dir()
        else:  # the kill left the swap half done, as intended
            assert old.is_dir() and final.exists() == (fault.n == 2), f"{fault}: not mid-swap"
    return hit, kept


@dataclass(frozen=True)
class Runs:
    """The uninterrupted run, the killed-and-finished run and what was injected into it."""

    ref: Path
    work: Path
    pipeline_file: Path
    injected: dict[str, list[faults.Fault]]
    rerun_kills: int
    rerun_kept_old: bool


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Runs:
    """The reference run, then the same pipeline killed at every seeded point and finished."""
    tmp = tmp_path_factory.mktemp("faults")
    t0 = time.perf_counter()
    ctx = faults.forkserver()
    annotations = tmp / "annotators.json"
    ref_file = write_spec(tmp / "ref.yaml", tmp / "ref", annotations)
    ref_events = tmp / "ref-events.jsonl"
    assert faults.run(ctx, ref_file, ref_events, to_stage="export") == 0
    shutil.copy(tmp / "ref" / "export" / "coco" / "annotations.json", annotations)  # the annotators' file
    assert faults.run(ctx, ref_file, ref_events) == 0
    t_ref = time.perf_counter() - t0

    kill_file = write_spec(tmp / "kill.yaml", tmp / "kill", annotations)
    events = tmp / "kill-events.jsonl"
    ref_counts = event_counts(faults.read_events(ref_events))
    injected = kill_every_stage(ctx, kill_file, events, ref_counts, np.random.default_rng(SEED))
    rerun_kills, kept = kill_a_rerun(ctx, kill_file, events, tmp / "ref", tmp / "kill")
    assert faults.run(ctx, kill_file, events) == 0
    print(f"\nreference run {t_ref:.1f} s, killed and resumed runs {time.perf_counter() - t0 - t_ref:.1f} s")
    return Runs(tmp / "ref", tmp / "kill", kill_file, injected, rerun_kills, kept)


def test_every_stage_type_survives_kills_at_seeded_points(runs):
    rows, failures = [], []
    for stage in STAGE_TYPES:
        kills = len(runs.injected.get(stage, []))
        diff = differences(runs.ref, runs.work, stage)
        failures += diff
        rows.append((stage, kills, 0 if diff else kills))
    rerun_ok = runs.rerun_kept_old and not differences(runs.ref, runs.work, RERUN)
    rows.append((f"{RERUN}, forced rerun (mid-build, mid-swap)", runs.rerun_kills, runs.rerun_kills if rerun_ok else 0))
    print("\n" + kill_table(rows))
    assert not failures, f"tables or files differ from the uninterrupted run: {failures}"
    assert runs.rerun_kept_old, "a rerun killed mid-build did not keep the previous output"
    assert runs.rerun_kills == len(RERUN_FAULTS)
    assert all(k >= 2 for _, k, _ in rows), f"fewer than two kills hit some stage type: {rows}"


def _flip_byte(path: Path, offset: int = -20) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def test_verify_names_a_corrupted_shard_and_weight_file(runs):
    work = runs.work
    shard = work / "detect" / read_manifest(work / "detect").shard_files("detections")[0]
    weights = work / "pretrain" / read_manifest(work / "pretrain").artifacts["model"]
    runner = CliRunner()
    assert runner.invoke(app, ["verify", str(work)]).exit_code == 0
    try:
        _flip_byte(shard)
        _flip_byte(weights, 100)
        r = runner.invoke(app, ["verify", str(work)], terminal_width=400)
        assert r.exit_code != 0 and str(shard) in r.output and str(weights) in r.output, r.output
        assert "Traceback" not in r.output
    finally:
        _flip_byte(shard)
        _flip_byte(weights, 100)
    assert runner.invoke(app, ["verify", str(work)]).exit_code == 0


def test_a_disk_full_rerun_fails_cleanly_and_keeps_the_old_output(runs, monkeypatch):
    import curator.store.tables as tables

    work, kill_file = runs.work, runs.pipeline_file
    before = {p: p.read_bytes() for p in sorted((work / "select").rglob("*")) if p.is_file()}

    def disk_full(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(tables.pq, "write_table", disk_full)
    r = CliRunner().invoke(app, ["run", str(kill_file), "--quiet", "-s", "select.budget=5", "--to", "select"],
                           terminal_width=400)
    assert r.exit_code != 0 and "No space left on device" in r.output, r.output
    assert "previous output kept" in r.output and "Traceback" not in r.output
    assert {p: p.read_bytes() for p in sorted((work / "select").rglob("*")) if p.is_file()} == before
