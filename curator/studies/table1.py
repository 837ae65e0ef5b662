"""Do the shipped exploration policies' walks give better labels than random long-term goals? The
paper's Table I from the policies that ship with curator: each method's walks in a seed's `train`
houses, 150 labels, one fine-tune, paired with Random per seed on the selection benchmark's
evaluation set; its last stage compares how the policies walked (pipelines/table1.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from curator.studies.common import EXTRA_CLASSES_ROW, RESULTS, generated, label_rules, stage
from curator.studies.exploration import EXPLORATION
from curator.studies.selection import SELECTION, SelectionPreset, build_selection, selection_epochs
from curator.studies.shipped_exploration import SHIPPED_EXPLORATION, SHIPPED_NAMES_SHOWN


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
    epochs = selection_epochs(selection, preset.budget)
    stages: list[dict] = [base["pretrain"], stage("pretrain_extra", "pretrain", {"extra_classes": True}),
                          base["eval_collect"], base["eval_label"],
                          stage("policy_random", "train_policy", {**EXPLORATION.policy, "reward": "random", "env_steps": 1})]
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
                stages.append(stage(col, "collect", {**pool, **policy}, ["policy_random"] if walker == "random" else None, seed))
                stages.append(stage(f"{col}_detect", "detect", None, [col, "pretrain"], seed))
                stages.append(stage(f"{col}_score", "score", None, [col, f"{col}_detect"], seed))
            tag = f"t1_{key}_s{seed}"
            stages.append(stage(f"select_{tag}", "select", {**rules[rule][1], "budget": preset.budget,
                                                            "min_frame_gap": selection.min_frame_gap}, [f"{col}_score"], seed))
            stages.append(stage(f"label_{tag}", "label", label, [col, f"select_{tag}"], seed))
            stages.append(stage(f"finetune_{tag}", "finetune", {**selection.finetune, "epochs": epochs},
                                ["pretrain", col, f"label_{tag}"], seed))
            names[f"finetune_{tag}"] = row
            images.setdefault(row, []).append(f"select_{tag}")
        ev = f"evaluate_t1_s{seed}"
        stages.append(stage(ev, "evaluate", {"names": names, "reference": f"finetune_t1_random_s{seed}",
                                             "resamples": selection.resamples},
                             [*names, "eval_collect", "eval_label"], seed))
        evaluations += [ev, *[f"select_t1_{k}_s{seed}" for k, _, _ in preset.methods]]
    goals_note = f", {RANDOM_GOALS_ROW} random navigable goals (the demo's walker)" if preset.random_goals_row else ""
    rows = [EXTRA_CLASSES_ROW, "Pre-trained", *([RANDOM_GOALS_ROW] if preset.random_goals_row else []),
            *[r for _, r, _ in preset.methods]]
    stages.append(stage("report_table1", "report", {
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
        "publish_dir": f"{RESULTS}/table1",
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
    return stage("compare_t1_walks", "compare_exploration", {
        "title": "How the shipped policies walked Table I's train houses",
        "policies": rows, "thresholds": list(SHIPPED_EXPLORATION.thresholds), "reference": "Random", "collects": collects,
        "publish_dir": f"{RESULTS}/table1", "files_prefix": "walks_",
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
    return generated(__name__, "TableOnePreset", comment, build_table_one(preset))
