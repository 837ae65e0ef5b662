"""Every `curator bench NAME` runs in quick mode and prints one JSON object of numbers.

A benchmark that only runs by hand rots: `bench rollout` crashed for weeks once the detector
gained depth inputs, and nobody saw it. These runs are CI-sized; they check that each benchmark
works and reports what it promises, never how fast anything is.
"""

from __future__ import annotations

import importlib.util
import json

import pytest
from typer.testing import CliRunner

from curator.benchmarks import available, run_benchmark
from curator.cli import app


def _numbers(result: dict) -> dict:
    return {k: v for k, v in result.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


QUICK = ["detect", "finetune", "map", "scale", "sim", "store"]
"""Every bench but rollout (tested below, through the CLI, with its keys)."""


def test_every_bench_is_run_here():
    assert sorted([*QUICK, "rollout"]) == available()


@pytest.mark.timeout(900)
@pytest.mark.parametrize("name", QUICK)
def test_bench_quick_runs_and_reports_numbers(name):
    """``curator bench detect|finetune|map|scale|sim|store --quick``."""
    if name == "scale" and importlib.util.find_spec("ray") is None:
        pytest.skip("bench scale compares against Ray: the [ray] extra is not installed")
    result = run_benchmark(name, quick=True)
    assert json.loads(json.dumps(result, allow_nan=False)) == result  # strict JSON: no NaN
    assert _numbers(result), f"bench {name} reported no figure"


def test_bench_map_and_sim_quick_through_the_cli():
    """What a user types, for the two cheapest benches: one JSON object on the last line."""
    for name in ("map", "sim"):
        res = CliRunner().invoke(app, ["bench", name, "--json", "--quick"])
        assert res.exit_code == 0, res.output
        assert _numbers(json.loads(res.output.strip().splitlines()[-1]))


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
