"""Drawing an evaluation set: frames at random across episodes, with a minimum of objects per class.

A set drawn uniformly holds what the houses hold: the demo's 300 `test`-house frames had 130
potted plants and 2 toilets, so toilet AP50 was 0 or 100 on a coin's throw and the mean over
classes moved with it. ``balanced_sample`` first takes, rarest class first, frames (in a seeded
random order) holding that class until it has ``min_per_class`` objects, then fills the rest of
the budget with frames in the same random order. Every frame still comes from the same walks
and every arm is scored on the same frames; rare classes are over-represented against their
share of the houses, on purpose: each class's AP then rests on enough objects to mean something.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from curator.categories import CATEGORIES


class ClassMinimumError(ValueError):
    """The candidate frames cannot meet the per-class minimum (the message names the classes)."""


def balanced_sample(counts: np.ndarray, size: int, min_per_class: int, rng: np.random.Generator,
                    class_names: Sequence[str] = CATEGORIES) -> np.ndarray:
    """Sorted indices of ``size`` frames whose objects reach ``min_per_class`` for every class.

    ``counts``: (N, C) objects of each class per candidate frame. Raises ClassMinimumError when a
    class has fewer than ``min_per_class`` objects in all candidates, or when ``size`` frames are
    too few to hold the minimum of every class.
    """
    counts = np.asarray(counts, np.int64)
    n, c = counts.shape
    totals = counts.sum(axis=0)
    short = [f"{class_names[k]} {totals[k]}" for k in range(c) if totals[k] < min_per_class]
    if short:
        raise ClassMinimumError(
            f"fewer than {min_per_class} objects in all {n} candidate frames for: {', '.join(short)}; "
            "add scenes or episodes to the collect stage, or lower min_instances_per_class")
    order = rng.permutation(n)
    chosen = np.zeros(n, bool)
    have = np.zeros(c, np.int64)
    for k in np.argsort(totals, kind="stable"):  # rarest class first
        for i in order:
            if have[k] >= min_per_class:
                break
            if not chosen[i] and counts[i, k] > 0:
                chosen[i] = True
                have += counts[i]
    if chosen.sum() > size:
        raise ClassMinimumError(
            f"{int(chosen.sum())} frames are needed to hold {min_per_class} objects of every class, more than "
            f"sample_frames {size}: raise sample_frames or lower min_instances_per_class")
    for i in order:
        if chosen.sum() >= size:
            break
        chosen[i] = True
    return np.flatnonzero(chosen)
