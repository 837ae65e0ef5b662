"""LeRobot datasets as a source: layouts v3.0 (episodes sharing Parquet and MP4 files) and v2.1
(a file per episode), written from simulator frames; decoded frames, depth, poses and intrinsics
match the originals; datasets without depth or pose score without the map; bad layouts name the
file and the key."""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from curator.sources.align import SourceStats
from curator.sources.errors import SourceError
from curator.sources.lerobot import LerobotSourceParams, iter_lerobot_episode, lerobot_episodes
from curator.sources.lerobot_write import CAMERA, DEPTH, INTRINSICS, POSE, write_lerobot
from curator.store.codecs import decode_depth, decode_rgb
from support.labeling import run_stage_fn
from support.pipelines import read_table

FULL = {"camera": CAMERA, "depth": DEPTH, "pose": POSE, "intrinsics_key": INTRINSICS}


@pytest.fixture(scope="module")
def sim_rows():
    from curator.exploration.episodes import EpisodeSpec, run_episode

    rows = []
    for e in range(3):
        rows += run_episode(EpisodeSpec(scene_id="train-0000", episode_index=e, seed=e, steps=9, width=80, height=60,
                                        policy="random_goal"))
    return rows


def read_all(params: LerobotSourceParams) -> tuple[list[dict], SourceStats]:
    stats = SourceStats()
    return [r for e in lerobot_episodes(params) for r in iter_lerobot_episode(params, e, stats)], stats


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_both_layouts_give_back_the_frames_they_were_written_from(tmp_path, sim_rows, version):
    root = tmp_path / "house_run"
    origin = write_lerobot(sim_rows, root, version=version, episodes_per_file=2)
    rows, stats = read_all(LerobotSourceParams(path=str(root), **FULL))
    assert len(rows) == 30 and stats.as_dict()["frames"] == 30
    assert {r["scene_id"] for r in rows} == {"house_run"} and {r["source"] for r in rows} == {"lerobot"}
    for r in rows:
        o = origin[(r["episode_index"], r["frame_index"])]
        assert r["timestamp"] == pytest.approx(r["frame_index"] / 10)
        np.testing.assert_allclose(np.reshape(r["pose_matrix"], (4, 4)), np.reshape(o["pose_matrix"], (4, 4)), atol=1e-6)
        assert (r["fx"], r["fy"], r["cx"], r["cy"]) == pytest.approx((o["fx"], o["fy"], o["cx"], o["cy"]), abs=1e-4)
        assert np.abs(decode_depth(r["depth"]) - decode_depth(o["depth"])).max() <= 1e-3  # millimetres, lossless
        # lossy video: the decoded frame is nearer its own original than any other frame of the episode
        rgb = decode_rgb(r["rgb"]).astype(int)
        own = np.abs(rgb - decode_rgb(o["rgb"]).astype(int)).mean()
        others = [np.abs(rgb - decode_rgb(origin[(r["episode_index"], j)]["rgb"]).astype(int)).mean()
                  for j in range(10) if j != r["frame_index"]]
        assert own < 8 and own < min(others)


def test_episodes_rate_and_size_options(tmp_path, sim_rows):
    root = tmp_path / "ds"
    write_lerobot(sim_rows, root, version="v3.0", episodes_per_file=2)
    rows, stats = read_all(LerobotSourceParams(path=str(root), camera=CAMERA, episodes=[2, 1], max_fps=5.0, max_frames=4,
                                               image_size=(40, 30)))
    assert sorted({r["episode_index"] for r in rows}) == [1, 2]
    assert [r["frame_index"] for r in rows if r["episode_index"] == 1] == [0, 2, 4, 6]  # 10 fps -> 5, at most 4
    # per episode frames 1, 3, 5, 7 fall to the rate cap, then 8 and 9 to the count cap
    assert stats.as_dict()["dropped"]["max_fps"] == 8 and stats.as_dict()["dropped"]["max_frames"] == 4
    assert {(r["width"], r["height"]) for r in rows} == {(40, 30)} and decode_rgb(rows[0]["rgb"]).shape == (30, 40, 3)
    # no depth, pose or intrinsics named: an empty depth, a NaN position, fx = 0
    assert rows[0]["depth"] == b"" and math.isnan(rows[0]["pose_x"]) and rows[0]["pose_matrix"] is None and rows[0]["fx"] == 0
    with pytest.raises(SourceError, match=r"episodes \[7\] are not in the dataset"):
        lerobot_episodes(LerobotSourceParams(path=str(root), camera=CAMERA, episodes=[7]))


