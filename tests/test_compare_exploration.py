"""The compare_exploration stage: frames with u > delta per episode, per policy, over seeds."""

from __future__ import annotations

import re

import pandas as pd
import pytest

from curator.studies import exploration
from curator.studies.common import PIPELINES
from curator.pipeline import StageInputError, load_pipeline
from curator.pipeline.config import Settings
from curator.pipeline.context import InputStage, StageContext
from curator.pipeline.manifest import read_manifest
from curator.exploration.compare import episode_measures, paired_differences
from curator.stages import compare_exploration as cmp
from curator.store.schemas import SCORES
from support.images import assert_figure
from support.pipelines import write_table_stage


def _score_row(scene: str, episode: int, frame: int, u: float, gain: float) -> dict:
    zeros = dict.fromkeys(["u_mean", "entropy_max", "entropy_mean", "margin_max", "least_confidence_max", "disagreement",
                           "label_inconsistency"], 0.0)
    return {"scene_id": scene, "episode_index": episode, "frame_index": frame, "n_objects": 1, "u_max": u, "u_count": 0,
            "entropy_count": 0, "coverage_gain_m2": gain, "drivers": [0], "places": [], "places_u": [], **zeros}


def _score_stage(workdir, name: str, us_per_episode: list[list[float]]) -> None:
    rows = [_score_row(f"test-{e:04d}", e, f, u, 0.5) for e, us in enumerate(us_per_episode) for f, u in enumerate(us)]
    write_table_stage(workdir, name, "score", SCORES, rows)


def _ctx(work, names):
    (work / "compare").mkdir()
    return StageContext(stage_name="compare", stage_type="compare_exploration", stage_dir=work / "compare", workdir=work,
                        seed=0, settings=Settings(), outputs=(), cache_key="abc",
                        inputs={n: InputStage(n, work / n, read_manifest(work / n)) for n in names})


def test_counts_uncertain_frames_per_episode_and_compares_with_the_reference(tmp_path):
    work = tmp_path / "work"
    # Random: per episode 1 of 4 frames above 0.25 (two seeds, two episodes each); EITS: 3 and 4 of 4
    _score_stage(work, "r0", [[0.1, 0.3, 0.2, 0.0], [0.26, 0.1, 0.1, 0.1]])
    _score_stage(work, "r1", [[0.9, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.5]])
    _score_stage(work, "e0", [[0.3, 0.3, 0.3, 0.0], [0.3, 0.3, 0.3, 0.0]])
    _score_stage(work, "e1", [[0.3, 0.3, 0.3, 0.3], [0.3, 0.3, 0.3, 0.3]])
    params = cmp.CompareExplorationParams(policies={"Random": ["r0", "r1"], "EITS": ["e0", "e1"]}, thresholds=[0.25],
                                          reference="Random", publish_dir=str(tmp_path / "pub"))
    summary = cmp.compare_exploration(_ctx(work, ["r0", "r1", "e0", "e1"]), params)
    text = summary["report"]
    assert "| Random | 2 | 1.0 ± 0.0 | 2.0 ± 0.0 |" in text  # 4 frames x 0.5 m² per episode
    assert "| EITS | 2 | 3.5 ± 0.7 | 2.0 ± 0.0 |" in text
    assert "EITS vs Random, u>0.25: +2.5 (spreads ±0.7 / ±0.0) — larger than the spread" in text
    pub = tmp_path / "pub"
    assert (pub / "exploration.md").read_text() == text
    csv = pd.read_csv(pub / "exploration.csv")  # one row per policy and seed: uncertain frames per episode
    assert csv[["policy", "seed_stage", "u>0.25"]].values.tolist() == [["Random", "r0", 1.0], ["Random", "r1", 1.0],
                                                                       ["EITS", "e0", 3.0], ["EITS", "e1", 4.0]]
    assert_figure(pub / "uncertain_frames.png", 660, 440, min_data_pixels=300)  # figsize (6, 4) at 110 dpi; points, not just a legend


