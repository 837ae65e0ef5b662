"""`curator bench NAME`: speed and memory benchmarks, one module of this package per name.

Each module has ``run(quick: bool) -> dict`` returning a flat, JSON-serialisable dict whose keys
name the measure, its unit and its size (``fps_128x128_batched``). Experiment reports (the paper's
comparison, the exploration study) are something else: pipelines whose outputs are published to
the repository's benchmarks/results/<study>/ (curator.studies).
"""

from __future__ import annotations

import importlib
import json
import math
from pathlib import Path
from typing import Any

BENCHMARKS: dict[str, str] = {
    "detect": "curator.benchmarks.detect",
    "finetune": "curator.benchmarks.finetune",
    "label_studio": "curator.benchmarks.label_studio",
    "map": "curator.benchmarks.map",
    "policy": "curator.benchmarks.policy",
    "rollout": "curator.benchmarks.rollout",
    "scale": "curator.benchmarks.scale",
    "sim": "curator.benchmarks.sim",
    "store": "curator.benchmarks.store",
}
"""Benchmark name -> module."""


def available() -> list[str]:
    return sorted(BENCHMARKS)


def run_benchmark(name: str, quick: bool = False) -> dict[str, Any]:
    if name not in BENCHMARKS:
        raise KeyError(f"unknown benchmark {name!r}; available: {', '.join(available())}")
    steal = CpuSteal()
    result = importlib.import_module(BENCHMARKS[name]).run(quick=quick)
    share = steal.percent()
    if share is not None:
        result["cpu_steal_percent"] = share
    result = {k: _finite(v) for k, v in result.items()}
    json.dumps(result, allow_nan=False)  # one strict JSON object
    return result


def _finite(value: Any) -> Any:
    """NaN and infinities (an AP over a category with no object) as None: JSON has no NaN."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def cpu_times(stat_text: str) -> tuple[int, int] | None:
    """(steal, total) CPU time in ticks, all cores, from /proc/stat's text; None without a
    steal column."""
    for line in stat_text.splitlines():
        fields = line.split()
        if fields and fields[0] == "cpu" and len(fields) >= 9:
            ticks = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
            return ticks[7], sum(ticks)
    return None


def steal_percent(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """Share of the CPU time between two readings that the hypervisor gave to other machines.
    A shared virtual machine's speed swings with it: the same fine-tuning took 117 s and,
    later that morning, 271 s on one 2-core AMD EPYC, with steal sampled at up to 45 % in
    between, so a speed figure means little without it."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return round(100.0 * (after[0] - before[0]) / (after[1] - before[1]), 1)


def read_cpu_times() -> tuple[int, int] | None:
    """This machine's (steal, total) CPU ticks now; None off Linux."""
    try:
        return cpu_times(Path("/proc/stat").read_text())
    except OSError:
        return None


class CpuSteal:
    """The steal share since this object was made: ``percent()`` reads the clock again."""

    def __init__(self) -> None:
        self._start = read_cpu_times()

    def percent(self) -> float | None:
        return steal_percent(self._start, read_cpu_times())


def peak_rss_mb() -> float:
    """Peak resident memory of this process in MiB."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
