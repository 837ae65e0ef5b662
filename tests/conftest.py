"""Shared fixtures. Tests generate all their data; nothing is downloaded."""

from __future__ import annotations

import os

import pytest

# Rendering and torch both want the two cores; keep torch from oversubscribing them in tests: two
# threads in a plain run, one per pytest-xdist worker (two workers share the two cores). A worker
# inherits the controller's environment, so the controller's default must not stick to it; an
# OMP_NUM_THREADS given by the user is kept either way.
_DEFAULTED = "CURATOR_TESTS_DEFAULT_OMP_NUM_THREADS"
if os.environ.get("PYTEST_XDIST_WORKER"):
    if "OMP_NUM_THREADS" not in os.environ or os.environ.get(_DEFAULTED):
        os.environ["OMP_NUM_THREADS"] = "1"
elif "OMP_NUM_THREADS" not in os.environ:
    os.environ["OMP_NUM_THREADS"] = "2"
    os.environ[_DEFAULTED] = "1"

from support.example_stages import register  # noqa: E402 - loads torch, so after OMP_NUM_THREADS

register()  # the engine tests' example stage types (make_rows, transform_rows) and their table


SLOW_GROUPS = (
    "ray",
    "tests/test_label_efficiency.py",
    "tests/test_fault_injection.py",
    "tests/test_finetune_torchvision.py",
    "tests/test_lerobot_rounds_pipeline.py",
    "tests/test_benchmarks_quick.py",
    "tests/test_policy_stage.py",
    "tests/test_viz_serve.py",
    "tests/test_label_studio.py",  # last of them: .ci/run installs its venv in the background meanwhile
)
"""The longest groups (about 20 s to 100 s each on two cores), handed out first under xdist so
that no worker is left with a long one at the end; measured with ``--durations``, any order works,
except that the Label Studio tests come after the others: their fixture waits for the venv that
.ci/run installs in the background while the tests start (about 2.5 minutes), and a worker reaches
them some 3 minutes in, after the groups above; the short groups after them keep the ends even."""


def _group(item) -> str:
    mark = item.get_closest_marker("xdist_group")
    return mark.args[0] if mark.args else mark.kwargs.get("name", "default")


def pytest_collection_modifyitems(config, items):
    """For pytest-xdist's ``--dist loadgroup`` (.ci/run): a file's tests run on one worker, so its
    module-scoped fixtures are built once; a test that names its own group (``ray``: every test
    that starts a Ray instance or looks for Ray's processes) runs with that group instead. On an
    xdist worker the slowest groups come first (with ``--no-loadscope-reorder`` the controller
    hands them out in this order); a plain run keeps the files' order."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
    if os.environ.get("PYTEST_XDIST_WORKER"):
        rank = {g: i for i, g in enumerate(SLOW_GROUPS)}
        items.sort(key=lambda item: rank.get(_group(item), len(rank)))  # stable: each group keeps its order


@pytest.fixture(scope="session")
def label_studio(tmp_path_factory):
    """A real Label Studio server on 127.0.0.1 (curator.labeling.label_studio_server), for the
    session; ended, with every process it started, when the tests end. Where its venv is still
    being installed in the background (``CURATOR_LABEL_STUDIO_STATUS``, set by .ci/run), it waits
    for that install, and fails with its log if the install failed. Without the venv the tests
    that use it fail, saying how to install it, unless CURATOR_SKIP_LABEL_STUDIO=1 skips them."""
    from pathlib import Path

    from curator.labeling import label_studio_server as ls

    if os.environ.get("CURATOR_SKIP_LABEL_STUDIO") == "1":
        pytest.skip("CURATOR_SKIP_LABEL_STUDIO=1: the tests against a real Label Studio server are skipped")
    if status := os.environ.get(ls.STATUS_ENV):
        try:
            waited = ls.wait_for_install(Path(status))
        except RuntimeError as e:
            pytest.fail(str(e), pytrace=False)
        if waited > 1:
            print(f"\nwaited {waited:.0f} s for the Label Studio install running in the background")
    if not ls.installed():
        pytest.fail(ls.missing_message(), pytrace=False)
    server = ls.start(tmp_path_factory.mktemp("label-studio"))
    yield server
    ls.stop(server)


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
