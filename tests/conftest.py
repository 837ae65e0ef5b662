"""Shared fixtures. Tests generate all their data; nothing is downloaded."""

from __future__ import annotations

import os

import pytest

# Rendering and torch both want the two cores; keep torch from oversubscribing them in tests.
os.environ.setdefault("OMP_NUM_THREADS", "2")

from support.example_stages import register  # noqa: E402 - loads torch, so after OMP_NUM_THREADS

register()  # the engine tests' example stage types (make_rows, transform_rows) and their table


@pytest.fixture
def one_torch_thread():
    """Torch on one thread for the test: the policy tests' tiny networks run far faster on one
    thread than on two cores the renderer also wants (and their figures were pinned that way)."""
    import torch  # here, not at the top: OMP_NUM_THREADS must be set before torch loads

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def wide_cli_output():
    """curator's rich consoles wide enough that no path, place or table cell wraps (a pipe is 80
    columns by default), so tests can look for whole messages."""
    from curator import cli

    before = [c._width for c in (cli.out, cli.console)]
    for c in (cli.out, cli.console):
        c._width = 400
    yield
    for c, w in zip((cli.out, cli.console), before):
        c._width = w
