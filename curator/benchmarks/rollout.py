"""Speed of the exploration policy's loop, phase by phase, and of training a policy with it.

The timed loop is what training pays per environment step (curator.exploration.rollout.run_episode),
for N environments at once:

- ``render``: the simulator (curator.sim.VectorEnv: actions, batched RGB-D render, depth noise);
- ``height``: each pixel's height above the floor, the detector's third input;
- ``detector_network`` and ``detector_postprocess``: the built-in detector's network and its
  instance extraction (curator.detectors.builtin.postprocess);
- ``paint``: per-pixel distributions painted from the instances (curator.mapping.paint);
- ``map``: the 3D semantic distribution map's fusion with r_d, coverage and inconsistency;
- ``rewards``: the reward terms (r_u from the instances);
- ``planner``: the Fast Marching local planner, per env;
- ``policy``: the global policy and its map observation, every 25 steps;
- ``ppo_update_amortised``: one PPO update (20 global steps x N envs, 4 epochs x 8 minibatches,
  the paper's settings) spread over the 500 local steps of its rollout.

Every ``ms_*`` figure is milliseconds per loop step of all N envs (N env steps). The detector
is the pre-trained built-in model that ships with curator (curator.detectors.builtin.bundle), so the
load the figures carry (instances per frame, ``detector_instances_per_frame``) is today's.

Precision: fp32, whatever the machine (``precision``), so figures compare across CPUs; where
``auto`` resolves to bf16 here (AMX CPUs, CUDA), the full loop is timed in it too
(``*_auto``), alternating with fp32 episode by episode in the same run. Each figure is the
fastest of ``episodes_per_figure`` episodes (the least disturbed one on a shared machine).

``train_policy_steps_per_s_*``: ``curator.exploration.train.train`` with reward ``eits`` for one PPO
update from scratch, PPO update included (what the ``train_policy`` stage runs), and the
minutes a 300k-step policy would take at that speed.

Torch keeps its default thread count (one per core), as train_policy does.
``curator bench rollout --json``; quick mode (CI-sized) times 4 envs for 50 steps.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch

from curator.benchmarks import peak_rss_mb
from curator.provenance import cpu_model
from curator.device import resolve_precision

WIDTH = HEIGHT = 128
PHASES = ("render", "height", "detector_network", "detector_postprocess", "paint", "map", "rewards", "planner", "policy")
"""The loop's phases, in the order a step runs them (module docstring)."""


def _detector(precision: str):
    from curator.detectors.builtin.bundle import load_bundled

    return load_bundled(precision=precision)


class _TimedEnv:
    """A VectorEnv whose ``step`` time is summed (the render phase)."""

    def __init__(self, env) -> None:
        self.env, self.seconds = env, 0.0

    def step(self, actions):
        t0 = time.perf_counter()
        out = self.env.step(actions)
        self.seconds += time.perf_counter() - t0
        return out

    def __getattr__(self, name):
        return getattr(self.env, name)


def _loop(num_envs: int, steps: int, with_detector: bool, precisions: tuple[str, ...], repeats: int, seed: int = 0) -> dict[str, dict[str, float]]:
    """Timed episodes on one set of envs: per precision, the fastest of ``repeats`` episodes."""
    from curator.exploration.rewards import RewardConfig
    from curator.exploration.rollout import ExplorationAgent, LoopConfig, RandomGoals, run_episode
    from curator.sim import VectorEnv, scene_ids

    env = _TimedEnv(VectorEnv(scene_ids("train", num_envs), WIDTH, HEIGHT, seed, max_steps=steps))
    det = _detector("fp32") if with_detector else None
    loop = LoopConfig(episode_steps=steps)
    agent = ExplorationAgent(num_envs, RandomGoals(225, torch.Generator().manual_seed(seed)), det, loop=loop, reward=RewardConfig(name="eits"))

    def use(precision: str) -> None:
        if det is not None:
            det.precision = precision

    for precision in precisions:  # warm-up: house meshes, shaders, caches, kernels of each precision
        use(precision)
        run_episode(env, agent, seed=seed)
    best: dict[str, dict[str, float]] = {}
    for rep in range(repeats):
        for precision in precisions:
            use(precision)
            agent.timings = dict.fromkeys(agent.timings, 0.0)
            agent.counts = dict.fromkeys(agent.counts, 0)
            env.seconds = 0.0
            if det is not None:
                det.timings = dict.fromkeys(det.timings, 0.0)
            ep = run_episode(env, agent, seed=seed + 1 + rep)
            loop_steps = ep.env_steps / num_envs
            seconds = {"render": env.seconds, **agent.timings}
            if det is not None:
                seconds["detector_network"] = det.timings["network"]
                seconds["detector_postprocess"] = det.timings["postprocess"]
            seconds.pop("detect")
            result = {"steps_per_s": ep.env_steps / ep.seconds, **{f"ms_{k}": 1000 * seconds.get(k, 0.0) / loop_steps for k in PHASES}}
            result["ms_other"] = 1000 * ep.seconds / loop_steps - sum(result[f"ms_{k}"] for k in PHASES)
            result["instances_per_frame"] = agent.counts["instances"] / max(agent.counts["frames"], 1)
            result["r_d_per_episode"] = float(ep.term_totals["r_d"].mean())
            result["r_u_per_episode"] = float(ep.term_totals["r_u"].mean())
            if precision not in best or result["steps_per_s"] > best[precision]["steps_per_s"]:
                best[precision] = result
    return best


