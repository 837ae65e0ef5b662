"""What a stage function sees: its params' neighbours (seed, settings, device), its inputs and
its output writers, with resumable units of work."""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import pyarrow as pa
import torch

from curator.categories import CategorySet
from curator.device import resolve_device, resolve_precision
from curator.pipeline.config import Settings
from curator.pipeline.executor import (
    ExecutorName,
    RaySettings,
    UnitError,
    UnitFailed,
    UnitOutput,
    UnitSpec,
    UnitWork,
    run_local,
)
from curator.pipeline.manifest import PROGRESS, Manifest
from curator.store.schemas import get_table
from curator.store.tables import DEFAULT_SHARD_BYTES, TMP_PREFIX, TableReader, fsync_dir

T = TypeVar("T")
log = logging.getLogger("curator")


class StageInputError(ValueError):
    """A stage asked for an input table or folder its pipeline does not give it."""


@dataclass
class InputStage:
    name: str
    dir: Path
    manifest: Manifest

    def table(self, table: str) -> TableReader:
        if table not in self.manifest.tables:
            raise StageInputError(f"input stage {self.name!r} has no table {table!r} (it has {sorted(self.manifest.tables)})")
        return TableReader(self.dir, self.manifest.table_schema(table), self.manifest.shard_files(table))

    def artifact(self, name: str) -> Path:
        """The file this stage declared as output ``name`` (``model``, ``policy``) in its manifest.

        A manifest that declares no outputs at all (written by hand, e.g. a test's stage folder)
        gives the stage folder, which the model and policy loaders also accept.
        """
        if name in self.manifest.artifacts:
            return self.dir / self.manifest.artifacts[name]
        if not self.manifest.artifacts:
            return self.dir
        raise StageInputError(
            f"input stage {self.name!r} ({self.manifest.type}) declares no output {name!r} "
            f"(it declares {sorted(self.manifest.artifacts)}); give this stage an input that writes one"
        )


