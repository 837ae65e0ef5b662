"""Which frames should be labeled? Every selection rule against random frames at equal labels, over
seeds that each walk their own `train` houses, on one class-balanced `test`-house evaluation set
(pipelines/selection.yaml). Its workdir is shared with the Table I, fine-tune stability and
self-training studies, which reuse its stages."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from curator.studies.common import RESULTS, curves_stage, generated, label_rules, stage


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
    publish_dir=f"{RESULTS}/selection",
    comment="two CPU cores: about 13 minutes per seed and budget 150 (3 fine-tunes), 3 hours in all; resumable, "
            "and each (budget, seed) evaluates on its own, so `--to evaluate_b150_s0` runs one cell",
)


def selection_epochs(preset: SelectionPreset, budget: int) -> int:
    return max(preset.min_epochs, min(preset.max_epochs, round(preset.images_per_finetune / budget)))


def build_selection(preset: SelectionPreset = SELECTION) -> dict[str, Any]:
    """pretrain and one class-balanced evaluation set; per seed a pool (collect -> detect -> score
    in that seed's houses); per seed, budget and rule: select -> label -> finetune; per seed and
    budget one evaluate (random frames the reference); then the report over seeds."""
    label = {"source": "simulator", "min_area": 25}
    stages: list[dict] = [
        stage("pretrain", "pretrain", {}),
        stage("eval_collect", "collect", preset.eval_collect),
        stage("eval_label", "label", {**label, "sample_frames": preset.eval_frames,
                                      "min_instances_per_class": preset.eval_min_per_class}, ["eval_collect"]),
    ]
    rules = label_rules(preset.delta)
    evaluations, evaluation_seeds, frames = [], [], {}
    for seed in preset.seeds:
        pool = f"pool_s{seed}"
        stages.append(stage(pool, "collect", {**preset.pool, "first_scene": preset.houses_per_seed * seed}, None, seed))
        stages.append(stage(f"{pool}_detect", "detect", None, [pool, "pretrain"], seed))
        stages.append(stage(f"{pool}_score", "score", None, [pool, f"{pool}_detect"], seed))
        for budget in preset.budgets:
            names = {"pretrain": "Pre-trained"}
            for rule in preset.rules:
                tag = f"{rule}_{budget}_s{seed}"
                select = {**rules[rule][1], "budget": budget, "min_frame_gap": preset.min_frame_gap}
                stages.append(stage(f"select_{tag}", "select", select, [f"{pool}_score"], seed))
                stages.append(stage(f"label_{tag}", "label", label, [pool, f"select_{tag}"], seed))
                stages.append(stage(f"finetune_{tag}", "finetune", {**preset.finetune, "epochs": selection_epochs(preset, budget)},
                                    ["pretrain", pool, f"label_{tag}"], seed))
                names[f"finetune_{tag}"] = f"{rule}@{budget}"
                frames.setdefault(f"{rule}@{budget}", []).append(f"select_{tag}")
            ev = f"evaluate_b{budget}_s{seed}"
            stages.append(stage(ev, "evaluate", {"names": names, "reference": f"random@{budget}", "resamples": preset.resamples},
                                ["pretrain", *[n for n in names if n != "pretrain"], "eval_collect", "eval_label"], seed))
            evaluations.append(ev)
            evaluation_seeds.append(seed)
    report: dict[str, Any] = {
        "title": f"Selection benchmark: every rule against random frames at equal labels (preset {preset.name})",
        "evaluations": evaluations, "evaluation_seeds": evaluation_seeds,
        "rules": {k: rules[k][0] for k in preset.rules}, "budgets": list(preset.budgets), "frames": frames,
        "files_prefix": "selection",
    }
    stages.append(curves_stage("selection_report", report, evaluations, frames, preset.publish_dir))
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
    return generated(__name__, f"SelectionPreset {preset.name!r}", comment, build_selection(preset))
