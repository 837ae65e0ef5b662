"""Live logging from a stage: off by default (nothing written), on -> <stage_dir>/live.rrd."""

from __future__ import annotations

from types import SimpleNamespace

import pyarrow.compute as pc
import pytest
from support.pipelines import read_table
from support.viz_run import MAP_PARAMS, write_synthetic_run

from curator.categories import PAPER_CATEGORIES
from curator.scoring.episode import ScoreSettings, make_map, score_episode
from curator.viz.live import LIVE_RRD, live_recorder
from curator.viz.paths import EpisodePaths
from curator.viz.readback import read_recording


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return write_synthetic_run(tmp_path_factory.mktemp("live") / "work", episodes=1, frames=5)


def _ctx(tmp_path):
    return SimpleNamespace(stage_dir=tmp_path / "stage", stage_name="collect", categories=PAPER_CATEGORIES)


def test_disabled_recorder_writes_nothing(run, tmp_path):
    with live_recorder(_ctx(tmp_path), enabled=False) as live:
        live.log_frames(read_table(run, "collect", "frames"))
        live.log_scores(read_table(run, "score", "scores"))
    assert not (tmp_path / "stage").exists()


def test_enabled_recorder_logs_what_stages_write(run, tmp_path, monkeypatch):
    monkeypatch.delenv("CURATOR_RERUN_URL", raising=False)
    frames = read_table(run, "collect", "frames")
    dets = read_table(run, "detect", "detections")
    settings = ScoreSettings(**MAP_PARAMS)
    vmap = make_map(settings)
    with live_recorder(_ctx(tmp_path), enabled=True) as live:
        live.log_instances(read_table(run, "collect", "instances"))
        for batch in frames.to_batches(max_chunksize=2):  # as a stage writes them, a few at a time
            live.log_frames(batch)
        live.log_detections(dets, height=frames["height"][0].as_py(), width=frames["width"][0].as_py())
        live.log_scores(score_episode(frames, dets, settings, vmap))
        live.log_map(vmap.export_sparse(0), "scene-000", 0)
    rec = read_recording(tmp_path / "stage" / LIVE_RRD)
    p = EpisodePaths.of("scene-000", 0)
    assert rec.times("/" + p.rgb) == list(range(5))
    assert rec.times("/" + p.score("u_max")) == list(range(5))
    assert set(rec.times("/" + p.detections)) == set(pc.unique(dets["frame_index"]).to_pylist())
    assert "/" + p.gt in rec.temporal and "/" + p.map_objects in rec.static and "/" + p.topdown_map in rec.static
    assert rec.blueprints == 1
