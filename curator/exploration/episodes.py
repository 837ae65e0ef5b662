"""One simulated episode -> rows of the ``frames`` table; one house -> rows of ``instances``.

These are the pure per-unit functions behind the ``collect`` stage: everything they return is
a function of their arguments (the same seed gives bit-identical rows).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from curator.geometry import camera_to_world
from curator.sim.agent import ACTIONS
from curator.sim.env import VectorEnv
from curator.sim.house import load_house
from curator.exploration.walkers import make_policy
from curator.store.codecs import encode_depth, encode_ids, encode_rgb
from curator.store.frames import frame_row

STEP_SECONDS = 0.25  # simulated time per action (frames' timestamps)


@dataclass(frozen=True)
class EpisodeSpec:
    scene_id: str
    episode_index: int  # unique within the frames table
    seed: int
    steps: int  # actions; the episode has steps + 1 frames (the start frame and one per action)
    width: int = 160
    height: int = 120
    policy: str = "random_goal"
    policy_kwargs: tuple[tuple[str, Any], ...] = ()  # e.g. (("policy_dir", ...),) for "learned"
    depth_noise: bool = False
    odometry_noise: bool = False
    rgb_format: str = "png"


def _frame_row(spec: EpisodeSpec, env: VectorEnv, obs: dict, info: dict, frame_index: int) -> dict[str, Any]:
    x, y, yaw = (float(v) for v in obs["pose"][0])  # the pose sensor (drifts with odometry noise)
    return frame_row(
        source="sim",
        scene_id=spec.scene_id,
        episode_index=spec.episode_index,
        frame_index=frame_index,
        timestamp=frame_index * STEP_SECONDS,
        T_world_cam=camera_to_world(x, y, yaw, env.config.camera_height),
        K=env.K,
        rgb=encode_rgb(obs["rgb"][0], spec.rgb_format),
        rgb_format="jpeg" if spec.rgb_format in ("jpeg", "jpg") else "png",
        depth_png=encode_depth(obs["depth"][0]),
        instance_ids=encode_ids(info["instance_ids"][0]),
        yaw=yaw,
    )


def run_episode(spec: EpisodeSpec) -> list[dict[str, Any]]:
    """Frames of one episode. pose_* and pose_matrix are what the pose sensor reports (they drift
    when odometry noise is on); ``action`` is the action chosen at that frame (None at the last)."""
    env = VectorEnv([spec.scene_id], spec.width, spec.height, seed=spec.seed, depth_noise=spec.depth_noise, odometry_noise=spec.odometry_noise, max_steps=max(spec.steps, 1), max_batch=1)
    policy = make_policy(spec.policy, **dict(spec.policy_kwargs))
    policy.reset(env.topdown(0), np.random.default_rng([spec.seed, 0x504F4C]))
    obs = env.reset()
    info = env.last_info
    rows = [_frame_row(spec, env, obs, info, 0)]
    for t in range(spec.steps):
        one_obs = {k: v[0] for k, v in obs.items()}
        one_info = {k: (v[0] if isinstance(v, (np.ndarray, list)) else v) for k, v in info.items()}
        action = int(policy.act(one_obs, one_info))
        rows[-1]["action"] = ACTIONS[action]
        obs, info = env.step([action])
        rows.append(_frame_row(spec, env, obs, info, t + 1))
        if info["done"][0]:
            break
    return rows


def instance_rows(scene_id: str) -> list[dict[str, Any]]:
    """The ``instances`` table rows of one house (targets and distractors)."""
    house = load_house(scene_id)
    return [
        {
            "scene_id": scene_id,
            "instance_id": i.instance_id,
            "category_id": i.category_id,
            "kind": i.kind,
            "box_min": [float(v) for v in i.box_min],
            "box_max": [float(v) for v in i.box_max],
        }
        for i in house.instances
    ]


def collect_episode(state: None, out: Any, episode: tuple[EpisodeSpec, bool]) -> int:
    """One unit of ``collect``: run an episode, write its frames (and, for a house's first episode,
    the house's instances) through ``out`` (the unit's writer); the number of frames. Runs
    in-process or on a Ray worker."""
    spec, first_of_scene = episode
    rows = run_episode(spec)
    out.write("frames", rows)
    if first_of_scene:  # each house's instances go with its first episode
        out.write("instances", instance_rows(spec.scene_id))
    return len(rows)
