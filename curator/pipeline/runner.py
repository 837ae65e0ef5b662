"""Plan and run a pipeline: skip cached stages, rerun changed ones and everything downstream,
resume killed ones from their finished units.

Whether a stage runs is decided by a few named rules (see :func:`plan`), in this order:
1. ``--to STAGE`` leaves out every stage that STAGE does not depend on;
2. ``--force [STAGE]`` and ``--from STAGE`` rerun the named stage(s) and everything downstream;
3. no manifest -> run (or resume, when an interrupted attempt with the same key left units);
4. the manifest is of an older format, or its cache key differs (params, inputs' output
   digests, outside files' content, code version, seed) -> run (or resume an interrupted rerun);
5. a listed shard or file is missing -> run;
6. an input stage runs -> run;
7. otherwise the stage is cached and skipped.

A rerun builds beside the previous output and replaces it only once finished
(curator.pipeline.commit), so a failed rerun keeps the previous output and manifest.
"""

from __future__ import annotations

import fcntl
import json
import logging
import time
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

from curator import __version__
from curator.provenance import code_commit
from curator.pipeline.commit import build_dir, drop_abandoned_rerun, finish_interrupted_swap, rerun_dir, swap_in
from curator.pipeline.config import Pipeline, Stage
from curator.pipeline.context import (
    InputStage,
    StageContext,
    load_progress,
    remove_orphan_shards,
    reset_stage_dir,
)
from curator.pipeline.manifest import (
    MANIFEST,
    PROGRESS,
    STATE,
    Manifest,
    cache_key,
    combined_digest,
    external_fingerprint,
    outputs_complete,
    read_lock,
    read_manifest,
    stage_params_json,
    write_lock,
    write_manifest,
)
from curator.store.schemas import get_table
from curator.store.digests import digest_cache, sha256_file
from curator.store.tables import atomic_write_bytes

log = logging.getLogger("curator")

Action = Literal["run", "resume", "skip", "excluded"]
LOCK_FILE = ".curator.run.lock"
"""In every workdir a run has used: one `curator run` per workdir at a time (workdir_lock)."""


@dataclass
class PlanItem:
    stage: Stage
    key: str
    input_keys: dict[str, str]
    action: Action
    reason: str


@dataclass
class StageResult:
    name: str
    type: str
    status: str  # ran | resumed | cached | failed | excluded | not run
    seconds: float = 0.0
    rows: dict[str, int] = field(default_factory=dict)
    dir: Path | None = None
    summary: dict[str, Any] = field(default_factory=dict)
    error: str | None = None


class StageFailed(RuntimeError):
    """A stage raised; ``kept`` is the previous output left in place when it was a rerun."""

    def __init__(self, stage: str, stage_type: str, error: BaseException, kept: Path | None = None, build: Path | None = None):
        self.stage, self.stage_type, self.error, self.kept = stage, stage_type, error, kept
        message = f"stage {stage!r} ({stage_type}) failed: {type(error).__name__}: {error}"
        if kept is not None:
            message += (f"\nprevious output kept: {kept} and its manifest are unchanged; this attempt's finished units "
                        f"are in {build} and resume on the next run with the same params")
        super().__init__(message)


class RunLockedError(RuntimeError):
    pass


def _read_state(stage_dir: Path) -> str | None:
    try:
        return json.loads((stage_dir / STATE).read_text())["cache_key"]
    except (OSError, ValueError, KeyError):
        return None


def _resumable(build: Path, key: str) -> int:
    """Units finished by an interrupted attempt with this cache key in ``build`` (0: none)."""
    return len(load_progress(build)) if _read_state(build) == key else 0


PENDING = "pending:"  # stands for the output digest of an input stage that runs first


