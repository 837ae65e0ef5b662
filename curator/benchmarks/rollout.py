"""Speed of the exploration policy's full loop and of one PPO update.

The timed loop is what training pays per environment step (curator.policy.rollout.run_episode):
render (curator.sim.VectorEnv, batched) + detect (the built-in detector, batched, frozen) + map
(SemanticVoxelMap update with r_d, coverage and inconsistency) + reward terms (r_u from the
detections) + Fast Marching planner (per env) + global policy (every 25 steps).

The detector is briefly pre-trained on catalog images first (``PRETRAIN_IMAGES`` images,
``PRETRAIN_EPOCHS`` epochs, 240 steps; about a minute) so that it finds what a pre-trained model
finds: post-processing, map painting and the reward's instance terms cost in proportion to the
instances, and an untrained network labels scattered pixels as objects that post-processing
drops as specks (0 instances per frame), while 48 steps of training predict all background.
This one finds about 7 instances per 128x128 house frame, as the default 36-epoch pre-trained
model does (8.6; the demo's fine-tuned model 2.4).
``detector_instances_per_frame`` is what it found during the timed episodes, so the load the
figures carry is on record.

The detector runs in the precision settings' ``auto`` picks on this machine (``precision``: bf16 on
AMX CPUs, else fp32); ``*_fp32`` keys are the same loop in fp32, alternating with it episode by
episode in the same run (each figure: the fastest of 3 episodes).

``ppo_update_s``: one update on a full rollout (20 global steps x N envs, 4 epochs x 8
minibatches, the paper's settings) of the 15 x 15-goal network on 60 x 60 map inputs.

Torch keeps its default thread count (one per core), as train_policy does by default: on an idle
2-core machine two threads ran the full loop at 106 steps/s against 72 on one thread (one thread
only wins when other jobs contend for the cores). ``curator bench rollout --json``
"""

from __future__ import annotations

import time

import torch

from curator.benchmarks import peak_rss_mb
from curator.device import resolve_precision

WIDTH = HEIGHT = 128
PRETRAIN_IMAGES = 400
PRETRAIN_EPOCHS = 20


def _briefly_pretrained_weights(images: int, epochs: int) -> tuple[dict[str, torch.Tensor], float]:
    """State dict of the default network after a short catalog pre-training, and its seconds."""
    from curator.perception.model import DenseDetectorNet
    from curator.perception.train import TrainConfig, TrainingSet, fit

    t0 = time.perf_counter()
    torch.manual_seed(0)
    net = DenseDetectorNet()
    data = TrainingSet.from_catalog(images, seed=0, width=160, height=120, split="train", boundary_radius=1)
    fit(net, data, TrainConfig(epochs=epochs, warmup_steps=10))
    return {k: v.detach().clone() for k, v in net.state_dict().items()}, time.perf_counter() - t0