def _ppo_update(num_envs: int) -> float:
    """Seconds of one PPO update on a full rollout of random observations."""
    from curator.exploration.network import GlobalPolicyNet, NetworkConfig, observation_shapes
    from curator.exploration.ppo import PPOConfig, RolloutBuffer, ppo_update

    cfg, ppo = NetworkConfig(), PPOConfig()
    net = GlobalPolicyNet(cfg)
    opt = torch.optim.Adam(net.parameters(), lr=ppo.learning_rate, eps=ppo.adam_eps)
    buf = RolloutBuffer(ppo.num_steps, num_envs, observation_shapes(cfg))
    gen = torch.Generator().manual_seed(0)
    while not buf.full:
        obs = {"maps": (torch.rand(num_envs, cfg.in_channels, cfg.map_size, cfg.map_size, generator=gen) > 0.8).float(), "state": torch.rand(num_envs, 3)}
        with torch.no_grad():
            a, logp, _, v = net.get_action_and_value(obs, generator=gen)
        buf.add(obs, a, logp, v)
        buf.reward(torch.rand(num_envs), torch.zeros(num_envs))
    t0 = time.perf_counter()
    ppo_update(net, opt, buf, torch.zeros(num_envs), ppo, generator=gen)
    return time.perf_counter() - t0


def _loop_steps_per_update() -> int:
    """Local steps (of all envs at once) in one PPO rollout: the horizon's global steps x 25."""
    from curator.exploration.ppo import PPOConfig
    from curator.exploration.rollout import LoopConfig

    return PPOConfig().num_steps * LoopConfig().local_steps


def _train_policy_speed(num_envs: int, episode_steps: int) -> float:
    """env steps/s of one PPO update of ``train`` with reward eits, from scratch."""
    from curator.exploration.ppo import PPOConfig
    from curator.exploration.rewards import RewardConfig
    from curator.exploration.rollout import LoopConfig
    from curator.exploration.train import TrainConfig, train
    from curator.sim import VectorEnv, scene_ids

    loop = LoopConfig(episode_steps=episode_steps)
    cfg = TrainConfig(total_env_steps=1, scenes=tuple(scene_ids("train", num_envs)), num_envs=num_envs, width=WIDTH, height=HEIGHT,
                      loop=loop, ppo=PPOConfig(num_steps=loop.global_steps), reward=RewardConfig(name="eits"))
    with tempfile.TemporaryDirectory() as tmp:
        rows = train(cfg, lambda ids, seed: VectorEnv(ids, WIDTH, HEIGHT, seed, max_steps=episode_steps), _detector("fp32"), Path(tmp))
    return rows[-1]["steps_per_s"]


def run(quick: bool = False) -> dict:
    threads = torch.get_num_threads()
    steps, repeats = (50, 1) if quick else (200, 3)
    sizes = (4,) if quick else (4, 8)
    auto = resolve_precision("auto", "cpu")
    precisions = ("fp32",) if auto == "fp32" else ("fp32", auto)
    out: dict[str, float | str] = {
        "cpu_model": cpu_model(),
        "precision": "fp32",
        "auto_precision": auto,
        "torch_threads": threads,
        "episodes_per_figure": repeats,
        "loop_steps_per_episode": steps,
    }
    loop_steps_per_update = _loop_steps_per_update()
    for n in sizes:
        runs = _loop(n, steps, True, precisions, repeats)
        fp32 = runs["fp32"]
        out[f"steps_per_s_{WIDTH}x{HEIGHT}_{n}env_full_loop"] = round(fp32["steps_per_s"], 2)
        if auto != "fp32":
            out[f"steps_per_s_{WIDTH}x{HEIGHT}_{n}env_full_loop_{auto}"] = round(runs[auto]["steps_per_s"], 2)
        nodet = _loop(n, steps, False, ("fp32",), repeats)["fp32"]
        out[f"steps_per_s_{WIDTH}x{HEIGHT}_{n}env_no_detector"] = round(nodet["steps_per_s"], 2)
        ppo_s = _ppo_update(n)
        out[f"ppo_update_s_20x{n}_4epochs_8minibatches"] = round(ppo_s, 3)
        for k in (*PHASES, "other"):
            out[f"ms_{k}_per_step_{n}env"] = round(fp32[f"ms_{k}"], 2)
        out[f"ms_ppo_update_amortised_per_step_{n}env"] = round(1000 * ppo_s / loop_steps_per_update, 2)
        out[f"detector_instances_per_frame_{n}env"] = round(fp32["instances_per_frame"], 2)
        out[f"r_d_per_episode_{n}env"] = round(fp32["r_d_per_episode"], 3)
        out[f"r_u_per_episode_{n}env"] = round(fp32["r_u_per_episode"], 3)
    n_train = sizes[-1]
    speed = _train_policy_speed(n_train, 50 if quick else 500)
    out[f"train_policy_steps_per_s_{n_train}env_eits"] = round(speed, 2)
    out["train_policy_minutes_per_300k_steps"] = round(300_000 / speed / 60, 1)
    torch.set_num_threads(threads)
    out["peak_rss_mb"] = round(peak_rss_mb(), 1)
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
