"""The collect stage (source: sim): valid tables, determinism, resume after SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from curator.pipeline.config import load_pipeline
from curator.pipeline.manifest import read_manifest
from curator.pipeline.runner import plan, run_pipeline as run_planned
from curator.sim.house import load_house
from curator.store.codecs import decode_depth, decode_ids, decode_rgb
from support.pipelines import read_table, run_pipeline

SPEC = {
    "seed": 5,
    "settings": {"image_width": 64, "image_height": 48},
    "stages": [{"name": "collect", "type": "collect", "params": {"scenes": 2, "episodes_per_scene": 2, "steps": 12, "policy": "random_goal"}}],
}


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("collect")
    run_pipeline(SPEC, tmp)
    work = tmp / "work"
    return read_table(work, "collect", "frames"), read_table(work, "collect", "instances")


def test_frames_table_is_valid_and_consistent(collected):
    frames, _ = collected
    assert frames.num_rows == 2 * 2 * 13  # (steps + 1) frames per episode
    rows = frames.to_pylist()
    keys = {(r["episode_index"], r["frame_index"]) for r in rows}
    assert len(keys) == len(rows)
    assert sorted({r["episode_index"] for r in rows}) == [0, 1, 2, 3]
    assert {r["scene_id"] for r in rows} == {"train-0000", "train-0001"}
    for r in rows[:13]:
        rgb, depth, ids = decode_rgb(r["rgb"]), decode_depth(r["depth"]), decode_ids(r["instance_ids"])
        assert rgb.shape == (48, 64, 3) and depth.shape == ids.shape == (48, 64)
        assert np.all((depth == 0) | ((depth >= 0.5) & (depth <= 5.0)))
        T = np.array(r["pose_matrix"]).reshape(4, 4)
        assert np.allclose(T[:3, 3], [r["pose_x"], r["pose_y"], 0.88])
        assert np.isclose(np.arctan2(T[1, 2], T[0, 2]), r["pose_yaw"])
        assert r["source"] == "sim" and r["width"] == 64 and r["rgb_format"] == "png"
        house = load_house(r["scene_id"])
        assert set(np.unique(ids).tolist()) <= {0} | {i.instance_id for i in house.instances}
    actions = [r["action"] for r in rows if r["frame_index"] < 12]
    assert set(actions) <= {"move_forward", "turn_left", "turn_right"} and "move_forward" in actions
    assert [r["action"] for r in rows if r["frame_index"] == 12] == [None] * 4  # each episode's last frame: no action after it


def test_instances_table_matches_the_houses(collected):
    _, inst = collected
    rows = inst.to_pylist()
    for sid in ("train-0000", "train-0001"):
        house = load_house(sid)
        mine = [r for r in rows if r["scene_id"] == sid]
        assert [r["instance_id"] for r in mine] == [i.instance_id for i in house.instances]
        for r, i in zip(mine, house.instances):
            assert r["category_id"] == i.category_id and r["kind"] == i.kind
            np.testing.assert_allclose(r["box_min"], i.box_min, atol=1e-5)


def test_same_seed_same_tables(collected, tmp_path):
    run_pipeline(SPEC, tmp_path)
    frames, inst = collected
    assert read_table(tmp_path / "work", "collect", "frames").equals(frames)
    assert read_table(tmp_path / "work", "collect", "instances").equals(inst)


def test_random_policy_and_noise_flags(tmp_path):
    spec = {
        "seed": 1,
        "stages": [{"name": "c", "type": "collect", "params": {"scene_set": "val", "scenes": 1, "steps": 8, "policy": "random", "width": 32, "height": 24, "depth_noise": True, "odometry_noise": True, "rgb_format": "jpeg"}}],
    }
    run_pipeline(spec, tmp_path)
    f = read_table(tmp_path / "work", "c", "frames")
    assert f.num_rows == 9 and set(f.column("scene_id").to_pylist()) == {"val-0000"}
    assert set(f.column("rgb_format").to_pylist()) == {"jpeg"}


def test_bad_params_are_rejected(tmp_path):
    for params, msg in (({"steps": 501}, "steps"), ({"policy": "teleport"}, "teleport"), ({"source": "rosbag"}, "source")):
        spec = {"stages": [{"name": "c", "type": "collect", "params": params}]}
        with pytest.raises(Exception, match=msg):
            run_pipeline(spec, tmp_path)


KILL_SPEC = """
workdir: {work}
seed: 2
settings: {{image_width: 48, image_height: 36}}
stages:
  - name: collect
    type: collect
    params: {{scenes: 3, episodes_per_scene: 2, steps: 40, policy: random}}
"""


def test_resume_after_sigkill_gives_identical_tables(tmp_path):
    work_a, work_b = tmp_path / "a", tmp_path / "b"
    (tmp_path / "a.yaml").write_text(KILL_SPEC.format(work=work_a))
    (tmp_path / "b.yaml").write_text(KILL_SPEC.format(work=work_b))
    proc = subprocess.Popen([sys.executable, "-m", "curator.cli", "run", "--quiet", str(tmp_path / "a.yaml")], cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    progress = work_a / "collect" / "_progress.jsonl"
    deadline = time.time() + 90
    while time.time() < deadline and (not progress.exists() or len(progress.read_text().splitlines()) < 2):
        if proc.poll() is not None:
            pytest.fail(f"collect ended before it could be killed: {proc.stderr.read().decode()[-2000:]}")
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert read_manifest(work_a / "collect") is None
    done_before = len(progress.read_text().splitlines())
    assert 2 <= done_before < 6
    pa_ = load_pipeline(tmp_path / "a.yaml")
    items = plan(pa_)
    assert items[0].action == "resume"
    run_planned(pa_, items)
    pb = load_pipeline(tmp_path / "b.yaml")
    run_planned(pb, plan(pb))
    for table in ("frames", "instances"):
        assert read_table(work_a, "collect", table).equals(read_table(work_b, "collect", table))
