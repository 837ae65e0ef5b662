"""A real Label Studio server for the tests: started from its own virtual environment (its Django
pins clash with curator's), on 127.0.0.1 and a free port, with a throw-away data dir and a
known legacy token; ended with its whole process tree.

Install it once (``.ci/run`` does)::

    python -m venv .venv-label-studio
    .venv-label-studio/bin/pip install "label-studio==1.23.*" "sentry-sdk<3"

``CURATOR_LABEL_STUDIO_VENV`` points elsewhere; ``CURATOR_SKIP_LABEL_STUDIO=1`` skips the server
tests (without it, a missing venv fails them, so CI cannot silently lose them).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import psutil
import requests

REPO = Path(__file__).resolve().parents[2]
VENV = Path(os.environ.get("CURATOR_LABEL_STUDIO_VENV", REPO / ".venv-label-studio"))
TOKEN = "curator-test-token-4f1c9a7e"
USER = "curator-tests@localhost"
INSTALL = ("bash install.sh (the README's install command), or alone: "
           f'python -m venv {VENV} && {VENV}/bin/pip install "label-studio==1.23.*" "sentry-sdk<3"')
START_TIMEOUT_S = 240.0


@dataclass
class Server:
    url: str
    token: str
    data_dir: Path
    log: Path
    process: subprocess.Popen
    start_seconds: float


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


EXE = VENV / "bin" / "label-studio"


def installed() -> bool:
    return EXE.exists()


def missing_message() -> str:
    return (f"no Label Studio server at {EXE}; install it: {INSTALL}  "
            "(or set CURATOR_SKIP_LABEL_STUDIO=1 to skip the tests that need it)")


def start(data_dir: Path) -> Server:
    """Start ``label-studio`` and wait until it answers with the token; raise (with its log) if it does not."""
    if not installed():
        raise FileNotFoundError(missing_message())
    exe = EXE
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("LABEL_STUDIO_", "DJANGO_"))}
    env.update({
        "LABEL_STUDIO_BASE_DATA_DIR": str(data_dir), "LABEL_STUDIO_USERNAME": USER,
        "LABEL_STUDIO_PASSWORD": "curator-tests-password", "LABEL_STUDIO_USER_TOKEN": TOKEN,
        "LABEL_STUDIO_ENABLE_LEGACY_API_TOKEN": "true",
        "SENTRY_DSN": "", "FRONTEND_SENTRY_DSN": "", "COLLECT_ANALYTICS": "false",  # no telemetry from tests
    })
    log = data_dir / "server.log"
    t0 = time.monotonic()
    with open(log, "wb") as out:
        proc = subprocess.Popen([str(exe), "start", "--no-browser", "--internal-host", "127.0.0.1", "--port", str(port),
                                 "--enable-legacy-api-token", "--data-dir", str(data_dir)],
                                stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    server = Server(f"http://127.0.0.1:{port}", TOKEN, data_dir, log, proc, 0.0)
    while time.monotonic() - t0 < START_TIMEOUT_S:
        if proc.poll() is not None:
            break
        try:
            r = requests.get(server.url + "/api/projects", headers={"Authorization": f"Token {TOKEN}"}, timeout=2)
            if r.status_code == 200:
                server.start_seconds = time.monotonic() - t0
                return server
        except requests.RequestException:
            pass
        time.sleep(0.5)
    stop(server)
    raise RuntimeError(f"Label Studio did not start within {START_TIMEOUT_S:.0f} s; its log ({log}):\n"
                       + log.read_text(errors="replace")[-3000:])


def stop(server: Server) -> None:
    """End the server and every process it started (its session), then make sure none is left."""
    try:
        tree = [psutil.Process(server.process.pid), *psutil.Process(server.process.pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        tree = []
    try:
        os.killpg(server.process.pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    _, alive = psutil.wait_procs(tree, timeout=10)
    for p in alive:
        p.kill()
    psutil.wait_procs(alive, timeout=5)
    server.process.wait(timeout=5)
