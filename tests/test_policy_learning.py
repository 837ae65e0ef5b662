"""Learning is real: a coverage-trained policy explores more than random long-term goals.

A real PPO run through the real loop (simulator, agent-built map, Fast Marching planner), fixed
seeds, on a test-sized budget, then both policies on held-out houses (``val``: never trained on)
from the same start poses. The budget, and why it differs from the paper's:

* 8 envs at 32 x 32 pixels (coverage needs depth only, no detector) and 200-step episodes
  (8 long-term goals of 25 steps), so one PPO update (8 global steps x 8 envs) costs ~1600 env
  steps, ~5-8 s on two cores;
* 12 updates (19.2k env steps; a 40-update run ends no better: ~70 vs ~65.5 m^2);
* learning rate 3e-3 instead of the paper's 2.5e-5, and 2 minibatches of 32 instead of 8 of 8:
  at 2.5e-5 the policy does not move in a budget this small (the paper trains 500k steps).
  Everything else is the paper's PPO (4 epochs, clip 0.2, entropy 0.001, value 0.5, reward
  coefficient 0.02).

Measured (this test's seeds): learned 69.1 m^2 vs random 63.2 m^2 explored per 200-step episode
(16 paired episodes on 8 held-out houses), the learned policy ahead in 69 % of them, on an Intel
CPU with AMX; 70.1 vs 63.2 and 75 % on a 2-core AMD EPYC. The asserted margins (+2 m^2, 60 %)
hold on both. About 75 s on
two idle cores; ~3 minutes when the machine is shared four times over.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from curator.exploration.ppo import PPOConfig
from curator.exploration.rewards import RewardConfig
from curator.exploration.rollout import LoopConfig, RandomGoals
from curator.exploration.train import TrainConfig, evaluate, load_policy, train

RES, ENVS, STEPS = 32, 8, 200


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_env(ids, seed):
    from curator.sim import VectorEnv

    return VectorEnv(ids, RES, RES, seed, max_steps=STEPS)


def test_coverage_policy_explores_more_than_random_goals_on_held_out_houses(tmp_path):
    from curator.sim import scene_ids

    loop = LoopConfig(episode_steps=STEPS)
    cfg = TrainConfig(
        total_env_steps=12 * 8 * 25 * ENVS,
        scenes=tuple(scene_ids("train", 16)),
        num_envs=ENVS,
        seed=0,
        width=RES,
        height=RES,
        ppo=PPOConfig(num_steps=8, num_minibatches=2, learning_rate=3e-3),
        loop=loop,
        reward=RewardConfig(name="coverage"),
    )
    curves = train(cfg, make_env, None, tmp_path)
    assert len(curves) == 12
    # what learning does on any CPU: the policy sharpens and the critic explains the returns; the
    # size of either move is not the claim (floating-point results differ across CPUs: the entropy
    # fell 5.416 -> 5.249 on an AMD EPYC, by more than 0.2 on an AMX CPU); the held-out outcome below is
    assert curves[-1]["entropy"] < curves[0]["entropy"]
    assert max(c["explained_variance"] for c in curves[-4:]) > 0.3

    held_out = scene_ids("val", 8)
    policy = load_policy(tmp_path)
    common = dict(episodes=2, num_envs=ENVS, seed=3, loop=loop, network=policy.network)
    learned = evaluate(policy.goal_policy(torch.Generator().manual_seed(5)), make_env, held_out, **common)
    random = evaluate(RandomGoals(policy.network.num_actions, torch.Generator().manual_seed(5)), make_env, held_out, **common)
    a = np.array([r["explored_m2"] for r in learned])
    b = np.array([r["explored_m2"] for r in random])
    assert [r["scene_id"] for r in learned] == [r["scene_id"] for r in random]
    diff = a - b
    print(f"explored m2 per episode: learned {a.mean():.1f}, random {b.mean():.1f}, wins {np.mean(diff > 0):.0%}")
    assert a.mean() > b.mean() + 2.0
    assert np.mean(diff > 0) >= 0.6