def test_one_seed_rows_are_not_judged_against_a_spread(tmp_path):
    work = tmp_path / "work"
    _score_stage(work, "r0", [[0.1, 0.3, 0.2, 0.0]])
    _score_stage(work, "e0", [[0.3, 0.3, 0.3, 0.0]])
    params = cmp.CompareExplorationParams(policies={"Random": ["r0"], "EITS": ["e0"]}, thresholds=[0.25], reference="Random")
    text = cmp.compare_exploration(_ctx(work, ["r0", "e0"]), params)["report"]
    assert "EITS vs Random, u>0.25: +2.0 (spreads ±0.0 / ±0.0) — one seed: no spread to judge it by" in text
    assert "larger than the spread" not in text


def test_a_policy_naming_a_missing_stage_is_a_clear_error(tmp_path):
    work = tmp_path / "work"
    _score_stage(work, "r0", [[0.3]])
    params = cmp.CompareExplorationParams(policies={"Random": ["r0", "r9"]})
    with pytest.raises(StageInputError, match="'r9', which is not among its inputs"):
        cmp.compare_exploration(_ctx(work, ["r0"]), params)


def test_generated_exploration_pipeline_trains_on_train_and_scores_on_test_houses():
    path = PIPELINES / "exploration.yaml"
    assert path.read_text() == exploration.render_exploration(), "stale: run python -m curator.studies"
    p = load_pipeline(path)
    by_name = {s.name: s for s in p.stages}
    assert by_name["compare"].type.name == "compare_exploration" and by_name["audit"].type.name == "audit_uncertainty"
    for s in p.stages:
        if s.type.name == "train_policy":
            assert s.params.scene_set == "train"
        if s.type.name == "collect":
            assert s.params.scene_set == "test" and s.params.policy == "learned"
    assert by_name["policy_eits_s0"].params.delta == exploration.EXPLORATION.delta
    budgets = exploration.EXPLORATION.budgets
    names = ["policy_eits_s{}"] + [f"policy_eits_s{{}}_{b // 1000}k" for b in budgets[1:]]
    for seed in exploration.EXPLORATION.seeds:
        # each budget continues the previous one's run of the same seed, with only env_steps changed
        for k in range(1, len(budgets)):
            short, long = by_name[names[k - 1].format(seed)], by_name[names[k].format(seed)]
            assert short.name in long.inputs and long.seed(0) == short.seed(0) == seed
            assert (short.params.env_steps, long.params.env_steps) == budgets[k - 1 : k + 1]
            assert long.params.model_copy(update={"env_steps": budgets[k - 1]}) == short.params
    policies = by_name["compare"].params.policies
    assert len(policies) == 1 + len(budgets)  # Random (trains nothing) + EITS at each budget
    tag = f"_{budgets[-1] // 1000}k"
    assert policies[f"EITS ({budgets[-1] // 1000}k steps)"] == [f"score_eits_s{s}{tag}" for s in exploration.EXPLORATION.seeds]
    assert by_name["audit"].inputs == ["collect_random_s0", "detect_random_s0"]


