"""Choose the frames to label from the ``scores`` table: threshold rules, a budget and a gap.

Rules (each a named threshold on one ``scores`` column; a frame passes when value > threshold):

* ``u``: ``u_max > delta`` (paper Eq. 4, delta = 0.1): some object's second-largest category
  probability exceeds delta.
* ``entropy``: ``entropy_max > 0.4`` nats (the paper's ECS variant).
* ``disagreement``: ``disagreement > its q-quantile over all scored frames`` (the quantile is
  computed on the input table, so the threshold adapts to the run).
* ``random``: every frame passes, ranked by a seeded uniform key: a budget then draws frames at
  random from the trajectories (the paper's "label the trajectory" baselines, without hard-sample
  selection, at the same label budget).

Rules combine with ``any`` (union) or ``all`` (intersection). Passing frames are ranked by one
column (default: the first rule's), best first, ties broken by (scene_id, episode_index,
frame_index). With ``min_frame_gap`` > 0 a frame is skipped when an already chosen frame of
the same episode lies fewer than ``min_frame_gap`` frames away (greedy in rank order, so the
budget is not spent on near-duplicate consecutive frames); ``budget`` keeps the first k.

With ``spread`` the passing frames are instead ranked greedily by what is new in them: a frame's
gain is the summed u of its uncertain objects (u > delta) at places, world cells of about one
piece of furniture (curator.mapping.places), that no frame chosen before it shows. One confusing
couch seen from ten frames is then charged once, and the budget moves on to other objects and
rooms; frames whose places are all taken follow in order of the ranking column. The ``score``
of a frame chosen this way is its gain when chosen.

Rounds: frames in ``exclude`` (labeled in an earlier round) never pass, and ``min_frame_gap``
also keeps the new frames that far from them.

Budget-aware (``auto``): below ``cover_below`` labels, u > delta spread over places (covering
picks); from it on, u > delta best first (uncertain picks). The low-budget active-learning
literature (TypiClust, ProbCover) finds covering picks win at small budgets and uncertain ones at
large; ``AUTO_COVER_BELOW`` is where curator's regime study measured the two curves cross (about
100 labels so far).

Class balance (``max_class_share``, Lightly's balance strategy as a cap): a frame's class is the
predicted category most of its uncertain objects (u > delta, ``places_label``) share, the most
uncertain one's on a tie; at most ``max_class_share`` of the budget goes to frames of one class,
so one confusing category cannot take every label. Frames without an uncertain object have no
class and are not capped. A cap can leave the budget unfilled: the walk never lifts it.
"""

from __future__ import annotations

import heapq
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pandas as pd
import pyarrow as pa

from curator.mapping.places import NO_PLACE
from curator.selection.cover import cover_first
from curator.selection.walk import KEY_COLUMNS, Walk, apply_gap_and_budget, class_cap, frame_classes
from curator.store.schemas import SELECTIONS

RuleName = Literal["u", "entropy", "disagreement", "random", "auto"]
RULE_COLUMNS: dict[str, str] = {"u": "u_max", "entropy": "entropy_max", "disagreement": "disagreement", "random": "random_key"}


AUTO_COVER_BELOW = 100
"""Budgets below this take ``spread``, the rest ``u`` best first: where the regime study's curves
cross (benchmarks/results/regime/regime.md, seed 0 of 3, today's fine-tune defaults; AP50 bbox
spread − u at 50 / 150 / 600 / 2,400 labels: +1.26, −0.38, −0.02, −0.88, crossing at about 115 in
log budget; the earlier last-weights run crossed at about 100). One seed, and each difference lies
within that seed's bootstrap SE (1-2 points): the default follows the curves as measured so far."""
SPREAD_COLUMNS = ("places", "places_u")


def auto_choice(budget: int | None, cover_below: int = AUTO_COVER_BELOW) -> Literal["spread", "u"]:
    """The rule ``auto`` stands for at ``budget``: covering picks below ``cover_below``, uncertain ones from it on."""
    if budget is None:
        raise ValueError("rule auto picks by the label budget: set budget")
    return "spread" if budget < cover_below else "u"


def missing_columns(scores: pd.DataFrame, rule: str, spread: bool) -> list[str]:
    """The scores columns ``rule`` (with ``spread``) needs that ``scores`` lacks."""
    needed = [RULE_COLUMNS[rule]] if rule in RULE_COLUMNS else []
    needed += list(SPREAD_COLUMNS) if spread else []
    return [c for c in needed if c not in scores.columns]


