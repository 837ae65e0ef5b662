"""Frame selection rules, budget and frame gap on a hand-made scores table."""

from __future__ import annotations

import pandas as pd
import pytest

from curator.selection.rules import EmptySelectionError, Rule, resolve_rules, select_frames

# One episode of 8 frames (plus one frame of another episode), u_max per frame chosen by hand.
SCORES = pd.DataFrame(
    {
        "scene_id": ["s"] * 9,
        "episode_index": [0] * 8 + [1],
        "frame_index": [0, 1, 2, 3, 4, 5, 6, 7, 0],
        "u_max": [0.05, 0.30, 0.28, 0.10, 0.02, 0.25, 0.26, 0.0, 0.20],
        "entropy_max": [0.1, 0.9, 0.2, 0.5, 0.0, 0.45, 0.3, 0.0, 0.41],
        "disagreement": [0.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0],
    }
)


def keys(table) -> list[tuple[int, int]]:
    return list(zip(table.column("episode_index").to_pylist(), table.column("frame_index").to_pylist()))


def test_u_threshold_selects_strictly_above_delta_ranked_by_u():
    out = select_frames(SCORES, resolve_rules(SCORES, ("u",)))
    # u > 0.1 (0.10 itself is not above): 0.30, 0.28, 0.26, 0.25, 0.20
    assert keys(out) == [(0, 1), (0, 2), (0, 6), (0, 5), (1, 0)]
    assert out.column("rank").to_pylist() == [0, 1, 2, 3, 4]
    assert out.column("score").to_pylist() == pytest.approx([0.30, 0.28, 0.26, 0.25, 0.20])
    assert set(out.column("rule").to_pylist()) == {"u_max>0.1"}


def test_budget_keeps_top_k():
    out = select_frames(SCORES, resolve_rules(SCORES, ("u",)), budget=2)
    assert keys(out) == [(0, 1), (0, 2)]


def test_budget_with_frame_gap_skips_near_duplicates():
    # gap 3: after frame 1, frames 2 (|1|) is skipped, 6 kept, 5 skipped (|1| from 6), episode 1 kept.
    out = select_frames(SCORES, resolve_rules(SCORES, ("u",)), budget=3, min_frame_gap=3)
    assert keys(out) == [(0, 1), (0, 6), (1, 0)]
    assert out.column("rank").to_pylist() == [0, 1, 2]
    # The gap is per episode: frame 0 of episode 1 is not "near" frame 1 of episode 0.
    out = select_frames(SCORES, resolve_rules(SCORES, ("u",)), min_frame_gap=10)
    assert keys(out) == [(0, 1), (1, 0)]


def test_combine_any_and_all_and_rule_names():
    rules = resolve_rules(SCORES, ("u", "entropy"), u_threshold=0.1, entropy_threshold=0.4)
    both = select_frames(SCORES, rules, combine="all")
    assert keys(both) == [(0, 1), (0, 5), (1, 0)]  # u > 0.1 and entropy > 0.4
    assert both.column("rule").to_pylist()[0] == "u_max>0.1,entropy_max>0.4"
    either = select_frames(SCORES, rules, combine="any", rank_by="entropy_max")
    assert keys(either)[:2] == [(0, 1), (0, 3)]  # ranked by entropy: 0.9, 0.5
    assert dict(zip(keys(either), either.column("rule").to_pylist()))[(0, 3)] == "entropy_max>0.4"


def test_disagreement_quantile_rule():
    (rule,) = resolve_rules(SCORES, ("disagreement",), disagreement_quantile=0.75)
    assert rule.threshold == pytest.approx(5.0)  # 0.75-quantile of 0,0,1,...,7 (linear)
    out = select_frames(SCORES, [rule])
    assert keys(out) == [(1, 0), (0, 7)]
    assert out.column("rule").to_pylist()[0] == "disagreement>5(q0.75)"


def test_empty_selection_names_rule_threshold_and_best_value():
    with pytest.raises(EmptySelectionError, match=r"u_max>0.5 over 9 scored frames \(max u_max = 0.3\)"):
        select_frames(SCORES, [Rule("u", "u_max", 0.5)])
    assert select_frames(SCORES, [Rule("u", "u_max", 0.5)], allow_empty=True).num_rows == 0
    with pytest.raises(EmptySelectionError, match="scores table is empty"):
        select_frames(SCORES.iloc[:0], [Rule("u", "u_max", 0.1)])


def test_unknown_rule():
    with pytest.raises(ValueError, match="unknown rule 'dice'"):
        resolve_rules(SCORES, ("dice",))