def test_collect_and_score_without_depth_or_pose_score_per_frame_and_say_so(tmp_path, sim_rows):
    import torch

    from curator.detectors.builtin.detector import BuiltinDetector

    root = tmp_path / "rgb_only"
    write_lerobot(sim_rows, root, version="v2.1", depth=False, pose=False, intrinsics=False, codec="h264")
    summary, collect = run_stage_fn(tmp_path, "collect", "collect", {"source": "lerobot", "lerobot": {"path": str(root), "camera": CAMERA}})
    assert summary["source"] == "lerobot" and summary["frames"] == 30 and summary["recordings"] == 3
    torch.manual_seed(0)
    BuiltinDetector().save(tmp_path / "model")
    _, detect = run_stage_fn(tmp_path, "detect", "detect", {"checkpoint": str(tmp_path / "model")}, [collect])
    scored, _ = run_stage_fn(tmp_path, "score", "score", {}, [collect, detect])
    assert scored["episodes_without_map"] == 3 and "3 no depth" in scored["report"] and scored["maps_saved"] == 0
    scores = read_table(tmp_path, "score", "scores").to_pandas()
    assert len(scores) == 30 and (scores.disagreement == 0).all() and (scores.coverage_gain_m2 == 0).all()
    assert (scores.u_max > 0).any() and all(p == -1 for ps in scores.places for p in ps)

    # the viewer shows such a run's frames and detections (no camera model, depth or 3D map)
    from curator.viz.paths import EpisodePaths
    from curator.viz.readback import read_recording
    from curator.viz.recording import inspect_run

    meta = inspect_run(tmp_path, episodes=[0]).meta
    assert meta["episodes"][0]["frames"] == 10 and meta["episodes"][0]["map_source"] is None
    assert read_recording(meta["rrd"]).times("/" + EpisodePaths.of("rgb_only", 0).rgb) == list(range(10))


def test_collect_with_depth_and_pose_scores_with_the_map(tmp_path, sim_rows):
    import torch

    from curator.detectors.builtin.detector import BuiltinDetector

    root = tmp_path / "rgbd"
    write_lerobot(sim_rows[:10], root, version="v3.0")
    _, collect = run_stage_fn(tmp_path, "collect", "collect", {"source": "lerobot", "lerobot": {"path": str(root), **FULL}})
    torch.manual_seed(0)
    BuiltinDetector().save(tmp_path / "model")
    _, detect = run_stage_fn(tmp_path, "detect", "detect", {"checkpoint": str(tmp_path / "model")}, [collect])
    scored, _ = run_stage_fn(tmp_path, "score", "score", {}, [collect, detect])
    assert "episodes_without_map" not in scored and scored["maps_saved"] == 1
    assert (read_table(tmp_path, "score", "scores").to_pandas().coverage_gain_m2 > 0).any()


def test_bad_layouts_name_the_file_and_the_key(tmp_path, sim_rows):
    with pytest.raises(SourceError, match="no meta/info.json"):
        lerobot_episodes(LerobotSourceParams(path=str(tmp_path), camera=CAMERA))
    root = tmp_path / "ds"
    write_lerobot(sim_rows[:10], root, version="v3.0")
    with pytest.raises(SourceError, match=r"info.json: no feature 'observation.images.wrist' \(the camera\); features: "):
        lerobot_episodes(LerobotSourceParams(path=str(root), camera="observation.images.wrist"))
    with pytest.raises(SourceError, match="not a video or image camera"):
        lerobot_episodes(LerobotSourceParams(path=str(root), camera=POSE))
    episodes = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(episodes)
    pq.write_table(table.drop([f"videos/{CAMERA}/from_timestamp"]), episodes)
    with pytest.raises(SourceError, match=rf"file-000.parquet: no column\(s\) videos/{CAMERA}/from_timestamp"):
        lerobot_episodes(LerobotSourceParams(path=str(root), camera=CAMERA))
    pq.write_table(table, episodes)
    (root / f"videos/{CAMERA}/chunk-000/file-000.mp4").unlink()
    params = LerobotSourceParams(path=str(root), camera=CAMERA)
    with pytest.raises(SourceError, match="file-000.mp4: missing video file"):
        list(iter_lerobot_episode(params, lerobot_episodes(params)[0]))
    info = json.loads((root / "meta" / "info.json").read_text())
    (root / "meta" / "info.json").write_text(json.dumps({**info, "codebase_version": "v1.6"}))
    with pytest.raises(SourceError, match="codebase_version 'v1.6' is not one this reader knows"):
        lerobot_episodes(params)
    v2 = tmp_path / "v2"
    write_lerobot(sim_rows[:10], v2, version="v2.1", codec="h264")
    (v2 / "meta" / "episodes.jsonl").write_text('{"episode_index": 0}\n')
    with pytest.raises(SourceError, match=r"episodes.jsonl:1: an episode line needs episode_index and length"):
        lerobot_episodes(LerobotSourceParams(path=str(v2), camera=CAMERA))
