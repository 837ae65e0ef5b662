"""The `curator` command line: run, validate, stages, status, verify, inspect, bench, schemas."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.logging import RichHandler
from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from curator import __version__
from curator.cli_help import FlagCommand, FlagGroup

app = typer.Typer(help="curator: turn an embodied agent's exploration into a labeled training set.", no_args_is_help=True,
                  pretty_exceptions_enable=False, add_completion=False, cls=FlagGroup)
console = Console(stderr=True)
out = Console()
log = logging.getLogger("curator")


class _State:
    quiet = False


def _version(value: bool) -> None:
    if value:
        print(f"curator {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    ctx: typer.Context,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars; only errors and the final summary.")] = False,
    log_level: Annotated[str, typer.Option("--log-level", help="DEBUG, INFO, WARNING or ERROR.")] = "INFO",
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")] = False,
) -> None:
    _State.quiet = quiet
    ctx.ensure_object(dict)["quiet"] = quiet  # for sub-apps (curator.viz.cli), which do not import this module
    level = "ERROR" if quiet else log_level.upper()
    logging.basicConfig(level=level, format="%(message)s", handlers=[RichHandler(console=console, show_path=False)], force=True)


def _escape(text: str) -> str:
    from rich.markup import escape

    return escape(text)


def _fail(message: str, code: int = 1) -> None:
    console.print("[bold red]error:[/] " + _escape(message), highlight=False)
    raise typer.Exit(code)


def _load(pipeline_file: Path, overrides: list[str], workdir: Optional[Path], check_paths: bool = True, to: list[str] | None = None):
    from curator.pipeline import PipelineError, load_pipeline

    try:
        return load_pipeline(pipeline_file, overrides, workdir, check_paths=check_paths, to=to or ())
    except PipelineError as e:
        console.print("[bold red]error:[/] " + _escape(str(e)), highlight=False)
        raise typer.Exit(2) from None


def _fmt_rows(rows: dict[str, int]) -> str:
    return ", ".join(f"{t}: {n}" for t, n in rows.items()) or "-"


@app.command(cls=FlagCommand)
def run(
    pipeline_file: Annotated[Path, typer.Argument(help="Pipeline YAML file.", exists=True, dir_okay=False)],
    workdir: Annotated[Optional[Path], typer.Option("--workdir", help="Replace the file's workdir.")] = None,
    set_: Annotated[Optional[list[str]], typer.Option("--set", "-s", help="Set one param: STAGE.PARAM=VALUE (repeatable).")] = None,
    force: Annotated[Optional[list[str]], typer.Option("--force", help="Rerun STAGE and everything downstream ('all' for every stage).")] = None,
    from_stage: Annotated[Optional[str], typer.Option("--from", help="Rerun from STAGE on (STAGE and downstream).")] = None,
    to_stage: Annotated[list[str] | None, typer.Option("--to", help="Stop after STAGE (run only what it needs; repeatable: "
                                                          "what each one needs).")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print what would run and why; run nothing.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars (same as `curator --quiet run`).")] = False,
) -> None:
    """Run a pipeline: stages whose inputs and params are unchanged are skipped (cached)."""
    from curator.pipeline.runner import RunLockedError, plan, run_pipeline

    if quiet:
        _State.quiet = True
        logging.getLogger().setLevel("ERROR")
    pipeline = _load(pipeline_file, set_ or [], workdir, to=to_stage)
    force_arg: bool | list[str] = False
    if force:
        force_arg = True if "all" in force else list(force)
    try:
        items = plan(pipeline, force=force_arg, from_stage=from_stage, to_stage=to_stage)
    except KeyError as e:
        _fail(str(e).strip("'\""))
    if dry_run:
        t = Table(title=f"plan for {pipeline_file} (workdir {pipeline.workdir})")
        for col in ("stage", "type", "action", "why"):
            t.add_column(col)
        for it in items:
            t.add_row(it.stage.name, it.stage.type.name, it.action, it.reason)
        out.print(t)
        return
    progress = None
    if not _State.quiet:
        progress = Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=True)
    try:
        if progress is not None:
            with progress:
                results = run_pipeline(pipeline, items, progress)
        else:
            results = run_pipeline(pipeline, items, None)
    except RunLockedError as e:
        _fail(str(e))
    t = Table(title=f"curator run {pipeline_file}")
    for col in ("stage", "type", "status", "rows", "time", "outputs"):
        t.add_column(col)
    for r in results:
        style = {"failed": "red", "ran": "green", "resumed": "green", "cached": "dim"}.get(r.status, "")
        t.add_row(r.name, r.type, f"[{style}]{r.status}[/]" if style else r.status, _fmt_rows(r.rows),
                  f"{r.seconds:.1f}s" if r.status in ("ran", "resumed") else "", str(r.dir) if r.dir else "")
    out.print(t)
    for r in results:  # stages with a human-readable report (e.g. evaluate's AP50 table) print it
        if r.status in ("ran", "resumed", "cached") and r.summary.get("report"):
            out.print(r.summary["report"], highlight=False, markup=False)
    failed = [r for r in results if r.status == "failed"]
    if failed:
        _fail(f"{failed[0].error}\nearlier stages' outputs are kept in {pipeline.workdir}; fix the cause and run again "
              f"(finished units of {failed[0].name!r} are resumed).")


@app.command(cls=FlagCommand)
def validate(
    pipeline_file: Annotated[Path, typer.Argument(help="Pipeline YAML file.", exists=True, dir_okay=False)],
    set_: Annotated[Optional[list[str]], typer.Option("--set", "-s", help="STAGE.PARAM=VALUE")] = None,
    to_stage: Annotated[list[str] | None, typer.Option("--to", help="Check the outside files (recordings, checkpoints, "
                                                          "annotations) only of what STAGE needs, as `run --to` does.")] = None,
) -> None:
    """Check a pipeline file without running anything: keys, values, inputs, and the files it names."""
    p = _load(pipeline_file, set_ or [], None, to=to_stage)
    names = [s.name for s in p.stages]
    shown = " -> ".join(names) if len(names) <= 12 else " -> ".join(names[:5]) + " -> ... -> " + " -> ".join(names[-3:])
    out.print(f"{pipeline_file}: ok ({len(names)} stages: {shown})")


@app.command(cls=FlagCommand)
def stages(
    name: Annotated[Optional[str], typer.Argument(help="Show only this stage type.")] = None,
) -> None:
    """List every stage type with its params, defaults and doc."""
    from curator.pipeline import load_stages

    types = load_stages()
    if name is not None and name not in types:
        _fail(f"unknown stage type {name!r}; known: {', '.join(types)}")
    for st in types.values():
        if name and st.name != name:
            continue
        out.print(f"[bold]{st.name}[/] (v{st.version}) -> {', '.join(st.outputs) or 'files only'}"
                  + (f"; needs {', '.join(st.needs)}" if st.needs else ""))
        out.print(f"  {st.doc}", highlight=False, markup=False)
        t = Table(show_header=True, box=None, padding=(0, 2))
        for col in ("param", "type", "default", "description"):
            t.add_column(col)
        for pname, f in st.params.model_fields.items():
            default = "required" if f.is_required() else repr(f.get_default(call_default_factory=True))
            ann = getattr(f.annotation, "__name__", None) or str(f.annotation).replace("typing.", "")
            t.add_row(pname, ann, default, f.description or "")
        out.print(t)
        out.print()


@app.command(cls=FlagCommand)
def status(workdir: Annotated[Path, typer.Argument(help="A run's workdir.", exists=True, file_okay=False)],
           pipeline_file: Annotated[Optional[Path], typer.Option("--pipeline", "-p", help="Compare against this pipeline file (shows stale stages).")] = None,
           as_json: Annotated[bool, typer.Option("--json", help="One JSON object per stage instead of the table (with each "
                                                  "stage's seconds and the commit that ran it).")] = False) -> None:
    """What is done, stale or missing in a workdir, and which files no longer match their manifest."""
    from curator.pipeline.commit import rerun_dir
    from curator.store.digests import digest_cache
    from curator.pipeline.manifest import changed_outputs, read_manifest
    from curator.pipeline.runner import plan

    if pipeline_file is None:
        _require_workdir(workdir)
    t = Table(title=f"status of {workdir}")
    for col in ("stage", "type", "state", "rows", "size", "finished"):
        t.add_column(col)
    changed: list[str] = []
    records: list[dict] = []
    with digest_cache(workdir):
        if pipeline_file is not None:
            pipeline = _load(pipeline_file, [], workdir, check_paths=False)
            rows = [(it.stage.name, it.stage.type.name, "done" if it.action == "skip" else
                     ("missing" if read_manifest(workdir / it.stage.name) is None else f"stale: {it.reason}")) for it in plan(pipeline)]
        else:
            rows = [(d.name, m.type if m else "?", _manifest_state(workdir, d, m)) for d in _stage_dirs(workdir) for m in [read_manifest(d)]]
        for name, stage_type, state in rows:
            d = workdir / name
            m = read_manifest(d)
            bad = changed_outputs(d, m) if m is not None and not m.outdated() else []
            changed += bad
            if bad and state == "done":
                state = f"modified: {len(bad)} file(s) differ from the manifest"
            if rerun_dir(d).exists():
                state += f" (an unfinished rerun waits in {rerun_dir(d).name}; a run with its params resumes it)"
            t.add_row(name, stage_type, state, _fmt_rows({k: m.rows(k) for k in m.tables}) if m else "-",
                      _size(output_bytes(d, m)) if m else "-", m.finished_at if m else "")
            records.append({"stage": name, "type": stage_type, "state": state, "rows": {k: m.rows(k) for k in m.tables} if m else {},
                            "bytes": output_bytes(d, m) if m else None,
                            "seconds": m.seconds if m else None, "finished": m.finished_at if m else None,
                            "commit": (m.commit or None) if m else None})
    if as_json:
        print(json.dumps({"workdir": str(workdir), "stages": records, "changed_on_disk": changed}, indent=1))
        return
    out.print(t)
    for line in changed:
        out.print(f"  changed on disk: {line}", highlight=False, markup=False, soft_wrap=True)
    if changed:
        out.print("  rerun the stages concerned (curator run FILE --force STAGE); `curator verify` checks every file", highlight=False)


def _stage_dirs(workdir: Path) -> list[Path]:
    """The stage folders of a workdir (hidden build folders of reruns left out)."""
    return sorted(p for p in workdir.iterdir() if p.is_dir() and not p.name.startswith("."))


def not_a_workdir(folder: Path) -> str | None:
    """Why ``folder`` is no workdir (None when it is one): `curator run` leaves its lock file or a
    stage folder with a manifest in every workdir, so a folder with neither was never run into."""
    from curator.pipeline.manifest import MANIFEST
    from curator.pipeline.runner import LOCK_FILE

    if (folder / LOCK_FILE).exists() or any((d / MANIFEST).exists() for d in _stage_dirs(folder)):
        return None
    what = ("a workdir is the folder a pipeline's `workdir:` names; `curator run` writes one folder per stage there, "
            "each with a manifest.json")
    if (folder / MANIFEST).exists():
        return f"{folder} is a stage folder, not a workdir: pass its workdir, {folder.parent} ({what})"
    return f"{folder} is not a workdir: it holds no stage folder with a manifest.json ({what})"


def _require_workdir(folder: Path) -> None:
    if (why := not_a_workdir(folder)) is not None:
        _fail(why, code=2)


def output_bytes(stage_dir: Path, m) -> int:
    """Bytes of a stage's outputs: its table shards (sizes from the manifest) and its other files
    (a model, an export; sizes from disk), so a stage that writes only files does not show 0 B."""
    files = (stage_dir / f for f in m.files)
    return m.total_bytes() + sum(f.stat().st_size for f in files if f.is_file())


def _manifest_state(workdir: Path, d: Path, m) -> str:
    """A stage folder's state from the manifests alone: done, stale (older format, or an input
    stage's output changed since it ran), incomplete or empty."""
    from curator.pipeline.manifest import outputs_complete, read_manifest

    if m is None:
        return "incomplete" if any(d.iterdir()) else "empty"
    if (why := m.outdated()) is not None:
        return f"stale: {why}"
    for name, digest in m.input_digests.items():
        up = read_manifest(workdir / name)
        if up is None or up.output_digest != digest:
            return f"stale: input {name!r} changed since this stage ran"
    missing = outputs_complete(d, m)
    return "done" if missing is None else f"broken: {missing}"


