"""Scoring: each episode replayed through the 3D map into per-frame scores (``episode``), and where
uncertain detections lie (``audit``). The measures themselves are in :mod:`curator.measures`, the
ground floor, since the map and the exploration rewards use them too."""

from curator.measures import (
    KL_EPS,
    aggregate,
    batch_u_max,
    category_probs,
    coverage_gain_m2,
    entropy,
    inconsistent_cells,
    kl_divergence,
    least_confidence,
    map_disagreement,
    margin,
    margin_uncertainty,
    second_max,
    with_background,
)

__all__ = [
    "KL_EPS",
    "aggregate",
    "batch_u_max",
    "category_probs",
    "coverage_gain_m2",
    "entropy",
    "inconsistent_cells",
    "kl_divergence",
    "least_confidence",
    "map_disagreement",
    "margin",
    "margin_uncertainty",
    "second_max",
    "with_background",
]
