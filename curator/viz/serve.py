"""A Rerun viewer or server process bound to one address (loopback unless asked otherwise).

rerun-sdk's ``RecordingStream.spawn`` and ``serve_grpc`` listen on every interface (0.0.0.0) and
take no bind address, which would open a robot's camera frames to the whole network without
authentication. The ``rerun`` executable does take ``--bind``, so curator starts it itself and
streams the recording to it over gRPC:

- ``viewer``: the native viewer (``rerun --bind HOST --port P``);
- ``server``: a gRPC proxy plus the web viewer (``rerun --serve-web --bind HOST --port P
  --web-viewer-port W``), for a browser or ``rerun --connect``.
"""

from __future__ import annotations

import ipaddress
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Literal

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
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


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
    process = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
    viewer = ViewerProcess(process, host, grpc_port, web_port if kind == "server" else None)
    deadline = time.monotonic() + timeout_s
    while not _port_open(_url_host(host), grpc_port):
        if process.poll() is not None:
            log.seek(0)
            err = log.read().decode(errors="replace").strip()
            raise ViewerStartError(f"rerun {kind} exited with status {process.returncode}: {err[-600:] or 'no output'}")
        if time.monotonic() > deadline:
            viewer.stop()
            raise ViewerStartError(f"rerun {kind} did not listen on {host}:{grpc_port} within {timeout_s:.0f} s")
        time.sleep(0.2)
    return viewer
