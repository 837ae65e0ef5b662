"""Label-efficiency curves: the paired statistics on hand-computed numbers, the report on a toy
table, and the tiny preset of pipelines/label_efficiency_tiny.yaml end to end."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pandas as pd
import pytest

from curator.categories import CATEGORIES
from curator.pipeline.config import Settings
from curator.pipeline.context import InputStage, StageContext
from curator.pipeline.manifest import read_manifest
from curator.stages import label_efficiency as le
from curator.store.schemas import METRICS, SELECTIONS
from curator.evaluation.curves import labels_needed, paired_differences, standard_error
from curator.evaluation.curves_report import map_labels_table
from support.images import assert_figure
from support.labeling import write_stage
from support.pipelines import run_pipeline, write_table_stage

REPO = Path(__file__).resolve().parent.parent


def test_paired_differences_by_hand():
    points = pd.DataFrame({
        "rule": ["random"] * 3 + ["u"] * 3,
        "budget": [50] * 6,
        "seed": [0, 1, 2] * 2,
        "ap50": [20.0, 22.0, 24.0, 23.0, 26.0, 26.0],
    })
    stats = paired_differences(points, "random").set_index("rule")
    # differences 3, 4, 2: mean 3, sample std 1, se 1/sqrt(3)
    assert stats.loc["u", "diff_mean"] == pytest.approx(3.0)
    assert stats.loc["u", "diff_se"] == pytest.approx(1 / math.sqrt(3))
    assert stats.loc["u", "ap50_mean"] == pytest.approx(25.0)
    assert stats.loc["u", "ap50_se"] == pytest.approx(standard_error([23.0, 26.0, 26.0]))
    assert stats.loc["random", "diff_mean"] == 0.0 and stats.loc["u", "paired_seeds"] == 3
    # unpaired (the SE of each curve: 2/sqrt(3) and sqrt(3)/sqrt(3)) would be larger than the paired SE
    assert stats.loc["random", "ap50_se"] == pytest.approx(2 / math.sqrt(3))


def test_labels_needed_interpolates_in_log_budget():
    assert labels_needed([25, 50, 100], [10.0, 20.0, 30.0], 25.0) == pytest.approx(math.sqrt(50 * 100))
    assert labels_needed([100, 25, 50], [30.0, 10.0, 20.0], 25.0) == pytest.approx(math.sqrt(50 * 100))  # any order
    assert labels_needed([25, 50, 100], [10.0, 20.0, 30.0], 5.0) == 25.0
    assert labels_needed([25, 50, 100], [10.0, 20.0, 30.0], 40.0) == math.inf
    assert labels_needed([25, 50], [10.0, 20.0], 20.0) == pytest.approx(50.0)


def _metrics(models: dict[str, float]) -> list[dict]:
    rows = [{"model": m, "task": t, "category": "average", "ap50": ap - (2 if t == "segm" else 0), "n_images": 10}
            for m, ap in models.items() for t in ("bbox", "segm")]
    # the pre-trained model's per-category rows: no toilet in the evaluation set (NaN)
    return rows + [{"model": "Pre-trained", "task": "bbox", "category": c, "ap50": math.nan if c == "toilet" else 10.0,
                    "n_images": 10} for c in CATEGORIES]


def _selections(n: int) -> list[dict]:
    return [{"scene_id": "s", "episode_index": 0, "frame_index": i, "rule": "r", "score": 1.0, "rank": i} for i in range(n)]


def _toy_curves(work: Path) -> tuple[list[str], dict[str, list[str]]]:
    """Three seeds' evaluate and select stages: random gains slowly, u faster, spread fastest."""
    curves = {"random": {10: 11.0, 20: 12.0, 40: 14.0}, "u": {10: 12.0, 20: 13.0, 40: 16.0},
              "spread": {10: 14.0, 20: 16.0, 40: 18.0}}
    evaluations, frames = [], {}
    for seed, noise in enumerate((0.0, 0.5, -0.3)):
        models = {"Pre-trained": 10.0, "u > 0.1, all": 15.0 + noise}
        for rule, points in curves.items():
            for budget, ap in points.items():
                models[f"{rule}@{budget}"] = ap + noise + (0.2 * seed if rule != "random" else 0.0)
                sel = f"select_{rule}_{budget}_s{seed}"
                write_table_stage(work, sel, "select", SELECTIONS, _selections(budget))
                frames.setdefault(f"{rule}@{budget}", []).append(sel)
        sel = f"select_all_s{seed}"
        write_table_stage(work, sel, "select", SELECTIONS, _selections(70))
        frames.setdefault("u > 0.1, all", []).append(sel)
        write_table_stage(work, f"evaluate_s{seed}", "evaluate", METRICS, _metrics(models))
        evaluations.append(f"evaluate_s{seed}")
    return evaluations, frames