def test_paired_comparison_differences_each_episode_with_the_same_seeds_reference(tmp_path):
    work = tmp_path / "work"
    # seed 0: EITS gathers +2 and +1 frames above 0.25 in the two episodes Random walked; seed 1: -1 and 0
    _score_stage(work, "r0", [[0.3, 0.0, 0.0, 0.0], [0.3, 0.3, 0.0, 0.0]])
    _score_stage(work, "r1", [[0.3, 0.3, 0.3, 0.0], [0.0, 0.0, 0.0, 0.0]])
    _score_stage(work, "e0", [[0.3, 0.3, 0.3, 0.0], [0.3, 0.3, 0.3, 0.0]])
    _score_stage(work, "e1", [[0.3, 0.3, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    params = cmp.CompareExplorationParams(policies={"Random": ["r0", "r1"], "EITS": ["e0", "e1"]}, thresholds=[0.25],
                                          reference="Random")
    text = cmp.compare_exploration(_ctx(work, ["r0", "r1", "e0", "e1"]), params)["report"]
    assert re.match(r"> \d{4}-\d\d-\d\d, commit `[0-9a-f]+(-dirty)?`, config hash `.*`, CPU ", text.splitlines()[2])  # the stamp
    # differences +2, +1, -1, 0: mean 0.5, std 1.29, standard error 0.65
    # t(0.975, 3 df) = 3.182: 0.50 ± 3.182 x 0.645
    assert ("EITS vs Random, u>0.25: +0.50 ± 0.65 per episode, 95 % interval [-1.55, +2.55] (4 paired episodes; "
            "per seed +1.5, -0.5) — within 2 standard errors") in text
    assert "EITS vs Random, explored_m2: +0.00 ± 0.00 per episode" in text


def test_run_notes_enter_the_report_and_its_cache_key_and_the_stamp_names_the_measured_commit(tmp_path):
    from support.reports import set_commit, stage_key

    work = tmp_path / "work"
    _score_stage(work, "r0", [[0.1, 0.3, 0.2, 0.0]])
    _score_stage(work, "e0", [[0.3, 0.3, 0.3, 0.0]])
    set_commit(work / "r0", "abc1234")
    set_commit(work / "e0", "abc1234")
    notes = tmp_path / "notes.md"
    notes.write_text("EITS s0 was trained before the reward fix.")
    params = {"policies": {"Random": ["r0"], "EITS": ["e0"]}, "thresholds": [0.25], "reference": "Random",
              "files_prefix": "x_", "run_notes": str(notes)}
    text = cmp.compare_exploration(_ctx(work, ["r0", "e0"]), cmp.CompareExplorationParams(**params))["report"]
    assert text.endswith("\n![frames per episode against delta](x_uncertain_frames.png)\n"
                         "\n## Notes\n\nEITS s0 was trained before the reward fix.\n")
    assert (work / "compare" / "x_exploration.md").read_text() == text
    assert text.splitlines()[2].endswith("; measured by stages run at commit `abc1234`")
    before = stage_key("compare_exploration", params, ["r0", "e0"], work)
    notes.write_text("EITS s0 was trained after the reward fix.")
    assert stage_key("compare_exploration", params, ["r0", "e0"], work) != before
    with pytest.raises(FileNotFoundError, match="run_notes: no notes file at"):
        cmp.compare_exploration(_fresh_ctx(work, ["r0", "e0"]), cmp.CompareExplorationParams(**{**params, "run_notes": "absent.md"}))


def test_paired_comparison_counts_a_consistent_gain_and_skips_unmatched_episodes():
    ref = [episode_measures(_frames_table({("a", 0): [0.0, 0.0], ("a", 1): [0.3, 0.0], ("b", 0): [0.0, 0.0]}), [0.25])]
    mine = [episode_measures(_frames_table({("a", 0): [0.3, 0.3], ("a", 1): [0.3, 0.3], ("c", 0): [0.3, 0.3]}), [0.25])]
    r = paired_differences(mine, ref, "u>0.25")
    assert r["episodes"] == 2 and r["mean"] == pytest.approx(1.5) and r["sem"] == pytest.approx(0.5)
    assert r["ci95"] == pytest.approx((1.5 - 12.7062 * 0.5, 1.5 + 12.7062 * 0.5), abs=1e-3)  # t(0.975, 1 df)
    nothing_shared = [episode_measures(_frames_table({("z", 0): [0.3]}), [0.25])]
    assert paired_differences(nothing_shared, ref, "u>0.25") is None


def _frames_table(us: dict[tuple[str, int], list[float]]):
    import pandas as pd

    return pd.DataFrame([{"scene_id": s, "episode_index": e, "u_max": u, "coverage_gain_m2": 0.1}
                         for (s, e), values in us.items() for u in values])


def test_objects_seen_counts_each_target_object_once_per_episode():
    import numpy as np

    from curator.labeling.oracle import objects_seen
    from curator.store.codecs import encode_ids

    def frame(episode, f, ids):
        return {"scene_id": "test-0000", "episode_index": episode, "frame_index": f, "instance_ids": encode_ids(np.array(ids, np.uint16))}

    big = lambda i: [[i] * 10] * 3  # noqa: E731 - 30 pixels of instance i
    categories = {("test-0000", 1): 1, ("test-0000", 2): 4, ("test-0000", 3): 0}  # 3: not a target category
    frames = [frame(0, 0, big(1)), frame(0, 1, big(1) + big(2)), frame(0, 2, big(3)), frame(1, 0, [[2] * 5] * 2),  # 10 px: too small
              frame(1, 1, [[0] * 10] * 3)]
    assert objects_seen(frames, categories) == {("test-0000", 0): 2, ("test-0000", 1): 0}


def test_the_report_adds_objects_seen_and_label_inconsistency_from_the_collect_stages(tmp_path):
    from curator.labeling.oracle import instance_categories, objects_seen
    from support.pipelines import read_table, run_pipeline

    run_pipeline({"seed": 0, "stages": [{"name": "walk", "type": "collect",
                                         "params": {"scene_set": "test", "scenes": 1, "steps": 20, "width": 64, "height": 48}}]}, tmp_path)
    work = tmp_path / "work"
    frames = read_table(work, "walk", "frames").to_pylist()
    rows = [_score_row(f["scene_id"], f["episode_index"], f["frame_index"], 0.3, 0.5) | {"label_inconsistency": 0.25} for f in frames]
    write_table_stage(work, "s0", "score", SCORES, rows)
    params = cmp.CompareExplorationParams(policies={"Random": ["s0"]}, thresholds=[0.25], collects={"s0": "walk"}, files_prefix="x_",
                                          publish_dir=str(tmp_path / "pub"))
    text = cmp.compare_exploration(_ctx(work, ["s0", "walk"]), params)["report"]
    seen = objects_seen(frames, instance_categories(read_table(work, "walk", "instances")))
    assert list(seen.values())[0] > 0
    assert (f"| Random | 1 | 21.0 ± 0.0 | 10.5 ± 0.0 | 5.2 ± 0.0 | {list(seen.values())[0]:.1f} ± 0.0 |") in text
    assert "objects seen/episode" in text and "label inconsistency/episode" in text
    assert sorted(f.name for f in (tmp_path / "pub").iterdir()) == ["x_exploration.csv", "x_exploration.md", "x_uncertain_frames.png"]
    assert "](x_uncertain_frames.png)" in text
    with pytest.raises(StageInputError, match="params.collects must name, for score stage 's0'"):
        cmp.compare_exploration(_fresh_ctx(work, ["s0"]), params.model_copy(update={"collects": {"s0": "x"}}))


def _fresh_ctx(work, names):
    """A context over a new, empty stage folder (the previous call left its output there)."""
    import shutil

    shutil.rmtree(work / "compare")
    return _ctx(work, names)


def test_shipped_policies_are_trained_and_walked_by_generated_pipelines():
    policies = load_pipeline(PIPELINES / "policies.yaml")
    trained = {s.name: s.params for s in policies.stages if s.type.name == "train_policy"}
    assert set(trained) == {f"policy_{n}" for n in ("eits", "coverage", "semantic_curiosity")}
    assert all(p.env_steps >= 300_000 and p.scene_set == "train" for p in trained.values())
    assert trained["policy_eits"].delta == exploration.EXPLORATION.delta
    walks = load_pipeline(PIPELINES / "shipped_exploration.yaml")
    by_name = {s.name: s for s in walks.stages}
    for seed in (0, 1, 2):
        cols = {k: by_name[f"collect_{k}_s{seed}"] for k in ("random", "random_goal", "eits", "coverage", "semantic_curiosity")}
        assert {c.seed(0) for c in cols.values()} == {seed}  # the same start poses for every policy of a seed
        assert {c.params.scene_set for c in cols.values()} == {"test"}
        assert cols["eits"].params.policy == "eits" and cols["random"].inputs == ["policy_random"]
    compare = walks.stages[-1].params
    assert compare.reference == "Random" and len(compare.policies["EITS (shipped)"]) == 3
    assert compare.collects["score_eits_s2"] == "collect_eits_s2"
