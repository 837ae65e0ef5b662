"""`curator inspect`: a Typer sub-app that curator.cli adds to the main app. It imports nothing from
curator.cli; ``--quiet`` reaches it through the click context's ``obj``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from rich.console import Console
from rich.markup import escape

from curator.cli_help import FlagCommand
from curator.viz.serve import GRPC_PORT, LOOPBACK, WEB_PORT, is_loopback, signals_interrupt, wait_until_stopped

app = typer.Typer(add_completion=False)
console = Console(stderr=True)
out = Console()


def _fail(message: str, code: int = 1) -> None:
    console.print("[bold red]error:[/] " + escape(message), highlight=False)
    raise typer.Exit(code)


@app.command("inspect", cls=FlagCommand)
def inspect_command(
    ctx: typer.Context,
    workdir: Annotated[Path, typer.Argument(help="A run's workdir.", exists=True, file_okay=False)],
    episode: Annotated[Optional[list[int]], typer.Option("--episode", "-e", help="Episode index to show (repeatable; default: all).")] = None,
    save: Annotated[Optional[Path], typer.Option("--save", help="Write the recording here (default: WORKDIR/inspect.rrd).", dir_okay=False)] = None,
    spawn: Annotated[bool, typer.Option("--spawn", help="Open a local Rerun viewer instead of saving.")] = False,
    serve: Annotated[bool, typer.Option("--serve", help="Serve the recording over gRPC + web viewer until Ctrl-C.")] = False,
    host: Annotated[str, typer.Option("--host", help="Address --spawn/--serve listen on. Default 127.0.0.1 (this machine "
                                      "only); another address opens the frames to that network, unauthenticated.")] = LOOPBACK,
    port: Annotated[int, typer.Option("--port", help="gRPC port of --spawn/--serve.", min=1, max=65535)] = GRPC_PORT,
    web_port: Annotated[int, typer.Option("--web-port", help="Web viewer port of --serve.", min=1, max=65535)] = WEB_PORT,
    replay: Annotated[bool, typer.Option("--replay/--no-replay", help="Replay episodes for the per-voxel disagreement view "
                                         "when the score stage's saved map lacks it (--no-replay: faster, that view empty).")] = True,
    collect: Annotated[str | None, typer.Option("--collect", help="The stage whose frames to show, when the run has several "
                                                   "collect stages (default: the one the later stages read); detections, "
                                                   "scores and selections come from the stages that read it.")] = None,
) -> None:
    """Look at a run in Rerun: 3D semantic map, trajectory, frames, detections, scores, chosen frames."""
    from curator.viz.recording import inspect_run
    from curator.viz.run_data import InspectError

    if sum([save is not None, spawn, serve]) > 1:
        _fail("choose one of --save, --spawn and --serve", code=2)
    mode = "spawn" if spawn else "serve" if serve else "save"
    if mode != "save" and not is_loopback(host):
        console.print(f"[yellow]warning:[/] --host {host}: the viewer accepts connections from that network, with no "
                      "authentication; anyone who reaches it sees the run's camera frames", soft_wrap=True)

    def progress(done: int, total: int) -> None:
        if not (ctx.obj or {}).get("quiet"):
            console.print(f"inspect: episode {done}/{total} logged", highlight=False, soft_wrap=True)

    # One handler scope from the viewer's start to its stop: a signal between the logging and the
    # wait would otherwise meet the handler curator started with (SIGINT is ignored in a background
    # job), and the server would keep running.
    with signals_interrupt():
        try:
            result = inspect_run(workdir, episode or None, mode=mode, save_path=save, on_episode=progress, replay=replay,
                                 host=host, grpc_port=port, web_port=web_port, collect=collect)
        except InspectError as e:
            _fail(str(e))
        except KeyboardInterrupt as e:
            console.print(f"inspect: stopped ({str(e) or 'SIGINT'}) before every episode was logged", highlight=False)
            raise typer.Exit(130) from None
        try:
            _report_and_wait(result, mode)
        except KeyboardInterrupt:  # landed while the lines printed, before the wait took over
            raise typer.Exit(130) from None
        finally:  # also when a signal lands while the lines print
            result.close()


def _report_and_wait(result, mode: str) -> None:
    """Print where the recording went; for a viewer or server, wait until it or curator is stopped."""
    meta = result.meta
    shown = ", ".join(f"{e['episode']} ({e['frames']} frames)" for e in meta["episodes"])
    if mode == "save":
        from curator.viz.recording import sidecar_path

        rrd = Path(meta["rrd"])
        out.print(f"wrote {rrd} (episodes {shown}; rerun-sdk {meta['rerun_sdk_version']}, see {sidecar_path(rrd).name})",
                  highlight=False, soft_wrap=True)
        out.print(f"open it with: rerun {rrd}", highlight=False, soft_wrap=True)
    elif mode == "spawn":
        out.print(f"sent episodes {shown} to a Rerun viewer listening on {meta['server_uri']}; close it or press Ctrl-C to stop",
                  highlight=False, soft_wrap=True)
        wait_until_stopped(result.viewer)
    else:
        uri = meta["server_uri"]
        out.print(f"serving episodes {shown} at {uri}; web viewer on {meta['web_viewer_url']} "
                  f"(or `rerun --connect {uri}`); Ctrl-C stops", highlight=False, soft_wrap=True)
        wait_until_stopped(result.viewer)
