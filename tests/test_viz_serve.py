"""`curator inspect --serve` listens on loopback only unless --host says otherwise."""

from __future__ import annotations

import socket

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
    procs = [proc, *proc.children(recursive=True)]
    return {(c.laddr.ip, c.laddr.port) for p in procs for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN}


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
        result.viewer.stop()
    assert result.viewer.process.poll() is not None
