"""Proximal Policy Optimisation for the global policy, written to read top to bottom.

One update is CleanRL's ``ppo.py`` in three steps: a rollout of ``num_steps`` global steps from
every environment (done by :mod:`curator.exploration.rollout`), then :func:`compute_gae` (a pure
function, tested against a plain reference loop), then :func:`ppo_update`: ``update_epochs``
passes over the flattened batch in ``num_minibatches`` shuffled minibatches, each minimising
the clipped surrogate + ``vf_coef`` x value loss - ``ent_coef`` x entropy (:func:`ppo_losses`).

Why not a library
-----------------
TorchRL (maintained, torch-native) and Stable-Baselines3 were both considered (both install
offline as wheels). TorchRL 0.15 pulls in tensordict and a compiled extension tied to the torch
minor version (curator pins torch); SB3 requires a gymnasium ``VecEnv`` and owns the rollout loop.
Our rollout is a semi-MDP — one global action (a long-term goal) per 25 local steps, with the
Fast Marching planner, the batched detector and the batched semantic map in between — so with
either library the real loop would hide behind an env wrapper and the algorithm behind the
library. The whole of PPO is the ~120 lines below; it has no dependency beyond torch and its
parts are tested one by one (tests/test_ppo.py).

Defaults are the paper's (Sec. Implementation details): horizon 20 global steps, 8 minibatches,
4 epochs, entropy 0.001, value loss 0.5, Adam lr 2.5e-5, clip 0.2; the reward coefficient 0.02
is applied to rewards by the rollout. gamma 0.99, GAE lambda 0.95 and gradient clipping 0.5 are
Neural SLAM / SemExp's values.

Conventions: tensors are ``(T, N)`` (time, environment); ``dones[t] = 1`` means the step taken at
``t`` ended its episode (so ``values[t + 1]`` belongs to a new episode and is not bootstrapped).
"""

from __future__ import annotations

from typing import Protocol

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn


class PPOSettings(BaseModel):
    """The PPO hyper-parameters a pipeline sets (paper defaults); the ``train_policy`` stage's
    params embed them, so each is declared, bounded and described here only."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    num_steps: int = Field(20, ge=1, description="Rollout horizon in global steps (a multiple of episode_steps / local_steps).")
    num_minibatches: int = Field(8, ge=1, description="Minibatches per epoch.")
    update_epochs: int = Field(4, ge=1, description="Epochs per update.")
    learning_rate: float = Field(2.5e-5, gt=0, description="Adam learning rate.")
    gamma: float = Field(0.99, gt=0, le=1, description="Discount per global step.")
    gae_lambda: float = Field(0.95, ge=0, le=1, description="GAE lambda.")
    clip_coef: float = Field(0.2, gt=0, description="PPO clipping range.")
    ent_coef: float = Field(0.001, ge=0, description="Entropy coefficient.")
    vf_coef: float = Field(0.5, ge=0, description="Value loss coefficient.")
    reward_coef: float = Field(0.02, gt=0, description="Rewards are scaled by this.")


class PPOConfig(PPOSettings):
    """PPO hyper-parameters: :class:`PPOSettings` plus the optimiser details that stay at the
    reference implementation's values (not pipeline params)."""

    adam_eps: float = Field(1e-5, gt=0, description="Adam epsilon (CleanRL / SemExp).")
    clip_vloss: bool = Field(True, description="Clip the value loss around the old values, as PPO's reference implementation does.")
    max_grad_norm: float = Field(0.5, gt=0, description="Global gradient-norm clipping.")
    norm_adv: bool = Field(True, description="Normalise advantages per minibatch.")

    def to_dict(self) -> dict:
        return self.model_dump()


class ActorCritic(Protocol):
    def get_action_and_value(
        self, obs: object, action: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> action, log-prob of the action, entropy, value (each ``(B,)``)."""
        ...


# ----------------------------------------------------------------------------------- GAE


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    next_value: torch.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over a ``(T, N)`` rollout.

    ``delta_t = r_t + gamma * (1 - done_t) * V_{t+1} - V_t`` with ``V_T = next_value``, and
    ``A_t = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}``. Returns (advantages, returns
    = advantages + values).
    """
    T = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(T)):
        nonterminal = 1.0 - dones[t].to(rewards.dtype)
        nxt = next_value if t == T - 1 else values[t + 1]
        delta = rewards[t] + gamma * nxt * nonterminal - values[t]
        last = delta + gamma * gae_lambda * nonterminal * last
        advantages[t] = last
    return advantages, advantages + values


# ----------------------------------------------------------------------------------- losses


