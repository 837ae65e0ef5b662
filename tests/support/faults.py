"""Fault injection for tests: run a pipeline in a child process that SIGKILLs itself at a chosen
file rename of one stage. The hooks wrap ``os.replace`` in the child only; nothing here is part
of curator.

Every output curator commits (shards, checkpoints, model files, plots, the manifest) is written
to a temporary name, fsynced and renamed with ``os.replace`` (curator.store.tables.atomic_path),
so the renames into a stage's build folder are the points where a kill matters, with the files
a stage opens for writing there (stages that write plain files, and every temporary file):

- ``write``: when the Nth file is opened for writing (the files before it are whole, this one
  and the rest of the unit are not written: a kill mid-unit);
- ``rename``: before the Nth output rename (the file is written and fsynced, not yet renamed);
- ``unit``: right after the Nth output rename (the file is in place, its unit not yet recorded in
  ``_progress.jsonl``: a kill mid-unit);
- ``manifest``: before the manifest's rename (every output written, the stage not yet finished);
- ``swap`` (a rerun, built in ``.<stage>.new``): right after the Nth rename of a whole stage
  folder (1: the previous output moved to ``.<stage>.old``, the new one not yet in place; 2: the
  new one in place, the old one not yet deleted).

Children are forked from a forkserver that has already imported curator, torch and the stage
modules, and leave with ``os._exit``, so a run costs its work, not its imports and teardown.
"""

from __future__ import annotations

import builtins
import io
import json
import multiprocessing as mp
import os
import signal
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

POINTS = ("write", "rename", "unit", "manifest")
AFTER = ("unit", "swap")  # points that kill right after their rename, not before
MANIFEST = "manifest.json"
BOOKKEEPING = ("_state.json",)  # the build folder's own state, not an output


@dataclass(frozen=True)
class Fault:
    """Where a child kills itself: at the ``n``th event of ``point`` in stage ``stage``."""

    stage: str
    point: str
    n: int = 1


def _stage_name(folder: str) -> str:
    """The stage a workdir entry belongs to: ``s``, ``.s.new`` and ``.s.old`` are stage ``s``."""
    for suffix in (".new", ".old"):
        if folder.startswith(".") and folder.endswith(suffix):
            return folder[1:-len(suffix)]
    return folder


def stage_of(dst: str | os.PathLike, workdir: Path, folder: bool = False) -> tuple[str, str] | None:
    """(stage name, 'manifest' | 'output' | 'swap') of ``dst``: a file inside a stage's build
    folder (``<workdir>/<stage>/`` or ``<workdir>/.<stage>.new/``), or with ``folder`` (a
    directory is renamed) a stage folder itself; None for anything else."""
    try:
        rel = Path(os.path.abspath(dst)).relative_to(workdir)
    except ValueError:
        return None
    if folder:
        return (_stage_name(rel.parts[0]), "swap") if len(rel.parts) == 1 else None
    if len(rel.parts) < 2 or rel.name in BOOKKEEPING:
        return None
    kind = "manifest" if len(rel.parts) == 2 and rel.name == MANIFEST else "output"
    return _stage_name(rel.parts[0]), kind


def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def event_kind(point: str) -> str:
    """The event kind a kill point counts."""
    return {"write": "write", "manifest": "manifest", "swap": "swap"}.get(point, "output")


def install_hook(workdir: Path, events: Path, fault: Fault | None) -> None:
    """Wrap ``os.replace`` and ``open``: append each stage rename and file opened for writing to
    ``events`` (JSON lines, flushed before a kill) and SIGKILL this process at ``fault``."""
    real_replace, real_open = os.replace, builtins.open
    seen: dict[tuple[str, str], int] = {}
    log = real_open(events, "a", buffering=1)

    def hit(where: tuple[str, str] | None, kind: str) -> bool:
        """Count an event; whether it is the fault's."""
        if where is None:
            return False
        key = (where[0], kind)
        seen[key] = seen.get(key, 0) + 1
        log.write(json.dumps({"stage": where[0], "kind": kind}) + "\n")
        return fault is not None and key == (fault.stage, event_kind(fault.point)) and seen[key] == fault.n

    def replace(src, dst, *args, **kwargs):
        where = stage_of(dst, workdir, folder=os.path.isdir(src))
        now = hit(where, where[1]) if where else False
        if now and fault.point not in AFTER:
            _die()
        real_replace(src, dst, *args, **kwargs)
        if now:
            _die()

    def open_(file, mode="r", *args, **kwargs):
        if isinstance(file, (str, os.PathLike)) and any(c in mode for c in "wax+") and hit(stage_of(file, workdir), "write"):
            _die()
        return real_open(file, mode, *args, **kwargs)

    os.replace = replace
    builtins.open = io.open = open_


def run_child(pipeline_file: str, events: str, fault: dict | None, to_stage: str | None, force: list[str]) -> None:
    """Child process body: run the pipeline (up to ``to_stage``, rerunning ``force``) with the
    hook; exit 1 on a failure."""
    import logging

    from curator.pipeline import load_pipeline
    from curator.pipeline.runner import plan, run_pipeline

    logging.getLogger("curator").setLevel(logging.WARNING)
    pipeline = load_pipeline(Path(pipeline_file), to=[to_stage] if to_stage else ())  # as `curator run --to`
    install_hook(pipeline.workdir.resolve(), Path(events), Fault(**fault) if fault else None)
    results = run_pipeline(pipeline, plan(pipeline, force=force, to_stage=to_stage))
    failed = [r.error for r in results if r.status == "failed"]
    if failed:
        print(failed[0], file=sys.stderr)
    sys.stderr.flush()
    os._exit(1 if failed else 0)  # no interpreter teardown (torch's takes seconds)


def preload_modules() -> list[str]:
    """What the forkserver imports once (by name: it does not see tests/ on its path): torch and
    torchvision before any EGL context (curator.sim.render), matplotlib, every stage module."""
    import pkgutil

    import curator.stages

    stages = [f"curator.stages.{m.name}" for m in pkgutil.iter_modules(curator.stages.__path__)]
    return ["torch", "torchvision", "matplotlib.pyplot", "curator.sim.render", "curator.pipeline.runner", *stages]


def forkserver() -> mp.context.BaseContext:
    """A multiprocessing context whose children fork from a server with curator imported."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(preload_modules())
    return ctx


def run(ctx: mp.context.BaseContext, pipeline_file: Path, events: Path, fault: Fault | None = None,
        to_stage: str | None = None, force: tuple[str, ...] = (), timeout_s: float = 120.0) -> int:
    """Run the pipeline in a forked child; its exit code (-9: killed by the fault)."""
    args = (str(pipeline_file), str(events), asdict(fault) if fault else None, to_stage, list(force))
    proc = ctx.Process(target=run_child, args=args)
    proc.start()
    proc.join(timeout_s)
    if proc.exitcode is None:
        proc.kill()
        proc.join()
        raise TimeoutError(f"pipeline child for {fault} ran past {timeout_s} s")
    return proc.exitcode


def read_events(events: Path) -> list[tuple[str, str]]:
    """(stage, kind) of every event the children logged, in order."""
    if not events.exists():
        return []
    out = []
    for line in events.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a torn last line from a kill
        out.append((rec["stage"], rec["kind"]))
    return out
