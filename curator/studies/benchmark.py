"""Does EITS choose better frames to label than the other exploration policies at an equal label
budget? The paper's comparison (Tables I, II, III and V) on the built-in simulator, as two presets:
``small`` (pipelines/benchmark.yaml, two CPU cores) and ``paper`` (pipelines/benchmark_paper.yaml,
the paper's scale, for a GPU).

Every method shares one pre-trained detector, the same `train` houses for policy training and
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

from dataclasses import dataclass, field
from typing import Any

from curator.sim.catalog import EXTRA_CLASSES
from curator.studies.common import EXTRA_CLASSES_ROW, RESULTS, generated, stage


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
    publish_dir=f"{RESULTS}/benchmark",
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
        stage("pretrain", "pretrain", preset.pretrain),
        stage("pretrain_extra", "pretrain", {**preset.pretrain, "extra_classes": True}),
        stage("eval_collect", "collect", preset.eval_collect),
        stage("eval_label", "label", {"source": "simulator", "min_area": 25, "sample_frames": preset.eval_frames}, ["eval_collect"]),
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
                stages.append(stage(col, "collect", {**preset.collect, "policy": "learned"}, [policy_stage], seed))
                stages.append(stage(det, "detect", None, [col, detector], seed))
                stages.append(stage(sco, "score", None, [col, det], seed))
            sel, lab, ft = f"select_{tag}{sfx}", f"label_{tag}{sfx}", f"finetune_{tag}{sfx}"
            stages.append(stage(sel, "select", select, [sco], seed))
            stages.append(stage(lab, "label", {"source": "simulator", "min_area": 25}, [col, sel], seed))
            stages.append(stage(ft, "finetune", preset.finetune, [detector, col, lab], seed))
            models.append(ft)
            methods[ft] = label
            images.setdefault(label, []).append(sel)
            return ft

        for reward in POLICIES:
            stages.append(stage(f"policy_{reward}{sfx}", "train_policy", {**preset.policy, "reward": reward}, ["pretrain"], seed))
        hard = {"rules": ["u"], "u_threshold": 0.1, **budget_sel}
        rand = {"rules": ["random"], **budget_sel}
        # Table I
        chain("random", f"policy_random{sfx}", "pretrain", rand, "Random", "random")
        chain("coverage", f"policy_coverage{sfx}", "pretrain", rand, "Coverage (Active Neural SLAM)", "coverage")
        chain("sc", f"policy_semantic_curiosity{sfx}", "pretrain", rand, "Semantic Curiosity", "semantic_curiosity")
        ft1 = chain("eits", f"policy_eits{sfx}", "pretrain", hard, "EITS (n=1)", "eits")
        prev = ft1
        for n in (2, 3):  # progressive: retrain the policy with the latest fine-tuned detector
            stages.append(stage(f"policy_eits_n{n}{sfx}", "train_policy", {**preset.policy, "reward": "eits"}, [prev], seed))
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
        stages.append(stage(ev, "evaluate", {"names": {m: methods[m] for m in ["pretrain", "pretrain_extra", *models]}},
                            ["pretrain", "pretrain_extra", *models, "eval_collect", "eval_label"]))
        evaluate_inputs[seed] = [ev, *[s.replace("finetune_", "select_") for s in models]]

    stages.append(stage("report", "report", {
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
    return generated(__name__, f"preset {preset.name!r}", comment, build(preset))
