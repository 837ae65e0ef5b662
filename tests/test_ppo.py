"""PPO pieces on hand-checked toys: GAE, the loss terms, the buffer, and a bandit it must learn."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from curator.exploration.network import (
    GlobalPolicyNet,
    NetworkConfig,
    goal_block_features,
    goal_cells,
    observation_shapes,
    policy_observation,
)
from curator.exploration.ppo import PPOConfig, RolloutBuffer, compute_gae, ppo_losses, ppo_update


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def reference_gae(rewards, values, dones, next_value, gamma, lam):
    """A plain per-environment loop, written independently of compute_gae."""
    T, N = rewards.shape
    adv = np.zeros((T, N))
    for n in range(N):
        running = 0.0
        for t in range(T - 1, -1, -1):
            if dones[t, n]:
                bootstrap, running = 0.0, 0.0
            else:
                bootstrap = next_value[n] if t == T - 1 else values[t + 1, n]
            delta = rewards[t, n] + gamma * bootstrap - values[t, n]
            running = delta + gamma * lam * running
            adv[t, n] = running
    return adv, adv + values


def test_gae_hand_computed():
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [0.2], [0.1]])
    d = torch.tensor([[0.0], [1.0], [0.0]])
    adv, ret = compute_gae(r, v, d, torch.tensor([0.3]), gamma=0.9, gae_lambda=0.8)
    # t=2: 2 + .9*.3 - .1 = 2.17 ; t=1 (ends the episode): 0 - .2 = -.2 ; t=0: 1 + .9*.2 - .5 + .9*.8*(-.2)
    assert adv[:, 0].tolist() == pytest.approx([0.536, -0.2, 2.17])
    assert ret[:, 0].tolist() == pytest.approx([1.036, 0.0, 2.27])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gae_matches_reference_loop(seed):
    rng = np.random.default_rng(seed)
    T, N = 20, 5
    r, v = rng.normal(size=(T, N)), rng.normal(size=(T, N))
    d = (rng.random((T, N)) < 0.15).astype(float)
    nv = rng.normal(size=N)
    adv, ret = compute_gae(*(torch.tensor(a) for a in (r, v, d, nv)), gamma=0.99, gae_lambda=0.95)
    ref_adv, ref_ret = reference_gae(r, v, d, nv, 0.99, 0.95)
    np.testing.assert_allclose(adv.numpy(), ref_adv, rtol=1e-10)
    np.testing.assert_allclose(ret.numpy(), ref_ret, rtol=1e-10)


def test_ppo_loss_terms_hand_computed():
    cfg = PPOConfig(norm_adv=False)
    out = ppo_losses(
        new_logprob=torch.tensor([math.log(1.5), math.log(0.5)]),
        old_logprob=torch.zeros(2),
        entropy=torch.tensor([1.0, 2.0]),
        new_value=torch.tensor([1.0, 0.0]),
        old_value=torch.tensor([0.5, 0.5]),
        advantages=torch.tensor([1.0, -1.0]),
        returns=torch.tensor([2.0, 0.0]),
        cfg=cfg,
    )
    # ratio 1.5 with A=+1 is clipped to 1.2; ratio 0.5 with A=-1 is clipped to 0.8.
    assert float(out["pg_loss"]) == pytest.approx((-1.2 + 0.8) / 2)
    # clipped values 0.7 and 0.3: max((1-2)^2, (0.7-2)^2) = 1.69, max(0, 0.09) = 0.09
    assert float(out["v_loss"]) == pytest.approx(0.5 * (1.69 + 0.09) / 2)
    assert float(out["entropy"]) == pytest.approx(1.5)
    assert float(out["loss"]) == pytest.approx(-0.2 - 0.001 * 1.5 + 0.5 * 0.445, abs=1e-6)
    assert float(out["clipfrac"]) == 1.0
    assert float(out["approx_kl"]) == pytest.approx(((0.5 - math.log(1.5)) + (-0.5 - math.log(0.5))) / 2)
    unclipped = ppo_losses(*(torch.tensor(x) for x in ([0.0], [0.0], [0.0], [1.0], [0.5], [1.0], [2.0])), cfg=PPOConfig(norm_adv=False, clip_vloss=False))
    assert float(unclipped["v_loss"]) == pytest.approx(0.5)


def test_paper_defaults():
    cfg = PPOConfig()
    assert (cfg.num_steps, cfg.num_minibatches, cfg.update_epochs) == (20, 8, 4)
    assert (cfg.learning_rate, cfg.clip_coef, cfg.ent_coef, cfg.vf_coef, cfg.reward_coef) == (2.5e-5, 0.2, 0.001, 0.5, 0.02)


def test_network_shapes_and_uniform_start():
    cfg = NetworkConfig()
    net = GlobalPolicyNet(cfg)
    b, L = 3, 240
    obs = policy_observation(
        torch.zeros(b, L, L, dtype=torch.bool), torch.zeros(b, L, L, dtype=torch.bool), torch.zeros(b, L, L, dtype=torch.bool),
        torch.full((b, 2), 120.0), torch.zeros(b, 6, L, L), torch.zeros(b), cfg.map_size, uncertainty=torch.zeros(b, L, L),
    )
    assert {k: tuple(v.shape[1:]) for k, v in obs.items()} == observation_shapes(cfg)
    assert cfg.in_channels == 12  # 5 base + 6 semantic + uncertainty
    with torch.no_grad():
        logits, value = net(obs["maps"], obs["state"])
    assert logits.shape == (b, cfg.num_actions) and value.shape == (b,)
    probs = logits.softmax(1)
    assert float(probs.max() / probs.min()) < 1.5  # the untrained policy is close to uniform
    cells = goal_cells(torch.tensor([0, cfg.num_actions - 1, cfg.goal_grid]), cfg.goal_grid, L)
    assert cells.tolist() == [[8.0, 8.0], [232.0, 232.0], [24.0, 8.0]]


def test_ppo_learns_a_spatial_bandit():
    """Reward 1 when the chosen goal block holds the agent: the whole update must learn it."""
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    cfg = NetworkConfig(map_size=16, goal_grid=4, channels=(8, 16, 16), hidden=32, uncertainty_channel=False)
    net = GlobalPolicyNet(cfg)
    ppo = PPOConfig(num_steps=8, num_minibatches=4, update_epochs=4, learning_rate=3e-3, ent_coef=0.0)
    opt = torch.optim.Adam(net.parameters(), lr=ppo.learning_rate, eps=ppo.adam_eps)
    N = 16

    def observe():
        cells = torch.randint(0, 16, (N, 2), generator=gen).float() + 0.5
        zeros = torch.zeros(N, 16, 16, dtype=torch.bool)
        return policy_observation(zeros, zeros, zeros, cells, torch.zeros(N, 6, 16, 16), torch.zeros(N), 16), cells

    def mean_reward(updates: int) -> float:
        rewards = []
        for _ in range(updates):
            buf = RolloutBuffer(ppo.num_steps, N, observation_shapes(cfg))
            while not buf.full:
                obs, cells = observe()
                with torch.no_grad():
                    a, logp, _, v = net.get_action_and_value(obs, generator=gen)
                buf.add(obs, a, logp, v)
                hit = (goal_cells(a, 4, 16) - cells).abs().max(dim=1).values < 2.0
                buf.reward(hit.float(), torch.ones(N))
                rewards.append(float(hit.float().mean()))
            ppo_update(net, opt, buf, torch.zeros(N), ppo, generator=gen)
        return float(np.mean(rewards[-ppo.num_steps * 3 :]))

    before = mean_reward(1)
    after = mean_reward(12)
    assert before < 0.2 and after > 0.5, (before, after)


def test_uncertainty_channel_is_the_last_map_plane_and_old_configs_load_without_it():
    L = 240
    zeros = torch.zeros(1, L, L, dtype=torch.bool)
    u = torch.zeros(1, L, L)
    u[0, 100:104, 60:64] = 0.4  # one confused 0.4 m block
    obs = policy_observation(zeros, zeros, zeros, torch.tensor([[120.5, 120.5]]), torch.zeros(1, 6, L, L), torch.zeros(1), 60, uncertainty=u)
    assert obs["maps"].shape[1] == NetworkConfig().in_channels
    assert obs["maps"][0, -1].nonzero().tolist() == [[25, 15]] and float(obs["maps"][0, -1].max()) == pytest.approx(0.4)
    assert policy_observation(zeros, zeros, zeros, torch.tensor([[120.5, 120.5]]), torch.zeros(1, 6, L, L), torch.zeros(1), 60)["maps"].shape[1] == 11
    old = {"map_size": 60, "goal_grid": 15, "channels": [32, 64, 64], "hidden": 128, "egocentric": True, "in_channels": 11}
    assert NetworkConfig.from_dict(old).in_channels == 11
    assert not NetworkConfig.from_dict(old).goal_inputs  # nor the goal-block inputs of the actor head
    new = NetworkConfig()
    assert NetworkConfig.from_dict(new.to_dict()) == new
    assert GlobalPolicyNet(NetworkConfig.from_dict(old)).encoder[0].in_channels == 11 + 3


def test_goal_block_features_are_z_scores_across_the_grid():
    maps = torch.zeros(2, 1, 8, 8)
    maps[0, 0, :2, :2] = 0.02  # a faint block still stands out (the spread's floor keeps it below a strong one)
    maps[1, 0, :2, :2] = 0.5
    z = goal_block_features(maps, 4)
    assert z.shape == (2, 2, 4, 4)
    assert torch.allclose(z.mean(dim=(2, 3)), torch.zeros(2, 2), atol=1e-6)
    # one block of value v among 15 zeros: mean v / 16, standard deviation v / 4
    assert float(z[0, 0, 0, 0]) == pytest.approx(0.02 * 15 / 16 / (0.02 / 4 + 0.01), rel=1e-4)  # 1.25
    assert float(z[1, 0, 0, 0]) == pytest.approx(0.5 * 15 / 16 / (0.5 / 4 + 0.01), rel=1e-4)  # 3.47
    assert float(z[1, 0, 1, 1]) < 0
    assert torch.equal(goal_block_features(torch.zeros(1, 3, 8, 8), 4), torch.zeros(1, 6, 4, 4))  # nothing to tell apart


def test_goal_inputs_give_each_goal_logit_its_own_blocks_channels():
    """With the conv features silenced, uncertainty in one goal block moves that goal's logit most."""
    torch.manual_seed(0)
    cfg = NetworkConfig(map_size=16, goal_grid=4, channels=(8, 16, 16), hidden=32)
    net = GlobalPolicyNet(cfg)
    for layer in net.encoder:
        if isinstance(layer, torch.nn.Conv2d):
            torch.nn.init.zeros_(layer.weight)
            torch.nn.init.zeros_(layer.bias)
    maps, state = torch.zeros(1, cfg.in_channels, 16, 16), torch.zeros(1, 3)
    confused = maps.clone()
    confused[0, -1, 4:8, 8:12] = 0.4  # goal block (1, 2) of the 4 x 4 grid
    with torch.no_grad():
        moved = (net(confused, state)[0] - net(maps, state)[0]).abs()[0]
    assert int(moved.argmax()) == 1 * 4 + 2 and float(moved.max()) > 2 * float(moved.sort().values[-2])
    plain = GlobalPolicyNet(NetworkConfig(map_size=16, goal_grid=4, channels=(8, 16, 16), hidden=32, goal_inputs=False))
    assert plain.actor[0].in_channels == 16 + 32 and net.actor[0].in_channels == 16 + 32 + 2 * cfg.in_channels


def test_egocentric_inputs_and_goals_are_centred_on_the_agent():
    L = 240
    agent = torch.tensor([[100.5, 60.5]])
    zeros = torch.zeros(1, L, L, dtype=torch.bool)
    obstacle = zeros.clone()
    obstacle[0, 100 + 8, 60] = True  # 0.8 m east of the agent
    obs = policy_observation(obstacle, zeros, zeros, agent, torch.zeros(1, 6, L, L), torch.zeros(1), 60, 0.5, egocentric=True)
    maps = obs["maps"][0]
    assert maps[2].nonzero().tolist() == [[30, 30]]  # the agent sits at the centre
    assert maps[0].nonzero().tolist() == [[32, 30]]  # the obstacle two pooled cells east of it
    assert obs["state"].tolist() == [[0.0, 1.0, 0.5]]
    centre_block = 7 * 15 + 7
    assert goal_cells(torch.tensor([centre_block]), 15, L, agent, 60).tolist() == [[100.0, 60.0]]
    east = goal_cells(torch.tensor([8 * 15 + 7]), 15, L, agent, 60)
    assert east.tolist() == [[116.0, 60.0]]  # one goal block (1.6 m) east
