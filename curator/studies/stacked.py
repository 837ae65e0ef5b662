"""What does curator's loop buy at 150 human labels with its levers stacked? Per seed of the
selection benchmark (its pools, random and spread frames and evaluation set, cached in its
workdir): cover-first frames, each rule's labels propagated to every view of their objects, the
stacked labels (cover first + propagation + confident map labels where no person labeled, far
background ignored), a second round that detects with the stacked model and rebuilds the map,
and the map labels alone; each paired with random frames at 150 (pipelines/stacked.yaml).

Every new fine-tune leaves ``epochs`` unset: the finetune stage's rule by the frames it trains on
(propagated and map labels add frames, so those runs train more steps, as a user's would).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from curator.studies.common import RESULTS, curves_stage, generated, stage
from curator.studies.selection import SELECTION, SelectionPreset, build_selection
from curator.studies.self_training import build_self_training


@dataclass(frozen=True)
class StackedPreset:
    budget: int = 150
    min_confidence: float = 0.8
    """Map labels of 3D objects under this confidence are left out of the stacked fine-tunes."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    publish_dir: str = f"{RESULTS}/stacked"


STACKED = StackedPreset()

ROWS = {
    "random": "Random frames",
    "spread": "u > 0.1 spread over places",
    "cover": "Cover first (map objects)",
    "random_propagated": "Random frames + propagation",
    "spread_propagated": "Spread + propagation",
    "cover_propagated": "Cover first + propagation",
    "stacked": "Stacked: cover first + propagation + confident map labels, far background ignored",
    "stacked_r2": "Stacked, second round (detected and mapped again with the stacked model)",
}
MAP_ONLY = "Map labels only, far background ignored"