def _changed_reason(stage: Stage, manifest: Manifest, input_keys: dict[str, str], input_digests: dict[str, str],
                    external: str, key: str) -> str:
    """Why a stage's cache key differs from its manifest's, in words."""
    params = stage_params_json(stage)
    if manifest.code_version != stage.type.version:
        return f"code version changed ({manifest.code_version} -> {stage.type.version})"
    if manifest.params != params:
        changed = sorted(k for k in set(manifest.params) | set(params) if manifest.params.get(k) != params.get(k))
        return f"params changed: {', '.join(changed)}"
    if set(manifest.input_keys) != set(input_keys):
        return f"inputs changed: {', '.join(sorted(set(manifest.input_keys) ^ set(input_keys)))}"
    pending = [n for n, d in input_digests.items() if d.startswith(PENDING)]
    if pending:
        return f"upstream {', '.join(pending)} reruns"
    changed = [n for n, d in input_digests.items() if manifest.input_digests.get(n) != d]
    if changed:
        return f"inputs changed (output content): {', '.join(changed)}"
    if manifest.external != external:
        return "outside files it reads changed (content)"
    return f"cache key changed ({manifest.cache_key} -> {key}: seed, settings or schema version)"


def _decide(manifest: Manifest | None, stage_dir: Path, key: str, why_changed: Callable[[], str],
            upstream_runs: list[str]) -> tuple[Action, str]:
    """Rules 3-7 of the module docstring for one selected, not forced stage."""
    if manifest is None:
        if n := _resumable(stage_dir, key):
            return "resume", f"resuming an interrupted run ({n} unit(s) done)"
        return "run", "no previous output"
    stale = manifest.outdated() or (why_changed() if manifest.cache_key != key else None)
    if stale:
        if n := _resumable(rerun_dir(stage_dir), key):
            return "resume", f"resuming an interrupted rerun ({n} unit(s) done; previous output kept until it finishes)"
        return "run", stale
    if (missing := outputs_complete(stage_dir, manifest)) is not None:
        return "run", f"outputs incomplete: {missing}"
    if upstream_runs:
        return "run", f"upstream {', '.join(upstream_runs)} reruns"
    return "skip", "cached"


def plan(
    pipeline: Pipeline,
    force: bool | Iterable[str] = False,
    from_stage: str | None = None,
    to_stage: str | Iterable[str] | None = None,
) -> list[PlanItem]:
    """Decide for every stage whether it runs, resumes, is skipped (cached) or excluded, and why.

    ``to_stage`` is one stage or several (``--to a --to b``): what each of them needs runs."""
    targets = [to_stage] if isinstance(to_stage, str) else list(to_stage or [])
    for n in [*(force if not isinstance(force, bool) else []), from_stage, *targets]:
        if n is not None:
            pipeline.stage(n)  # raises KeyError naming the stages
    selected = set().union(*(pipeline.upstream(t) for t in targets)) if targets else {s.name for s in pipeline.stages}
    forced: dict[str, str] = {}
    if force is True:
        forced = {s.name: "forced (--force)" for s in pipeline.stages}
    elif force:
        for n in force:
            for d in pipeline.downstream(n):
                forced.setdefault(d, f"forced (--force {n})" if d == n else f"downstream of forced {n!r}")
    if from_stage:
        for d in pipeline.downstream(from_stage):
            forced.setdefault(d, f"--from {from_stage}")

    keys: dict[str, str] = {}
    outputs: dict[str, str] = {}  # output digest of each stage that does not run
    items: list[PlanItem] = []
    running: set[str] = set()
    with digest_cache(pipeline.workdir):
        for st in pipeline.stages:
            input_keys = {i: keys[i] for i in st.inputs}
            input_digests = {i: outputs.get(i) or f"{PENDING}{keys[i]}" for i in st.inputs}
            external = external_fingerprint(st, pipeline.workdir)
            key = keys[st.name] = cache_key(st, input_digests, pipeline, external)
            stage_dir = pipeline.workdir / st.name
            manifest = read_manifest(stage_dir)
            if st.name not in selected:
                action, reason = "excluded", f"not needed for --to {', '.join(targets)}"
            elif st.name in forced:
                action, reason = "run", forced[st.name]
            else:
                action, reason = _decide(
                    manifest, stage_dir, key,
                    lambda: _changed_reason(st, manifest, input_keys, input_digests, external, key),
                    [i for i in st.inputs if i in running],
                )
            if action in ("run", "resume"):
                running.add(st.name)
            elif manifest is not None and manifest.output_digest and not manifest.outdated():
                outputs[st.name] = manifest.output_digest
            items.append(PlanItem(st, key, input_keys, action, reason))
    return items