def _curves_ctx(work: Path, names: list[str]) -> StageContext:
    (work / "curves").mkdir()
    return StageContext(stage_name="curves", stage_type="label_efficiency", stage_dir=work / "curves", workdir=work, seed=0,
                        settings=Settings(), outputs=(), cache_key="abc",
                        inputs={n: InputStage(n, work / n, read_manifest(work / n)) for n in names})


def test_report_on_a_toy_table(tmp_path):
    """Random gains slowly, u faster, spread fastest: the tables, the labels needed, the targets."""
    work = tmp_path / "work"
    evaluations, frames = _toy_curves(work)
    params = le.LabelEfficiencyParams(
        evaluations=evaluations, budgets=[10, 20, 40], no_budget=["u > 0.1, all"], frames=frames,
        rules={"random": "Random frames", "u": "u > 0.1", "spread": "Spread"}, publish_dir=str(tmp_path / "pub"))
    names = [*evaluations, *[s for sels in frames.values() for s in sels]]
    summary = le.label_efficiency(_curves_ctx(work, names), params)
    text = (tmp_path / "pub" / "label_efficiency.md").read_text()
    csv = pd.read_csv(tmp_path / "pub" / "label_efficiency.csv")
    assert len(csv) == 3 * (1 + 1 + 9) and set(csv.kind) == {"pretrained", "no_budget", "budget"}
    assert set(csv[csv.model == "spread@20"].frames) == {20}
    # figsize (7, 4.5) at 110 dpi; the rules' curves with error bars, far more colour than their legend alone
    assert_figure(tmp_path / "pub" / "label_efficiency.png", 770, 495, min_data_pixels=2000)
    # random's mean at 40 is 14.07: u crosses it between 20 (13.27) and 40, spread is above it at 10 already
    assert summary["labels_needed"]["random"] == pytest.approx(40.0, abs=0.5)
    assert 20 < summary["labels_needed"]["u"] < 40 and summary["labels_needed"]["spread"] == 10.0
    # u vs random: differences 1.0, 1.2, 1.4 at 10 and 20 labels (mean 1.2, SE 0.2/sqrt(3)), 2.0-2.4 at 40
    assert "| u > 0.1 | 1.20 ± 0.12 | 1.20 ± 0.12 | 2.20 ± 0.12 |" in text
    assert "| Random frames | 40 |\n| u > 0.1 | 24 |\n| Spread | 10 |" in text
    assert "Curves separate at 20 labels" in text and "best Spread +4.20 ± 0.12 — yes" in text
    assert "Label efficiency ≥ 2× (a rule reaches the AP50 of Random frames at 40 labels with ≤ 20): best Spread needs 10 — yes" in text
    assert "never worse by more than 2 SE — yes; better by more than 2 SE at one budget or more — yes" in text
    assert "| u > 0.1, all | 70 | 15.07 ± 0.23 |" in text
    assert "The evaluation set lacks toilet: its average is over chair, couch, potted_plant, bed, tv only." in text