class EmptySelectionError(ValueError):
    """No frame passed the rules; the message names the rules and the best values seen."""


@dataclass(frozen=True)
class Rule:
    name: str
    column: str
    threshold: float
    note: str = ""

    @property
    def description(self) -> str:
        """E.g. ``u_max>0.1`` or ``disagreement>0.35(q0.9)``."""
        return f"{self.column}>{self.threshold:.6g}{self.note}"


def resolve_rules(
    scores: pd.DataFrame,
    names: tuple[str, ...],
    u_threshold: float = 0.1,
    entropy_threshold: float = 0.4,
    disagreement_quantile: float = 0.9,
) -> list[Rule]:
    """Named rules -> concrete thresholds (the disagreement quantile is taken over ``scores``)."""
    rules = []
    for name in names:
        if name == "u":
            rules.append(Rule("u", "u_max", u_threshold))
        elif name == "entropy":
            rules.append(Rule("entropy", "entropy_max", entropy_threshold))
        elif name == "disagreement":
            values = scores["disagreement"].to_numpy(dtype=np.float64)
            q = float(np.quantile(values, disagreement_quantile)) if len(values) else 0.0
            rules.append(Rule("disagreement", "disagreement", q, f"(q{disagreement_quantile:g})"))
        elif name == "random":
            rules.append(Rule("random", "random_key", -1.0, "(uniform)"))
        elif name == "auto":
            raise ValueError("rule auto stands for u or u spread over places by the budget: resolve it with auto_choice first")
        else:
            raise ValueError(f"unknown rule {name!r}; known: {', '.join(RULE_COLUMNS)}")
    return rules


def with_random_key(scores: pd.DataFrame, seed: int) -> pd.DataFrame:
    """Add the ``random_key`` column (uniform in [0, 1), fixed by ``seed`` and the frame order)."""
    ordered = scores.sort_values(KEY_COLUMNS, kind="mergesort")
    key = pd.Series(np.random.default_rng(seed).random(len(ordered)), index=ordered.index)
    return scores.assign(random_key=key.reindex(scores.index).to_numpy())


def passing(scores: pd.DataFrame, rules: list[Rule], combine: Literal["any", "all"]) -> tuple[np.ndarray, list[str]]:
    """Boolean mask of frames passing the combined rules, and per frame the rules it passed."""
    hits = np.stack([scores[r.column].to_numpy(dtype=np.float64) > r.threshold for r in rules])
    mask = hits.any(axis=0) if combine == "any" else hits.all(axis=0)
    names = [",".join(r.description for r, hit in zip(rules, col) if hit) for col in hits.T]
    return mask, names


def _gain(places, places_u, scene: str, covered: set) -> float:
    return float(sum(u for p, u in zip(places, places_u) if p == NO_PLACE or (scene, p) not in covered))


def spread_over_places(ranked: pd.DataFrame, min_frame_gap: int, budget: int | None, walk: Walk | None = None) -> pd.DataFrame:
    """Greedy by new places (the module docstring's ``spread``) over ``ranked``, which is in
    order of the ranking column (the tie-break, and the order of frames that add nothing new).

    Lazy greedy: a frame's gain only falls as places are covered, so a stale heap entry is
    re-scored and pushed back instead of re-scoring every frame at every step.
    """
    walk = walk or Walk(min_frame_gap)
    n = len(ranked) if budget is None else min(budget, len(ranked))
    scenes = ranked["scene_id"].tolist()
    places, places_u = ranked["places"].tolist(), ranked["places_u"].tolist()
    classes = frame_classes(ranked, walk)
    heap = [(-_gain(places[i], places_u[i], scenes[i], set()), i) for i in range(len(ranked))]
    heapq.heapify(heap)
    covered: set = set()
    episodes, frames = ranked["episode_index"].tolist(), ranked["frame_index"].tolist()
    order: list[int] = []
    gains: list[float] = []
    while heap and len(order) < n:
        neg, i = heapq.heappop(heap)
        gain = _gain(places[i], places_u[i], scenes[i], covered)
        if gain < -neg - 1e-12:  # stale: re-score and let it compete again
            heapq.heappush(heap, (-gain, i))
            continue
        if gain <= 0:
            break  # nothing new anywhere: the rest follow in ranking order
        if not walk.allows(scenes[i], int(episodes[i]), int(frames[i]), classes[i]):
            continue
        walk.keep(scenes[i], int(episodes[i]), int(frames[i]), classes[i])
        order.append(i)
        gains.append(gain)
        covered.update((scenes[i], p) for p in places[i] if p != NO_PLACE)
    chosen = ranked.iloc[order].assign(score=gains)
    if len(order) < n:
        rest = ranked.drop(index=ranked.index[order]).assign(score=0.0)
        chosen = pd.concat([chosen, apply_gap_and_budget(rest, min_frame_gap, n - len(order), walk)])
    return chosen


