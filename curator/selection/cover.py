"""Cover first: spend a label budget on distinct 3D objects of the map, one well-visible view
each, before any second view of an object, then on uncertain views.

At 150 labels the low-budget literature finds covering picks beat uncertain ones (TypiClust,
ProbCover; for detection OFDS and CSOD pick objects, not frames). curator's map already knows the
objects: ``pseudo_label`` cuts the fused map into 3D objects and labels every frame that sees one
(its ``labels``, ``label_source: map``, and ``map_objects``). A frame's gain is the sum, over the
objects it shows well (a mask of at least ``min_area`` pixels) that no chosen frame shows yet, of
the frames each object was labeled in: the views one human label on it would reach through
``propagate``. Objects are covered class by class in turn (the class with the fewest covered
objects first, by the map's predicted category), so one common category does not take the
budget. When no frame adds an object, the rest of the budget goes down the rule's ranking
(u > delta best first by default), under the same frame gap.
"""

from __future__ import annotations

import heapq
from collections import defaultdict

import pandas as pd

from curator.selection.walk import KEY_COLUMNS, Walk, apply_gap_and_budget

ObjectKey = tuple[str, int, int]
"""(scene_id, episode_index, object_id): a map object lives in one episode's map."""


def frame_objects(map_labels: pd.DataFrame, map_objects: pd.DataFrame, min_area: int) -> dict[tuple[str, int, int], list[tuple[ObjectKey, int, int]]]:
    """Frame key -> [(object, category, views)] for every map object the frame shows with a mask
    of at least ``min_area`` pixels; views: the frames that object was labeled in."""
    views = {(str(r.scene_id), int(r.episode_index), int(r.object_id)): (int(r.category_id), int(r.frames))
             for r in map_objects.itertuples()}
    out: dict[tuple[str, int, int], list[tuple[ObjectKey, int, int]]] = defaultdict(list)
    seen = map_labels[map_labels.area >= min_area]
    for r in seen.itertuples():
        obj = (str(r.scene_id), int(r.episode_index), int(r.annotation_index))
        if obj in views:
            category, n = views[obj]
            out[(str(r.scene_id), int(r.episode_index), int(r.frame_index))].append((obj, category, n))
    return dict(out)


def _gains(objs: list[tuple[ObjectKey, int, int]], covered: set[ObjectKey]) -> dict[int, int]:
    """Per category: the views of the frame's objects not covered yet."""
    out: dict[int, int] = defaultdict(int)
    for obj, category, n in objs:
        if obj not in covered:
            out[category] += n
    return out


def cover_objects(candidates: pd.DataFrame, objects: dict, budget: int | None, walk: Walk) -> tuple[pd.DataFrame, int]:
    """Greedy cover of the map objects over ``candidates`` (scores rows, any order), class by class
    in turn; the chosen rows with ``score`` = views gained and ``rule`` naming the objects, and the
    number of objects covered. Lazy greedy per class: a frame's gain only falls as objects are covered."""
    covered: set[ObjectKey] = set()
    per_class: dict[int, int] = defaultdict(int)
    rows = candidates.reset_index(drop=True)
    keys = list(zip(rows.scene_id.astype(str), rows.episode_index.astype(int), rows.frame_index.astype(int)))
    heaps: dict[int, list[tuple[int, int, int]]] = defaultdict(list)
    for i, key in enumerate(keys):
        gains = _gains(objects.get(key, []), covered)
        total = sum(gains.values())
        for category, g in gains.items():
            heaps[category].append((-g, -total, i))
    for heap in heaps.values():
        heapq.heapify(heap)
    order, scores, names = [], [], []
    limit = len(rows) if budget is None else budget
    while len(order) < limit and any(heaps.values()):
        category = min((c for c in heaps if heaps[c]), key=lambda c: (per_class[c], c))
        neg, neg_total, i = heapq.heappop(heaps[category])
        gains = _gains(objects.get(keys[i], []), covered)
        g, total = gains.get(category, 0), sum(gains.values())
        if g == 0:
            continue  # its objects of this class are covered: drop it from this class's heap
        if (g, total) < (-neg, -neg_total):  # stale: re-score and let it compete again
            heapq.heappush(heaps[category], (-g, -total, i))
            continue
        scene, episode, frame = keys[i]
        if not walk.allows(scene, episode, frame):
            continue
        walk.keep(scene, episode, frame)
        new = [obj for obj, _, _ in objects[keys[i]] if obj not in covered]
        for obj, c, _ in objects[keys[i]]:
            if obj not in covered:
                per_class[c] += 1
        covered.update(new)
        order.append(i)
        scores.append(float(total))
        names.append(f"cover: {len(new)} new object(s)")
    chosen = rows.iloc[order].assign(score=scores, rule=names)
    return chosen, len(covered)


def cover_first(scores: pd.DataFrame, ranked: pd.DataFrame, objects: dict, budget: int | None, walk: Walk) -> tuple[pd.DataFrame, int]:
    """Cover the map objects over every scored frame, then fill the budget from ``ranked`` (the
    frames passing the rules, best first) under the same walk; the chosen rows and the objects covered."""
    covered, n_objects = cover_objects(scores, objects, budget, walk)
    left = None if budget is None else budget - len(covered)
    if left == 0:
        return covered, n_objects
    taken = set(map(tuple, covered[KEY_COLUMNS].itertuples(index=False)))
    rest = ranked[[tuple(k) not in taken for k in ranked[KEY_COLUMNS].itertuples(index=False)]]
    return pd.concat([covered, apply_gap_and_budget(rest, walk.min_frame_gap, left, walk)]), n_objects
