"""Learning runs end to end: a short coverage PPO run through the real loop (simulator,
agent-built map, Fast Marching planner) moves the policy, and the saved policy walks held-out
houses (``val``: never trained on) beside random long-term goals from the same start poses.

A smoke check at test size: 4 envs at 32 x 32 pixels (coverage needs depth only, no detector),
100-step episodes (4 long-term goals of 25 steps), one episode per PPO update, 4 updates (1,600
env steps), learning rate 1e-2 so that the policy visibly sharpens within them (the paper's
2.5e-5 does not move in a budget this small). About 10 s of CPU.

Whether a coverage-trained policy explores *more* than random goals is a full-size experiment,
not a test: ``pipelines/policies.yaml`` trains the shipped coverage policy (300k env steps) and
``pipelines/shipped_exploration.yaml`` walks it beside Random on 12 held-out ``test`` houses
(3 walk seeds x 4 episodes); ``benchmarks/results/archive/2026-12-24_shipped_exploration.md`` reports
+2.83 ± 0.95 m² explored per episode over 144 paired episodes. (This test once trained 12
updates of 8 envs for that claim: 69-70 vs 63 m² on 8 ``val`` houses, 95 s on two idle cores.)
PPO's own learning is checked on a toy in tests/test_ppo.py (a spatial bandit it must learn).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from curator.exploration.ppo import PPOConfig
from curator.exploration.rewards import RewardConfig
from curator.exploration.rollout import LoopConfig, RandomGoals
from curator.exploration.train import TrainConfig, evaluate, load_policy, train

RES, ENVS, STEPS, UPDATES = 32, 4, 100, 4


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_env(ids, seed):
    from curator.sim import VectorEnv

    return VectorEnv(ids, RES, RES, seed, max_steps=STEPS)


def test_a_short_coverage_run_learns_and_its_policy_walks_held_out_houses_beside_random_goals(tmp_path):
    from curator.sim import scene_ids

    loop = LoopConfig(episode_steps=STEPS)
    cfg = TrainConfig(
        total_env_steps=UPDATES * STEPS * ENVS,
        scenes=tuple(scene_ids("train", 8)),
        num_envs=ENVS,
        seed=0,
        width=RES,
        height=RES,
        ppo=PPOConfig(num_steps=STEPS // 25, num_minibatches=2, learning_rate=1e-2),
        loop=loop,
        reward=RewardConfig(name="coverage"),
    )
    curves = train(cfg, make_env, None, tmp_path)
    assert len(curves) == UPDATES and curves[-1]["env_steps"] == UPDATES * STEPS * ENVS
    assert all(c["explored_m2"] > 0 for c in curves)
    # what learning does on any CPU: the policy sharpens (from uniform over the goal grid, log 225 =
    # 5.416) and the critic comes to explain the returns (measured: entropy 5.410 -> 5.263,
    # explained variance 0.52 at the 4th update on a 2-core AMD EPYC; the sizes are not the claim)
    assert curves[-1]["entropy"] < curves[0]["entropy"]
    assert max(c["explained_variance"] for c in curves) > 0.2

    held_out = scene_ids("val", ENVS)
    policy = load_policy(tmp_path)
    common = dict(episodes=1, num_envs=ENVS, seed=3, loop=loop, network=policy.network)
    learned = evaluate(policy.goal_policy(torch.Generator().manual_seed(5)), make_env, held_out, **common)
    random = evaluate(RandomGoals(policy.network.num_actions, torch.Generator().manual_seed(5)), make_env, held_out, **common)
    # paired: the same held-out houses, one episode per env; the trained policy's goals are its own
    assert [r["scene_id"] for r in learned] == [r["scene_id"] for r in random] == held_out
    a = np.array([r["explored_m2"] for r in learned])
    b = np.array([r["explored_m2"] for r in random])
    print(f"explored m2 per episode: learned {a.mean():.1f}, random {b.mean():.1f}")
    assert (a > 0).all() and (b > 0).all() and not np.array_equal(a, b)
