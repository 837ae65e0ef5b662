"""`curator inspect` on a real tiny run: sim collect -> detect (untrained built-in model) -> score -> select."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from curator.cli import app
from curator.pipeline.registry import load_stages
from curator.viz.paths import EpisodePaths
from curator.viz.readback import read_recording
from support.pipelines import read_table, run_pipeline

STEPS = 8


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    missing = {"collect", "detect", "score", "select"} - set(load_stages())
    if missing:
        pytest.skip(f"stage types not implemented yet: {', '.join(sorted(missing))}")
    import torch

    from curator.detectors.builtin.detector import BuiltinDetector

    tmp = tmp_path_factory.mktemp("viz_run")
    torch.manual_seed(0)
    BuiltinDetector().save(tmp / "model")  # untrained: its cost is not this test's
    spec = {"seed": 0, "settings": {"image_width": 160, "image_height": 120}, "stages": [
        {"name": "collect", "type": "collect", "params": {"scenes": 1, "episodes_per_scene": 1, "steps": STEPS}},
        {"name": "detect", "type": "detect", "inputs": ["collect"], "params": {"checkpoint": str(tmp / "model")}},
        {"name": "score", "type": "score", "inputs": ["collect", "detect"], "params": {"map_size_m": 16.0}},
        {"name": "select", "type": "select", "inputs": ["score"],
         "params": {"rules": ["disagreement"], "disagreement_quantile": 0.5, "allow_empty": True}},
    ]}  # fmt: skip
    run_pipeline(spec, tmp)
    return tmp / "work"


def test_inspect_a_real_run(workdir):
    res = CliRunner().invoke(app, ["inspect", str(workdir)])
    assert res.exit_code == 0, res.output
    rec = read_recording(workdir / "inspect.rrd")
    frames = read_table(workdir, "collect", "frames")
    scene = frames["scene_id"][0].as_py()
    p = EpisodePaths.of(scene, frames["episode_index"][0].as_py())
    assert rec.times("/" + p.rgb) == list(range(STEPS + 1))
    assert rec.times("/" + p.score("disagreement")) == list(range(STEPS + 1))
    assert "/" + p.gt in rec.temporal  # the simulator's ground truth
    assert {"/" + p.map_surfaces, "/" + p.topdown_map, "/" + p.trajectory} <= set(rec.static)  # objects: model-dependent
    chosen = sorted(read_table(workdir, "select", "selections")["frame_index"].to_pylist())
    if chosen:
        assert rec.times("/" + p.selected_by("select")) == chosen
