"""Pipeline files generated from presets: the paper's comparison, the exploration study and the
label-efficiency curves.

``python -m curator.pipeline_files`` regenerates them (``pipelines/benchmark.yaml``: preset ``small``;
``benchmark_paper.yaml``: ``paper``; ``exploration.yaml``); a test fails when they are stale. Every
method shares one pre-trained detector, the same `train` houses for policy training and
collection and the same `test`-house evaluation set; each method runs once per seed (a stage
``seed``), and every method that fine-tunes gets the same label budget, except the delta rows
(Table III), which keep every frame above their threshold and report the count.

Rows (per seed s):
  Table I   Pre-trained, 6 + 16 classes (a source detector of more classes, the paper's
            Pre-trained), Pre-trained (six categories only: its Re-trained, and the start of
            every fine-tuning), Random (random long-term goals), Coverage (Active Neural SLAM
            reward), Semantic Curiosity, EITS n=1, EITS progressive n=2, n=3. The baselines
            label frames drawn at random from their trajectories (no hard-sample selection),
            EITS its hard samples (u > delta, best first).
  Table II  EITS w/o r_d, w/o r_u, w/o hard-sample selection (random frames of the EITS
            trajectories), Semantic Curiosity + hard-sample selection.
  Table III delta = 0.1, 0.2, 0.3 on the EITS trajectories, no budget (counts reported).
  Table V   ECS: entropy > 0.4 in place of the second-max, same budget.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from curator.categories import NUM_CLASSES
from curator.sim.catalog import EXTRA_CLASSES

PIPELINES = Path(__file__).resolve().parent.parent / "pipelines"


@dataclass(frozen=True)
class Preset:
    name: str
    workdir: str
    seeds: tuple[int, ...]
    pretrain: dict[str, Any]
    policy: dict[str, Any]
    collect: dict[str, Any]
    budget: int
    min_frame_gap: int
    finetune: dict[str, Any]
    eval_collect: dict[str, Any]
    eval_frames: int
    comment: str = ""
    deltas: tuple[float, ...] = (0.1, 0.2, 0.3)
    extra: dict[str, Any] = field(default_factory=dict)
    publish_dir: str | None = None


SMALL = Preset(
    name="small",
    workdir="runs/benchmark",
    seeds=(0, 1, 2),
    pretrain={},  # the stage defaults (2,000 catalog images, 20 epochs): the shipped pre-trained weights
    policy={"env_steps": 4000, "learning_rate": 0.001, "scenes": 8, "num_envs": 4, "width": 128, "height": 128,
            "episode_steps": 250},
    collect={"scene_set": "train", "scenes": 4, "first_scene": 8, "episodes_per_scene": 1, "steps": 150},
    budget=60,
    min_frame_gap=2,
    finetune={"epochs": 40, "batch_size": 16, "lr": 0.0001, "holdout_fraction": 0.0},  # as the demo
    # the label-efficiency pipeline's evaluation set: 640 frames of 8 `test` houses, all six categories
    # (3 houses and 200 frames held no bed and 2 toilets)
    eval_collect={"scene_set": "test", "scenes": 8, "episodes_per_scene": 2, "steps": 100, "policy": "random_goal"},
    eval_frames=640,
    comment="two CPU cores, 1 to 2 hours by the CPU (run it in the background)",
    publish_dir="benchmarks/results",
)

PAPER = Preset(
    name="paper",
    workdir="runs/benchmark_paper",
    seeds=(0, 1, 2),
    pretrain={"images": 20000, "val_images": 1000, "epochs": 20},
    policy={"env_steps": 500000, "learning_rate": 2.5e-5, "scenes": 54, "num_envs": 8, "width": 128, "height": 128,
            "episode_steps": 500},
    collect={"scene_set": "train", "scenes": 54, "first_scene": 0, "episodes_per_scene": 2, "steps": 500},
    budget=20000,
    min_frame_gap=0,
    finetune={"epochs": 12, "batch_size": 16, "lr": 0.001, "holdout_fraction": 0.05, "patience": 3},
    eval_collect={"scene_set": "test", "scenes": 10, "episodes_per_scene": 4, "steps": 500, "policy": "random_goal"},
    eval_frames=2000,
    comment="the paper's scale (500k policy steps, about 20k labeled images): for a machine with a GPU",
)

PRESETS = {p.name: p for p in (SMALL, PAPER)}

# method key -> (display name, policy reward, selection rule, table)
POLICIES = ("random", "coverage", "semantic_curiosity", "eits", "eits_no_rd", "eits_no_ru")


def _stage(name: str, type_: str, params: dict | None = None, inputs: list[str] | None = None, seed: int | None = None) -> dict:
    s: dict[str, Any] = {"name": name, "type": type_}
    if params:
        s["params"] = params
    if inputs:
        s["inputs"] = inputs
    if seed is not None:
        s["seed"] = seed
    return s


EXTRA_CLASSES_ROW = f"Pre-trained, {NUM_CLASSES} + {len(EXTRA_CLASSES)} classes"
"""The row of the source detector pre-trained on the catalog's other furniture too (pretrain
``extra_classes``), read as one of the six."""


def benchmark_notes(preset: Preset) -> list[str]:
    """What the report says about its detector and policies (the paper's Table I rows included)."""
    from curator.stages.pretrain import PretrainParams

    pretrain = PretrainParams(**preset.pretrain)
    images, epochs = pretrain.images, pretrain.epochs
    pol, ev = preset.policy, preset.eval_collect
    return [
        f"Evaluation: {preset.eval_frames:,} frames drawn from {ev['policy'].replace('_', '-')} walks "
        f"({ev['episodes_per_scene']} episodes of {ev['steps']} steps) in {ev['scenes']} `{ev['scene_set']}` houses, "
        "the same frames for every row and seed.",
        f"Detector: the built-in curator-fcn (RGB-D and height above the floor), pre-trained from nothing on {images:,} "
        f"catalog images for {epochs} epochs (curator.stages.pretrain); every fine-tuning starts from it "
        f"({preset.finetune['epochs']} epochs at lr {preset.finetune['lr']:g}, batch {preset.finetune['batch_size']}).",
        f"Policies: PPO, {pol['env_steps']:,} environment steps each on {pol['scenes']} `train` houses ({pol['num_envs']} "
        f"environments, {pol['width']}x{pol['height']}, {pol['episode_steps']}-step episodes); EITS n=2 and n=3 train a "
        "new policy of the same budget with the previous round's fine-tuned detector.",
        f"The paper's Table I compares a source model of COCO's 80 classes (its Pre-trained) with the same model re-trained "
        f"with only the six categories labeled (its Re-trained). Here \"{EXTRA_CLASSES_ROW}\" is the first: pre-trained on "
        f"the same catalog images with the {len(EXTRA_CLASSES)} other furniture kinds (tables, cabinets, shelves, ...) labeled as classes of "
        "their own, folded into background at inference; \"Pre-trained\" (six categories only, the start of every "
        "fine-tuning) is the second.",
    ]


def build(preset: Preset) -> dict[str, Any]:
    """The pipeline mapping of one preset."""
    stages: list[dict] = [
        _stage("pretrain", "pretrain", preset.pretrain),
        _stage("pretrain_extra", "pretrain", {**preset.pretrain, "extra_classes": True}),
        _stage("eval_collect", "collect", preset.eval_collect),
        _stage("eval_label", "label", {"source": "simulator", "min_area": 25, "sample_frames": preset.eval_frames}, ["eval_collect"]),
    ]
    budget_sel = {"budget": preset.budget, "min_frame_gap": preset.min_frame_gap}
    methods: dict[str, str] = {"pretrain": "Pre-trained", "pretrain_extra": EXTRA_CLASSES_ROW}
    evaluate_inputs: dict[int, list[str]] = {}
    images: dict[str, list[str]] = {}

    for seed in preset.seeds:
        sfx = f"_s{seed}"
        models: list[str] = []

        def chain(tag: str, policy_stage: str, detector: str, select: dict, label: str, policy_key: str) -> str:
            """collect -> detect -> score (once per policy stage) then select -> label -> finetune."""
            col, det, sco = f"collect_{policy_key}{sfx}", f"detect_{policy_key}{sfx}", f"score_{policy_key}{sfx}"
            if not any(s["name"] == col for s in stages):
                stages.append(_stage(col, "collect", {**preset.collect, "policy": "learned"}, [policy_stage], seed))
                stages.append(_stage(det, "detect", None, [col, detector], seed))
                stages.append(_stage(sco, "score", None, [col, det], seed))
            sel, lab, ft = f"select_{tag}{sfx}", f"label_{tag}{sfx}", f"finetune_{tag}{sfx}"
            stages.append(_stage(sel, "select", select, [sco], seed))
            stages.append(_stage(lab, "label", {"source": "simulator", "min_area": 25}, [col, sel], seed))
            stages.append(_stage(ft, "finetune", preset.finetune, [detector, col, lab], seed))
            models.append(ft)
            methods[ft] = label
            images.setdefault(label, []).append(sel)
            return ft

        for reward in POLICIES:
            stages.append(_stage(f"policy_{reward}{sfx}", "train_policy", {**preset.policy, "reward": reward}, ["pretrain"], seed))
        hard = {"rules": ["u"], "u_threshold": 0.1, **budget_sel}
        rand = {"rules": ["random"], **budget_sel}
        # Table I
        chain("random", f"policy_random{sfx}", "pretrain", rand, "Random", "random")
        chain("coverage", f"policy_coverage{sfx}", "pretrain", rand, "Coverage (Active Neural SLAM)", "coverage")
        chain("sc", f"policy_semantic_curiosity{sfx}", "pretrain", rand, "Semantic Curiosity", "semantic_curiosity")
        ft1 = chain("eits", f"policy_eits{sfx}", "pretrain", hard, "EITS (n=1)", "eits")
        prev = ft1
        for n in (2, 3):  # progressive: retrain the policy with the latest fine-tuned detector
            stages.append(_stage(f"policy_eits_n{n}{sfx}", "train_policy", {**preset.policy, "reward": "eits"}, [prev], seed))
            prev = chain(f"eits_n{n}", f"policy_eits_n{n}{sfx}", prev, hard, f"EITS (n={n})", f"eits_n{n}")
        # Table II
        chain("eits_no_rd", f"policy_eits_no_rd{sfx}", "pretrain", hard, "EITS w/o r_d", "eits_no_rd")
        chain("eits_no_ru", f"policy_eits_no_ru{sfx}", "pretrain", hard, "EITS w/o r_u", "eits_no_ru")
        chain("eits_no_hss", f"policy_eits{sfx}", "pretrain", rand, "EITS w/o HSS", "eits")
        chain("sc_hss", f"policy_semantic_curiosity{sfx}", "pretrain", hard, "Semantic Curiosity + HSS", "semantic_curiosity")
        # Table III (no budget: each threshold keeps what passes) and Table V (ECS)
        for d in preset.deltas:
            tag = f"delta_{str(d).replace('.', 'p')}"
            chain(tag, f"policy_eits{sfx}", "pretrain", {"rules": ["u"], "u_threshold": d, "min_frame_gap": preset.min_frame_gap},
                  f"EITS delta={d}", "eits")
        chain("ecs", f"policy_eits{sfx}", "pretrain", {"rules": ["entropy"], "entropy_threshold": 0.4, **budget_sel},
              "EITS ECS (entropy > 0.4)", "eits")
        ev = f"evaluate{sfx}"
        stages.append(_stage(ev, "evaluate", {"names": {m: methods[m] for m in ["pretrain", "pretrain_extra", *models]}},
                             ["pretrain", "pretrain_extra", *models, "eval_collect", "eval_label"]))
        evaluate_inputs[seed] = [ev, *[s.replace("finetune_", "select_") for s in models]]

    stages.append(_stage("report", "report", {
        "title": f"EITS on the built-in simulator (preset {preset.name})",
        "budget": preset.budget,
        "images": images,
        "tables": [
            {"title": "Table I: comparison with other exploration policies (equal label budget)",
             "methods": [EXTRA_CLASSES_ROW, "Pre-trained", "Random", "Coverage (Active Neural SLAM)", "Semantic Curiosity", "EITS (n=1)", "EITS (n=2)", "EITS (n=3)"]},
            {"title": "Table II: ablations (n=1, equal label budget)",
             "methods": ["EITS w/o r_d", "EITS w/o r_u", "EITS w/o HSS", "Semantic Curiosity + HSS", "EITS (n=1)"]},
            {"title": "Table III: threshold delta of hard-sample selection (no budget; images = frames selected)",
             "methods": [f"EITS delta={d}" for d in preset.deltas], "bbox_only": True},
            {"title": "Table V: entropy (ECS) in place of the second-max (equal label budget)",
             "methods": ["EITS (n=1)", "EITS ECS (entropy > 0.4)"], "bbox_only": True},
        ],
        "reference": "EITS (n=1)",
        "notes": benchmark_notes(preset),
        **({"publish_dir": preset.publish_dir} if preset.publish_dir else {}),
    }, [s for seed in preset.seeds for s in evaluate_inputs[seed]]))
    return {"workdir": preset.workdir, "seed": 0,
            "settings": {"device": "auto", "image_width": 160, "image_height": 120}, "stages": stages}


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
    stages: list[dict] = [_stage("pretrain", "pretrain", {})]  # the defaults: the shipped pre-trained weights
    policies: dict[str, list[str]] = {}
    for seed in preset.seeds:
        for reward in preset.rewards:
            params = {**preset.policy, "reward": reward, **({"delta": preset.delta} if reward.startswith("eits") else {})}
            budgets = preset.budgets if reward != "random" else preset.budgets[:1]  # random goals train nothing
            previous: str | None = None
            for k, budget in enumerate(budgets):
                tag = f"{reward}_s{seed}" + (f"_{budget // 1000}k" if k else "")
                inputs = ["pretrain"] + ([previous] if previous else [])
                stages.append(_stage(f"policy_{tag}", "train_policy", {**params, "env_steps": budget}, inputs, seed))
                stages.append(_stage(f"collect_{tag}", "collect", {**preset.collect, "policy": "learned"}, [f"policy_{tag}"], seed))
                stages.append(_stage(f"detect_{tag}", "detect", None, [f"collect_{tag}", "pretrain"], seed))
                stages.append(_stage(f"score_{tag}", "score", {"u_threshold": preset.delta}, [f"collect_{tag}", f"detect_{tag}"], seed))
                name = EXPLORATION_NAMES[reward] + (f" ({budget // 1000}k steps)" if len(budgets) > 1 else "")
                policies.setdefault(name, []).append(f"score_{tag}")
                previous = f"policy_{tag}"
    stages.append(_stage("compare", "compare_exploration", {
        "title": "High-uncertainty frames per episode on held-out houses",
        "policies": policies, "thresholds": list(preset.thresholds), "reference": "Random",
    }, [s for names in policies.values() for s in names]))
    # where the uncertain detections of the random-goal walks lie (targets, furniture, walls)
    if "random" in preset.rewards:
        first = preset.seeds[0]
        stages.append(_stage("audit", "audit_uncertainty", {"thresholds": list(preset.thresholds)},
                             [f"collect_random_s{first}", f"detect_random_s{first}"]))
    return {"workdir": preset.workdir, "seed": 0,
            "settings": {"device": "auto", "image_width": 160, "image_height": 120}, "stages": stages}


def _generated(source: str, comment: str, pipeline: dict[str, Any]) -> str:
    """A generated pipeline file: the line that names its source, the comment, the YAML."""
    line = f"# GENERATED by `python -m curator.pipeline_files` from curator/pipeline_files.py ({source}):\n"
    return line + comment + yaml.safe_dump(pipeline, sort_keys=False, width=120)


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
    return _generated("ExplorationPreset", comment, build_exploration(preset))


@dataclass(frozen=True)
class PoliciesPreset:
    """The exploration policies that ship with curator (curator/exploration/shipped/): one per trained
    reward, on the exploration comparison's settings, at a budget the comparison showed to pay."""

    workdir: str = "runs/policies"
    seed: int = 0
    rewards: tuple[str, ...] = ("eits", "coverage", "semantic_curiosity")
    """Trained in this order: EITS first (the paper's method), coverage next (no detector, the fastest)."""
    env_steps: int = 300_000
    """At 300k env steps EITS (one seed) collected +8.15 +- 2.78 more frames with u > 0.1 per held-out
    episode than random goals; at 60k it did not differ (benchmarks/results/exploration.md)."""
    delta: float = EXPLORATION.delta


SHIPPED_POLICIES = PoliciesPreset()


def build_policies(preset: PoliciesPreset = SHIPPED_POLICIES) -> dict[str, Any]:
    """pretrain -> one train_policy stage per reward (``policy_<reward>``), each resumable update by update."""
    stages: list[dict] = [_stage("pretrain", "pretrain", {})]
    for reward in preset.rewards:
        params = {**EXPLORATION.policy, "reward": reward, **({"delta": preset.delta} if reward.startswith("eits") else {}),
                  "env_steps": preset.env_steps}
        stages.append(_stage(f"policy_{reward}", "train_policy", params, ["pretrain"], preset.seed))
    return {"workdir": preset.workdir, "seed": 0,
            "settings": {"device": "auto", "image_width": 160, "image_height": 120}, "stages": stages}


def render_policies(preset: PoliciesPreset = SHIPPED_POLICIES) -> str:
    comment = (
        "# trains the exploration policies that ship with curator. Edit the preset there, not this file.\n"
        "# Two CPU cores: about 47 min for EITS and for Semantic Curiosity each (107 steps/s), less for\n"
        "# coverage (no detector). Every PPO update is checkpointed, so a killed run goes on where it stopped:\n#\n"
        "#   curator run pipelines/policies.yaml\n"
        "#   python -m curator.exploration.shipped runs/policies    # copy the trained policies into the package\n"
    )
    return _generated("PoliciesPreset", comment, build_policies(preset))


@dataclass(frozen=True)
class ShippedExplorationPreset:
    """How the shipped policies walk held-out houses, paired episode by episode with random goals."""

    workdir: str = "runs/shipped_exploration"
    seeds: tuple[int, ...] = (0, 1, 2)
    """Walk seeds: each seed gives every policy the same start poses in the same houses (the policies
    themselves are the shipped ones, one training seed each)."""
    policies: tuple[str, ...] = ("eits", "coverage", "semantic_curiosity")
    collect: dict[str, Any] = field(default_factory=lambda: dict(EXPLORATION.collect))
    thresholds: tuple[float, ...] = (0.1, 0.2, 0.3)


SHIPPED_EXPLORATION = ShippedExplorationPreset()
SHIPPED_NAMES_SHOWN = {"eits": "EITS (shipped)", "coverage": "Coverage (shipped)", "semantic_curiosity": "Semantic Curiosity (shipped)"}


def build_shipped_exploration(preset: ShippedExplorationPreset = SHIPPED_EXPLORATION) -> dict[str, Any]:
    """pretrain, a 'random' policy file; per seed: collect with random goals on the agent's map (the
    reference), with random navigable goals (the demo's walker) and with each shipped policy on
    held-out houses -> detect -> score; then compare_exploration (u, m², inconsistency, objects seen)."""
    stages: list[dict] = [_stage("pretrain", "pretrain", {}),
                          _stage("policy_random", "train_policy", {**EXPLORATION.policy, "reward": "random", "env_steps": 1})]
    walkers = {"Random": ("random", {"policy": "learned"}, ["policy_random"]),
               "Random goals (true map)": ("random_goal", {"policy": "random_goal"}, [])}
    walkers |= {SHIPPED_NAMES_SHOWN[p]: (p, {"policy": p}, []) for p in preset.policies}
    rows: dict[str, list[str]] = {}
    collects: dict[str, str] = {}
    for seed in preset.seeds:
        for shown, (tag, policy, inputs) in walkers.items():
            t = f"{tag}_s{seed}"
            stages.append(_stage(f"collect_{t}", "collect", {**preset.collect, **policy}, inputs or None, seed))
            stages.append(_stage(f"detect_{t}", "detect", None, [f"collect_{t}", "pretrain"], seed))
            stages.append(_stage(f"score_{t}", "score", {"u_threshold": preset.thresholds[0]}, [f"collect_{t}", f"detect_{t}"], seed))
            rows.setdefault(shown, []).append(f"score_{t}")
            collects[f"score_{t}"] = f"collect_{t}"
    stages.append(_stage("compare", "compare_exploration", {
        "title": "How the shipped exploration policies walk held-out houses",
        "policies": rows, "thresholds": list(preset.thresholds), "reference": "Random", "collects": collects,
        "publish_dir": "benchmarks/results", "files_prefix": "shipped_",
    }, [s for names in rows.values() for s in names] + list(collects.values())))
    return {"workdir": preset.workdir, "seed": 0,
            "settings": {"device": "auto", "image_width": 160, "image_height": 120}, "stages": stages}


def render_shipped_exploration(preset: ShippedExplorationPreset = SHIPPED_EXPLORATION) -> str:
    comment = (
        "# do the policies that ship with curator walk differently from random goals? Edit the preset there.\n"
        f"# Per walk seed ({', '.join(map(str, preset.seeds))}), every policy walks the same {preset.collect['scenes']} held-out `test` houses\n"
        f"# x {preset.collect['episodes_per_scene']} episodes x {preset.collect['steps']} steps from the same start poses; the pre-trained detector scores every\n"
        "# frame. The compare stage pairs each policy with Random (random long-term goals on the agent's own\n"
        "# map, the paper's baseline) episode by episode: frames with u > delta, m² explored, label\n"
        "# inconsistency and distinct target objects seen. About 5 min per walk on two CPU cores.\n#\n"
        "#   curator run pipelines/shipped_exploration.yaml\n"
    )
    return _generated("ShippedExplorationPreset", comment, build_shipped_exploration(preset))


@dataclass(frozen=True)
class LabelEfficiencyPreset:
    """What a label buys: one pool of trajectories scored once; per rule, budget and seed a
    selection, oracle labels, a fine-tuning from the same pre-trained model and an evaluation on
    one fixed `test`-house set."""

    name: str
    workdir: str
    settings: dict[str, Any]
    pretrain: dict[str, Any]
    pool: dict[str, Any]
    """The random-goal walks in `train` houses every rule selects from (the demo's scale)."""
    eval_collect: dict[str, Any]
    eval_frames: int
    finetune: dict[str, Any]
    images_per_finetune: int
    """Labeled-frame presentations per fine-tuning: epochs = this / budget (within min_epochs and
    max_epochs). Every fine-tuning at a budget takes the same number of steps whatever the rule,
    and the cost per fine-tuning stays flat as the budget grows. 1,200 labeled and as many replayed
    images keeps the preset under 2 hours on two cores in fp32 even on a Zen 4 EPYC (1 h 32 min
    from an empty workdir there, about 33 s per fine-tuning; a Zen 5 one trains 2x faster). More steps gain more at the
    fixed 1e-4 (150 frames: 20 epochs +0.7 AP50, 40 epochs +2.6, curator.detectors.builtin.finetune), so
    raise it where the CPU allows; the demo trains 6,000 presentations."""
    min_epochs: int
    max_epochs: int
    no_budget_epochs: int
    seeds: tuple[int, ...] = (0, 1, 2)
    budgets: tuple[int, ...] = (25, 50, 100, 200, 400)
    deltas: tuple[float, ...] = (0.1, 0.2, 0.3)
    delta: float = 0.1
    """delta of the u and spread rules (the paper's 0.1)."""
    min_frame_gap: int = 2
    publish_dir: str | None = None
    comment: str = ""


def label_rules(delta: float) -> dict[str, tuple[str, dict[str, Any]]]:
    """Rule key -> (display name, select params). Margin, least confidence and KL have no
    threshold of their own: every frame passes and the budget takes the highest."""
    return {
        "random": ("Random frames", {"rules": ["random"]}),
        "u": (f"u > {delta:g}, best first (EITS)", {"rules": ["u"], "u_threshold": delta}),
        "entropy": ("Entropy > 0.4, highest first (ECS)", {"rules": ["entropy"], "entropy_threshold": 0.4}),
        "margin": ("Margin, smallest first", {"rules": ["random"], "rank_by": "margin_max"}),
        "least_confidence": ("Least confidence", {"rules": ["random"], "rank_by": "least_confidence_max"}),
        "disagreement": ("Disagreement with the map (KL)", {"rules": ["random"], "rank_by": "disagreement"}),
        "spread": (f"u > {delta:g} spread over places (curator)", {"rules": ["u"], "u_threshold": delta, "spread": True}),
    }

LABEL_EFFICIENCY = LabelEfficiencyPreset(
    name="default",
    workdir="runs/label_efficiency",
    settings={"device": "auto", "image_width": 160, "image_height": 120},
    pretrain={},  # the shipped pre-trained weights
    pool={"scene_set": "train", "scenes": 4, "episodes_per_scene": 2, "steps": 150, "policy": "random_goal"},
    eval_collect={"scene_set": "test", "scenes": 8, "episodes_per_scene": 2, "steps": 100, "policy": "random_goal"},
    eval_frames=640,
    finetune={"batch_size": 16, "lr": 0.0001},
    images_per_finetune=1200,
    min_epochs=3,
    max_epochs=80,
    no_budget_epochs=5,
    publish_dir="benchmarks/results",
    comment="two CPU cores, 1 to 2 hours by the CPU, resumable (run it in the background)",
)

LABEL_EFFICIENCY_TINY = LabelEfficiencyPreset(
    name="tiny",
    workdir="runs/label_efficiency_tiny",
    settings={"device": "auto", "precision": "fp32", "image_width": 48, "image_height": 48},
    pretrain={"images": 16, "val_images": 0, "epochs": 1, "batch_size": 8},
    pool={"scene_set": "train", "scenes": 2, "episodes_per_scene": 1, "steps": 12, "policy": "random_goal"},
    eval_collect={"scene_set": "test", "scenes": 1, "episodes_per_scene": 2, "steps": 10, "policy": "random_goal"},
    eval_frames=16,
    finetune={"batch_size": 4, "lr": 0.0001},
    images_per_finetune=8,
    min_epochs=1,
    max_epochs=4,
    no_budget_epochs=1,
    budgets=(2, 4),
    deltas=(0.0, 0.01, 0.02),  # a detector trained for seconds is rarely unsure by 0.1: every rule must find frames
    delta=0.02,
    comment="the pipeline end to end at toy sizes, for CI (about 2 minutes); its figures mean nothing",
)


def _epochs(preset: LabelEfficiencyPreset, budget: int) -> int:
    return max(preset.min_epochs, min(preset.max_epochs, round(preset.images_per_finetune / budget)))


def _curves_stage(name: str, report: dict[str, Any], evaluations: list[str], frames: dict[str, list[str]],
                  publish_dir: str | None) -> dict:
    """The label_efficiency stage over ``evaluations`` and the select stages behind ``frames``."""
    if publish_dir:
        report = {**report, "publish_dir": publish_dir}
    return _stage(name, "label_efficiency", report, [*evaluations, *[s for sels in frames.values() for s in sels]])


def build_label_efficiency(preset: LabelEfficiencyPreset = LABEL_EFFICIENCY) -> dict[str, Any]:
    """pretrain, one pool (collect -> detect -> score) and one evaluation set; per seed, rule and
    budget: select -> label -> finetune; per seed one evaluate; then the label_efficiency report."""
    label = {"source": "simulator", "min_area": 25}
    stages: list[dict] = [
        _stage("pretrain", "pretrain", preset.pretrain),
        _stage("pool", "collect", preset.pool),
        _stage("pool_detect", "detect", None, ["pool", "pretrain"]),
        _stage("pool_score", "score", None, ["pool", "pool_detect"]),
        _stage("eval_collect", "collect", preset.eval_collect),
        _stage("eval_label", "label", {**label, "sample_frames": preset.eval_frames}, ["eval_collect"]),
    ]
    evaluations, frames = [], {}
    no_budget = [f"u > {d:g}, all" for d in preset.deltas]
    rules = label_rules(preset.delta)
    for seed in preset.seeds:
        names = {"pretrain": "Pre-trained"}
        rows = [(f"{rule}@{b}", f"{rule}_{b}", {**params, "budget": b, "min_frame_gap": preset.min_frame_gap}, _epochs(preset, b))
                for rule, (_, params) in rules.items() for b in preset.budgets]
        rows += [(name, f"delta_{str(d).replace('.', 'p')}", {"rules": ["u"], "u_threshold": d, "min_frame_gap": preset.min_frame_gap},
                  preset.no_budget_epochs) for d, name in zip(preset.deltas, no_budget)]
        for model, tag, select, epochs in rows:
            sel, lab, ft = f"select_{tag}_s{seed}", f"label_{tag}_s{seed}", f"finetune_{tag}_s{seed}"
            stages.append(_stage(sel, "select", select, ["pool_score"], seed))
            stages.append(_stage(lab, "label", label, ["pool", sel], seed))
            stages.append(_stage(ft, "finetune", {**preset.finetune, "epochs": epochs}, ["pretrain", "pool", lab], seed))
            names[ft] = model
            frames.setdefault(model, []).append(sel)
        ev = f"evaluate_s{seed}"
        stages.append(_stage(ev, "evaluate", {"names": names}, ["pretrain", *[n for n in names if n != "pretrain"],
                                                                 "eval_collect", "eval_label"]))
        evaluations.append(ev)
    report: dict[str, Any] = {
        "title": f"What a label buys: AP50 against labeled frames (preset {preset.name})",
        "evaluations": evaluations, "rules": {k: v[0] for k, v in rules.items()}, "budgets": list(preset.budgets),
        "no_budget": no_budget, "frames": frames,
    }
    stages.append(_curves_stage("label_efficiency", report, evaluations, frames, preset.publish_dir))
    return {"workdir": preset.workdir, "seed": 0, "settings": dict(preset.settings), "stages": stages}


def render_label_efficiency(preset: LabelEfficiencyPreset = LABEL_EFFICIENCY) -> str:
    path = "pipelines/label_efficiency.yaml" if preset.name == "default" else f"pipelines/label_efficiency_{preset.name}.yaml"
    rules = "".join(f"#   {k:<17} {v[0]}\n" for k, v in label_rules(preset.delta).items())
    comment = (
        f"# {preset.comment}. Edit the preset there, not this file.\n#\n#   curator run {path}\n#\n"
        "# One pool of random-goal walks in `train` houses, detected and scored once; for each rule, label budget\n"
        f"# ({', '.join(map(str, preset.budgets))} frames) and seed ({', '.join(map(str, preset.seeds))}): select, oracle labels, fine-tune the same\n"
        f"# pre-trained detector ({preset.images_per_finetune} labeled-frame presentations each, as many replayed catalog images), and\n"
        f"# evaluate on the same {preset.eval_frames} frames of held-out `test` houses. Rules:\n{rules}"
        f"# plus the paper's no-budget rows (every frame with u > {', '.join(f'{d:g}' for d in preset.deltas)}). The label_efficiency\n"
        "# stage pairs every rule with random frames at the same budget and seed (curator.evaluation.curves).\n"
    )
    return _generated(f"LabelEfficiencyPreset {preset.name!r}", comment, build_label_efficiency(preset))


@dataclass(frozen=True)
class SelectionPreset:
    """The selection benchmark: every rule against random frames at equal labels, over seeds that
    each draw their own `train` houses (``houses_per_seed`` from house ``houses_per_seed * seed``),
    walks, frames and fine-tuning seed, scored on one class-balanced `test`-house evaluation set."""

    name: str
    workdir: str
    settings: dict[str, Any]
    pool: dict[str, Any]
    """collect params of one seed's walks (first_scene is set per seed)."""
    houses_per_seed: int
    eval_collect: dict[str, Any]
    eval_frames: int
    eval_min_per_class: int
    finetune: dict[str, Any]
    images_per_finetune: int
    """Labeled-frame presentations per fine-tune (epochs = this / budget, clipped): the demo's 150 x 40."""
    min_epochs: int
    max_epochs: int
    rules: tuple[str, ...] = ("random", "u", "spread")
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    budgets: tuple[int, ...] = (50, 150, 300)
    delta: float = 0.1
    min_frame_gap: int = 2
    resamples: int = 1000
    publish_dir: str | None = None
    comment: str = ""


SELECTION = SelectionPreset(
    name="default",
    workdir="runs/selection",
    settings={"device": "auto", "precision": "fp32", "image_width": 160, "image_height": 120},
    pool={"scene_set": "train", "scenes": 4, "episodes_per_scene": 2, "steps": 150, "policy": "random_goal"},
    houses_per_seed=4,
    # 20 `test` houses, 1,000 frames, >= 60 objects per class: with 400 frames of 10 houses (>= 30 per class) one
    # evaluation's paired difference had a bootstrap SE of 0.9-2.1 AP50, and toilet AP alone swung the mean by 1.5
    eval_collect={"scene_set": "test", "scenes": 20, "episodes_per_scene": 2, "steps": 150, "policy": "random_goal"},
    eval_frames=1000,
    eval_min_per_class=60,
    finetune={"batch_size": 16, "lr": 0.0001},
    images_per_finetune=6000,
    min_epochs=20,
    max_epochs=120,
    publish_dir="benchmarks/results",
    comment="two CPU cores: about 13 minutes per seed and budget 150 (3 fine-tunes), 3 hours in all; resumable, "
            "and each (budget, seed) evaluates on its own, so `--to evaluate_b150_s0` runs one cell",
)


def _selection_epochs(preset: SelectionPreset, budget: int) -> int:
    return max(preset.min_epochs, min(preset.max_epochs, round(preset.images_per_finetune / budget)))


def build_selection(preset: SelectionPreset = SELECTION) -> dict[str, Any]:
    """pretrain and one class-balanced evaluation set; per seed a pool (collect -> detect -> score
    in that seed's houses); per seed, budget and rule: select -> label -> finetune; per seed and
    budget one evaluate (random frames the reference); then the report over seeds."""
    label = {"source": "simulator", "min_area": 25}
    stages: list[dict] = [
        _stage("pretrain", "pretrain", {}),
        _stage("eval_collect", "collect", preset.eval_collect),
        _stage("eval_label", "label", {**label, "sample_frames": preset.eval_frames,
                                       "min_instances_per_class": preset.eval_min_per_class}, ["eval_collect"]),
    ]
    rules = label_rules(preset.delta)
    evaluations, evaluation_seeds, frames = [], [], {}
    for seed in preset.seeds:
        pool = f"pool_s{seed}"
        stages.append(_stage(pool, "collect", {**preset.pool, "first_scene": preset.houses_per_seed * seed}, None, seed))
        stages.append(_stage(f"{pool}_detect", "detect", None, [pool, "pretrain"], seed))
        stages.append(_stage(f"{pool}_score", "score", None, [pool, f"{pool}_detect"], seed))
        for budget in preset.budgets:
            names = {"pretrain": "Pre-trained"}
            for rule in preset.rules:
                tag = f"{rule}_{budget}_s{seed}"
                select = {**rules[rule][1], "budget": budget, "min_frame_gap": preset.min_frame_gap}
                stages.append(_stage(f"select_{tag}", "select", select, [f"{pool}_score"], seed))
                stages.append(_stage(f"label_{tag}", "label", label, [pool, f"select_{tag}"], seed))
                stages.append(_stage(f"finetune_{tag}", "finetune", {**preset.finetune, "epochs": _selection_epochs(preset, budget)},
                                     ["pretrain", pool, f"label_{tag}"], seed))
                names[f"finetune_{tag}"] = f"{rule}@{budget}"
                frames.setdefault(f"{rule}@{budget}", []).append(f"select_{tag}")
            ev = f"evaluate_b{budget}_s{seed}"
            stages.append(_stage(ev, "evaluate", {"names": names, "reference": f"random@{budget}", "resamples": preset.resamples},
                                 ["pretrain", *[n for n in names if n != "pretrain"], "eval_collect", "eval_label"], seed))
            evaluations.append(ev)
            evaluation_seeds.append(seed)
    report: dict[str, Any] = {
        "title": f"Selection benchmark: every rule against random frames at equal labels (preset {preset.name})",
        "evaluations": evaluations, "evaluation_seeds": evaluation_seeds,
        "rules": {k: rules[k][0] for k in preset.rules}, "budgets": list(preset.budgets), "frames": frames,
        "files_prefix": "selection",
    }
    stages.append(_curves_stage("selection_report", report, evaluations, frames, preset.publish_dir))
    return {"workdir": preset.workdir, "seed": 0, "settings": dict(preset.settings), "stages": stages}


def render_selection(preset: SelectionPreset = SELECTION) -> str:
    path = "pipelines/selection.yaml" if preset.name == "default" else f"pipelines/selection_{preset.name}.yaml"
    rules = "".join(f"#   {k:<17} {label_rules(preset.delta)[k][0]}\n" for k in preset.rules)
    comment = (
        f"# {preset.comment}. Edit the preset there, not this file.\n#\n#   curator run {path}\n#\n"
        f"# Per seed ({', '.join(map(str, preset.seeds))}) random-goal walks in {preset.houses_per_seed} `train` houses of its own, "
        "detected and scored; per label\n"
        f"# budget ({', '.join(map(str, preset.budgets))} frames) and rule: select, oracle labels, fine-tune the shipped detector "
        f"({preset.images_per_finetune} labeled-frame\n"
        f"# presentations, as many replayed catalog images); evaluate on {preset.eval_frames} frames of held-out `test` houses with at least\n"
        f"# {preset.eval_min_per_class} objects of every class, with bootstrap intervals and paired differences to random frames. Rules:\n{rules}"
        "# The report pairs every rule with random frames at the same budget and seed (mean ± SE over seeds).\n"
    )
    return _generated(f"SelectionPreset {preset.name!r}", comment, build_selection(preset))


def build_finetune_stability(preset: SelectionPreset = SELECTION, rule: str = "random", budget: int = 150,
                             seeds: tuple[int, ...] = (0, 100, 101), ema_decays: tuple[float, ...] = (0.0, 0.99)) -> dict[str, Any]:
    """How much one fine-tune's AP50 hangs on its seed: the selection benchmark's frames of seed 0
    (``rule`` at ``budget``) fine-tuned with several stage seeds (data order, augmentation) and each
    weight-averaging decay, all on the benchmark's evaluation set (same workdir: the shared stages are cached)."""
    base = {s["name"]: s for s in build_selection(preset)["stages"]}
    tag = f"{rule}_{budget}_s0"
    keep = ["pretrain", "eval_collect", "eval_label", "pool_s0", "pool_s0_detect", "pool_s0_score", f"select_{tag}", f"label_{tag}"]
    stages = [base[n] for n in keep]
    names = {"pretrain": "Pre-trained"}
    for decay in ema_decays:
        for seed in seeds:
            name = f"finetune_{tag}" if seed == 0 and decay == 0 else f"finetune_{tag}_ema{round(decay * 1000)}_seed{seed}"
            params = dict(base[f"finetune_{tag}"]["params"], **({"ema_decay": decay} if decay else {}))
            stages.append(_stage(name, "finetune", params, ["pretrain", "pool_s0", f"label_{tag}"], seed))
            names[name] = f"ema {decay:g} seed {seed}"
    stages.append(_stage("evaluate_stability", "evaluate", {"names": names, "resamples": preset.resamples},
                         ["pretrain", *[n for n in names if n != "pretrain"], "eval_collect", "eval_label"]))
    return {"workdir": preset.workdir, "seed": 0, "settings": dict(preset.settings), "stages": stages}


def render_finetune_stability() -> str:
    comment = (
        "# one labeled set of the selection benchmark (random frames, 150 labels, seed 0) fine-tuned with three seeds,\n"
        "# with and without a moving average of the weights (ema_decay 0.99), scored on the benchmark's evaluation set;\n"
        "# it shares runs/selection with pipelines/selection.yaml, so the shared stages are cached. Two CPU cores: ~20 min.\n#\n"
        "#   curator run pipelines/finetune_stability.yaml\n#\n"
    )
    return _generated("build_finetune_stability", comment, build_finetune_stability())


MAP_IGNORE_ROW = "Map labels only, far background ignored"


def build_self_training(preset: SelectionPreset = SELECTION, budget: int = 150, map_epochs: int = 12,
                        propagated_epochs: int = 7) -> dict[str, Any]:
    """Labels from the map against human labels, in the selection benchmark's workdir (its pools,
    random frames and evaluation set are shared and cached): per seed, map labels alone (0 human
    labels), ``budget`` random human labels, the same plus propagation to every view, and random
    2 x ``budget``; each fine-tune sees about the same number of labeled-frame presentations
    (map labels cover ~480 frames of a pool, propagation ~820: ``map_epochs``, ``propagated_epochs``)."""
    base = {s["name"]: s for s in build_selection(preset)["stages"]}
    stages = [base[n] for n in ("pretrain", "eval_collect", "eval_label")]
    evaluations, seeds, frames = [], [], {}
    for seed in preset.seeds:
        pool = f"pool_s{seed}"
        stages += [base[pool], base[f"{pool}_detect"], base[f"{pool}_score"]]
        human, double = f"{budget}_s{seed}", f"{2 * budget}_s{seed}"
        for tag in (human, double):
            stages += [base[f"select_random_{tag}"], base[f"label_random_{tag}"], base[f"finetune_random_{tag}"]]
        stages.append(_stage(f"pseudo_{pool}", "pseudo_label", None, [pool, f"{pool}_detect", f"{pool}_score"], seed))
        stages.append(_stage(f"propagate_random_{human}", "propagate", None, [pool, f"label_random_{human}"], seed))
        ft = dict(base[f"finetune_random_{human}"]["params"])
        stages.append(_stage(f"finetune_map_s{seed}", "finetune", {**ft, "epochs": map_epochs}, ["pretrain", pool, f"pseudo_{pool}"], seed))
        stages.append(_stage(f"finetune_propagated_{human}", "finetune", {**ft, "epochs": propagated_epochs},
                             ["pretrain", pool, f"label_random_{human}", f"propagate_random_{human}"], seed))
        # the same two, with the far background of map / propagated frames left out of the loss
        ignore = {"unlabeled_pixels": "ignore"}
        stages.append(_stage(f"finetune_map_ignore_s{seed}", "finetune", {**ft, "epochs": map_epochs, **ignore},
                             ["pretrain", pool, f"pseudo_{pool}"], seed))
        stages.append(_stage(f"finetune_propagated_ignore_{human}", "finetune", {**ft, "epochs": propagated_epochs, **ignore},
                             ["pretrain", pool, f"label_random_{human}", f"propagate_random_{human}"], seed))
        names = {"pretrain": "Pre-trained", f"finetune_map_s{seed}": "Map labels only", f"finetune_random_{human}": f"random@{budget}",
                 f"finetune_propagated_{human}": f"propagated@{budget}", f"finetune_random_{double}": f"random@{2 * budget}",
                 f"finetune_map_ignore_s{seed}": MAP_IGNORE_ROW, f"finetune_propagated_ignore_{human}": f"propagated_ignore@{budget}"}
        ev = f"evaluate_self_s{seed}"
        stages.append(_stage(ev, "evaluate", {"names": names, "reference": f"random@{budget}", "resamples": preset.resamples},
                             ["pretrain", *[n for n in names if n != "pretrain"], "eval_collect", "eval_label"], seed))
        evaluations.append(ev)
        seeds.append(seed)
        frames.setdefault(f"random@{budget}", []).append(f"select_random_{human}")
        frames.setdefault(f"random@{2 * budget}", []).append(f"select_random_{double}")
    report = {"title": f"Labels from the map: map labels alone and {budget} human labels spread to every view (preset {preset.name})",
              "evaluations": evaluations, "evaluation_seeds": seeds,
              "rules": {"random": "Random frames (human labels)", "propagated": "Random frames + propagation",
                        "propagated_ignore": "Random frames + propagation, far background of propagated frames ignored"},
              "budgets": [budget, 2 * budget], "no_budget": ["Map labels only", MAP_IGNORE_ROW], "frames": frames, "paper_rule": None,
              "own_rule": None, "files_prefix": "self_training"}
    stages.append(_curves_stage("self_training_report", report, evaluations, frames, preset.publish_dir))
    return {"workdir": preset.workdir, "seed": 0, "settings": dict(preset.settings), "stages": stages}


def render_self_training() -> str:
    comment = (
        "# per seed of the selection benchmark: map labels alone (pseudo_label, 0 human labels), 150 random human labels,\n"
        "# the same spread to every view of their objects (propagate), and 300 random human labels, all fine-tuned from the\n"
        "# shipped detector and evaluated on the benchmark's class-balanced test set; map-only and propagated again with\n"
        "# the far background of their frames left out of the loss (finetune unlabeled_pixels: ignore). It shares\n"
        "# runs/selection with pipelines/selection.yaml. Two CPU cores: about 14 minutes per seed beyond what the\n"
        "# selection benchmark ran.\n#\n"
        "#   curator run pipelines/self_training.yaml\n#\n"
    )
    return _generated("build_self_training", comment, build_self_training())


@dataclass(frozen=True)
class TableOnePreset:
    """The paper's Table I from the shipped policies: each method's walks in a seed's `train` houses,
    150 labels, one fine-tune, the selection benchmark's evaluation set (its workdir, so its
    pretrain, evaluation set and random-goal rows are reused), paired with Random per seed."""

    seeds: tuple[int, ...] = (0, 1, 2)
    budget: int = 150
    methods: tuple[tuple[str, str, str], ...] = (
        ("random", "Random", "random"),
        ("coverage", "Coverage (Active Neural SLAM)", "random"),
        ("semantic_curiosity", "Semantic Curiosity", "random"),
        ("eits", "EITS (n=1)", "u"),
    )
    """(key, row, selection rule): the paper's rows. The baselines label random frames of their walks,
    EITS its hard samples (u > 0.1, best first). Add ``("eits_spread", "EITS (n=1), u > 0.1 spread",
    "spread")`` for the selection benchmark's best rule on the EITS walks (3 more fine-tunes)."""
    random_goals_row: bool = False
    """Also the selection benchmark's own row, random frames of random navigable goals' walks: free
    where that benchmark ran in the same workdir, 3 walks and 3 fine-tunes (about 15 min) otherwise."""


TABLE_ONE = TableOnePreset()
RANDOM_GOALS_ROW = "Random goals (true map)"


def build_table_one(preset: TableOnePreset = TABLE_ONE, selection: SelectionPreset = SELECTION) -> dict[str, Any]:
    """pretrain (+ the 6 + 16 classes source model), the selection evaluation set; per seed and method:
    collect (its policy) -> detect -> score -> select -> label -> finetune; per seed one evaluate
    paired with Random; a report (report.md) with Table I and the paired differences."""
    base = {s["name"]: s for s in build_selection(selection)["stages"]}
    label = {"source": "simulator", "min_area": 25}
    rules = label_rules(selection.delta)
    epochs = _selection_epochs(selection, preset.budget)
    stages: list[dict] = [base["pretrain"], _stage("pretrain_extra", "pretrain", {"extra_classes": True}),
                          base["eval_collect"], base["eval_label"],
                          _stage("policy_random", "train_policy", {**EXPLORATION.policy, "reward": "random", "env_steps": 1})]
    evaluations, images = [], {}
    for seed in preset.seeds:
        pool = {k: v for k, v in selection.pool.items() if k != "policy"} | {"first_scene": selection.houses_per_seed * seed}
        names = {"pretrain": "Pre-trained", "pretrain_extra": EXTRA_CLASSES_ROW}
        if preset.random_goals_row:  # random frames of random-goal walks: the selection benchmark's own row, reused
            for n in (f"pool_s{seed}", f"pool_s{seed}_detect", f"pool_s{seed}_score", f"select_random_{preset.budget}_s{seed}",
                      f"label_random_{preset.budget}_s{seed}", f"finetune_random_{preset.budget}_s{seed}"):
                stages.append(base[n])
            names[f"finetune_random_{preset.budget}_s{seed}"] = RANDOM_GOALS_ROW
            images.setdefault(RANDOM_GOALS_ROW, []).append(f"select_random_{preset.budget}_s{seed}")
            evaluations.append(f"select_random_{preset.budget}_s{seed}")
        for key, row, rule in preset.methods:
            walker = key.removesuffix("_spread")
            col = f"t1_{walker}_s{seed}"
            if not any(st["name"] == col for st in stages):
                policy = {"policy": "learned"} if walker == "random" else {"policy": walker}
                stages.append(_stage(col, "collect", {**pool, **policy}, ["policy_random"] if walker == "random" else None, seed))
                stages.append(_stage(f"{col}_detect", "detect", None, [col, "pretrain"], seed))
                stages.append(_stage(f"{col}_score", "score", None, [col, f"{col}_detect"], seed))
            tag = f"t1_{key}_s{seed}"
            stages.append(_stage(f"select_{tag}", "select", {**rules[rule][1], "budget": preset.budget,
                                                             "min_frame_gap": selection.min_frame_gap}, [f"{col}_score"], seed))
            stages.append(_stage(f"label_{tag}", "label", label, [col, f"select_{tag}"], seed))
            stages.append(_stage(f"finetune_{tag}", "finetune", {**selection.finetune, "epochs": epochs},
                                 ["pretrain", col, f"label_{tag}"], seed))
            names[f"finetune_{tag}"] = row
            images.setdefault(row, []).append(f"select_{tag}")
        ev = f"evaluate_t1_s{seed}"
        stages.append(_stage(ev, "evaluate", {"names": names, "reference": f"finetune_t1_random_s{seed}",
                                              "resamples": selection.resamples},
                             [*names, "eval_collect", "eval_label"], seed))
        evaluations += [ev, *[f"select_t1_{k}_s{seed}" for k, _, _ in preset.methods]]
    goals_note = f", {RANDOM_GOALS_ROW} random navigable goals (the demo's walker)" if preset.random_goals_row else ""
    rows = [EXTRA_CLASSES_ROW, "Pre-trained", *([RANDOM_GOALS_ROW] if preset.random_goals_row else []),
            *[r for _, r, _ in preset.methods]]
    stages.append(_stage("report_table1", "report", {
        "title": "Table I from the shipped exploration policies",
        "budget": preset.budget, "images": images,
        "tables": [{"title": f"Table I: exploration policies at {preset.budget} labels", "methods": rows}],
        "reference": "Random",
        "notes": [
            f"Evaluation: {selection.eval_frames:,} frames of {selection.eval_collect['scenes']} `test` houses with at least "
            f"{selection.eval_min_per_class} objects per class (the selection benchmark's set), the same for every row and seed.",
            f"Walks: per seed {pool['scenes']} `train` houses from house {selection.houses_per_seed} x seed, "
            f"{pool['episodes_per_scene']} episodes of {pool['steps']} steps; Random is random long-term goals on the agent's own "
            f"map{goals_note}; coverage, Semantic Curiosity and EITS are the policies that ship with curator "
            "(curator/exploration/shipped/, their cards say how they were trained).",
            f"Fine-tuning: the pre-trained detector, {epochs} epochs at lr {selection.finetune['lr']:g}, batch "
            f"{selection.finetune['batch_size']}, labeled frames mixed with as many catalog images; \"Pre-trained\" is the "
            f"paper's Re-trained (six categories only), \"{EXTRA_CLASSES_ROW}\" its source model.",
        ],
        "publish_dir": "benchmarks/results",
    }, evaluations))
    stages.append(_table_one_walks_compare(preset))
    return {"workdir": selection.workdir, "seed": 0, "settings": dict(selection.settings), "stages": stages}


def _table_one_walks_compare(preset: TableOnePreset) -> dict[str, Any]:
    """How each policy walked Table I's houses, paired episode by episode with Random (seconds: it
    reads the walks' score tables): frames with u > t, m², label inconsistency, objects seen."""
    walkers = dict.fromkeys(k.removesuffix("_spread") for k, _, _ in preset.methods)
    shown = {w: "Random" if w == "random" else SHIPPED_NAMES_SHOWN.get(w, w) for w in walkers}
    rows = {shown[w]: [f"t1_{w}_s{seed}_score" for seed in preset.seeds] for w in walkers}
    collects = {f"t1_{w}_s{seed}_score": f"t1_{w}_s{seed}" for w in walkers for seed in preset.seeds}
    return _stage("compare_t1_walks", "compare_exploration", {
        "title": "How the shipped policies walked Table I's train houses",
        "policies": rows, "thresholds": list(SHIPPED_EXPLORATION.thresholds), "reference": "Random", "collects": collects,
        "publish_dir": "benchmarks/results", "files_prefix": "table1_walks_",
    }, [s for names in rows.values() for s in names] + list(collects.values()))


def render_table_one(preset: TableOnePreset = TABLE_ONE) -> str:
    comment = (
        "# the paper's Table I from the exploration policies that ship with curator, at 150 labels, on the\n"
        "# selection benchmark's evaluation set (same workdir: its pretrain and evaluation set are reused).\n"
        f"# {len(preset.seeds)} seeds x {len(preset.methods) + int(preset.random_goals_row)} fine-tunes (about 3 min each on two CPU cores) plus the\n"
        "# walks, the evaluation set and the 6 + 16 classes source model (13 min): 53 min on two Zen 3 EPYC\n"
        "# cores from an empty workdir; resumable. The last stage compares the policies' walks (m², uncertain\n"
        "# frames, label inconsistency, objects seen) the way pipelines/shipped_exploration.yaml does.\n#\n"
        "#   curator run pipelines/table1.yaml\n"
    )
    return _generated("TableOnePreset", comment, build_table_one(preset))


def _methods_doc() -> str:
    """The module docstring from "Every method" on: what the benchmark files' headers explain."""
    import re
    import textwrap

    found = re.search(r"Every\s+method.*", __doc__ or "", re.S)
    if not found:
        return ""
    head, _, rest = found.group(0).partition("\n\n")
    return textwrap.fill(" ".join(head.split()), 96) + "\n\n" + rest.rstrip()


def render(preset: Preset) -> str:
    comment = (
        f"# {preset.comment}. Edit the preset there, not this file.\n#\n"
        f"#   curator run {('pipelines/benchmark.yaml' if preset.name == 'small' else 'pipelines/benchmark_paper.yaml')}\n#\n"
        + "".join(f"# {line}\n" if line else "#\n" for line in _methods_doc().splitlines())
    )
    return _generated(f"preset {preset.name!r}", comment, build(preset))


def files() -> dict[Path, str]:
    return {PIPELINES / "benchmark.yaml": render(SMALL), PIPELINES / "benchmark_paper.yaml": render(PAPER),
            PIPELINES / "exploration.yaml": render_exploration(),
            PIPELINES / "policies.yaml": render_policies(),
            PIPELINES / "shipped_exploration.yaml": render_shipped_exploration(),
            PIPELINES / "table1.yaml": render_table_one(),
            PIPELINES / "label_efficiency.yaml": render_label_efficiency(LABEL_EFFICIENCY),
            PIPELINES / "label_efficiency_tiny.yaml": render_label_efficiency(LABEL_EFFICIENCY_TINY),
            PIPELINES / "selection.yaml": render_selection(SELECTION),
            PIPELINES / "finetune_stability.yaml": render_finetune_stability(),
            PIPELINES / "self_training.yaml": render_self_training()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="Fail when the committed files are stale.")
    args = ap.parse_args()
    stale = [str(p) for p, text in files().items() if not p.exists() or p.read_text() != text]
    if args.check:
        raise SystemExit(f"stale: {stale}; run python -m curator.pipeline_files" if stale else 0)
    for p, text in files().items():
        p.write_text(text)
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