def build_stacked(preset: StackedPreset = STACKED, selection: SelectionPreset = SELECTION) -> dict[str, Any]:
    """The selection benchmark's shared stages; per seed the cover-first selection, the propagation
    of each rule's labels, the stacked fine-tune and its second round; per seed one evaluate paired
    with random@budget; the report."""
    base = {s["name"]: s for s in build_selection(selection)["stages"]}
    base |= {s["name"]: s for s in build_self_training(selection, budget=preset.budget)["stages"]}
    label = {"source": "simulator", "min_area": 25}
    finetune = dict(selection.finetune)  # epochs unset: the stage's rule
    stages = [base[n] for n in ("pretrain", "eval_collect", "eval_label")]
    evaluations, seeds, frames = [], [], {}
    b = preset.budget
    for seed in preset.seeds:
        pool, sfx = f"pool_s{seed}", f"{b}_s{seed}"
        pseudo = f"pseudo_{pool}"
        stages += [base[pool], base[f"{pool}_detect"], base[f"{pool}_score"], base[pseudo]]
        for rule in ("random", "spread"):
            stages += [base[f"select_{rule}_{sfx}"], base[f"label_{rule}_{sfx}"], base[f"finetune_{rule}_{sfx}"]]
        cover = {"rules": ["u"], "u_threshold": selection.delta, "budget": b, "min_frame_gap": selection.min_frame_gap,
                 "cover": True}
        stages.append(stage(f"select_cover_{sfx}", "select", cover, [f"{pool}_score", pseudo], seed))
        stages.append(stage(f"label_cover_{sfx}", "label", label, [pool, f"select_cover_{sfx}"], seed))
        stages.append(stage(f"finetune_cover_{sfx}", "finetune", dict(finetune), ["pretrain", pool, f"label_cover_{sfx}"], seed))
        names = {"pretrain": "Pre-trained", f"finetune_random_{sfx}": f"random@{b}", f"finetune_spread_{sfx}": f"spread@{b}",
                 f"finetune_cover_{sfx}": f"cover@{b}"}
        for rule in ("random", "spread", "cover"):
            prop = f"propagate_{rule}_{sfx}"
            if rule != "random":
                stages.append(stage(prop, "propagate", None, [pool, f"label_{rule}_{sfx}"], seed))
            else:
                stages.append(base[prop])
            ft = f"finetune_{rule}_propagated_{sfx}"
            stages.append(stage(ft, "finetune", dict(finetune), ["pretrain", pool, f"label_{rule}_{sfx}", prop], seed))
            names[ft] = f"{rule}_propagated@{b}"
        stacked = {**finetune, "stack": True, "min_confidence": preset.min_confidence, "unlabeled_pixels": "ignore"}
        human = [f"label_cover_{sfx}", f"propagate_cover_{sfx}"]
        stages.append(stage(f"finetune_stacked_{sfx}", "finetune", stacked, ["pretrain", pool, *human, pseudo], seed))
        names[f"finetune_stacked_{sfx}"] = f"stacked@{b}"
        # the second round: detect with the stacked model, rebuild the map, map labels again, fine-tune on from round 1
        r2 = f"{pool}_r2"
        stages.append(stage(f"{r2}_detect", "detect", None, [pool, f"finetune_stacked_{sfx}"], seed))
        stages.append(stage(f"{r2}_score", "score", None, [pool, f"{r2}_detect"], seed))
        stages.append(stage(f"pseudo_{r2}", "pseudo_label", None, [pool, f"{r2}_detect", f"{r2}_score"], seed))
        stages.append(stage(f"finetune_stacked_r2_{sfx}", "finetune", stacked,
                            [f"finetune_stacked_{sfx}", pool, *human, f"pseudo_{r2}"], seed))
        names[f"finetune_stacked_r2_{sfx}"] = f"stacked_r2@{b}"
        stages.append(base[f"finetune_map_ignore_s{seed}"])
        names[f"finetune_map_ignore_s{seed}"] = MAP_ONLY
        for rule in ("random", "spread", "cover"):
            for key in (rule, f"{rule}_propagated"):
                frames.setdefault(f"{key}@{b}", []).append(f"select_{rule}_{sfx}")
        for key in ("stacked", "stacked_r2"):
            frames.setdefault(f"{key}@{b}", []).append(f"select_cover_{sfx}")
        ev = f"evaluate_stacked_s{seed}"
        stages.append(stage(ev, "evaluate", {"names": names, "reference": f"random@{b}", "resamples": selection.resamples},
                            [*names, "eval_collect", "eval_label"], seed))
        evaluations.append(ev)
        seeds.append(seed)
    map_labels = {f"pseudo_pool_s{seed}{r}": seed for seed in preset.seeds for r in ("", "_r2")}
    report = {"title": f"curator's levers at {b} human labels, alone and stacked",
              "map_labels": map_labels, "map_min_confidence": preset.min_confidence,
              "evaluations": evaluations, "evaluation_seeds": seeds, "rules": ROWS, "budgets": [b],
              "no_budget": [MAP_ONLY], "frames": frames, "paper_rule": None, "own_rule": None, "files_prefix": "stacked"}
    out = curves_stage("stacked_report", report, evaluations, frames, preset.publish_dir)
    out["inputs"] = [*out["inputs"], *map_labels]
    stages.append(out)
    return {"workdir": selection.workdir, "seed": 0, "settings": dict(selection.settings), "stages": stages}


def render_stacked(preset: StackedPreset = STACKED) -> str:
    comment = (
        f"# curator's levers at {preset.budget} human labels, alone and stacked, per seed of the selection benchmark "
        f"({', '.join(map(str, preset.seeds))}),\n"
        "# sharing runs/selection with pipelines/selection.yaml and self_training.yaml (their stages are cached there).\n"
        "# Rows, each paired with random frames at the same budget and seed:\n"
        + "".join(f"#   {k:<18} {v}\n" for k, v in ROWS.items())
        + f"#   {'map only':<18} {MAP_ONLY}\n#\n#   curator run pipelines/stacked.yaml\n#\n"
    )
    return generated(__name__, "StackedPreset", comment, build_stacked(preset))
