"""Every `curator bench NAME` runs in quick mode and prints one JSON object of numbers.

A benchmark that only runs by hand rots: `bench rollout` crashed for weeks once the detector
gained depth inputs, and nobody saw it. These runs are CI-sized; they check that each benchmark
works and reports what it promises, never how fast anything is.
"""

from __future__ import annotations

import importlib.util
import json
import sys

import pytest
from typer.testing import CliRunner

from curator.benchmarks import available
from curator.cli import app


def _numbers(result: dict) -> dict:
    return {k: v for k, v in result.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


QUICK = ["detect", "finetune", "map", "policy", "scale", "sim", "store"]
"""Every bench but rollout and label_studio, each with its own test below (rollout's checks its
keys too); label_studio's runs in tests/test_label_studio.py, beside the server tests (it needs
Label Studio's venv, which .ci/run installs while the tests start)."""


def test_every_bench_is_run_here():
    from pathlib import Path

    assert sorted([*QUICK, "rollout", "label_studio"]) == available()
    assert all(callable(globals().get(f"test_bench_{name}_quick")) for name in QUICK)
    assert "def test_bench_label_studio_quick" in (Path(__file__).parent / "test_label_studio.py").read_text()


def _bench(argv: list[str]) -> dict:
    """Run ``curator ARGV`` as a user types it; the one strict-JSON object it prints, with figures."""
    res = CliRunner().invoke(app, argv)
    assert res.exit_code == 0, res.output
    result = json.loads(res.output.strip().splitlines()[-1])
    assert json.loads(json.dumps(result, allow_nan=False)) == result  # strict JSON: no NaN
    assert _numbers(result), f"{' '.join(argv)} reported no figure"
    return result


@pytest.mark.timeout(900)
def test_bench_detect_quick():
    _bench(["bench", "detect", "--json", "--quick"])


@pytest.mark.timeout(600)
def test_bench_finetune_quick():
    result = _bench(["bench", "finetune", "--json", "--quick"])
    assert result["frames_per_s_fasterrcnn_mobilenet_v3_large_fpn_96"] > 0 and result["precision"] == "fp32"


def test_bench_map_quick():
    _bench(["bench", "map", "--json", "--quick"])


@pytest.mark.timeout(900)
@pytest.mark.xdist_group("ray")  # on the Ray tests' worker: one private instance at a time (tests/conftest.py)
def test_bench_scale_quick():
    if importlib.util.find_spec("ray") is None:
        pytest.skip("bench scale compares against Ray: the [ray] extra is not installed")
    figures = _bench(["bench", "scale", "--json", "--quick"])
    for key in ("cpu", "precision", "local_frames_per_s", "ray_frames_per_s", "speedup", "ray_unit_overhead_ms", "tables_equal"):
        assert key in figures
    assert figures["frames"] == 62 and figures["speedup"] > 0 and figures["ray_unit_overhead_ms"] > 0
    assert not sys.modules["ray"].is_initialized()  # the benchmark shuts its private instance down when it ends


def test_bench_policy_quick(monkeypatch):
    from curator.exploration.shipped import SHIPPED_NAMES

    monkeypatch.delenv("CURATOR_POLICY_DIR", raising=False)  # the package's policies, every one of which ships
    result = _bench(["bench", "policy", "--json", "--quick"])
    assert result["policies"] == len(SHIPPED_NAMES) > 0
    for name in SHIPPED_NAMES:
        assert result[f"{name}_load_s"] > 0 and result[f"{name}_file_mb"] > 0, name


def test_bench_sim_quick():
    _bench(["bench", "sim", "--json", "--quick"])


def test_bench_store_quick():
    _bench(["bench", "store", "--json", "--quick"])


@pytest.mark.timeout(600)
def test_bench_rollout_quick_through_the_cli():
    res = CliRunner().invoke(app, ["bench", "rollout", "--json", "--quick"])
    assert res.exit_code == 0, res.output
    result = json.loads(res.output)
    from curator.benchmarks.rollout import PHASES

    for phase in (*PHASES, "ppo_update_amortised", "other"):
        assert result[f"ms_{phase}_per_step_4env"] >= 0
    assert result["ms_detector_network_per_step_4env"] > 0 and result["ms_render_per_step_4env"] > 0
    assert result["steps_per_s_128x128_4env_full_loop"] > 0 and result["steps_per_s_128x128_4env_no_detector"] > 0
    assert result["train_policy_steps_per_s_4env_eits"] > 0
    assert result["precision"] == "fp32" and result["cpu_model"] and result["torch_threads"] >= 1
    # the detector in the loop is today's pre-trained one: it finds objects
    assert result["detector_instances_per_frame_4env"] > 0
