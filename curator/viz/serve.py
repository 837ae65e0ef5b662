"""A Rerun viewer or server process bound to one address (loopback unless asked otherwise).

rerun-sdk's ``RecordingStream.spawn`` and ``serve_grpc`` listen on every interface (0.0.0.0) and
take no bind address, which would open a robot's camera frames to the whole network without
authentication. The ``rerun`` executable does take ``--bind``, so curator starts it itself and
streams the recording to it over gRPC:

- ``viewer``: the native viewer (``rerun --bind HOST --port P``);
- ``server``: a gRPC proxy plus the web viewer (``rerun --serve-web --bind HOST --port P
  --web-viewer-port W``), for a browser or ``rerun --connect``.

``python -m rerun`` starts the ``rerun`` binary as a child of its own, which outlives its parent
when only that parent is terminated (a server was found still listening on loopback, orphaned,
after a test run). The process therefore starts in a session of its own, and ``stop()`` ends
every process of that tree: the process group first, then any descendant that left it.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Literal

import psutil

LOOPBACK = "127.0.0.1"
"""Default bind address of everything ``curator inspect`` serves."""
GRPC_PORT = 9876
WEB_PORT = 9090
START_TIMEOUT_S = 30.0
"""How long the process gets to open its gRPC port (the first start unpacks the web viewer)."""


class ViewerStartError(RuntimeError):
    """The Rerun process exited or did not listen in time; the message has its output."""


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _url_host(host: str) -> str:
    """The address a client on this machine connects to (a wildcard bind is reached on loopback)."""
    if host in ("0.0.0.0", "::", ""):
        return LOOPBACK
    return f"[{host}]" if ":" in host else host


@dataclass
class ViewerProcess:
    """A running ``rerun`` process; ``stop()`` ends it."""

    process: subprocess.Popen
    host: str
    grpc_port: int
    web_port: int | None

    @property
    def grpc_url(self) -> str:
        """What ``RecordingStream.connect_grpc`` and ``rerun --connect`` take."""
        return f"rerun+http://{_url_host(self.host)}:{self.grpc_port}/proxy"

    @property
    def web_url(self) -> str | None:
        if self.web_port is None:
            return None
        return f"http://{_url_host(self.host)}:{self.web_port}/?url={self.grpc_url}"

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the viewer and every process it started (SIGTERM, then SIGKILL after ``timeout_s``)."""
        try:
            tree = [psutil.Process(self.process.pid), *psutil.Process(self.process.pid).children(recursive=True)]
        except psutil.NoSuchProcess:
            tree = []
        try:
            os.killpg(self.process.pid, signal.SIGTERM)  # its own session: the group id is its pid
        except (ProcessLookupError, PermissionError):
            pass
        for proc in tree:
            try:
                proc.terminate()
            except psutil.NoSuchProcess:
                pass
        _, alive = psutil.wait_procs(tree, timeout=timeout_s)
        for proc in alive:
            try:
                proc.kill()
            except psutil.NoSuchProcess:
                pass
        psutil.wait_procs(alive, timeout=timeout_s)
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait()

    def processes(self) -> list[psutil.Process]:
        """The viewer's process and its descendants that are still running."""
        try:
            root = psutil.Process(self.process.pid)
            return [p for p in (root, *root.children(recursive=True)) if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        except psutil.NoSuchProcess:
            return []


def _port_open(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host.strip("[]"), port), timeout=0.5):
            return True
    except OSError:
        return False


def start_rerun(
    kind: Literal["viewer", "server"],
    host: str = LOOPBACK,
    grpc_port: int = GRPC_PORT,
    web_port: int = WEB_PORT,
    timeout_s: float = START_TIMEOUT_S,
) -> ViewerProcess:
    """Start ``rerun`` bound to ``host`` and wait until its gRPC port accepts connections."""
    args = [sys.executable, "-m", "rerun", "--bind", host, "--port", str(grpc_port)]
    if kind == "server":
        args += ["--serve-web", "--web-viewer-port", str(web_port)]
    log = tempfile.TemporaryFile()  # a file, not a pipe: a long-lived process never blocks on a full pipe
    process = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    viewer = ViewerProcess(process, host, grpc_port, web_port if kind == "server" else None)
    deadline = time.monotonic() + timeout_s
    try:
        while not _port_open(_url_host(host), grpc_port):
            if process.poll() is not None:
                log.seek(0)
                err = log.read().decode(errors="replace").strip()
                raise ViewerStartError(f"rerun {kind} exited with status {process.returncode}: {err[-600:] or 'no output'}")
            if time.monotonic() > deadline:
                raise ViewerStartError(f"rerun {kind} did not listen on {host}:{grpc_port} within {timeout_s:.0f} s")
            time.sleep(0.2)
    except BaseException:  # failed, timed out or interrupted while starting: nothing may stay behind
        viewer.stop()
        raise
    return viewer


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGHUP arrived while curator runs a viewer: handled like Ctrl-C."""


@contextlib.contextmanager
def signals_interrupt():
    """Within the block SIGTERM and SIGHUP raise :class:`Interrupted` in the main thread, as
    SIGINT raises KeyboardInterrupt, so ``finally`` clauses (the viewer's ``stop()``) run
    whichever way curator is asked to end."""

    def _raise(signum, _frame):
        raise Interrupted(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, _raise) for sig in (signal.SIGTERM, signal.SIGHUP)}
    # Ctrl-C too, even where curator started with SIGINT ignored (a shell's background job)
    previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def wait_until_stopped(viewer: ViewerProcess, poll_s: float = 0.5) -> str:
    """Block until the viewer exits (its window closed) or curator is asked to stop (Ctrl-C,
    SIGTERM, SIGHUP); returns what ended the wait. The caller then ends the viewer's tree
    (``Inspection.close``): curator stays in the foreground while its viewer runs, so ending
    curator ends the viewer, and nothing it started keeps listening after it is gone.
    """
    with signals_interrupt():
        try:
            while viewer.process.poll() is None:
                time.sleep(poll_s)
        except KeyboardInterrupt as stop:
            return str(stop) or "SIGINT"
    return "viewer exited"