@app.command(cls=FlagCommand)
def verify(workdir: Annotated[Path, typer.Argument(help="A run's workdir.", exists=True, file_okay=False)]) -> None:
    """Check every output file against its manifest's SHA-256; exit 1 naming each bad file.

    Every file of every finished stage is re-read (no digest cache), so this is the check to run
    after copying or restoring a workdir."""
    from curator.store.digests import sha256_file
    from curator.pipeline.manifest import changed_outputs, read_manifest

    _require_workdir(workdir)
    problems: list[str] = []
    checked = stages = 0
    for d in _stage_dirs(workdir):
        m = read_manifest(d)
        if m is None:
            continue
        stages += 1
        if (why := m.outdated()) is not None:
            problems.append(f"{d / 'manifest.json'}: {why} (no digests to check)")
            continue
        problems += changed_outputs(d, m, digest=sha256_file)
        checked += len(m.digests())
    if problems:
        for line in problems:
            console.print(f"[red]mismatch:[/] {_escape(line)}", highlight=False, soft_wrap=True)  # paths stay whole
        _fail(f"{len(problems)} problem(s) in {workdir}; rerun the stages concerned (curator run FILE --force STAGE)")
    out.print(f"{workdir}: {checked} file(s) of {stages} stage(s) match their manifests")