def test_random_rule_draws_budget_frames_uniformly_and_reproducibly():
    from curator.selection.rules import with_random_key

    scored = with_random_key(SCORES, seed=3)
    out = select_frames(scored, resolve_rules(scored, ("random",)), budget=4)
    assert out.num_rows == 4 and len(set(keys(out))) == 4
    assert keys(select_frames(with_random_key(SCORES, 3), resolve_rules(scored, ("random",)), budget=4)) == keys(out)
    other = select_frames(with_random_key(SCORES, 4), resolve_rules(scored, ("random",)), budget=4)
    assert keys(other) != keys(out)  # another seed, another draw (fixed seeds: this holds)
    # not biased towards uncertain frames: all 9 frames can be chosen without a budget
    assert select_frames(scored, resolve_rules(scored, ("random",))).num_rows == 9


# Five views of one confusing couch (place 7, the most uncertain object), one view each of a
# chair (place 8) and a plant (place 9, with an object of unknown place), in two scenes.
SPREAD = pd.DataFrame(
    {
        "scene_id": ["a"] * 7 + ["b"],
        "episode_index": [0] * 8,
        "frame_index": [0, 1, 2, 3, 4, 5, 6, 0],
        "u_max": [0.50, 0.49, 0.48, 0.47, 0.46, 0.30, 0.20, 0.45],
        "places": [[7], [7], [7], [7], [7], [8], [9, -1], [7]],
        "places_u": [[0.50], [0.49], [0.48], [0.47], [0.46], [0.30], [0.20, 0.15], [0.45]],
    }
)


def test_spread_charges_an_object_seen_from_many_frames_once():
    rules = resolve_rules(SPREAD, ("u",))
    by_u = select_frames(SPREAD, rules, budget=4)
    assert [k for k in zip(by_u.column("scene_id").to_pylist(), by_u.column("frame_index").to_pylist())] == [
        ("a", 0), ("a", 1), ("a", 2), ("a", 3)]  # four views of the couch
    spread = select_frames(SPREAD, rules, budget=4, spread=True)
    # the couch once, then scene b's place 7 (another house: another object), the chair, the plant
    assert list(zip(spread.column("scene_id").to_pylist(), spread.column("frame_index").to_pylist())) == [
        ("a", 0), ("b", 0), ("a", 6), ("a", 5)]
    assert spread.column("score").to_pylist() == pytest.approx([0.50, 0.45, 0.35, 0.30])  # gains when chosen
    # past the new places, frames follow in u order with no gain
    more = select_frames(SPREAD, rules, budget=6, spread=True)
    assert more.column("frame_index").to_pylist()[4:] == [1, 2] and more.column("score").to_pylist()[4:] == [0.0, 0.0]
    assert more.column("rank").to_pylist() == list(range(6))


def test_spread_keeps_the_frame_gap():
    rules = resolve_rules(SPREAD, ("u",))
    out = select_frames(SPREAD, rules, budget=4, spread=True, min_frame_gap=2)
    frames_a = sorted(f for s, f in zip(out.column("scene_id").to_pylist(), out.column("frame_index").to_pylist()) if s == "a")
    # without the gap the fourth frame would be 5 (the new place 8), beside the chosen 6; with it, 2 follows in u order
    assert frames_a == [0, 2, 6] and all(b - a >= 2 for a, b in zip(frames_a, frames_a[1:]))
    assert len(out) == 4


# Ten frames of one episode: chairs confuse the detector most, so u alone gives the budget to them.
# places_label: predicted category of each uncertain object (1 chair, 2 couch, 6 tv).
BALANCE = pd.DataFrame(
    {
        "scene_id": ["s"] * 10,
        "episode_index": [0] * 10,
        "frame_index": list(range(10)),
        "u_max": [0.50, 0.49, 0.48, 0.47, 0.46, 0.45, 0.30, 0.29, 0.20, 0.15],
        "places": [[1]] * 10,
        "places_u": [[0.5]] * 10,
        "places_label": [[1], [1], [1], [1, 2, 2], [1, 1, 2], [1], [2], [6], [2, 6], []],
    }
)


