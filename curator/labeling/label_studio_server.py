"""A throw-away Label Studio server on loopback, for the tests and ``curator bench label_studio``:
started from its own virtual environment (its Django pins clash with curator's), on 127.0.0.1 and a
free port, with a fresh data dir and a random legacy token; ended with its whole process tree.

Install it once (``bash install.sh`` does)::

    python -m venv .venv-label-studio
    .venv-label-studio/bin/pip install "label-studio==1.23.*" "sentry-sdk<3"
    .venv-label-studio/bin/python curator/labeling/label_studio_server.py prepare

Why ``prepare``: a fresh data dir costs Label Studio's database migrations on every start (46 s
on two shared cores, 37 s of it CPU). ``prepare`` migrates one empty database into the venv once;
each start copies it and answers in about 5 s. A start without it prepares it first; a Label
Studio upgraded in the venv applies its newer migrations to the copy when it starts.

``CURATOR_LABEL_STUDIO_VENV`` points elsewhere. ``CURATOR_LABEL_STUDIO_STATUS`` names a file that
an install running in the background (``.ci/run``) writes when it ends: ``ok``, or ``failed`` and
its log's path; :func:`wait_for_install` waits for it.

Only the standard library is imported at the top (psutil and requests where used), so that the
venv's own python runs this file as a script (``prepare``) before curator is installed.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
USER = "curator@localhost"
DATABASE = "label_studio.sqlite3"
TEMPLATE = "curator-empty-database"
"""Folder of the venv that holds the migrated empty database (:func:`prepare`)."""
START_TIMEOUT_S = 240.0
INSTALL_TIMEOUT_S = 420.0
"""Longest wait for a background install: below the server tests' own timeout (600 s), so its message shows."""
STATUS_ENV = "CURATOR_LABEL_STUDIO_STATUS"
NO_NETWORK = {"SENTRY_DSN": "", "FRONTEND_SENTRY_DSN": "", "COLLECT_ANALYTICS": "false", "LATEST_VERSION_CHECK": "false"}
"""No telemetry and no version check against pypi.org: the server only talks to loopback."""


@dataclass
class Server:
    url: str
    token: str
    data_dir: Path
    log: Path
    process: subprocess.Popen
    start_seconds: float


def venv() -> Path:
    return Path(os.environ.get("CURATOR_LABEL_STUDIO_VENV", REPO / ".venv-label-studio"))


def executable() -> Path:
    return venv() / "bin" / "label-studio"


def installed() -> bool:
    return executable().exists()


def install_hint() -> str:
    v = venv()
    return ("bash install.sh (the README's install command; `bash install.sh --only label-studio` for this venv alone), or by hand: "
            f'python -m venv {v} && {v}/bin/pip install "label-studio==1.23.*" "sentry-sdk<3"')


def missing_message() -> str:
    return (f"no Label Studio server at {executable()}; install it: {install_hint()}  "
            "(or set CURATOR_SKIP_LABEL_STUDIO=1 to skip the tests that need it)")


def server_env(base: dict[str, str], data_dir: Path, token: str) -> dict[str, str]:
    """The server's environment: ``base`` without Label Studio's or Django's own settings (a
    user's shell must not leak into a throw-away server), plus its data dir, user and token."""
    env = {k: v for k, v in base.items() if not k.startswith(("LABEL_STUDIO_", "DJANGO_"))}
    env.update(NO_NETWORK)
    env.update({
        "LABEL_STUDIO_BASE_DATA_DIR": str(data_dir), "LABEL_STUDIO_USERNAME": USER,
        "LABEL_STUDIO_PASSWORD": secrets.token_hex(12), "LABEL_STUDIO_USER_TOKEN": token,
        "LABEL_STUDIO_ENABLE_LEGACY_API_TOKEN": "true",
    })
    return env


