"""Does the EITS policy gather more high-uncertainty frames than random long-term goals on
held-out houses? Policies trained on `train` houses at growing PPO budgets, each walking the same
held-out `test` houses, every frame scored by the same pre-trained detector
(pipelines/exploration.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from curator.studies.common import generated, stage


@dataclass(frozen=True)
class ExplorationPreset:
    """The exploration comparison: policies trained on `train` houses, scored on held-out ones."""

    workdir: str = "runs/exploration"
    seeds: tuple[int, ...] = (0, 1, 2)
    rewards: tuple[str, ...] = ("random", "eits")
    """Coverage (Active Neural SLAM) is left out to keep the run near 3.5 hours on two cores; add
    "coverage" to compare it too (its learning against random goals is pinned by a test)."""
    delta: float = 0.2
    """delta of EITS's r_u. The paper's 0.1 fits Mask R-CNN's calibration; with the built-in detector
    most frames have an object with u > 0.1. u > 0.2 holds for 31 % of the frames of the demo's
    random-goal walks in `train` houses (1,208 frames, the previous RGB pre-trained detector; 0.28
    did for the earlier one): a reward that is on for about a third of the steps. Set on `train`
    houses only, never from the held-out ones."""
    budgets: tuple[int, ...] = (60000, 150000, 300000)
    """PPO budgets in env steps. Each budget after the first continues the previous one's training
    (a ``train_policy`` stage with the shorter run as input, which ends with the weights a run of
    the whole budget would have), and every budget's policy walks the held-out houses, so one file
    shows the held-out result as training goes on: 60k steps (15 PPO updates) never beat random
    goals here, r_u on the training houses starts to rise between 60k and 150k, and
    at 300k the policy beats random goals on the held-out houses (previous RGB detector)."""
    policy: dict[str, Any] = field(default_factory=lambda: {
        "learning_rate": 0.001, "gamma": 0.5, "scenes": 8, "num_envs": 8, "width": 128, "height": 128,
        "episode_steps": 250, "goal_grid": 7})
    """7 x 7 goals 3.4 m apart (the default 15 x 15 grid leaves most goals outside the house and a
    near-uniform policy rarely tries an informative one); gamma 0.5 per global step instead of the
    paper's 0.99: at 15 PPO updates the returns of later, random goals drown a goal's own effect."""
    collect: dict[str, Any] = field(default_factory=lambda: {
        "scene_set": "test", "scenes": 12, "episodes_per_scene": 4, "steps": 150})
    """48 held-out episodes per policy and seed. With 18 (6 houses x 3) one seed's
    difference from random goals swung by 8 frames between two episode sets: a paired difference's
    per-episode standard deviation is 15-21 frames here, so its standard error over
    48 episodes is about 2.5 frames and over 3 seeds x 48 about 1.5."""
    thresholds: tuple[float, ...] = (0.1, 0.2, 0.25, 0.28, 0.3)


EXPLORATION = ExplorationPreset()
EXPLORATION_NAMES = {"random": "Random", "coverage": "Coverage (Active Neural SLAM)", "eits": "EITS"}


def build_exploration(preset: ExplorationPreset = EXPLORATION) -> dict[str, Any]:
    """pretrain -> per seed and reward: train_policy (`train` houses) -> collect (held-out `test`
    houses) -> detect -> score; then compare_exploration over every score stage, and
    audit_uncertainty over the first seed's random-goal walks."""
    stages: list[dict] = [stage("pretrain", "pretrain", {})]  # the defaults: the shipped pre-trained weights
    policies: dict[str, list[str]] = {}
    for seed in preset.seeds:
        for reward in preset.rewards:
            params = {**preset.policy, "reward": reward, **({"delta": preset.delta} if reward.startswith("eits") else {})}
            budgets = preset.budgets if reward != "random" else preset.budgets[:1]  # random goals train nothing
            previous: str | None = None
            for k, budget in enumerate(budgets):
                tag = f"{reward}_s{seed}" + (f"_{budget // 1000}k" if k else "")
                inputs = ["pretrain"] + ([previous] if previous else [])
                stages.append(stage(f"policy_{tag}", "train_policy", {**params, "env_steps": budget}, inputs, seed))
                stages.append(stage(f"collect_{tag}", "collect", {**preset.collect, "policy": "learned"}, [f"policy_{tag}"], seed))
                stages.append(stage(f"detect_{tag}", "detect", None, [f"collect_{tag}", "pretrain"], seed))
                stages.append(stage(f"score_{tag}", "score", {"u_threshold": preset.delta}, [f"collect_{tag}", f"detect_{tag}"], seed))
                name = EXPLORATION_NAMES[reward] + (f" ({budget // 1000}k steps)" if len(budgets) > 1 else "")
                policies.setdefault(name, []).append(f"score_{tag}")
                previous = f"policy_{tag}"
    stages.append(stage("compare", "compare_exploration", {
        "title": "High-uncertainty frames per episode on held-out houses",
        "policies": policies, "thresholds": list(preset.thresholds), "reference": "Random",
    }, [s for names in policies.values() for s in names]))
    # where the uncertain detections of the random-goal walks lie (targets, furniture, walls)
    if "random" in preset.rewards:
        first = preset.seeds[0]
        stages.append(stage("audit", "audit_uncertainty", {"thresholds": list(preset.thresholds)},
                            [f"collect_random_s{first}", f"detect_random_s{first}"]))
    return {"workdir": preset.workdir, "seed": 0,
            "settings": {"device": "auto", "image_width": 160, "image_height": 120}, "stages": stages}


def render_exploration(preset: ExplorationPreset = EXPLORATION) -> str:
    comment = (
        "# does the EITS policy gather more high-uncertainty frames than random long-term goals? Edit the\n"
        "# preset there, not this file. Two CPU cores, about 3.5 hours.\n#\n"
        "#   curator run pipelines/exploration.yaml\n#\n"
        f"# Per seed, the policies ({', '.join(EXPLORATION_NAMES[r] for r in preset.rewards)}; Random: random long-term goals, no training) are trained on\n"
        f"# `train` houses ({' then '.join(f'{b:,}' for b in preset.budgets)} env steps, each budget continuing the shorter run), then\n"
        "# each walks the same held-out `test` houses; every frame is scored with the same pre-trained\n"
        "# detector and the `compare` stage counts, per episode, the frames where some object has u > t\n"
        f"# (t = {', '.join(f'{t:g}' for t in preset.thresholds)}).\n"
        f"# EITS's reward uses delta = {preset.delta:g} (see ExplorationPreset.delta for why not the paper's 0.1).\n"
        "# The `audit` stage says where the uncertain detections of the random-goal walks lie (targets,\n"
        "# other furniture, walls and floors).\n"
    )
    return generated(__name__, "ExplorationPreset", comment, build_exploration(preset))