def _loop(num_envs: int, steps: int, weights: dict[str, torch.Tensor] | None, seed: int = 0,
          precisions: tuple[str, ...] = ("auto",), repeats: int = 1) -> dict[str, dict[str, float]]:
    """Timed episodes on one set of envs; per detector precision, the fastest of ``repeats`` episodes.

    The precisions alternate episode by episode on the same envs, agent and detector weights, so a
    slow spell of a shared machine hits both; the best episode is the least disturbed one.
    ``weights``: the detector's state dict; None runs the loop without a detector.
    """
    from curator.perception.builtin import BuiltinDetector
    from curator.policy.rewards import RewardConfig
    from curator.policy.rollout import ExplorationAgent, LoopConfig, RandomGoals, run_episode
    from curator.sim import VectorEnv, scene_ids

    env = VectorEnv(scene_ids("train", num_envs), WIDTH, HEIGHT, seed, max_steps=steps)
    render = {"s": 0.0}
    step = env.step

    def timed_step(actions):
        t0 = time.perf_counter()
        out = step(actions)
        render["s"] += time.perf_counter() - t0
        return out

    env.step = timed_step  # type: ignore[method-assign]
    det, found = None, {"instances": 0, "frames": 0}
    if weights is not None:
        det = BuiltinDetector()
        det.net.load_state_dict(weights)
        predict = det.predict

        def counted_predict(frames):
            dets = predict(frames)
            found["instances"] += sum(len(d.scores) for d in dets)
            found["frames"] += len(dets)
            return dets

        det.predict = counted_predict  # type: ignore[method-assign]
    loop = LoopConfig(episode_steps=steps)
    agent = ExplorationAgent(num_envs, RandomGoals(225, torch.Generator().manual_seed(seed)), det, loop=loop, reward=RewardConfig(name="eits"))
    best: dict[str, dict[str, float]] = {}

    def use(precision: str) -> None:
        if det is not None:
            det.precision = resolve_precision(precision, "cpu")

    for precision in precisions:  # warm-up: house meshes, shaders, caches, kernels of each precision
        use(precision)
        run_episode(env, agent, seed=seed)
    for rep in range(repeats):
        for precision in precisions:
            use(precision)
            agent.timings = dict.fromkeys(agent.timings, 0.0)
            render["s"] = 0.0
            found.update(instances=0, frames=0)
            ep = run_episode(env, agent, seed=seed + 1 + rep)
            n = ep.env_steps
            result = {
                "steps_per_s": n / ep.seconds,
                "ms_render": 1000 * render["s"] / (n / num_envs),
                **{f"ms_{k}": 1000 * v / (n / num_envs) for k, v in agent.timings.items()},
            }
            if det is not None:
                result["detector_instances_per_frame"] = found["instances"] / max(found["frames"], 1)
            if precision not in best or result["steps_per_s"] > best[precision]["steps_per_s"]:
                best[precision] = result
    return best


def _ppo_update(num_envs: int) -> float:
    from curator.policy.network import GlobalPolicyNet, NetworkConfig, observation_shapes
    from curator.policy.ppo import PPOConfig, RolloutBuffer, ppo_update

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


def run(quick: bool = False) -> dict:
    threads = torch.get_num_threads()
    try:
        steps, repeats = (50, 1) if quick else (200, 3)
        images, epochs = (64, 1) if quick else (PRETRAIN_IMAGES, PRETRAIN_EPOCHS)
        weights, pretrain_s = _briefly_pretrained_weights(images, epochs)
        out: dict[str, float | str] = {
            "precision": resolve_precision("auto", "cpu"),
            "episodes_per_figure": repeats,
            "detector_pretrain_images": images,
            "detector_pretrain_epochs": epochs,
            "detector_pretrain_s": round(pretrain_s, 1),
        }
        for n in (4,) if quick else (4, 8):
            runs = _loop(n, steps, weights, precisions=("auto", "fp32"), repeats=repeats)
            for k, v in runs["auto"].items():
                if k == "steps_per_s":
                    out[f"{k}_{WIDTH}x{HEIGHT}_{n}env_full_loop"] = round(v, 2)
                elif k.startswith("ms_"):
                    out[f"{k}_per_step_{n}env"] = round(v, 2)
                else:
                    out[f"{k}_{n}env"] = round(v, 2)
            out[f"steps_per_s_{WIDTH}x{HEIGHT}_{n}env_full_loop_fp32"] = round(runs["fp32"]["steps_per_s"], 2)
            out[f"ms_detect_per_step_{n}env_fp32"] = round(runs["fp32"]["ms_detect"], 2)
            nodet = _loop(n, steps, None)["auto"]
            out[f"steps_per_s_{WIDTH}x{HEIGHT}_{n}env_no_detector"] = round(nodet["steps_per_s"], 2)
        for n in (4,) if quick else (4, 8):
            out[f"ppo_update_s_20x{n}_4epochs_8minibatches"] = round(_ppo_update(n), 3)
        out["torch_threads"] = threads
        out["peak_rss_mb"] = round(peak_rss_mb(), 1)
        return out
    finally:
        torch.set_num_threads(threads)


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