def test_class_share_caps_the_budget_of_one_predicted_class():
    rules = resolve_rules(BALANCE, ("u",))
    assert select_frames(BALANCE, rules, budget=5).column("frame_index").to_pylist() == [0, 1, 2, 3, 4]
    from curator.selection.rules import choose_frames
    from curator.selection.walk import frame_class

    # frame 3's uncertain objects are mostly couches; frame 8 ties couch and tv: the first (most uncertain) wins
    assert [frame_class(x) for x in BALANCE["places_label"]] == [1, 1, 1, 2, 1, 1, 2, 6, 2, 0]
    out = choose_frames(BALANCE, rules, budget=5, max_class_share=0.4)  # at most 2 of 5 per class
    assert out.table.column("frame_index").to_pylist() == [0, 1, 3, 6, 7]
    assert out.capped == {1: 3}  # frames 2, 4 and 5 (chairs) passed over
    # a tight cap leaves the budget unfilled rather than lifting itself; classless frames are never capped
    tight = choose_frames(BALANCE, rules, budget=10, max_class_share=0.1)
    # frame 9 passes u > 0.1 without a class (an object of unknown class here): not capped
    assert tight.table.column("frame_index").to_pylist() == [0, 3, 7, 9]
    assert tight.capped == {1: 4, 2: 2}
    with pytest.raises(ValueError, match="set budget"):
        choose_frames(BALANCE, rules, max_class_share=0.5)


def test_frames_of_earlier_rounds_are_never_chosen_again_and_keep_the_gap():
    from curator.selection.rules import choose_frames

    rules = resolve_rules(SCORES, ("u",))
    first = choose_frames(SCORES, rules, budget=2)
    taken = {("s", e, f) for e, f in keys(first.table)}
    second = choose_frames(SCORES, rules, budget=2, exclude=taken)
    assert not set(keys(second.table)) & {(e, f) for _, e, f in taken} and second.excluded == 2
    assert keys(second.table) == [(0, 6), (0, 5)]
    gapped = choose_frames(SCORES, rules, budget=2, exclude=taken, min_frame_gap=3)  # (0,1),(0,2) taken: 5, 6 far enough
    assert keys(gapped.table) == [(0, 6), (1, 0)]
    with pytest.raises(EmptySelectionError, match="labeled in earlier rounds"):
        choose_frames(SCORES, rules, exclude={("s", e, f) for e, f in keys(select_frames(SCORES, rules))})


def _score_rows(table: pd.DataFrame) -> list[dict]:
    zeros = {c: 0.0 for c in ("u_mean", "entropy_mean", "margin_max", "least_confidence_max", "coverage_gain_m2",
                              "label_inconsistency")}
    return [{**zeros, "scene_id": r.scene_id, "episode_index": int(r.episode_index), "frame_index": int(r.frame_index),
             "n_objects": 1, "u_max": float(r.u_max), "u_count": 1, "entropy_max": float(r.entropy_max), "entropy_count": 0,
             "disagreement": float(r.disagreement), "drivers": [0], "places": [], "places_u": [], "places_label": []}
            for r in table.itertuples()]


def _labels_of(selections) -> list[dict]:
    return [{"scene_id": s, "episode_index": e, "frame_index": f, "annotation_index": 0, "category_id": 0,
             "box": [0.0] * 4, "mask_rle": "", "area": 0.0, "label_source": "coco"}
            for s, e, f in zip(*(selections.column(c).to_pylist() for c in ("scene_id", "episode_index", "frame_index")))]


def test_two_rounds_through_the_stage_choose_disjoint_frames(tmp_path):
    import json

    from support.labeling import run_stage_fn, write_stage
    from support.pipelines import read_table

    from curator.pipeline.manifest import MANIFEST
    from curator.pipeline.runner import StageFailed

    collect = write_stage(tmp_path, "collect", "collect", {})
    scores = write_stage(tmp_path, "score", "score", {"scores": _score_rows(SCORES)})
    params = {"budget": 3}
    first, _ = run_stage_fn(tmp_path, "select_r1", "select", params, [scores])
    round1 = write_stage(tmp_path, "import_r1", "import", {"labels": _labels_of(read_table(tmp_path, "select_r1", "selections"))})
    second, _ = run_stage_fn(tmp_path, "select_r2", "select", params, [scores, round1])
    r1 = set(keys(read_table(tmp_path, "select_r1", "selections")))
    r2 = set(keys(read_table(tmp_path, "select_r2", "selections")))
    assert len(r1) == 3 and len(r2) == 3 and not r1 & r2
    assert r2 == {(0, 5), (1, 0), (0, 3)}  # the next three by u (0.10 stored as float32 lies just above 0.1)
    assert second["excluded"] == 3 and second["earlier_rounds"] == {"import_r1": 3} and "earlier rounds" in second["report"]

    # an earlier round that labeled another collect's frames is refused (the keys would not name the same frames)
    other = write_stage(tmp_path, "collect_other", "collect", {"frames": []})
    write_stage(tmp_path, "collect", "collect", {"frames": []})
    for name, source in (("score", "collect"), ("import_r1", "collect_other")):
        path = tmp_path / name / MANIFEST
        manifest = json.loads(path.read_text())
        manifest["input_digests"] = {source: f"digest-of-{source}"}
        path.write_text(json.dumps(manifest))
    from support.labeling import as_input

    with pytest.raises(StageFailed, match="another frames table"):
        run_stage_fn(tmp_path, "select_r3", "select", params, [as_input(tmp_path / "score"), as_input(tmp_path / "import_r1")])
    assert other.name == "collect_other" and collect.name == "collect"