def _size(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


@app.command(cls=FlagCommand)
def bench(
    name: Annotated[str, typer.Argument(help="Benchmark name (a module of curator.benchmarks; a wrong name lists them).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object on the last line.")] = False,
    quick: Annotated[bool, typer.Option("--quick", help="A smaller, faster variant (for smoke tests).")] = False,
) -> None:
    """Run a speed/memory benchmark and print its figures."""
    from curator.benchmarks import available, run_benchmark

    if name not in available():
        _fail(f"unknown benchmark {name!r}; available: {', '.join(available()) or 'none'}")
    result = run_benchmark(name, quick=quick)
    if as_json:
        print(json.dumps(result))
    else:
        t = Table(title=f"bench {name}")
        t.add_column("measure")
        t.add_column("value", justify="right")
        for k, v in result.items():
            t.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
        out.print(t)


@app.command(cls=FlagCommand)
def schemas(
    write: Annotated[bool, typer.Option("--write", help="Regenerate the files in schemas/.")] = False,
) -> None:
    """Check (or --write) the generated JSON Schemas in schemas/."""
    from curator.schema_files import check_schema_files, write_schema_files

    if write:
        for p in write_schema_files():
            out.print(f"wrote {p}")
        return
    stale = check_schema_files()
    if stale:
        _fail("stale schema files: " + ", ".join(stale) + "; run `curator schemas --write`")
    out.print("schemas/ is up to date")


@app.command(cls=FlagCommand)
def bundle(
    stage_dir: Annotated[Path, typer.Argument(help="A finished pretrain stage folder, e.g. runs/pretrain/pretrain.", exists=True, file_okay=False)],
) -> None:
    """Pack a pretrain stage's detector as the one that ships with curator (curator/detectors/builtin/bundled/)."""
    from curator.stages.pretrain import pack_bundle

    try:
        out.print(f"wrote {pack_bundle(stage_dir)}")
    except (ValueError, OSError) as exc:  # ModelLoadError is a ValueError
        _fail(str(exc))


def _add_sub_apps() -> None:
    """Sub-apps: their commands join the main app's (``curator inspect`` from curator.viz.cli)."""
    from curator.viz.cli import app as viz_app

    app.add_typer(viz_app)


_add_sub_apps()

if __name__ == "__main__":  # pragma: no cover
    app()
