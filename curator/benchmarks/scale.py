"""Throughput of ``detect`` + ``score`` under the local executor and under Ray on this machine.

One set of simulator episodes is collected once; then the same two stages run on copies of it,
first with ``executor: local`` (one process: the detector on torch's default threads, the map on
one thread), then with ``executor: ray`` (a private instance of ``num_cpus`` CPUs, one worker per
CPU, each loading the detector or the map once). Figures:

- ``<executor>_{detect,score,total}_s`` and ``<executor>_frames_per_s`` (detect + score);
- ``speedup`` = local total / Ray total;
- ``ray_start_s``: starting the private instance (paid once per ``curator run``);
- ``ray_pool_start_s``: starting a pool of workers (processes, imports) until a first no-op unit
  is back; ``ray_unit_overhead_ms``: wall time per further no-op unit on that pool (hand-out,
  result), over ``overhead_units`` units; ``local_unit_overhead_ms`` likewise;
- ``tables_equal``: Ray's detections and scores equal the local run's bit for bit, and
  ``max_prob_diff`` otherwise (torch's CPU sums depend on the thread count in their last bit);
- the CPU model, whether bf16 was fast (AMX) and the precision used (``CURATOR_BENCH_PRECISION``:
  auto, fp32 or bf16; default auto).

``curator bench scale --json``
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from curator.provenance import cpu_model


def _pipeline(workdir: Path, executor: str, precision: str, episodes: int, steps: int, num_cpus: int, stages: int = 4):
    """The first ``stages`` of: pretrain (briefly: throughput does not depend on training), collect,
    detect, score."""
    from curator.pipeline import validate_pipeline

    return validate_pipeline({
        "workdir": str(workdir), "seed": 0,
        "settings": {"precision": precision, "executor": executor, "ray": {"num_cpus": num_cpus}},
        "stages": [
            {"name": "pretrain", "type": "pretrain", "params": {"images": 16, "val_images": 0, "epochs": 1}},
            {"name": "collect", "type": "collect", "params": {"scenes": episodes, "steps": steps}},
            {"name": "detect", "type": "detect", "inputs": ["collect", "pretrain"]},
            {"name": "score", "type": "score", "inputs": ["collect", "detect"], "params": {"save_maps": False}},
        ][:stages]})


def _run(pipeline) -> dict[str, float]:
    from curator.pipeline.runner import plan, run_pipeline

    results = run_pipeline(pipeline, plan(pipeline))
    failed = [r for r in results if r.status == "failed"]
    if failed:
        raise RuntimeError(failed[0].error)
    return {r.name: r.seconds for r in results}


def _noop(state, out, payload) -> None:
    return None


def _unit_overhead(executor: str, units: int, num_cpus: int) -> tuple[float, float]:
    """(seconds to the first finished no-op unit: the workers' start, then wall milliseconds per
    further unit) through an executor."""
    from curator.pipeline.executor import RaySettings, UnitSpec, run_local

    with tempfile.TemporaryDirectory() as tmp:
        specs = [UnitSpec("bench", Path(tmp), (), f"u{i}", i, 1 << 20) for i in range(units)]
        payloads = {s.unit: None for s in specs}
        t0 = time.perf_counter()
        if executor == "ray":
            from curator.pipeline.ray_executor import run_ray

            finished = run_ray(specs, _noop, payloads, None, RaySettings(num_cpus=num_cpus))
        else:
            finished = run_local(specs, _noop, payloads, None)
        next(finished)
        first = time.perf_counter()
        n = sum(1 for _ in finished)
        return first - t0, (time.perf_counter() - first) / n * 1000


def _compare(local: Path, ray_run: Path) -> tuple[bool, float]:
    from curator.store.schemas import get_table
    from curator.store.tables import TableReader

    equal, diff = True, 0.0
    for stage, table in (("detect", "detections"), ("score", "scores")):
        a = TableReader(local / stage, get_table(table)).read()
        b = TableReader(ray_run / stage, get_table(table)).read()
        equal &= a.equals(b)
        if table == "detections" and a.num_rows == b.num_rows:
            pa_, pb = np.array(a["probs"].to_pylist()), np.array(b["probs"].to_pylist())
            diff = float(np.abs(pa_ - pb).max()) if len(pa_) else 0.0
    return equal, diff


def run(quick: bool = False) -> dict:
    import torch

    from curator.device import bf16_is_fast, resolve_precision
    from curator.pipeline.executor import RaySettings
    from curator.pipeline.ray_executor import connect

    requested = os.environ.get("CURATOR_BENCH_PRECISION", "auto")
    num_cpus = os.cpu_count() or 1
    episodes, steps = (2, 30) if quick else (8, 100)
    out: dict = {"cpu": cpu_model(), "cpu_count": num_cpus, "amx_bf16_fast": bf16_is_fast("cpu"),
                 "precision": resolve_precision(requested, "cpu"), "torch_threads_local": torch.get_num_threads(),
                 "ray_workers": num_cpus, "episodes": episodes, "frames": episodes * (steps + 1)}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        _run(_pipeline(base, "local", requested, episodes, steps, num_cpus, stages=2))
        seconds = {}
        for executor in ("local", "ray"):
            work = Path(tmp) / executor
            for stage in ("pretrain", "collect"):
                shutil.copytree(base / stage, work / stage)
            if executor == "ray":
                t0 = time.perf_counter()
                connect(RaySettings(num_cpus=num_cpus))
                out["ray_start_s"] = round(time.perf_counter() - t0, 2)
            seconds[executor] = s = _run(_pipeline(work, executor, requested, episodes, steps, num_cpus))
            total = s["detect"] + s["score"]
            out.update({f"{executor}_detect_s": round(s["detect"], 2), f"{executor}_score_s": round(s["score"], 2),
                        f"{executor}_total_s": round(total, 2), f"{executor}_frames_per_s": round(out["frames"] / total, 1)})
        out["speedup"] = round(out["local_total_s"] / out["ray_total_s"], 2)
        out["tables_equal"], out["max_prob_diff"] = _compare(Path(tmp) / "local", Path(tmp) / "ray")
        units = 100 if quick else 400
        out["overhead_units"] = units
        pool_start, per_unit = _unit_overhead("ray", units, num_cpus)
        out["ray_pool_start_s"], out["ray_unit_overhead_ms"] = round(pool_start, 2), round(per_unit, 2)
        out["local_unit_overhead_ms"] = round(_unit_overhead("local", units, num_cpus)[1], 3)
    connect(RaySettings()).shutdown()
    out["load_avg_1min"] = round(os.getloadavg()[0], 2)
    return out
