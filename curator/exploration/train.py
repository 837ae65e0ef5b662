"""Training the global policy with PPO, checkpoints that resume, curves, evaluation, loading.

The loop, per update (CleanRL's order)::

    for each episode of the rollout:                  # num_steps // global steps per episode
        run_episode(env, agent, seed, actor=net)      # N envs x 500 local steps, 20 goals each
        buffer <- (obs, goal, log-prob, value, reward_coef * reward, done at the episode's end)
    ppo_update(net, optimizer, buffer)                # GAE, 4 epochs x 8 minibatches
    checkpoint (atomic), one curve row

Episodes are whole, so a checkpoint always falls between episodes: a killed run resumes from the
last checkpoint and, because each episode's seed and houses derive from (seed, episode index),
ends with the same weights as a run that was never killed.

On disk (a ``train_policy`` stage folder)::

    checkpoint.pt     training state: weights, Adam state, counters, RNG state, curve rows
    policy.pt         the trained policy for inference (weights + network/loop/reward config)
    curves.png        reward terms, explored area, episode return and losses per update
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from curator.exploration.network import GlobalPolicyNet, NetworkConfig, observation_shapes
from curator.exploration.planner import PlannerConfig
from curator.exploration.ppo import PPOConfig, RolloutBuffer, ppo_update
from curator.exploration.rewards import TERMS, RewardConfig, TermBalance
from curator.exploration.rollout import ExplorationAgent, LoopConfig, RandomGoals, run_episode
from curator.store.tables import atomic_path

CHECKPOINT_FILE = "checkpoint.pt"
POLICY_FILE = "policy.pt"
PLOT_FILE = "curves.png"
POLICY_FORMAT = "curator-exploration-policy"
POLICY_VERSION = 1


class PolicyLoadError(ValueError):
    """A file that does not hold a curator exploration policy."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run's result."""

    total_env_steps: int
    """Budget in environment steps (summed over envs); rounded up to whole updates."""
    scenes: tuple[str, ...]
    """Training houses; env i of episode round r gets scenes[(r * num_envs + i) % len]."""
    num_envs: int = 4
    seed: int = 0
    width: int = 128
    height: int = 128
    ppo: PPOConfig = field(default_factory=PPOConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)

    @property
    def episodes_per_update(self) -> int:
        per_episode = self.loop.global_steps
        if self.ppo.num_steps % per_episode:
            raise ValueError(
                f"PPO horizon ({self.ppo.num_steps} global steps) must be a multiple of the global steps per "
                f"episode ({self.loop.episode_steps} / {self.loop.local_steps} = {per_episode})"
            )
        return self.ppo.num_steps // per_episode

    @property
    def env_steps_per_update(self) -> int:
        return self.ppo.num_steps * self.loop.local_steps * self.num_envs

    @property
    def num_updates(self) -> int:
        return max(1, math.ceil(self.total_env_steps / self.env_steps_per_update))


def episode_seed(seed: int, episode: int) -> int:
    """Seed of one episode round (start poses, goal sampling): a pure function of both."""
    return (seed * 1_000_003 + episode * 7919 + 12345) % (2**31 - 1)


def scenes_for_round(scenes: Sequence[str], num_envs: int, round_index: int) -> list[str]:
    return [scenes[(round_index * num_envs + i) % len(scenes)] for i in range(num_envs)]


def _set_scenes(env: Any, scene_ids: Sequence[str]) -> None:
    for i, sid in enumerate(scene_ids):
        if env.scene_ids[i] != sid:
            env.set_scene(i, sid)


