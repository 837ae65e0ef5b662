"""`curator inspect --serve` listens on loopback only unless --host says otherwise."""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from curator.viz.recording import inspect_run
from curator.viz.serve import is_loopback
from support.viz_run import write_synthetic_run


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(pid: int) -> set[tuple[str, int]]:
    proc = psutil.Process(pid)
    found = set()
    for p in [proc, *proc.children(recursive=True)]:
        try:
            found |= {(c.laddr.ip, c.laddr.port) for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN}
        except psutil.NoSuchProcess:  # a short-lived child that ended after it was listed (not the process asked about)
            if p.pid == pid:
                raise
    return found


def test_is_loopback():
    assert is_loopback("127.0.0.1") and is_loopback("127.8.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("::") and not is_loopback("10.0.0.5")


@pytest.mark.timeout(120)
def test_serve_listens_on_loopback_only_and_prints_the_real_url(tmp_path):
    run = write_synthetic_run(tmp_path / "work", episodes=1, frames=4)
    grpc_port, web_port = _free_port(), _free_port()
    result = inspect_run(run, mode="serve", grpc_port=grpc_port, web_port=web_port)
    try:
        listening = _listening(result.viewer.process.pid)
        assert ("127.0.0.1", grpc_port) in listening and ("127.0.0.1", web_port) in listening
        assert all(ip == "127.0.0.1" for ip, _ in listening), listening
        assert result.meta["server_uri"] == f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        assert result.meta["web_viewer_url"].startswith(f"http://127.0.0.1:{web_port}/")
        with socket.create_connection(("127.0.0.1", web_port), timeout=2):
            pass
    finally:
        result.close()
    assert result.viewer.process.poll() is not None


def _alive(pids: set[int]) -> set[int]:
    """The pids that still run (zombies count as gone: nothing of them listens or computes)."""
    alive = set()
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                alive.add(pid)
        except psutil.NoSuchProcess:
            pass
    return alive


@pytest.mark.timeout(120)
def test_stop_ends_the_viewers_whole_process_tree(tmp_path):
    """``python -m rerun`` starts the server binary as a child; stopping the parent alone left it
    listening, orphaned. After stop() nothing of the tree runs."""
    run = write_synthetic_run(tmp_path / "work", episodes=1, frames=2)
    result = inspect_run(run, mode="serve", grpc_port=_free_port(), web_port=_free_port())
    tree = {p.pid for p in result.viewer.processes()}
    result.close()
    assert len(tree) >= 1 and not _alive(tree)


@pytest.mark.timeout(180)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signal_to_curator_inspect_serve_ends_the_server(tmp_path, sig):
    run = write_synthetic_run(tmp_path / "work", episodes=1, frames=2)
    grpc_port = _free_port()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", "from curator.cli import app; app()", "inspect", str(run), "--serve", "--port", str(grpc_port),
                             "--web-port", str(_free_port())], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
    tree: set[int] = set()
    said: list[str] = []
    try:
        # the signal comes once curator serves (it prints "Ctrl-C stops"), the case the CLI documents;
        # read the pipe's fd itself: a readline() could leave that line in the text wrapper's buffer,
        # where select() does not see it
        deadline = time.monotonic() + 90
        fd = proc.stdout.fileno()
        while time.monotonic() < deadline and "Ctrl-C stops" not in "".join(said):
            assert proc.poll() is None, "".join(said) + proc.stdout.read()
            if select.select([fd], [], [], 0.3)[0]:
                said.append(os.read(fd, 65536).decode(errors="replace"))
        assert ("127.0.0.1", grpc_port) in _listening(proc.pid), "".join(said)
        tree = {proc.pid, *(c.pid for c in psutil.Process(proc.pid).children(recursive=True))}
        assert len(tree) >= 2, "the viewer never started"
        proc.send_signal(sig)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            pytest.fail(f"curator still ran 30 s after {sig.name}; it said: {''.join(said)}")
        time.sleep(0.5)
        assert not _alive(tree), f"left running after {sig.name}: {_alive(tree)}; curator said: {''.join(said) + proc.stdout.read()}"
    finally:  # whatever failed, the test leaves nothing of the tree behind
        for pid in _alive(tree | {proc.pid}):
            try:
                psutil.Process(pid).kill()
            except psutil.NoSuchProcess:
                pass
        proc.wait(10)
