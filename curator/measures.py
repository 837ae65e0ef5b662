"""Uncertainty and disagreement measures: small pure torch functions, formula in each docstring.

Which distribution each measure reads (decided once, here):

* Detections carry ``probs`` over C+1 entries, background first (curator.store.schemas).
* ``u`` (paper Eq. 4) and the margin read the paper's ``P_i`` over the C *categories*: the
  background entry is dropped and the rest is **not** renormalised, i.e. the per-category scores
  a Mask R-CNN head reports (detectron2 drops the background column the same way). The paper's
  delta = 0.1 was tuned on such scores. Use :func:`category_probs` to get them.
* Entropy (the paper's ECS variant) and least confidence need a proper distribution, so they read
  all C+1 entries (background included: "is it an object at all" is part of the uncertainty).
  Entropy is in nats and not normalised by default (threshold 0.4 nats, the paper's value; pass
  ``normalise=True`` to divide by ln(n)).
* Map disagreement compares full C+1 distributions; the map stores only the C category channels
  and a voxel's background share is ``1 - sum`` (:func:`with_background`).

All functions reduce over the last axis and broadcast over leading axes.
"""

from __future__ import annotations

import math

import torch

KL_EPS = 1e-6
"""Added to both arguments of the log in :func:`kl_divergence` (keeps log(0) finite)."""


def category_probs(probs: torch.Tensor) -> torch.Tensor:
    """``(..., C+1)`` -> ``(..., C)``: drop the background entry (index 0), no renormalisation."""
    return probs[..., 1:]


def with_background(class_probs: torch.Tensor) -> torch.Tensor:
    """``(..., C)`` category mass -> ``(..., C+1)`` distribution: ``p_bg = clamp(1 - sum_k p_k, 0)``."""
    bg = (1.0 - class_probs.sum(dim=-1, keepdim=True)).clamp_min(0.0)
    return torch.cat([bg, class_probs], dim=-1)


def _top2(p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    if p.shape[-1] < 2:
        raise ValueError("need at least two classes")
    top = torch.topk(p, 2, dim=-1).values
    return top[..., 0], top[..., 1]


def second_max(p: torch.Tensor) -> torch.Tensor:
    """Paper Eq. 4: ``u = Second_max(P)``, the second-largest entry (pass category probabilities)."""
    return _top2(p)[1]


def margin(p: torch.Tensor) -> torch.Tensor:
    """Best-versus-second-best margin ``p_(1) - p_(2)`` (small = uncertain)."""
    first, second = _top2(p)
    return first - second


def margin_uncertainty(p: torch.Tensor) -> torch.Tensor:
    """``1 - (p_(1) - p_(2))`` in [0, 1]: the margin turned into "higher = more uncertain".

    This is what the ``margin_max`` column of ``scores`` aggregates, so that every ``*_max``
    column points the same way.
    """
    return 1.0 - margin(p)


def entropy(p: torch.Tensor, normalise: bool = False) -> torch.Tensor:
    """Shannon entropy ``H = -sum_k p_k ln p_k`` in nats (0 ln 0 = 0).

    ``normalise=True`` divides by ``ln n`` so that the uniform distribution over n entries gives 1.
    """
    h = -torch.special.xlogy(p, p).sum(dim=-1)
    if normalise:
        h = h / math.log(p.shape[-1])
    return h


def least_confidence(p: torch.Tensor) -> torch.Tensor:
    """Least confidence normalised to [0, 1]: ``(1 - p_max) * n / (n - 1)``.

    0 for a one-hot, 1 for the uniform distribution over n entries. modAL, libact and distil
    report the unnormalised ``1 - p_max``; the n/(n-1) factor follows R. Munro's
    uncertainty-sampling reference code (Human-in-the-Loop Machine Learning, 2021) so that the
    value does not depend on the number of classes' floor ``1/n``.
    """
    n = p.shape[-1]
    return (1.0 - p.max(dim=-1).values) * (n / (n - 1))


def kl_divergence(p: torch.Tensor, q: torch.Tensor, eps: float = KL_EPS) -> torch.Tensor:
    """``KL(p || q) = sum_k p_k (ln(p_k + eps) - ln(q_k + eps))`` in nats, per leading index.

    Terms with ``p_k = 0`` contribute 0; identical arguments give exactly 0. The eps keeps a
    category that ``q`` never saw (q_k = 0) finite: at most about ``p_k * ln(1/eps)`` = 13.8 p_k.
    """
    return (p * (torch.log(p + eps) - torch.log(q + eps))).sum(dim=-1)


def map_disagreement(m_t: torch.Tensor, m_prev: torch.Tensor, eps: float = KL_EPS) -> torch.Tensor:
    """Paper's r_d per voxel: ``KL(m_t || M_{t-1})`` on full C+1 distributions.

    Both arguments are ``(..., C)`` category channels as the map stores them; the background
    share ``1 - sum`` is restored first (:func:`with_background`). Callers reduce over the voxels
    seen before *and* now (see :class:`curator.mapping.SemanticVoxelMap`).
    """
    return kl_divergence(with_background(m_t), with_background(m_prev), eps)


def coverage_gain_m2(explored_before: torch.Tensor, explored_after: torch.Tensor, cell_area_m2: float) -> torch.Tensor:
    """Active Neural SLAM coverage reward: newly explored top-down area in m².

    ``(..., L, W)`` bool maps -> ``(...)``: ``cell_area * #(after & ~before)``.
    """
    new = explored_after & ~explored_before
    return new.flatten(-2).sum(dim=-1).to(torch.float32) * cell_area_m2


def inconsistent_cells(label_map: torch.Tensor) -> torch.Tensor:
    """Semantic Curiosity's inconsistency: number of top-down cells labelled with > 1 category.

    Chaplot et al., "Semantic Curiosity for Active Visual Learning", ECCV 2020 (arXiv 2006.09367),
    Sec. 3: a binary K x M x M top-down map where entry (k, x, y) is 1 if category k was
    predicted at (x, y) in any frame of the trajectory so far; the curiosity of a trajectory is
    ``sum_{x,y} 1[sum_k map[k, x, y] > 1]``, and the per-step reward is its increase.

    ``(..., C, L, W)`` bool -> ``(...)`` int64.
    """
    return (label_map.sum(dim=-3) > 1).flatten(-2).sum(dim=-1)


def aggregate(values: torch.Tensor, threshold: float) -> tuple[float, float, int]:
    """Frame aggregation of per-object values: ``(max, mean, #values > threshold)``.

    A frame with no objects gives ``(0.0, 0.0, 0)`` (the ``scores`` table's rule: n_objects = 0
    and 0.0 for every object measure), so "nothing detected" never looks uncertain.
    """
    if values.numel() == 0:
        return 0.0, 0.0, 0
    return float(values.max()), float(values.mean()), int((values > threshold).sum())


def batch_u_max(instance_probs: list[torch.Tensor]) -> torch.Tensor:
    """Per-env largest u over that env's objects: a list of ``(N_b, C+1)`` -> ``(B,)``.

    An env with no objects gets 0.0 (the frame-aggregation rule of :func:`aggregate`).
    """
    values = [second_max(category_probs(p)).max() if p.shape[0] else torch.zeros((), device=p.device) for p in instance_probs]
    return torch.stack(values).to(torch.float32) if values else torch.zeros(0)
