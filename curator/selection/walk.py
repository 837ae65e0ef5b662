"""The greedy walk every selection order shares: down ranked frames, keeping a frame unless a kept
frame of its episode lies closer than ``min_frame_gap`` or its class has its share of the budget."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import pandas as pd

KEY_COLUMNS = ["scene_id", "episode_index", "frame_index"]

NO_CLASS = 0
"""The class of a frame without an uncertain object (never capped)."""


def frame_class(places_label: Sequence[int]) -> int:
    """The predicted category most of a frame's uncertain objects share (the first, most
    uncertain, on a tie); NO_CLASS for none."""
    if len(places_label) == 0:
        return NO_CLASS
    counts = Counter(int(c) for c in places_label)
    top = max(counts.values())
    return next(int(c) for c in places_label if counts[int(c)] == top)


def class_cap(max_class_share: float | None, budget: int | None) -> int | None:
    """Frames of one class the budget may take (at least 1); None without a cap."""
    if max_class_share is None:
        return None
    if budget is None:
        raise ValueError("max_class_share caps a share of the budget: set budget too")
    return max(1, math.floor(max_class_share * budget))


@dataclass
class Walk:
    """What a greedy walk down ranked frames may keep: no two frames of an episode closer than
    ``min_frame_gap`` (counting frames kept before, e.g. by earlier rounds), at most ``cap``
    frames of one class."""

    min_frame_gap: int = 0
    cap: int | None = None
    kept_frames: dict[tuple[str, int], list[int]] = field(default_factory=dict)
    per_class: Counter = field(default_factory=Counter)
    capped: Counter = field(default_factory=Counter)
    """Frames passed over because their class was full, per class."""

    def allows(self, scene: str, episode: int, frame: int, cls: int = NO_CLASS) -> bool:
        if self.min_frame_gap > 1 and any(abs(frame - f) < self.min_frame_gap for f in self.kept_frames.get((scene, episode), ())):
            return False
        if self.cap is not None and cls != NO_CLASS and self.per_class[cls] >= self.cap:
            self.capped[cls] += 1
            return False
        return True

    def keep(self, scene: str, episode: int, frame: int, cls: int = NO_CLASS) -> None:
        self.kept_frames.setdefault((scene, episode), []).append(frame)
        if cls != NO_CLASS:
            self.per_class[cls] += 1


def frame_classes(ranked: pd.DataFrame, walk: Walk) -> list[int]:
    if walk.cap is None:
        return [NO_CLASS] * len(ranked)
    return [frame_class(labels) for labels in ranked["places_label"]]


def apply_gap_and_budget(ranked: pd.DataFrame, min_frame_gap: int, budget: int | None, walk: Walk | None = None) -> pd.DataFrame:
    """Greedy walk down ``ranked``: keep a frame unless ``walk`` forbids it (a kept frame of its
    episode closer than ``min_frame_gap``, its class full); stop after ``budget`` frames."""
    walk = walk or Walk(min_frame_gap)
    if walk.min_frame_gap <= 1 and walk.cap is None and not walk.kept_frames:  # nothing to check
        return ranked if budget is None else ranked.head(budget)
    kept_idx: list[int] = []
    columns = zip(ranked.index, ranked["scene_id"], ranked["episode_index"], ranked["frame_index"], frame_classes(ranked, walk))
    for idx, scene, ep, frame, cls in columns:
        if budget is not None and len(kept_idx) >= budget:
            break
        if not walk.allows(scene, int(ep), int(frame), cls):
            continue
        walk.keep(scene, int(ep), int(frame), cls)
        kept_idx.append(idx)
    return ranked.loc[kept_idx]