@dataclass
class StageContext:
    stage_name: str
    stage_type: str
    stage_dir: Path
    workdir: Path
    seed: int
    settings: Settings
    outputs: tuple[str, ...]
    inputs: dict[str, InputStage]
    progress_bar: Any = None  # rich.progress.Progress or None when quiet
    cache_key: str = ""
    shard_bytes: int = DEFAULT_SHARD_BYTES
    done_units: dict[str, dict[str, Any]] = field(default_factory=dict)
    unit_order: list[str] = field(default_factory=list)
    declared: dict[str, str] = field(default_factory=dict)  # output name -> file relative to stage_dir
    _positions: dict[str, int] = field(default_factory=dict)  # unit -> its place in unit_order
    executor: ExecutorName = "local"  # where map_units runs the units (the settings' or the stage's own)
    ray: RaySettings = field(default_factory=RaySettings)
    _device: torch.device | None = None

    # ---- environment -------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        if self._device is None:
            self._device = resolve_device(self.settings.device)
        return self._device

    @property
    def categories(self) -> CategorySet:
        """The run's categories (settings.categories; curator.categories): what every class
        distribution, map channel, export and model head of this stage follows."""
        return self.settings.category_set

    @property
    def precision(self) -> str:
        """'bf16' or 'fp32': the settings' precision resolved for this stage's device (curator.device)."""
        return resolve_precision(self.settings.precision, self.device)

    def unit_seed(self, unit: str) -> int:
        """A seed for one unit, derived from the pipeline seed, the stage name and the unit."""
        import zlib

        return (self.seed * 1_000_003 + zlib.crc32(f"{self.stage_name}/{unit}".encode())) % (2**31)

    # ---- inputs ------------------------------------------------------------------------
    def input_table(self, table: str) -> TableReader:
        """The one input stage that provides ``table``."""
        found = [s for s in self.inputs.values() if table in s.manifest.tables or table in _declared(s)]
        if not found:
            raise StageInputError(
                f"stage {self.stage_name!r} needs table {table!r} but none of its inputs ({', '.join(self.inputs) or 'none'}) has it"
            )
        if len(found) > 1:
            raise StageInputError(f"stage {self.stage_name!r}: table {table!r} is provided by several inputs: {[s.name for s in found]}")
        return found[0].table(table)

    def input_tables(self, table: str) -> list[TableReader]:
        """Every input stage's ``table`` (for stages that merge several)."""
        return [s.table(table) for s in self.inputs.values() if table in s.manifest.tables]

    def input_dir(self, name: str | None = None, stage_type: str | None = None) -> Path:
        """Folder of an input stage, by name or by its stage type."""
        if name is not None:
            if name not in self.inputs:
                raise StageInputError(f"stage {self.stage_name!r} has no input named {name!r}; inputs: {', '.join(self.inputs)}")
            return self.inputs[name].dir
        found = [s for s in self.inputs.values() if stage_type is None or s.manifest.type == stage_type]
        if len(found) != 1:
            raise StageInputError(
                f"stage {self.stage_name!r} needs exactly one input of type {stage_type!r}, found {[s.name for s in found]}"
            )
        return found[0].dir

    def input_of_types(self, *types: str) -> InputStage | None:
        """The single input stage whose type is among ``types`` (None when there is none)."""
        found = [s for s in self.inputs.values() if s.manifest.type in types]
        if len(found) > 1:
            raise StageInputError(f"stage {self.stage_name!r}: several inputs of types {types}: {[s.name for s in found]}")
        return found[0] if found else None

    # ---- progress ----------------------------------------------------------------------
    def progress(self, iterable: Iterable[T], total: int | None = None, description: str = "") -> Iterator[T]:
        """Iterate with a progress bar (none when quiet)."""
        if self.progress_bar is None:
            yield from iterable
            return
        if total is None and hasattr(iterable, "__len__"):
            total = len(iterable)  # type: ignore[arg-type]
        task = self.progress_bar.add_task(f"{self.stage_name}: {description}", total=total)
        try:
            for item in iterable:
                yield item
                self.progress_bar.advance(task)
        finally:
            self.progress_bar.remove_task(task)

    @contextmanager
    def progress_task(self, description: str, total: float | None):
        """A manual progress bar: ``with ctx.progress_task('training', total=n) as update: update(1, loss=...)``."""
        if self.progress_bar is None:
            yield lambda advance=1, **info: None
            return
        task = self.progress_bar.add_task(f"{self.stage_name}: {description}", total=total)

        def update(advance: float = 1, **info: Any) -> None:
            extra = " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in info.items())
            self.progress_bar.update(task, advance=advance, description=f"{self.stage_name}: {description} {extra}".rstrip())

        try:
            yield update
        finally:
            self.progress_bar.remove_task(task)

    # ---- outputs -----------------------------------------------------------------------
    def pending_units(self, units: Sequence[str], label: str = "units") -> Iterator[str]:
        """Yield the units not finished in an earlier (killed) attempt, in order, with a bar.

        Unit order fixes shard names, so a resumed stage ends with the same tables.
        """
        todo = self._plan_units(units, label)
        yield from self.progress(todo, total=len(todo), description=label)

    def _plan_units(self, units: Sequence[str], label: str) -> list[str]:
        """Fix the units' order (their shard names) and return those not finished yet."""
        units = list(units)
        if len(set(units)) != len(units):
            raise ValueError("unit names must be unique")
        self.unit_order = units
        self._positions = {u: i for i, u in enumerate(units)}
        todo = [u for u in units if u not in self.done_units]
        if len(todo) < len(units):  # units of *this* list done by an earlier attempt (not this run's other loops)
            log.info("%s: resuming, %d of %d %s already done", self.stage_name, len(units) - len(todo), len(units), label)
        return todo

    def _unit_spec(self, unit: str) -> UnitSpec:
        if unit in self.done_units:
            raise ValueError(f"unit {unit!r} already committed")
        if unit in self._positions:
            pos = self._positions[unit]
        else:  # ad-hoc units (ctx.write) come after the ordered ones
            pos = 90000 + sum(1 for u in self.done_units if u not in self._positions)
        return UnitSpec(self.stage_name, self.stage_dir, self.outputs, unit, pos, self.shard_bytes,
                        self.categories.num_classes_with_bg)

    def _record(self, spec: UnitSpec, shards: dict[str, list[dict[str, Any]]]) -> None:
        """A finished unit: one fsynced line in the progress file, so a resumed run skips it."""
        record = {"unit": spec.unit, "pos": spec.pos, "shards": shards}
        with open(self.stage_dir / PROGRESS, "a") as f:
            f.write(json.dumps(record) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.done_units[spec.unit] = record

    @contextmanager
    def unit(self, unit: str) -> Iterator[UnitOutput]:
        """Collect one unit's rows in this process; on normal exit its shards are committed and recorded."""
        spec = self._unit_spec(unit)
        out = UnitOutput(spec)
        yield out
        self._record(spec, out.commit())

    def map_units(self, units: Sequence[str], work: UnitWork, payloads: dict[str, Any], *,
                  setup: Callable[[], Any] | None = None, label: str = "units") -> Iterator[tuple[str, Any]]:
        """Run ``work(state, out, payloads[unit])`` for every unit not finished yet, on this stage's
        executor (curator.pipeline.executor), and yield (unit, result) as each one is recorded.

        ``work`` and ``setup`` must be module-level functions (or partials of them): under Ray they
        travel to other processes. ``setup()`` builds a worker's state once (a model); units
        arrive in completion order, which under Ray is not the list's order, but shard names
        follow the list, so the tables do not depend on it.
        """
        specs = [self._unit_spec(u) for u in self._plan_units(units, label)]
        if self.executor == "ray":
            from curator.pipeline.ray_executor import run_ray

            finished = run_ray(specs, work, payloads, setup, self.ray)
        else:
            finished = run_local(specs, work, payloads, setup)
        by_unit = {s.unit: s for s in specs}
        try:
            for unit, shards, result in self.progress(finished, total=len(specs), description=label):
                self._record(by_unit[unit], shards)
                yield unit, result
        except UnitError as e:
            done = sum(u in self.done_units for u in self.unit_order)
            raise UnitFailed(self.stage_name, e.unit, e.cause, done, len(self.unit_order)) from None

    def unit_table(self, unit: str, table: str) -> pa.Table:
        """The rows a finished unit wrote to ``table`` (for driver-side logging after a remote unit)."""
        files = [s["file"] for s in self.done_units[unit]["shards"].get(table, [])]
        return TableReader(self.stage_dir, get_table(table, self.categories.num_classes_with_bg), files).read()

    def write(self, table: str, rows: pa.Table | pa.RecordBatch | Sequence[dict[str, Any]]) -> None:
        """Write a whole table in one go (a stage with a single unit of work per table).

        After a resume the table is already committed and the call does nothing.
        """
        unit = f"write-{table}"
        if unit in self.done_units:
            return
        with self.unit(unit) as out:
            out.write(table, rows)

    def unit_done(self, unit: str) -> bool:
        return unit in self.done_units

    def declare_output(self, name: str, path: str | Path) -> None:
        """Declare a file this stage wrote as its output ``name`` (a model's weights, a policy):
        the manifest lists it with its digest and downstream stages find it by name
        (``InputStage.artifact``), not by folder convention."""
        rel = Path(path)
        rel = rel.relative_to(self.stage_dir) if rel.is_absolute() else rel
        if not (self.stage_dir / rel).is_file():
            raise FileNotFoundError(f"stage {self.stage_name!r} declares output {name!r} as {self.stage_dir / rel}, which does not exist")
        self.declared[name] = str(rel)


def _declared(s: InputStage) -> tuple[str, ...]:
    from curator.pipeline.registry import load_stages

    st = load_stages().get(s.manifest.type)
    return st.outputs if st else ()


def load_progress(stage_dir: Path) -> dict[str, dict[str, Any]]:
    """Units recorded by an earlier attempt whose shards all still exist."""
    path = stage_dir / PROGRESS
    done: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            break  # a torn last line from a kill
        files = [s["file"] for ss in rec["shards"].values() for s in ss]
        if all((stage_dir / f).exists() for f in files):
            done[rec["unit"]] = rec
    return done


def remove_orphan_shards(stage_dir: Path, done: dict[str, dict[str, Any]]) -> int:
    """Delete shards and temp files not recorded as part of a finished unit (from a kill)."""
    keep = {s["file"] for rec in done.values() for ss in rec["shards"].values() for s in ss}
    removed = 0
    for p in stage_dir.glob("*/part-*.parquet"):
        if str(p.relative_to(stage_dir)) not in keep:
            p.unlink()
            removed += 1
    for p in stage_dir.rglob(TMP_PREFIX + "*"):
        p.unlink()
        removed += 1
    return removed


def reset_stage_dir(stage_dir: Path) -> None:
    """Empty a stage folder before a fresh (non-resumed) run."""
    if stage_dir.exists():
        shutil.rmtree(stage_dir)
    stage_dir.mkdir(parents=True)
    fsync_dir(stage_dir.parent)
