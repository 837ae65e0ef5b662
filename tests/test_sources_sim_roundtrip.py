"""Simulator frames (known poses) written into real recordings and ingested back."""

from __future__ import annotations

import numpy as np
import pytest

from curator.sources import RosbagSourceParams, iter_rosbag_frames
from curator.sources.synthetic import write_frames_as_rosbag
from curator.store.codecs import decode_depth, decode_rgb


@pytest.fixture(scope="module")
def sim_rows():
    from curator.exploration.episodes import EpisodeSpec, run_episode

    return run_episode(EpisodeSpec(scene_id="train-0000", episode_index=0, seed=3, steps=5, width=64, height=48))


@pytest.mark.parametrize("fmt,chain", [("ros1", True), ("mcap", True), ("sqlite3", False)])
def test_sim_frames_survive_a_recording(tmp_path, sim_rows, fmt, chain):
    path = tmp_path / ("sim.bag" if fmt == "ros1" else "sim")
    write_frames_as_rosbag(sim_rows, path, fmt=fmt, chain=chain)
    rows = list(iter_rosbag_frames(RosbagSourceParams(path=str(path))))
    assert len(rows) == len(sim_rows)
    for a, b in zip(sim_rows, rows):
        np.testing.assert_array_equal(decode_rgb(a["rgb"]), decode_rgb(b["rgb"]))
        np.testing.assert_allclose(decode_depth(b["depth"]), decode_depth(a["depth"]), atol=1e-3)
        np.testing.assert_allclose(b["pose_matrix"], a["pose_matrix"], atol=1e-6)
        assert b["pose_yaw"] == pytest.approx(a["pose_yaw"], abs=1e-6)
        for k in ("fx", "fy", "cx", "cy"):
            assert b[k] == pytest.approx(a[k], abs=1e-4)
        assert (b["width"], b["height"]) == (a["width"], a["height"])