class LearnedGoals:
    """A trained network as a goal policy (samples from it; ``deterministic`` takes the argmax)."""

    def __init__(self, net: GlobalPolicyNet, generator: torch.Generator | None = None, deterministic: bool = False):
        self.net = net.eval()
        self.generator = generator or torch.Generator().manual_seed(0)
        self.deterministic = deterministic

    def __call__(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        with torch.no_grad():
            action, _, _, _ = self.net.get_action_and_value(obs, generator=self.generator, deterministic=self.deterministic)
        return action


# ----------------------------------------------------------------------------------- training


def train(
    cfg: TrainConfig,
    make_env: Callable[[list[str], int], Any],
    detector: object | None,
    out_dir: Path,
    progress: Callable[[dict[str, float]], None] | None = None,
    max_updates: int | None = None,
    init_weights: dict[str, torch.Tensor] | None = None,
) -> list[dict[str, float]]:
    """Train (or resume) into ``out_dir``; returns the curve rows (one per update).

    ``make_env(scene_ids, seed)`` builds the vector env; ``detector`` is frozen (None: the map's
    semantic channels stay empty, enough for ``coverage``). ``max_updates`` stops early (tests
    of resumption); ``progress(row)`` is called after every update. ``init_weights`` starts a
    new run from another policy's weights (a shipped one; a checkpoint, when there is one, wins).
    Each call that trains appends ``{first_update, commit, started}`` to the checkpoint's ``runs``,
    so a policy trained over several runs says so on its card.
    """
    from curator.provenance import code_commit

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    net = GlobalPolicyNet(cfg.network)
    if init_weights is not None:
        net.load_state_dict(init_weights)
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.ppo.learning_rate, eps=cfg.ppo.adam_eps)
    generator = torch.Generator().manual_seed(cfg.seed)
    balance = TermBalance()
    state = {"update": 0, "env_steps": 0, "curves": [], "seconds": 0.0, "runs": []}
    ckpt = out_dir / CHECKPOINT_FILE
    if ckpt.exists():
        saved = torch.load(ckpt, weights_only=True)
        if saved.get("config") != _config_dict(cfg):
            raise ValueError(f"{ckpt} was written by another training config; delete it to start over")
        net.load_state_dict(saved["net"])
        optimizer.load_state_dict(saved["optimizer"])
        generator.set_state(saved["generator"])
        balance.load_state_dict(saved["balance"])
        state = {k: saved[k] for k in state if k != "runs"}
        # a checkpoint written before runs were recorded: its updates came from an unrecorded run
        state["runs"] = list(saved.get("runs") or ([{"first_update": 0, "commit": "unrecorded", "started": ""}] if saved["update"] else []))

    env = make_env(scenes_for_round(cfg.scenes, cfg.num_envs, 0), cfg.seed)
    agent = ExplorationAgent(cfg.num_envs, RandomGoals(cfg.network.num_actions), detector, loop=cfg.loop, network=cfg.network, reward=cfg.reward)
    obs_shapes = observation_shapes(cfg.network)
    last = cfg.num_updates if max_updates is None else min(cfg.num_updates, state["update"] + max_updates)

    def actor(obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        action, logprob, _, value = net.get_action_and_value(obs, generator=generator)
        return action, logprob, value

    if state["update"] < last:
        state["runs"].append({"first_update": state["update"], "commit": code_commit(mark_dirty=True),
                              "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    while state["update"] < last:
        t0 = time.perf_counter()
        net.eval()
        buffer = RolloutBuffer(cfg.ppo.num_steps, cfg.num_envs, obs_shapes)
        episodes = []
        for k in range(cfg.episodes_per_update):
            round_index = state["update"] * cfg.episodes_per_update + k
            _set_scenes(env, scenes_for_round(cfg.scenes, cfg.num_envs, round_index))
            ep = run_episode(env, agent, episode_seed(cfg.seed, round_index), actor=actor, balance=balance)
            steps = len(ep.rewards)
            for t in range(steps):
                buffer.add(ep.obs[t], ep.actions[t], ep.logprobs[t], ep.values[t])
                done = torch.full((cfg.num_envs,), float(t == steps - 1))
                buffer.reward(ep.rewards[t] * cfg.ppo.reward_coef, done)
            episodes.append(ep)
        stats = ppo_update(net, optimizer, buffer, torch.zeros(cfg.num_envs), cfg.ppo, generator=generator)
        env_steps = sum(ep.env_steps for ep in episodes)
        seconds = time.perf_counter() - t0
        state["update"] += 1
        state["env_steps"] += env_steps
        state["seconds"] += seconds
        row = {
            "update": state["update"],
            "env_steps": state["env_steps"],
            "episode_return": float(np.mean([float(torch.stack(ep.rewards).sum(0).mean()) for ep in episodes])),
            "explored_m2": float(np.mean([float(ep.explored_m2.mean()) for ep in episodes])),
            **{f"{k}_per_episode": float(np.mean([float(ep.term_totals[k].mean()) for ep in episodes])) for k in TERMS},
            **{k: float(v) for k, v in stats.items()},
            "steps_per_s": env_steps / seconds,
            "wall_s": state["seconds"],
        }
        state["curves"].append(row)
        _save_checkpoint(ckpt, cfg, net, optimizer, generator, balance, state)
        if progress is not None:
            progress(row)
    save_policy(out_dir / POLICY_FILE, net, cfg)
    return list(state["curves"])


def continue_from(previous_dir: Path, out_dir: Path, cfg: TrainConfig) -> None:
    """Start ``out_dir``'s training at a shorter run's last checkpoint.

    Nothing in training depends on the budget (no learning-rate schedule, episodes seeded by their
    index), so going on from a run whose config differs only in ``total_env_steps`` ends with the
    weights that training this budget from the start would give: a longer run reuses a shorter one.
    """
    src = Path(previous_dir) / CHECKPOINT_FILE
    if not src.exists():
        raise ValueError(f"{src} does not exist: the stage to continue from has no training checkpoint (a 'random' policy?)")
    saved = torch.load(src, weights_only=True)
    theirs, ours = dict(saved["config"]), _config_dict(cfg)
    theirs.pop("total_env_steps", None)
    ours.pop("total_env_steps")
    differ = _differing_keys(theirs, ours)
    if differ:
        raise ValueError(f"{src} was trained with other settings ({', '.join(differ)} differ); only env_steps may change")
    if saved["update"] > cfg.num_updates:
        raise ValueError(f"{src} has {saved['update']} updates, more than this budget's {cfg.num_updates}: raise env_steps")
    saved["config"] = _config_dict(cfg)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    _atomic_save(saved, Path(out_dir) / CHECKPOINT_FILE)


def _differing_keys(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted names of the entries where two nested config dicts differ."""
    out = []
    for k in sorted(set(a) | set(b)):
        if isinstance(a.get(k), dict) and isinstance(b.get(k), dict):
            out += _differing_keys(a[k], b[k], f"{prefix}{k}.")
        elif a.get(k) != b.get(k):
            out.append(f"{prefix}{k}")
    return out


def updates_done(out_dir: Path) -> int:
    """PPO updates in ``out_dir``'s checkpoint (0 without one)."""
    ckpt = Path(out_dir) / CHECKPOINT_FILE
    return int(torch.load(ckpt, weights_only=True)["update"]) if ckpt.exists() else 0


def _config_dict(cfg: TrainConfig) -> dict:
    d = asdict(cfg)
    for part in ("ppo", "loop", "reward"):  # pydantic configs: asdict copies them as objects
        d[part] = getattr(cfg, part).model_dump()
    d["scenes"] = list(cfg.scenes)
    d["network"]["channels"] = list(cfg.network.channels)
    return d


def _save_checkpoint(path: Path, cfg: TrainConfig, net, optimizer, generator, balance: TermBalance, state: dict) -> None:
    _atomic_save(
        {
            "config": _config_dict(cfg), "net": net.state_dict(), "optimizer": optimizer.state_dict(),
            "generator": generator.get_state(), "balance": balance.state_dict(), **state,
        },
        path,
    )


def _atomic_save(obj: dict, path: Path) -> None:
    """torch.save to a temporary name, fsync, rename: a kill never leaves half a checkpoint."""
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


# ----------------------------------------------------------------------------------- policy files


def save_policy(path: Path, net: GlobalPolicyNet, cfg: TrainConfig) -> Path:
    """Write the inference file: weights + the configs needed to rebuild and drive the policy."""
    path = Path(path)
    _atomic_save(
        {
            "format": POLICY_FORMAT,
            "format_version": POLICY_VERSION,
            "network": asdict(cfg.network),
            "loop": cfg.loop.model_dump(),
            "reward": cfg.reward.model_dump(),
            "kind": "random" if not cfg.reward.trains else "learned",
            "state_dict": net.state_dict(),
        },
        path,
    )
    return path


@dataclass
class LoadedPolicy:
    net: GlobalPolicyNet
    network: NetworkConfig
    loop: LoopConfig
    reward: RewardConfig
    kind: str = "learned"
    """"learned" (a trained network) or "random" (uniform random goals; the net is unused)."""

    def goal_policy(self, generator: torch.Generator | None = None, deterministic: bool = False):
        """The goal policy this file stands for."""
        if self.kind == "random":
            return RandomGoals(self.network.num_actions, generator)
        return LearnedGoals(self.net, generator, deterministic)


def load_policy(path: str | Path) -> LoadedPolicy:
    """Read ``policy.pt`` (or the folder holding it) written by :func:`save_policy`."""
    path = Path(path)
    if path.is_dir():
        path = path / POLICY_FILE
    if not path.is_file():
        raise PolicyLoadError(f"{path}: no {POLICY_FILE} here (expected a train_policy stage folder)")
    try:
        data = torch.load(path, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means "not ours"
        raise PolicyLoadError(f"{path}: not a curator policy file ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != POLICY_FORMAT:
        raise PolicyLoadError(f"{path}: not a curator exploration policy (format={data.get('format') if isinstance(data, dict) else None!r})")
    if int(data.get("format_version", 0)) > POLICY_VERSION:
        raise PolicyLoadError(f"{path}: policy format_version {data['format_version']} is newer than this curator ({POLICY_VERSION})")
    network = NetworkConfig.from_dict(data["network"])
    loop_d = dict(data["loop"])
    loop = LoopConfig(**{**loop_d, "planner": PlannerConfig(**loop_d["planner"])})
    net = GlobalPolicyNet(network)
    net.load_state_dict(data["state_dict"])
    return LoadedPolicy(net.eval(), network, loop, RewardConfig(**data["reward"]), str(data.get("kind", "learned")))


# ----------------------------------------------------------------------------------- evaluation


def evaluate(
    goal_policy: Callable[[dict[str, torch.Tensor]], torch.Tensor],
    make_env: Callable[[list[str], int], Any],
    scenes: Sequence[str],
    detector: object | None = None,
    *,
    episodes: int = 1,
    num_envs: int = 4,
    seed: int = 0,
    loop: LoopConfig = LoopConfig(),
    network: NetworkConfig = NetworkConfig(),
    reward: RewardConfig = RewardConfig(),
) -> list[dict[str, float]]:
    """One row per (episode, env): explored area and every reward-term total, on ``scenes``.

    The same seeds give every policy the same houses and start poses.
    """
    env = make_env(scenes_for_round(scenes, num_envs, 0), seed)
    agent = ExplorationAgent(num_envs, goal_policy, detector, loop=loop, network=network, reward=reward)
    rows = []
    rounds = max(episodes, math.ceil(len(scenes) / num_envs) * episodes)
    for r in range(rounds):
        ids = scenes_for_round(scenes, num_envs, r)
        _set_scenes(env, ids)
        ep = run_episode(env, agent, episode_seed(seed + 1, r))
        for e in range(num_envs):
            rows.append({
                "round": r, "env": e, "scene_id": ids[e], "explored_m2": float(ep.explored_m2[e]),
                **{k: float(ep.term_totals[k][e]) for k in TERMS},
            })
    return rows


def _fields_of(settings: Any, config: type) -> dict:
    """The settings that are ``config``'s (a pydantic model's) fields, by name."""
    return settings.model_dump(include=set(config.model_fields))


def train_config(settings: Any, seed: int, width: int, height: int) -> TrainConfig:
    """The TrainConfig of the ``train_policy`` stage's settings (its params: env_steps, houses,
    envs, goal grid, input channels and the PPOSettings, LoopSettings and RewardWeights fields)."""
    from curator.exploration.ppo import PPOConfig, PPOSettings
    from curator.exploration.rollout import LoopSettings
    from curator.exploration.rewards import RewardWeights
    from curator.sim.house import scene_ids

    return TrainConfig(
        total_env_steps=settings.env_steps,
        scenes=tuple(scene_ids(settings.scene_set, settings.scenes, settings.first_scene)),
        num_envs=settings.num_envs,
        seed=seed,
        width=width,
        height=height,
        ppo=PPOConfig(**_fields_of(settings, PPOSettings)),
        network=NetworkConfig(map_size=4 * settings.goal_grid, goal_grid=settings.goal_grid,
                              uncertainty_channel=settings.uncertainty_channel, goal_inputs=settings.goal_inputs),  # two 2x pools
        loop=LoopConfig(**_fields_of(settings, LoopSettings)),
        reward=RewardConfig(name=settings.reward, **_fields_of(settings, RewardWeights)),
    )


def curve_ends(rows: list[dict], keys: tuple[str, ...], window: int = 10) -> dict[str, float]:
    """Mean of each curve over the first and the last ``window`` updates (``<key>_first10``,
    ``<key>_last10``): one update's value is one noisy episode batch and says little on its own."""
    n = min(window, len(rows))
    out = {}
    for key in keys:
        out[f"{key}_first{window}"] = round(float(np.mean([r[key] for r in rows[:n]])), 2)
        out[f"{key}_last{window}"] = round(float(np.mean([r[key] for r in rows[-n:]])), 2)
    return out


DETECTOR_DIR = "detector"
"""Folder beside a trained policy holding the detector it was trained with."""


def copy_detector(src: Path, dst: Path) -> None:
    """Keep the detector the policy was trained with beside it (collect uses the same one)."""
    import shutil

    from curator.detectors.builtin.detector import CARD_FILE, WEIGHTS_FILE

    dst.mkdir(parents=True, exist_ok=True)
    for name in (WEIGHTS_FILE, CARD_FILE):
        if (src / name).exists():
            shutil.copy2(src / name, dst / name)


def trained_with(policy_dir: Path) -> str | None:
    """The model id of the detector a train_policy folder's policy was trained with (None: none)."""
    import json

    from curator.detectors.builtin.detector import CARD_FILE

    card = Path(policy_dir) / DETECTOR_DIR / CARD_FILE
    return json.loads(card.read_text()).get("model_id") if card.exists() else None