@dataclass
class Selection:
    """The ``selections`` table and what shaped it."""

    table: pa.Table
    excluded: int = 0
    """Scored frames left out because an earlier round labeled them."""
    capped: dict[int, int] = field(default_factory=dict)
    """Per class id, passing frames passed over because the class had its share of the budget."""
    covered_objects: int | None = None
    """With ``cover``: the map objects the chosen frames show (curator.selection.cover)."""


def choose_frames(
    scores: pd.DataFrame,
    rules: list[Rule],
    combine: Literal["any", "all"] = "any",
    rank_by: str | None = None,
    budget: int | None = None,
    min_frame_gap: int = 0,
    allow_empty: bool = False,
    spread: bool = False,
    exclude: Collection[tuple[str, int, int]] = (),
    max_class_share: float | None = None,
    cover: dict | None = None,
) -> Selection:
    """The selection for ``scores`` (a DataFrame with the scores columns), leaving out the frame
    keys in ``exclude`` (labeled in earlier rounds).

    ``cover`` (frame key -> its map objects, curator.selection.cover.frame_objects) spends the
    budget on distinct map objects first, over every scored frame, then on the ranked passing ones.

    Raises :class:`EmptySelectionError` when nothing passes, unless ``allow_empty``.
    """
    if not rules:
        raise ValueError("select needs at least one rule")
    rank_by = rank_by or rules[0].column
    walk = Walk(min_frame_gap, class_cap(max_class_share, budget))
    if len(scores) == 0:
        if allow_empty:
            return Selection(SELECTIONS.schema.empty_table())
        raise EmptySelectionError("select: the scores table is empty (no frames were scored); nothing to select")
    excluded = np.zeros(len(scores), bool)
    if exclude:
        exclude = set(exclude)
        keys = zip(scores["scene_id"], scores["episode_index"], scores["frame_index"])
        excluded = np.fromiter(((str(s), int(e), int(f)) in exclude for s, e, f in keys), bool, len(scores))
        for s, e, f in exclude:  # earlier rounds' frames count for the gap
            walk.kept_frames.setdefault((s, e), []).append(f)
    mask, passed = passing(scores, rules, combine)
    mask &= ~excluded
    if not mask.any() and not allow_empty:
        best = ", ".join(f"max {r.column} = {scores[r.column][~excluded].max():.4g}" for r in rules) if (~excluded).any() else ""
        left = f"; {int(excluded.sum())} frames were labeled in earlier rounds" if excluded.any() else ""
        raise EmptySelectionError(
            f"select: no frame passes {f' {combine} '.join(r.description for r in rules)} "
            f"over {len(scores)} scored frames ({best}{left}); lower the threshold(s) or set allow_empty: true"
        )
    chosen = scores.assign(rule=passed, score=scores[rank_by].astype(np.float64))[mask]
    chosen = chosen.sort_values(["score", *KEY_COLUMNS], ascending=[False, True, True, True], kind="mergesort")
    covered = None
    if cover is not None:
        everything = scores[~excluded].assign(rule="", score=0.0)
        chosen, covered = cover_first(everything, chosen, cover, budget, walk)
    elif spread:
        chosen = spread_over_places(chosen, min_frame_gap, budget, walk)
    else:
        chosen = apply_gap_and_budget(chosen, min_frame_gap, budget, walk)
    out = chosen[[*KEY_COLUMNS, "rule", "score"]].assign(rank=np.arange(len(chosen), dtype=np.int32))
    table = pa.Table.from_pandas(out.reset_index(drop=True), schema=SELECTIONS.schema, preserve_index=False)
    return Selection(table, int(excluded.sum()), dict(walk.capped), covered)


def select_frames(scores: pd.DataFrame, rules: list[Rule], **options) -> pa.Table:
    """:func:`choose_frames`' ``selections`` table alone."""
    return choose_frames(scores, rules, **options).table