def prepare() -> Path:
    """The venv's migrated empty database, made once (about 40 s of CPU) if it is not there; safe
    when two processes race (each migrates in a folder of its own, the first rename wins)."""
    target = venv() / TEMPLATE
    if (target / DATABASE).exists():
        return target / DATABASE
    if not installed():
        raise FileNotFoundError(missing_message())
    work = Path(tempfile.mkdtemp(prefix=TEMPLATE + "-", dir=venv()))
    try:
        env = {k: v for k, v in os.environ.items() if not k.startswith(("LABEL_STUDIO_", "DJANGO_"))} | NO_NETWORK
        done = subprocess.run([str(executable()), "version", "--data-dir", str(work)], check=False, env=env,
                              capture_output=True, text=True, timeout=START_TIMEOUT_S * 2)
        if done.returncode != 0 or not (work / DATABASE).exists():
            raise RuntimeError(f"Label Studio could not migrate an empty database in {work} (exit {done.returncode}):\n"
                               + (done.stdout + done.stderr)[-3000:])
        (work / ".env").unlink(missing_ok=True)  # its secret key: each server makes its own
        try:
            work.rename(target)
        except OSError:  # another process made it first
            pass
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return target / DATABASE


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(data_dir: Path, token: str | None = None, port: int | None = None) -> Server:
    """Start ``label-studio`` on a loopback port (``port``, or a free one) with an empty
    ``data_dir`` (the prepared database copied in) and wait until it answers with the token;
    raise, with its log, if it does not. ``token``: a random one by default."""
    import requests

    if not installed():
        raise FileNotFoundError(missing_message())
    data_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    shutil.copy2(prepare(), data_dir / DATABASE)
    token = token or secrets.token_hex(20)
    port = port or _free_port()
    log = data_dir / "server.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([str(executable()), "start", "--no-browser", "--internal-host", "127.0.0.1", "--port", str(port),
                                 "--enable-legacy-api-token", "--data-dir", str(data_dir)],
                                stdout=out, stderr=subprocess.STDOUT, env=server_env(dict(os.environ), data_dir, token),
                                start_new_session=True)
    server = Server(f"http://127.0.0.1:{port}", token, data_dir, log, proc, 0.0)
    while time.monotonic() - t0 < START_TIMEOUT_S:
        if proc.poll() is not None:
            break
        try:
            r = requests.get(server.url + "/api/projects", headers={"Authorization": f"Token {token}"}, timeout=2)
            if r.status_code == 200:
                server.start_seconds = time.monotonic() - t0
                return server
        except requests.RequestException:
            pass
        time.sleep(0.25)
    stop(server)
    raise RuntimeError(f"Label Studio did not start within {START_TIMEOUT_S:.0f} s; its log ({log}):\n"
                       + log.read_text(errors="replace")[-3000:])


def stop(server: Server) -> None:
    """End the server and every process it started (its session), then make sure none is left."""
    import psutil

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


# -- an install running in the background (.ci/run) ----------------------------------------------


def install_state(text: str | None) -> tuple[str, str]:
    """('running' | 'ok' | 'failed', the rest of the line) from a status file's text (None: not
    written yet)."""
    if text is None or not text.strip():
        return "running", ""
    word, _, rest = text.strip().partition(" ")
    return (word, rest) if word in ("ok", "failed") else ("failed", f"unreadable status {text.strip()[:200]!r}")


def wait_for_install(status: Path, timeout_s: float = INSTALL_TIMEOUT_S, poll_s: float = 1.0) -> float:
    """Wait until the background install that writes ``status`` has ended -> seconds waited;
    RuntimeError naming its log when it failed or did not end within ``timeout_s``."""
    t0 = time.monotonic()
    while True:
        state, rest = install_state(status.read_text() if status.exists() else None)
        if state == "ok":
            return time.monotonic() - t0
        if state == "failed":
            raise RuntimeError(f"the Label Studio install running in the background failed ({rest}); "
                               f"{_tail(rest)}fix it and run again; to install it: {install_hint()}")
        if time.monotonic() - t0 > timeout_s:
            raise RuntimeError(f"the Label Studio install running in the background did not finish within {timeout_s:.0f} s "
                               f"(its status file {status} is not written yet)")
        time.sleep(poll_s)


def _tail(log: str) -> str:
    """The last lines of the install's log, when ``log`` names a readable file."""
    try:
        lines = Path(log.strip()).read_text(errors="replace").splitlines()[-20:]
    except OSError:
        return ""
    return "its log ends:\n" + "\n".join(lines) + "\n"


if __name__ == "__main__":
    if sys.argv[1:] != ["prepare"]:
        sys.exit("usage: python curator/labeling/label_studio_server.py prepare")
    t = time.monotonic()
    print(f"Label Studio's empty database: {prepare()} ({time.monotonic() - t:.0f} s)")