def test_a_class_share_without_a_budget_is_refused_when_the_pipeline_is_read():
    from pydantic import ValidationError

    from curator.stages.select import SelectParams

    with pytest.raises(ValidationError, match="max_class_share caps a share of the budget: set budget too"):
        SelectParams(max_class_share=0.5)
    assert SelectParams(max_class_share=0.5, budget=10).max_class_share == 0.5


def test_a_budget_beyond_the_candidates_is_refused_and_an_unfilled_one_warns(tmp_path):
    from support.labeling import run_stage_fn, write_stage

    from curator.pipeline.runner import StageFailed

    scores = write_stage(tmp_path, "score", "score", {"scores": _score_rows(SCORES)})
    n = len(SCORES)
    with pytest.raises(StageFailed, match=rf"params.budget: {n + 1} frames asked for, but the scores input holds {n} frames"):
        run_stage_fn(tmp_path, "select_big", "select", {"budget": n + 1, "rules": ["random"]}, [scores])
    assert not (tmp_path / "select_big" / "selections").exists() or not any((tmp_path / "select_big" / "selections").iterdir())
    summary, _ = run_stage_fn(tmp_path, "select_u", "select", {"budget": n, "u_threshold": 0.1}, [scores])
    assert summary["selected"] < n and summary["warning"].startswith(f"budget unfilled: {summary['selected']} of {n} frames pass")


def test_an_unknown_rule_name_is_refused_when_the_pipeline_is_read():
    from pydantic import ValidationError

    from curator.stages.select import SelectParams

    with pytest.raises(ValidationError, match="rules"):
        SelectParams(rules=["kcenter"])


def _spread_rows() -> list[dict]:
    base = SPREAD.assign(entropy_max=0.0, disagreement=0.0)
    rows = _score_rows(base)
    for row, places, places_u in zip(rows, SPREAD.places, SPREAD.places_u):
        row.update(places=places, places_u=places_u, places_label=[1] * len(places))
    return rows


@pytest.mark.parametrize("cover_below, stands_for", [(5, "spread"), (4, "u")])
def test_auto_covers_below_its_budget_and_takes_uncertain_frames_from_it_on(tmp_path, cover_below, stands_for):
    from support.labeling import run_stage_fn, write_stage
    from support.pipelines import read_table

    scores = write_stage(tmp_path, "score", "score", {"scores": _spread_rows()})
    auto, _ = run_stage_fn(tmp_path, "select_auto", "select", {"rules": ["auto"], "budget": 4, "auto_cover_below": cover_below},
                           [scores])
    fixed = {"rules": ["u"], "budget": 4, **({"spread": True} if stands_for == "spread" else {})}
    run_stage_fn(tmp_path, "select_fixed", "select", fixed, [scores])
    chosen = read_table(tmp_path, "select_auto", "selections")
    assert keys(chosen) == keys(read_table(tmp_path, "select_fixed", "selections"))
    assert [f for f in chosen.column("frame_index").to_pylist()] == ([0, 0, 6, 5] if stands_for == "spread" else [0, 1, 2, 3])
    assert auto["rule"].startswith(f"auto at budget 4 (cover below {cover_below}): u_max>0.1")
    assert auto["rule"].endswith("spread over places") == (stands_for == "spread")


def test_auto_needs_a_budget_and_stands_alone_and_names_a_missing_column():
    from pydantic import ValidationError

    from curator.selection.rules import AUTO_COVER_BELOW, auto_choice, missing_columns
    from curator.stages.select import SelectParams

    for bad in ({"rules": ["auto"]}, {"rules": ["auto", "random"], "budget": 5}, {"rules": ["auto"], "budget": 5, "spread": True}):
        with pytest.raises(ValidationError, match="rule auto picks u or u spread over places by the label budget"):
            SelectParams(**bad)
    assert auto_choice(AUTO_COVER_BELOW - 1) == "spread" and auto_choice(AUTO_COVER_BELOW) == "u"
    assert SelectParams(rules=["auto"], budget=AUTO_COVER_BELOW - 1).resolved() == (("u",), True)
    assert SelectParams(rules=["auto"], budget=AUTO_COVER_BELOW).resolved() == (("u",), False)
    assert missing_columns(SCORES, "u", spread=True) == ["places", "places_u"]
    assert missing_columns(SCORES.drop(columns="u_max"), "u", spread=False) == ["u_max"]
    assert missing_columns(SPREAD, "u", spread=True) == []
