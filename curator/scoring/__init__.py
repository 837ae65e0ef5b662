"""Uncertainty and disagreement measures, per-frame scoring of episodes, and frame selection."""

from curator.scoring.measures import (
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