@contextmanager
def workdir_lock(workdir: Path):
    """One `curator run` per workdir at a time."""
    workdir.mkdir(parents=True, exist_ok=True)
    f = open(workdir / LOCK_FILE, "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise RunLockedError(f"another `curator run` is using {workdir}; wait for it or choose another --workdir") from None
    try:
        yield
    finally:
        fcntl.flock(f, fcntl.LOCK_UN)
        f.close()


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _stage_files(stage_dir: Path, tables: Iterable[str]) -> list[str]:
    skip = {MANIFEST, PROGRESS, STATE}
    table_dirs = set(tables)
    out = []
    for p in sorted(stage_dir.rglob("*")):
        if not p.is_file():
            continue
        rel = p.relative_to(stage_dir)
        if rel.parts[0] in table_dirs or str(rel) in skip or p.name.startswith(".tmp-"):
            continue
        out.append(str(rel))
    return out


class CategoryMismatch(ValueError):
    """An input stage ran with other categories than the stage that reads it."""


def _load_inputs(st: Stage, pipeline: Pipeline) -> dict[str, InputStage]:
    inputs: dict[str, InputStage] = {}
    for name in st.inputs:
        m = read_manifest(pipeline.workdir / name)
        if m is None:
            raise StageFailed(st.name, st.type.name, RuntimeError(
                f"input stage {name!r} has no finished output in {pipeline.workdir}; run it first (drop --to)"
            ))
        if (why := pipeline.settings.category_set.mismatch(m.categories)) is not None:
            raise StageFailed(st.name, st.type.name, CategoryMismatch(
                f"input stage {name!r} was made with categories {why} (this pipeline's settings.categories): its class "
                f"ids and distributions mean other things here; rerun it with these categories (curator run ... --force "
                f"{name}) or set settings.categories back to what it was made with"))
        inputs[name] = InputStage(name=name, dir=pipeline.workdir / name, manifest=m)
    return inputs


def _prepare_build(build: Path, key: str, resume: bool) -> dict[str, dict[str, Any]]:
    """Units an interrupted attempt finished in ``build`` (resume), or an empty ``build``."""
    if resume and _read_state(build) == key:
        done = load_progress(build)
        remove_orphan_shards(build, done)
        (build / MANIFEST).unlink(missing_ok=True)
        return done
    reset_stage_dir(build)
    atomic_write_bytes(build / STATE, json.dumps({"cache_key": key}).encode())
    return {}


def _relocated(obj: Any, build: Path, final: Path) -> Any:
    """``obj`` (JSON-able) with paths into the build folder pointing at the final folder."""
    text = json.dumps(obj, default=str)
    if build != final:
        for b, f in ((build.resolve(), final.resolve()), (build, final)):
            text = text.replace(json.dumps(str(b))[1:-1], json.dumps(str(f))[1:-1])
    return json.loads(text)


def _output_tables(st: Stage, ctx: StageContext) -> dict[str, dict[str, Any]]:
    """Each output table's rows and shards (with digests) from the units the stage committed."""
    records = sorted(ctx.done_units.values(), key=lambda r: (r["pos"], r["unit"]))
    tables: dict[str, dict[str, Any]] = {}
    for table in st.type.outputs:
        shards = [s if s.get("sha256") else {**s, "sha256": sha256_file(ctx.stage_dir / s["file"])}
                  for r in records for s in r["shards"].get(table, [])]
        tables[table] = {"rows": sum(s["rows"] for s in shards), "shards": shards}
    return tables


def _update_lock(pipeline: Pipeline, name: str, key: str | None) -> None:
    """Record (or, with key None, drop) a stage's key in curator.lock, in pipeline order."""
    lock = read_lock(pipeline.workdir)
    if key is None:
        if lock.pop(name, None) is not None:
            write_lock(pipeline.workdir, lock)
        return
    lock[name] = key
    order = [s.name for s in pipeline.stages]
    write_lock(pipeline.workdir, dict(sorted(lock.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order))))