def test_run_notes_enter_the_report_and_its_cache_key_and_the_stamp_names_the_measured_commits(tmp_path):
    from support.reports import set_commit, stage_key

    work = tmp_path / "work"
    evaluations, frames = _toy_curves(work)
    names = [*evaluations, *[s for sels in frames.values() for s in sels]]
    for name in names:
        set_commit(work / name, "abc1234")
    set_commit(work / evaluations[2], "def5678-dirty")
    notes = tmp_path / "notes.md"
    notes.write_text("Seed 1's pool was walked twice.\n")
    params = {"evaluations": evaluations, "budgets": [10, 20, 40], "frames": frames, "files_prefix": "curves",
              "rules": {"random": "Random frames", "u": "u > 0.1", "spread": "Spread"}, "run_notes": str(notes)}
    le.label_efficiency(_curves_ctx(work, names), le.LabelEfficiencyParams(**params))
    text = (work / "curves" / "curves.md").read_text()
    assert text.endswith("![AP50 against labeled frames](curves.png)\n\n## Notes\n\nSeed 1's pool was walked twice.\n")
    assert "; measured by stages run at commits `abc1234`, `def5678-dirty`, 3 seed(s);" in text.splitlines()[2]
    before = stage_key("label_efficiency", params, names, work)
    notes.write_text("Seed 1's pool was walked once.\n")
    assert stage_key("label_efficiency", params, names, work) != before
    missing = {**params, "run_notes": str(tmp_path / "absent.md")}
    with pytest.raises(FileNotFoundError, match="run_notes: no notes file at"):
        le.label_efficiency(_fresh(work, names), le.LabelEfficiencyParams(**missing))


def _quality(floors_pr: dict[float, tuple[float | None, float, int]]) -> list[dict]:
    return [{"min_confidence": f, "labels": n, "truth": 100, "precision": p, "recall": r} for f, (p, r, n) in floors_pr.items()]


def test_the_map_labels_table_reads_each_pseudo_label_stage_and_judges_the_kept_floor(tmp_path):
    from curator.pipeline.manifest import write_manifest
    from curator.store.schemas import LABELS

    work = tmp_path / "work"
    evaluations, frames = _toy_curves(work)
    good = {0.7: (0.7, 0.5, 900), 0.8: (0.85, 0.45, 600), 0.9: (0.95, 0.2, 100)}
    poor = {0.7: (0.6, 0.4, 800), 0.8: (0.81, 0.3, 300), 0.9: (None, 0.0, 0)}
    for name, quality in (("pseudo_s0", good), ("pseudo_s1", poor)):
        d = write_table_stage(work, name, "pseudo_label", LABELS, [])
        manifest = read_manifest(d)
        manifest.summary = {"quality_by_confidence": _quality(quality)}
        write_manifest(d, manifest)
    names = [*evaluations, *[s for sels in frames.values() for s in sels], "pseudo_s0", "pseudo_s1"]
    params = {"evaluations": evaluations, "budgets": [10, 20, 40], "frames": frames,
              "rules": {"random": "Random frames", "u": "u > 0.1", "spread": "Spread"},
              "map_labels": {"pseudo_s0": 0, "pseudo_s1": 1}, "map_min_confidence": 0.8}
    le.label_efficiency(_curves_ctx(work, names), le.LabelEfficiencyParams(**params))
    text = (work / "curves" / "label_efficiency.md").read_text()
    assert "| stage | seed | ≥ 0.7 | ≥ 0.8 | ≥ 0.9 |" in text
    assert "| pseudo_s0 | 0 | 0.7 / 0.5 (900) | 0.85 / 0.45 (600) | 0.95 / 0.2 (100) |" in text
    assert "| pseudo_s1 | 1 | 0.6 / 0.4 (800) | 0.81 / 0.3 (300) | - / 0.0 (0) |" in text
    # seed 1's recall at 0.8 is under 0.4: the target is not met
    assert "(confidence ≥ 0.8): precision ≥ 0.8 at recall ≥ 0.4 in every stage: 0.85 at 0.45, 0.81 at 0.3 — not met" in text
    assert map_labels_table([{"stage": "p", "seed": 0}], 0.8) == ""  # no ground truth: no section


def _fresh(work: Path, names: list[str]) -> StageContext:
    shutil.rmtree(work / "curves")
    return _curves_ctx(work, names)


