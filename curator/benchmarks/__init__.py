"""`curator bench NAME`: speed and memory benchmarks, one module of this package per name.

Each module has ``run(quick: bool) -> dict`` returning a flat, JSON-serialisable dict whose keys
name the measure, its unit and its size (``fps_128x128_batched``). Experiment reports (the paper's
comparison, the exploration study) are something else: pipelines whose outputs are published to
the repository's benchmarks/results/.
"""

from __future__ import annotations

import importlib
import json
from typing import Any

BENCHMARKS: dict[str, str] = {
    "detect": "curator.benchmarks.detect",
    "map": "curator.benchmarks.map",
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
    result = importlib.import_module(BENCHMARKS[name]).run(quick=quick)
    json.dumps(result)  # must be JSON-serialisable
    return result


def peak_rss_mb() -> float:
    """Peak resident memory of this process in MiB."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
