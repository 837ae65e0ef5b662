"""What does a label buy? AP50 against the number of labeled frames (25 to 400) for seven selection
rules on one pool of walks, each paired with random frames at the same budget and seed
(pipelines/label_efficiency.yaml; label_efficiency_tiny.yaml runs it at toy sizes for CI)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from curator.studies.common import RESULTS, curves_stage, generated, label_rules, stage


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
    publish_dir=f"{RESULTS}/label_efficiency",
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


def build_label_efficiency(preset: LabelEfficiencyPreset = LABEL_EFFICIENCY) -> dict[str, Any]:
    """pretrain, one pool (collect -> detect -> score) and one evaluation set; per seed, rule and
    budget: select -> label -> finetune; per seed one evaluate; then the label_efficiency report."""
    label = {"source": "simulator", "min_area": 25}
    stages: list[dict] = [
        stage("pretrain", "pretrain", preset.pretrain),
        stage("pool", "collect", preset.pool),
        stage("pool_detect", "detect", None, ["pool", "pretrain"]),
        stage("pool_score", "score", None, ["pool", "pool_detect"]),
        stage("eval_collect", "collect", preset.eval_collect),
        stage("eval_label", "label", {**label, "sample_frames": preset.eval_frames}, ["eval_collect"]),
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
            stages.append(stage(sel, "select", select, ["pool_score"], seed))
            stages.append(stage(lab, "label", label, ["pool", sel], seed))
            stages.append(stage(ft, "finetune", {**preset.finetune, "epochs": epochs}, ["pretrain", "pool", lab], seed))
            names[ft] = model
            frames.setdefault(model, []).append(sel)
        ev = f"evaluate_s{seed}"
        stages.append(stage(ev, "evaluate", {"names": names}, ["pretrain", *[n for n in names if n != "pretrain"],
                                                                 "eval_collect", "eval_label"]))
        evaluations.append(ev)
    report: dict[str, Any] = {
        "title": f"What a label buys: AP50 against labeled frames (preset {preset.name})",
        "evaluations": evaluations, "rules": {k: v[0] for k, v in rules.items()}, "budgets": list(preset.budgets),
        "no_budget": no_budget, "frames": frames,
    }
    stages.append(curves_stage("label_efficiency", report, evaluations, frames, preset.publish_dir))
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
    return generated(__name__, f"LabelEfficiencyPreset {preset.name!r}", comment, build_label_efficiency(preset))