def test_tiny_preset_end_to_end(tmp_path):
    """pipelines/label_efficiency_tiny.yaml from an empty workdir: every rule, budget and seed."""
    spec_path = REPO / "pipelines" / "label_efficiency_tiny.yaml"
    import yaml

    spec = yaml.safe_load(spec_path.read_text())
    spec["workdir"] = str(tmp_path / "work")
    spec["settings"]["device"] = "cpu"
    run_pipeline(spec, tmp_path)
    out = tmp_path / "work" / "label_efficiency"
    csv = pd.read_csv(out / "label_efficiency.csv")
    assert set(csv[csv.kind == "budget"].rule) == {"random", "u", "entropy", "margin", "least_confidence", "disagreement", "spread"}
    assert sorted(csv.seed.unique()) == [0, 1, 2]
    assert "### Targets, as measured" in (out / "label_efficiency.md").read_text()
    shutil.rmtree(tmp_path / "work")


def test_several_evaluations_per_seed_merge_into_one_seed(tmp_path):
    """One evaluate per (budget, seed), as pipelines/selection.yaml has: the same statistics as one per seed."""
    work = tmp_path / "work"
    evaluations, seeds, frames = [], [], {}
    for seed, noise in enumerate((0.0, 1.0, -0.5)):
        for budget in (10, 40):
            models = {"Pre-trained": 10.0, f"random@{budget}": 12.0 + budget / 10 + noise,
                      f"u@{budget}": 13.0 + budget / 10 + noise + 0.1 * seed}
            name = f"evaluate_b{budget}_s{seed}"
            diffs = [{"model": f"u@{budget}", "reference": f"random@{budget}", "task": "bbox", "category": "average",
                      "diff": 1.0 + 0.1 * seed, "se": 0.4, "low": 0.2, "high": 1.9, "unit": "episode", "n_units": 20,
                      "resamples": 1000}]
            write_stage(work, name, "evaluate", {"metrics": _metrics(models), "ap50_differences": diffs})
            evaluations.append(name)
            seeds.append(seed)
            for rule in ("random", "u"):
                sel = f"select_{rule}_{budget}_s{seed}"
                write_table_stage(work, sel, "select", SELECTIONS, _selections(budget))
                frames.setdefault(f"{rule}@{budget}", []).append(sel)
    params = le.LabelEfficiencyParams(evaluations=evaluations, evaluation_seeds=seeds, budgets=[10, 40], frames=frames,
                                      rules={"random": "Random frames", "u": "u > 0.1"}, files_prefix="selection")
    names = [*evaluations, *[s for sels in frames.values() for s in sels]]
    (work / "sel").mkdir()
    ctx = StageContext(stage_name="sel", stage_type="label_efficiency", stage_dir=work / "sel", workdir=work, seed=0,
                       settings=Settings(), outputs=(), cache_key="abc",
                       inputs={n: InputStage(n, work / n, read_manifest(work / n)) for n in names})
    summary = le.label_efficiency(ctx, params)
    assert summary["seeds"] == 3
    csv = pd.read_csv(work / "sel" / "selection.csv")
    assert len(csv) == 3 * (1 + 4)  # the pre-trained row once per seed, not once per evaluation
    text = (work / "sel" / "selection.md").read_text()
    assert "3 seed(s)" in text and "| u > 0.1 | 1.10 ± 0.06 | 1.10 ± 0.06 |" in text and "(selection.png)" in text
    assert "| Random frames | 0.76 | 0.76 |" in text  # SD over seeds of 12+b/10 + (0, 1, -0.5)
    assert "(20 episodes, 1000 resamples)" in text and "| 2 | +1.20 ± 0.40 [+0.20, +1.90] | +1.20 ± 0.40 [+0.20, +1.90] |" in text
    with pytest.raises(ValueError, match="evaluation_seeds has 2 entries for 6 evaluations"):
        le.LabelEfficiencyParams(evaluations=evaluations, evaluation_seeds=[0, 1], budgets=[10], rules={"random": "R"}).seed_of()


def test_selection_preset_draws_houses_per_seed_and_evaluates_each_budget_against_random():
    from curator.studies.selection import SELECTION, build_selection

    spec = build_selection(SELECTION)
    stages = {s["name"]: s for s in spec["stages"]}
    firsts = {stages[f"pool_s{s}"]["params"]["first_scene"] for s in SELECTION.seeds}
    assert len(firsts) == len(SELECTION.seeds) >= 5  # every seed walks its own houses
    assert stages["eval_label"]["params"]["min_instances_per_class"] >= 30
    ev = stages["evaluate_b150_s3"]
    assert ev["params"]["reference"] == "random@150" and ev["seed"] == 3
    assert set(ev["params"]["names"].values()) == {"Pre-trained", "random@150", "u@150", "spread@150"}
    assert stages["finetune_u_150_s3"]["params"]["epochs"] == 40 and stages["finetune_u_50_s3"]["params"]["epochs"] == 120
    report = stages["selection_report"]["params"]
    assert report["evaluation_seeds"].count(3) == len(SELECTION.budgets) and report["files_prefix"] == "selection"


