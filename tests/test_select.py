"""Frame selection rules, budget and frame gap on a hand-made scores table."""

from __future__ import annotations

import pandas as pd
import pytest

from curator.scoring.select import EmptySelectionError, Rule, resolve_rules, select_frames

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
    from curator.scoring.select import with_random_key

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
    out = select_frames(SPREAD, rules, budget=3, spread=True, min_frame_gap=2)
    frames_a = sorted(f for s, f in zip(out.column("scene_id").to_pylist(), out.column("frame_index").to_pylist()) if s == "a")
    assert all(b - a >= 2 for a, b in zip(frames_a, frames_a[1:]))
    assert len(out) == 3
