"""Where a stage's units of work run: in this process (``local``) or as Ray tasks (``ray``).

A unit (a recording, an episode) is a module-level function ``work(state, out, payload)`` that
writes its rows through ``out`` (a :class:`UnitOutput`; shards are written atomically by the
store) and returns a small result. ``state`` is what an optional ``setup()`` returned, built
once per worker: the detector for ``detect``, the voxel map for ``score``. The same function runs
under either executor; only the driver records a finished unit (its line in the stage's progress
file) and writes the manifest, so resuming and the tables do not depend on the executor.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import pyarrow as pa
from pydantic import Field

from curator.store.digests import sha256_file
from curator.store.schemas import get_table
from curator.store.tables import ShardInfo, ShardWriter
from curator.strict_model import StrictModel

ExecutorName = Literal["local", "ray"]
UnitWork = Callable[[Any, "UnitOutput", Any], Any]


class RaySettings(StrictModel):
    """How ``executor: ray`` reaches a cluster and sizes its tasks."""

    address: str | None = Field(
        None, description="null: start a private Ray instance in this process, bound to 127.0.0.1 only; 'auto': join the "
        "cluster started with `ray start --head` on this machine; 'ray://host:10001': a remote cluster through Ray Client.",
    )
    num_cpus: int | None = Field(
        None, ge=1, le=4096, description="address null only: CPUs the private instance offers (default: all of this machine's)."
    )
    num_cpus_per_task: float = Field(
        1.0, gt=0, le=256,
        description="CPUs each worker reserves; torch runs on that many threads (at least 1). Tables equal a local run's "
                    "bit for bit when this equals the local run's torch threads: torch's CPU kernels split sums by thread, "
                    "so other counts can move class probabilities in their last bit (1.5e-8 measured).",
    )
    num_gpus_per_task: float = Field(0.0, ge=0, le=16, description="GPUs each worker reserves (fractions share a GPU).")
    workers: int | None = Field(
        None, ge=1, le=100_000,
        description="Workers (Ray actors, each loading its model once); default: the cluster's CPUs / num_cpus_per_task "
                    "(and GPUs / num_gpus_per_task), at most one per pending unit.",
    )
    max_retries: int = Field(
        3, ge=0, le=100, description="Times Ray retries a unit whose worker died (process killed, node lost) before the stage fails.",
    )
    retry_exceptions: bool = Field(
        False, description="Also retry units that raised (an error in the data usually repeats, so off by default).",
    )


class ExecutorError(RuntimeError):
    """The executor cannot start (Ray missing, cluster unreachable)."""


class UnitError(RuntimeError):
    """A unit failed on a remote worker after its retries (``cause``: the worker's error, in one line)."""

    def __init__(self, unit: str, cause: str):
        self.unit, self.cause = unit, cause
        super().__init__(f"{unit}: {cause}")


class UnitFailed(RuntimeError):
    """A unit failed for good; the stage's finished units are kept and a rerun resumes from them."""

    def __init__(self, stage: str, unit: str, cause: str, finished: int, total: int):
        self.stage, self.unit, self.cause = stage, unit, cause
        super().__init__(
            f"unit {unit!r} of stage {stage!r} failed: {cause}; {finished} of {total} units are finished and kept "
            "(the next run with the same params resumes from them)"
        )


@dataclass(frozen=True)
class UnitSpec:
    """Where one unit writes: everything a worker needs, and nothing of the driver's state."""

    stage_name: str
    stage_dir: Path
    outputs: tuple[str, ...]
    unit: str
    pos: int  # fixes the unit's shard names, so a resumed or distributed run names its shards alike
    shard_bytes: int
    classes: int | None = None  # C + 1 of the run's categories: the size of class distributions it writes (None: the paper's)


class UnitOutput:
    """Writers for one unit of work; rows become visible only when the unit commits."""

    def __init__(self, spec: UnitSpec):
        self.spec = spec
        self.unit, self.pos = spec.unit, spec.pos
        self._writers: dict[str, ShardWriter] = {}

    def write(self, table: str, rows: pa.Table | pa.RecordBatch | Sequence[dict[str, Any]]) -> None:
        if table not in self.spec.outputs:
            raise ValueError(f"stage {self.spec.stage_name!r} does not declare output table {table!r} (declared: {self.spec.outputs})")
        w = self._writers.get(table)
        if w is None:
            w = self._writers[table] = ShardWriter(self.spec.stage_dir, get_table(table, self.spec.classes), self.pos,
                                                         self.spec.shard_bytes)
        w.write(rows)

    def commit(self) -> dict[str, list[dict[str, Any]]]:
        """Flush every shard; each shard's record carries its SHA-256 (read back once, warm)."""
        for w in self._writers.values():
            w.flush()
        return {t: [_with_digest(self.spec.stage_dir, s) for s in w.shards] for t, w in self._writers.items()}


def _with_digest(stage_dir: Path, shard: ShardInfo) -> dict[str, Any]:
    return {**shard.__dict__, "sha256": sha256_file(stage_dir / shard.file)}


def run_unit(spec: UnitSpec, work: UnitWork, state: Any, payload: Any) -> tuple[dict[str, list[dict[str, Any]]], Any]:
    """Run one unit and commit its shards: (shard records, the unit's result). Runs on workers too."""
    out = UnitOutput(spec)
    result = work(state, out, payload)
    return out.commit(), result


def run_local(specs: Sequence[UnitSpec], work: UnitWork, payloads: dict[str, Any],
              setup: Callable[[], Any] | None) -> Iterator[tuple[str, dict[str, list[dict[str, Any]]], Any]]:
    """Units one after another in this process; ``setup`` runs once, and only if a unit is pending."""
    state = setup() if setup is not None and specs else None
    for spec in specs:
        shards, result = run_unit(spec, work, state, payloads[spec.unit])
        yield spec.unit, shards, result