def run_stage(item: PlanItem, pipeline: Pipeline, progress_bar: Any = None) -> StageResult:
    """Run one planned stage; on success its manifest is written last and, for a rerun, the
    finished build replaces the previous output (which a failure leaves in place)."""
    st = item.stage
    final = pipeline.workdir / st.name
    inputs = _load_inputs(st, pipeline)
    with digest_cache(pipeline.workdir):
        external = external_fingerprint(st, pipeline.workdir)
    input_digests = {n: i.manifest.output_digest for n, i in inputs.items()}
    key = cache_key(st, input_digests, pipeline, external)
    finish_interrupted_swap(final)
    build = build_dir(final)
    kept = final if build != final else None
    try:
        done = _prepare_build(build, key, item.action == "resume")
        if kept is None:
            _update_lock(pipeline, st.name, None)
        executor, ray_settings = st.executor(pipeline.settings)
        ctx = StageContext(
            stage_name=st.name, stage_type=st.type.name, stage_dir=build, workdir=pipeline.workdir,
            seed=st.seed(pipeline.seed), settings=pipeline.settings, cache_key=key, outputs=st.type.outputs,
            inputs=inputs, progress_bar=progress_bar, done_units=done, executor=executor, ray=ray_settings,
        )
        started, t0 = _now(), time.perf_counter()
        summary = dict(st.type.fn(ctx, st.params) or {})
        seconds = time.perf_counter() - t0
        extra = summary.pop("_manifest_extra", {})
        if "_external" in summary:  # what it read outside was known only once it ran (a pull that waited for annotators)
            external = str(summary.pop("_external"))
            key = cache_key(st, input_digests, pipeline, external)
        tables = _output_tables(st, ctx)
        files = _stage_files(build, st.type.outputs)
        file_digests = {f: sha256_file(build / f) for f in files}
        shard_digests = {s["file"]: s["sha256"] for t in tables.values() for s in t["shards"]}
        manifest = Manifest(
            stage=st.name, type=st.type.name, params=stage_params_json(st), cache_key=key,
            input_keys={n: i.manifest.cache_key for n, i in inputs.items()}, code_version=st.type.version,
            curator_version=__version__, schema_versions={t: get_table(t).version for t in st.type.outputs},
            tables=tables, files=files, summary=_relocated(summary, build, final), started_at=started,
            finished_at=_now(), seconds=round(seconds, 3), extra=_relocated(extra, build, final),
            input_digests=input_digests, file_digests=file_digests, artifacts=dict(ctx.declared), external=external,
            output_digest=combined_digest({**shard_digests, **file_digests}), commit=code_commit(mark_dirty=True),
            categories=list(pipeline.settings.category_set.names),
        )
        write_manifest(build, manifest)
        (build / PROGRESS).unlink(missing_ok=True)
        (build / STATE).unlink(missing_ok=True)
        swap_in(build, final)
    except Exception as e:  # noqa: BLE001 - reported with the stage's name; earlier and previous outputs untouched
        raise StageFailed(st.name, st.type.name, e, kept=kept, build=build) from e
    _update_lock(pipeline, st.name, key)
    return StageResult(
        name=st.name,
        type=st.type.name,
        status="resumed" if item.action == "resume" else "ran",
        seconds=seconds,
        rows={t: v["rows"] for t, v in tables.items()},
        dir=final,
        summary=manifest.summary,
    )


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=str))


def run_pipeline(
    pipeline: Pipeline,
    items: list[PlanItem],
    progress_bar: Any = None,
    on_stage_done: Any = None,
) -> list[StageResult]:
    """Run the planned stages in order; stop at the first failure (earlier outputs stay)."""
    results: list[StageResult] = []
    with workdir_lock(pipeline.workdir), digest_cache(pipeline.workdir):
        failed = False
        for item in items:
            st = item.stage
            d = pipeline.workdir / st.name
            if failed:
                results.append(StageResult(st.name, st.type.name, "not run", dir=d))
                continue
            if item.action == "excluded":
                results.append(StageResult(st.name, st.type.name, "excluded", dir=d))
                continue
            if item.action == "skip":
                drop_abandoned_rerun(d)
                m = read_manifest(d)
                results.append(StageResult(st.name, st.type.name, "cached", rows={t: m.rows(t) for t in m.tables} if m else {}, dir=d,
                                           summary=m.summary if m else {}))
                continue
            log.info("running %s (%s): %s", st.name, st.type.name, item.reason)
            try:
                res = run_stage(item, pipeline, progress_bar)
            except StageFailed as e:
                log.error("%s", e)
                results.append(StageResult(st.name, st.type.name, "failed", dir=d, error=str(e)))
                failed = True
                continue
            results.append(res)
            if on_stage_done:
                on_stage_done(res)
    return results
