"""The regime study: its pipeline's cells, and its report (auto row, targets, fine-tune times) on a toy table."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from curator.evaluation.regime import bootstrap_se, difference_target, seeds_needed, with_auto
from curator.pipeline.config import Settings
from curator.pipeline.context import InputStage, StageContext
from curator.pipeline.manifest import read_manifest
from curator.stages import label_efficiency as le
from curator.store.schemas import SELECTIONS
from support.labeling import write_stage
from support.pipelines import write_table_stage


def test_the_regime_pipeline_leaves_epochs_to_the_finetune_stage_and_runs_cell_by_cell():
    from curator.pipeline.config import validate_pipeline
    from curator.studies.regime import REGIME, build_regime, check_epochs

    spec = build_regime(REGIME)
    stages = {s["name"]: s for s in spec["stages"]}
    finetunes = [s for s in spec["stages"] if s["type"] == "finetune"]
    assert all("epochs" not in s["params"] for s in finetunes if "two_thirds" not in s["name"])
    assert stages["finetune_two_thirds_2400_s1"]["params"]["epochs"] == check_epochs(2400) == 13
    assert stages["finetune_no_replay_150_s2"]["params"]["replay"] == 0.0
    # the checks train on the random cell's labels; the EITS arm walks the same houses with the shipped policy
    assert stages["finetune_two_thirds_150_s0"]["inputs"] == ["pretrain", "pool_s0", "label_random_150_s0"]
    eits_walk, pool = stages["eits_pool_s2"]["params"], stages["pool_s2"]["params"]
    assert eits_walk["policy"] == "eits" and {**eits_walk, "policy": "random_goal"} == pool
    assert pool["scenes"] * pool["episodes_per_scene"] * pool["steps"] >= 4 * max(REGIME.budgets)
    assert len({stages[f"pool_s{s}"]["params"]["first_scene"] for s in REGIME.seeds}) == len(REGIME.seeds)
    ev = stages["evaluate_b2400_s0"]
    assert ev["params"]["reference"] == "random@2400" and set(ev["params"]["names"].values()) == {
        "Pre-trained", "random@2400", "u@2400", "spread@2400"}
    # the no-budget row is paired with random frames at the largest budget
    every = stages["evaluate_all_s1"]["params"]
    assert every["reference"] == "random@2400" and set(every["names"].values()) == {"u > 0.1, all", "random@2400"}

    # one cell runs alone: evaluate_b2400_s0 needs nothing of another budget or seed
    pipeline = validate_pipeline(spec)
    needed, todo = set(), ["evaluate_b2400_s0"]
    by_name = {s.name: s for s in pipeline.stages}
    while todo:
        name = todo.pop()
        if name not in needed:
            needed.add(name)
            todo.extend(by_name[name].inputs)
    assert not {n for n in needed if n.endswith(("_s1", "_s2")) or "_150_" in n or "_600_" in n or "eits" in n}
    report = stages["regime_report"]["params"]
    assert report["targets"] == "regime" and set(report["finetunes"]) >= {"random@2400", "eits_u@2400", "u > 0.1, all"}
    assert set(stages["regime_report"]["inputs"]) >= {s["name"] for s in finetunes}


def test_seeds_needed_and_a_target_line():
    assert seeds_needed(1.0, 3, 0.5) == 12 and seeds_needed(0.4, 3, 0.5) == 3 and seeds_needed(float("nan"), 1, 0.5) is None
    line = difference_target("u − random", pd.Series([2.0, 1.0, 3.0]).to_numpy(), 1.5, 0.5)
    # mean 2, SE 1/sqrt(3) = 0.58 > 0.5: missed on its SE, and 4 seeds would do
    assert line == ("- u − random ≥ +1.5, SE ≤ 0.5: 2.00 ± 0.58 (n = 3 seeds; per seed +2.00, +1.00, +3.00) — not met; "
                    "an SE of 0.5 would need about 4 seeds at this spread")
    assert difference_target("x", pd.Series([], dtype=float).to_numpy(), 8.0, None).endswith("not measured yet")
    one = difference_target("r − pre", pd.Series([11.5]).to_numpy(), 8.0, 0.5, [1.82])
    assert one == ("- r − pre ≥ +8.0, SE ≤ 0.5: 11.50 (n = 1 seed; per seed +11.50; bootstrap SE over the evaluation episodes "
                   "1.82) — not met; one seed has no SE over seeds")


def test_bootstrap_se_counts_each_seed_once():
    # u@2400 against random@2400 is in the 2,400-label cell and in the EITS arm's evaluate stage of the same seed
    row = {"task": "bbox", "category": "average", "model": "u@2400", "reference": "random@2400"}
    boot = pd.DataFrame([{**row, "seed": 0, "se": 1.05}, {**row, "seed": 0, "se": 1.05}, {**row, "seed": 1, "se": 0.9},
                         {**row, "model": "random@2400", "reference": "u@2400", "seed": 2, "se": 0.8},
                         {**row, "task": "segm", "seed": 3, "se": 0.7}])
    assert bootstrap_se(boot, "u@2400", "random@2400") == [1.05, 0.9, 0.8]
    assert bootstrap_se(None, "u@2400", "random@2400") == []


def _metrics(models: dict[str, float]) -> list[dict]:
    return [{"model": m, "task": t, "category": "average", "ap50": ap, "n_images": 10} for m, ap in models.items()
            for t in ("bbox", "segm")]


def _diff(model: str, reference: str, diff: float, se: float) -> dict:
    return {"model": model, "reference": reference, "task": "bbox", "category": "average", "diff": diff, "se": se,
            "low": diff - 2 * se, "high": diff + 2 * se, "unit": "episode", "n_units": 40, "resamples": 1000}


def test_the_regime_report_adds_auto_checks_its_targets_and_lists_every_finetune(tmp_path):
    """Two seeds, budgets 150 and 2400: spread best at 150, u best at 2400; auto crosses at 600."""
    work = tmp_path / "work"
    evaluations, seeds, frames, finetunes = [], [], {}, {}
    for seed, noise in enumerate((0.0, 1.0)):
        cells = {150: {"random": 20.0, "u": 20.5, "spread": 21.5}, 2400: {"random": 29.0, "u": 31.0, "spread": 30.0}}
        for budget, aps in cells.items():
            models = {"Pre-trained": 18.0 + noise, **{f"{r}@{budget}": ap + noise + 0.2 * seed * (r != "random")
                                                       for r, ap in aps.items()}}
            diffs = [_diff(f"{r}@{budget}", f"random@{budget}", models[f"{r}@{budget}"] - models[f"random@{budget}"], 0.8)
                     for r in aps]
            name = f"evaluate_b{budget}_s{seed}"
            write_stage(work, name, "evaluate", {"metrics": _metrics(models), "ap50_differences": diffs})
            evaluations.append(name)
            seeds.append(seed)
            for rule in aps:
                sel, ft = f"select_{rule}_{budget}_s{seed}", f"finetune_{rule}_{budget}_s{seed}"
                write_table_stage(work, sel, "select", SELECTIONS, [
                    {"scene_id": "s", "episode_index": 0, "frame_index": i, "rule": "r", "score": 1.0, "rank": i} for i in range(budget)])
                frames.setdefault(f"{rule}@{budget}", []).append(sel)
                write_stage(work, ft, "finetune", summary={"epochs_run": 40 if budget == 150 else 10, "steps": 750 if budget == 150 else 3000,
                                                          "labeled_frames": budget})
                finetunes.setdefault(f"{rule}@{budget}", []).append(ft)
        name = f"evaluate_checks_b150_s{seed}"
        write_stage(work, name, "evaluate", {
            "metrics": _metrics({"random@150": 20.0 + noise, "two_thirds@150": 19.7 + noise}),
            "ap50_differences": [_diff("two_thirds@150", "random@150", -0.3, 0.9 if seed == 0 else 0.2)]})
        evaluations.append(name)
        seeds.append(seed)
    params = le.LabelEfficiencyParams(
        evaluations=evaluations, evaluation_seeds=seeds, budgets=[150, 2400], frames=frames, finetunes=finetunes,
        rules={"random": "Random frames", "u": "u best first", "spread": "Spread", "two_thirds": "2/3 of the steps"},
        targets="regime", auto_cover_below=600, files_prefix="regime")
    names = [*evaluations, *[s for sels in frames.values() for s in sels], *[s for fts in finetunes.values() for s in fts]]
    (work / "rep").mkdir()
    ctx = StageContext(stage_name="rep", stage_type="label_efficiency", stage_dir=work / "rep", workdir=work, seed=0,
                       settings=Settings(), outputs=(), cache_key="abc",
                       inputs={n: InputStage(n, work / n, read_manifest(work / n)) for n in names})
    le.label_efficiency(ctx, params)
    text = (work / "rep" / "regime.md").read_text()
    # auto is spread at 150 (21.5, 22.7) and u at 2400 (31.0, 32.2); random 20/21 and 29/30
    assert "| auto: spread below 600, u best first from it (same frames) | 22.10 ± 0.60 | 31.60 ± 0.60 |" in text
    assert "random@2,400 − pre-trained ≥ +8.0: 11.00 ± 0.00 (n = 2 seeds; per seed +11.00, +11.00) — met" in text
    assert ("u > 0.1 best first − random at 2,400 ≥ +1.5, SE ≤ 0.5: 2.10 ± 0.10 (n = 2 seeds; per seed +2.00, +2.20; bootstrap SE "
            "over the evaluation episodes 0.80, 0.80) — met") in text
    assert "EITS walks + u best first − random-goal walks + random frames at 2,400 ≥ +2.0, SE ≤ 0.7: not measured yet" in text
    assert "random@600 − random@150" not in text  # no 600 budget in this toy
    assert ("Converged at 150 labels (AP50 at 2/3 of the steps − at the last, within 1 bootstrap SE): seed 0: -0.30 ± 0.90, "
            "seed 1: -0.30 ± 0.20 — not met") in text
    assert "auto = spread, best spread" in text and "auto = u, best u" in text and "best fixed rule at every budget measured" in text
    assert "| random@2400 | 1 | 2,400 | 10 | 3,000 | 0 |" in text and text.count("| spread@150 | ") >= 2


def test_with_auto_copies_the_rule_it_stands_for_at_each_budget():
    points = pd.DataFrame({"model": ["u@50", "spread@50", "u@900", "spread@900", "Pre-trained"],
                           "kind": ["budget"] * 4 + ["pretrained"], "rule": ["u", "spread", "u", "spread", "Pre-trained"],
                           "budget": [50, 50, 900, 900, math.nan], "seed": [0] * 5, "ap50_bbox": [1.0, 2.0, 3.0, 4.0, 0.5],
                           "ap50_segm": [0.0] * 5, "frames": [50, 50, 900, 900, 0]})
    auto = with_auto(points, cover_below=600).query("rule == 'auto'").set_index("model").ap50_bbox.to_dict()
    assert auto == {"auto@50": 2.0, "auto@900": 3.0}


def test_the_variance_split_separates_the_finetune_seed_from_the_pool():
    from curator.evaluation.regime import variance_split

    # two pools (seeds): random@150 at 20 and 24; two more fine-tunes of each pool's labels at +-1 around it
    rows = []
    for seed, centre in ((0, 20.0), (1, 24.0)):
        for rule, ap in (("random", centre), ("repeat1", centre + 1.0), ("repeat2", centre - 1.0)):
            rows.append({"model": f"{rule}@150", "kind": "budget", "rule": rule, "budget": 150, "seed": seed, "ap50_bbox": ap})
    boot = pd.DataFrame([_diff("repeat1@150", "random@150", 1.0, 0.6) | {"seed": 0},
                         _diff("repeat1@150", "random@150", 1.0, 0.8) | {"seed": 1}])
    table = variance_split(pd.DataFrame(rows), boot)
    # SD over seeds sqrt(8) = 2.83; within a seed SD 1; the pool sqrt(8 - 1) = 2.65; bootstrap SE 0.70
    assert "| 150 | 2 | 2.83 | 1.00 | 2.65 | 0.70 |" in table
    assert variance_split(pd.DataFrame(rows[:1]), None) == ""


def test_a_partial_run_file_keeps_the_finished_cells_only(tmp_path):
    import yaml

    from curator.studies.regime import current_evaluations, finished_evaluations, partial, render_partial

    for name in ("evaluate_b150_s0", "evaluate_b2400_s0", "evaluate_eits_s0", "evaluate_checks_b150_s0", "evaluate_b150_s1"):
        write_stage(tmp_path, name, "evaluate", {"metrics": _metrics({"Pre-trained": 1.0})})
    (tmp_path / "evaluate_b600_s0").mkdir()  # begun, not finished: no manifest
    cut = partial({"evaluate_b150_s0", "evaluate_b2400_s0", "evaluate_eits_s0", "evaluate_checks_b150_s0"})
    assert (cut.seeds, cut.budgets, cut.check_budgets, cut.eits, cut.all_pass) == ((0,), (150, 2400), (150,), True, False)
    spec = yaml.safe_load(render_partial(tmp_path, finished_evaluations(tmp_path)))
    # seed 1 finished only 150: the budgets every begun seed finished
    report = next(s for s in spec["stages"] if s["name"] == "regime_report")["params"]
    assert spec["workdir"] == str(tmp_path) and report["budgets"] == [150] and report["evaluation_seeds"] == [0, 1]
    assert "(preset partial: seeds 0, 1; budgets 150)" in report["title"]
    with pytest.raises(ValueError, match="no budget has finished"):
        partial(set())
    # those folders were not made by the regime pipeline's stages: none is current, so by default
    # nothing is reported (a stale cell would be trained again, not read)
    assert finished_evaluations(tmp_path) and current_evaluations(tmp_path) == set()
    with pytest.raises(ValueError, match="no budget has finished"):
        render_partial(tmp_path)


def test_current_evaluations_are_the_evaluate_stages_the_plan_skips(tmp_path, monkeypatch):
    from dataclasses import replace

    from curator.pipeline import runner
    from curator.studies.regime import current_evaluations

    real_plan = runner.plan

    def plan_with_two_cached(pipeline, *args, **kwargs):  # as if b50 of seed 0 had run and the rest had not
        cached = {"evaluate_b50_s0", "finetune_random_50_s0"}
        return [replace(i, action="skip") if i.stage.name in cached else i for i in real_plan(pipeline, *args, **kwargs)]

    monkeypatch.setattr(runner, "plan", plan_with_two_cached)
    assert current_evaluations(tmp_path) == {"evaluate_b50_s0"}


def test_per_category_table_lists_the_pretrained_model_and_each_rule():
    from curator.evaluation.regime import per_category

    def seed(offset: float) -> pd.DataFrame:
        return pd.DataFrame([{"model": m, "task": "bbox", "category": c, "ap50": ap + offset}
                             for m, ap in (("Pre-trained", 10.0), ("random@150", 12.0), ("u@150", 14.0))
                             for c in ("chair", "bed", "average")])
    table = per_category([seed(0.0), seed(1.0)], [150])
    assert "| model | chair | bed | average |" in table and "| u@150 | 14.50 | 14.50 | 14.50 |" in table
    assert table.index("Pre-trained") < table.index("random@150") < table.index("u@150")
