"""Can labels from the 3D map stand in for human labels? Map labels alone (0 human labels), random
human labels, the same spread to every view of their objects, and twice the human labels, per
seed of the selection benchmark (pipelines/self_training.yaml)."""

from __future__ import annotations

from typing import Any

from curator.studies.common import RESULTS, curves_stage, generated, stage
from curator.studies.selection import SELECTION, SelectionPreset, build_selection


MAP_IGNORE_ROW = "Map labels only, far background ignored"


def build_self_training(preset: SelectionPreset = SELECTION, budget: int = 150, map_epochs: int = 12,
                        propagated_epochs: int = 7, publish_dir: str | None = f"{RESULTS}/self_training") -> dict[str, Any]:
    """Labels from the map against human labels, in the selection benchmark's workdir (its pools,
    random frames and evaluation set are shared and cached): per seed, map labels alone (0 human
    labels), ``budget`` random human labels, the same plus propagation to every view, and random
    2 x ``budget``; each fine-tune sees about the same number of labeled-frame presentations
    (map labels cover ~480 frames of a pool, propagation ~820: ``map_epochs``, ``propagated_epochs``).
    The report goes to ``publish_dir``, not to the selection benchmark's folder."""
    base = {s["name"]: s for s in build_selection(preset)["stages"]}
    stages = [base[n] for n in ("pretrain", "eval_collect", "eval_label")]
    evaluations, seeds, frames = [], [], {}
    for seed in preset.seeds:
        pool = f"pool_s{seed}"
        stages += [base[pool], base[f"{pool}_detect"], base[f"{pool}_score"]]
        human, double = f"{budget}_s{seed}", f"{2 * budget}_s{seed}"
        for tag in (human, double):
            stages += [base[f"select_random_{tag}"], base[f"label_random_{tag}"], base[f"finetune_random_{tag}"]]
        stages.append(stage(f"pseudo_{pool}", "pseudo_label", None, [pool, f"{pool}_detect", f"{pool}_score"], seed))
        stages.append(stage(f"propagate_random_{human}", "propagate", None, [pool, f"label_random_{human}"], seed))
        ft = dict(base[f"finetune_random_{human}"]["params"])
        stages.append(stage(f"finetune_map_s{seed}", "finetune", {**ft, "epochs": map_epochs}, ["pretrain", pool, f"pseudo_{pool}"], seed))
        stages.append(stage(f"finetune_propagated_{human}", "finetune", {**ft, "epochs": propagated_epochs},
                            ["pretrain", pool, f"label_random_{human}", f"propagate_random_{human}"], seed))
        # the same two, with the far background of map / propagated frames left out of the loss
        ignore = {"unlabeled_pixels": "ignore"}
        stages.append(stage(f"finetune_map_ignore_s{seed}", "finetune", {**ft, "epochs": map_epochs, **ignore},
                            ["pretrain", pool, f"pseudo_{pool}"], seed))
        stages.append(stage(f"finetune_propagated_ignore_{human}", "finetune", {**ft, "epochs": propagated_epochs, **ignore},
                            ["pretrain", pool, f"label_random_{human}", f"propagate_random_{human}"], seed))
        names = {"pretrain": "Pre-trained", f"finetune_map_s{seed}": "Map labels only", f"finetune_random_{human}": f"random@{budget}",
                 f"finetune_propagated_{human}": f"propagated@{budget}", f"finetune_random_{double}": f"random@{2 * budget}",
                 f"finetune_map_ignore_s{seed}": MAP_IGNORE_ROW, f"finetune_propagated_ignore_{human}": f"propagated_ignore@{budget}"}
        ev = f"evaluate_self_s{seed}"
        stages.append(stage(ev, "evaluate", {"names": names, "reference": f"random@{budget}", "resamples": preset.resamples},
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
    stages.append(curves_stage("self_training_report", report, evaluations, frames, publish_dir))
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
    return generated(__name__, "build_self_training", comment, build_self_training())