def ppo_losses(
    new_logprob: torch.Tensor,
    old_logprob: torch.Tensor,
    entropy: torch.Tensor,
    new_value: torch.Tensor,
    old_value: torch.Tensor,
    advantages: torch.Tensor,
    returns: torch.Tensor,
    cfg: PPOConfig,
) -> dict[str, torch.Tensor]:
    """The clipped PPO objective on one minibatch; ``loss`` is what gets minimised.

    ``pg = mean(max(-A r, -A clip(r, 1-eps, 1+eps)))`` with ``r = exp(logp - logp_old)``;
    ``v = 0.5 mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2))`` (unclipped when
    ``clip_vloss`` is off); ``loss = pg - ent_coef * mean(H) + vf_coef * v``.
    """
    logratio = new_logprob - old_logprob
    ratio = logratio.exp()
    if cfg.norm_adv and advantages.numel() > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    pg_loss = torch.max(-advantages * ratio, -advantages * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
    if cfg.clip_vloss:
        v_clipped = old_value + (new_value - old_value).clamp(-cfg.clip_coef, cfg.clip_coef)
        v_loss = 0.5 * torch.max((new_value - returns) ** 2, (v_clipped - returns) ** 2).mean()
    else:
        v_loss = 0.5 * ((new_value - returns) ** 2).mean()
    entropy_loss = entropy.mean()
    loss = pg_loss - cfg.ent_coef * entropy_loss + cfg.vf_coef * v_loss
    with torch.no_grad():
        approx_kl = ((ratio - 1) - logratio).mean()  # the low-variance k3 estimator
        clipfrac = ((ratio - 1.0).abs() > cfg.clip_coef).float().mean()
    return {"loss": loss, "pg_loss": pg_loss, "v_loss": v_loss, "entropy": entropy_loss, "approx_kl": approx_kl, "clipfrac": clipfrac}


# ----------------------------------------------------------------------------------- buffer


class RolloutBuffer:
    """``(T, N)`` storage of one rollout: observations, actions, log-probs, rewards, dones, values.

    Observations are dicts of tensors (``(T, N, ...)`` each); :meth:`flat` returns the batch with
    time and environment merged, as the update consumes it.
    """

    def __init__(self, num_steps: int, num_envs: int, obs_shapes: dict[str, tuple[int, ...]], device: torch.device | str = "cpu"):
        self.T, self.N = num_steps, num_envs
        self.obs = {k: torch.zeros((num_steps, num_envs, *s), device=device) for k, s in obs_shapes.items()}
        self.actions = torch.zeros((num_steps, num_envs), dtype=torch.long, device=device)
        self.logprobs = torch.zeros((num_steps, num_envs), device=device)
        self.rewards = torch.zeros((num_steps, num_envs), device=device)
        self.dones = torch.zeros((num_steps, num_envs), device=device)
        self.values = torch.zeros((num_steps, num_envs), device=device)
        self.step = 0

    def add(self, obs: dict[str, torch.Tensor], action: torch.Tensor, logprob: torch.Tensor, value: torch.Tensor) -> None:
        """Record what the policy saw and did at global step ``self.step``."""
        t = self.step
        for k, v in obs.items():
            self.obs[k][t] = v
        self.actions[t], self.logprobs[t], self.values[t] = action, logprob, value

    def reward(self, reward: torch.Tensor, done: torch.Tensor) -> None:
        """Record the outcome of the step, then move on."""
        self.rewards[self.step], self.dones[self.step] = reward, done.to(self.dones.dtype)
        self.step += 1

    @property
    def full(self) -> bool:
        return self.step >= self.T

    def flat(self) -> dict[str, object]:
        n = self.T * self.N
        return {
            "obs": {k: v.reshape(n, *v.shape[2:]) for k, v in self.obs.items()},
            "actions": self.actions.reshape(n),
            "logprobs": self.logprobs.reshape(n),
            "values": self.values.reshape(n),
        }


# ----------------------------------------------------------------------------------- update


def ppo_update(
    agent: nn.Module,
    optimizer: torch.optim.Optimizer,
    buffer: RolloutBuffer,
    next_value: torch.Tensor,
    cfg: PPOConfig,
    generator: torch.Generator | None = None,
) -> dict[str, float]:
    """GAE, then ``update_epochs`` x ``num_minibatches`` gradient steps; returns mean statistics."""
    advantages, returns = compute_gae(buffer.rewards, buffer.values, buffer.dones, next_value, cfg.gamma, cfg.gae_lambda)
    batch = buffer.flat()
    adv_flat, ret_flat = advantages.reshape(-1), returns.reshape(-1)
    n = adv_flat.numel()
    mb = max(1, n // cfg.num_minibatches)
    sums: dict[str, float] = {}
    count = 0
    agent.train()
    for _ in range(cfg.update_epochs):
        order = torch.randperm(n, generator=generator)
        for start in range(0, n - mb + 1, mb):
            idx = order[start : start + mb].to(adv_flat.device)
            obs = {k: v[idx] for k, v in batch["obs"].items()}  # type: ignore[union-attr]
            _, new_logprob, entropy, new_value = agent.get_action_and_value(obs, batch["actions"][idx])  # type: ignore[index]
            losses = ppo_losses(
                new_logprob, batch["logprobs"][idx], entropy, new_value, batch["values"][idx],  # type: ignore[index]
                adv_flat[idx], ret_flat[idx], cfg,
            )
            optimizer.zero_grad()
            losses["loss"].backward()
            nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
            optimizer.step()
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            count += 1
    stats = {k: v / max(count, 1) for k, v in sums.items()}
    var_y = float(ret_flat.var()) if n > 1 else 0.0
    stats["explained_variance"] = float("nan") if var_y == 0 else 1.0 - float((ret_flat - batch["values"]).var()) / var_y  # type: ignore[operator]
    return stats