def test_self_training_and_stability_presets_share_the_selection_benchmarks_stages():
    from curator.studies.finetune_stability import build_finetune_stability
    from curator.studies.selection import SELECTION, build_selection
    from curator.studies.self_training import MAP_IGNORE_ROW, build_self_training

    selection = {s["name"]: s for s in build_selection(SELECTION)["stages"]}
    for spec in (build_self_training(), build_finetune_stability()):
        assert spec["workdir"] == SELECTION.workdir
        for s in spec["stages"]:
            if s["name"] in selection:  # the same definition, so the same cache key: run once, shared
                assert s == selection[s["name"]], s["name"]
    self_training = {s["name"]: s for s in build_self_training()["stages"]}
    assert self_training["finetune_propagated_150_s2"]["inputs"] == ["pretrain", "pool_s2", "label_random_150_s2",
                                                                     "propagate_random_150_s2"]
    assert self_training["finetune_map_s2"]["inputs"] == ["pretrain", "pool_s2", "pseudo_pool_s2"]
    assert set(self_training["evaluate_self_s2"]["params"]["names"].values()) == {
        "Pre-trained", "Map labels only", "random@150", "propagated@150", "random@300", MAP_IGNORE_ROW, "propagated_ignore@150"}
    # the ignore arms differ from their twins in the loss only
    for twin in ("finetune_map_s2", "finetune_propagated_150_s2"):
        ignore = self_training[twin.replace("map_", "map_ignore_").replace("propagated_", "propagated_ignore_")]
        assert ignore["inputs"] == self_training[twin]["inputs"]
        assert ignore["params"] == {**self_training[twin]["params"], "unlabeled_pixels": "ignore"}
    stability = {s["name"]: s for s in build_finetune_stability()["stages"]}
    seeds = {s["seed"] for n, s in stability.items() if n.startswith("finetune_")}
    finetunes = [s for n, s in stability.items() if n.startswith("finetune_")]
    # three seeds keep the last weights (ema_decay 0), three the stage's default average (unset)
    assert seeds == {0, 100, 101} and [s["params"].get("ema_decay") for s in finetunes] == [0.0] * 3 + [None] * 3


def test_a_pair_two_evaluations_of_a_seed_both_score_counts_once(tmp_path):
    """The regime's u@2400 against random@2400 is in its 2,400-label cell and in its EITS arm: one row per seed."""
    work = tmp_path / "work"
    pair = {"model": "u@2400", "reference": "random@2400", "task": "bbox", "category": "average", "diff": -0.2,
            "se": 1.05, "low": -2.3, "high": 1.7, "unit": "episode", "n_units": 40, "resamples": 1000}
    eits = {**pair, "model": "eits_u@2400", "diff": -3.0}
    write_stage(work, "evaluate_b2400_s0", "evaluate", {"metrics": _metrics({"random@2400": 34.5}), "ap50_differences": [pair]})
    write_stage(work, "evaluate_eits_s0", "evaluate", {"metrics": _metrics({"random@2400": 34.5}), "ap50_differences": [pair, eits]})
    names = ["evaluate_b2400_s0", "evaluate_eits_s0"]
    params = le.LabelEfficiencyParams(evaluations=names, evaluation_seeds=[0, 0], budgets=[2400], rules={"random": "R"})
    ctx = StageContext(stage_name="r", stage_type="label_efficiency", stage_dir=work / "r", workdir=work, seed=0,
                       settings=Settings(), outputs=(), cache_key="abc",
                       inputs={n: InputStage(n, work / n, read_manifest(work / n)) for n in names})
    rows = le.bootstrap_differences(ctx, params)
    assert sorted(rows.model) == ["eits_u@2400", "u@2400"] and set(rows.seed) == {0}
