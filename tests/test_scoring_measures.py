"""Uncertainty and disagreement measures on vectors whose answers are worked out by hand."""

from __future__ import annotations

import math

import pytest
import torch

from curator.measures import (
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

P = torch.tensor([0.1, 0.6, 0.3])


def test_second_max_margin_on_known_vector():
    assert second_max(P).item() == pytest.approx(0.3)
    assert margin(P).item() == pytest.approx(0.3)
    assert margin_uncertainty(P).item() == pytest.approx(0.7)


def test_entropy_on_known_vectors():
    h = -(0.1 * math.log(0.1) + 0.6 * math.log(0.6) + 0.3 * math.log(0.3))  # 0.8979 nats
    assert entropy(P).item() == pytest.approx(h, rel=1e-6)
    assert entropy(P, normalise=True).item() == pytest.approx(h / math.log(3), rel=1e-6)
    uniform = torch.full((7,), 1 / 7)
    assert entropy(uniform).item() == pytest.approx(math.log(7))
    assert entropy(uniform, normalise=True).item() == pytest.approx(1.0)
    assert entropy(torch.tensor([0.0, 1.0, 0.0])).item() == 0.0  # 0 ln 0 = 0
    # The ECS threshold 0.4 nats: a 0.9 / 0.1 split is below it, 0.8 / 0.1 / 0.1 above.
    assert entropy(torch.tensor([0.9, 0.1])).item() == pytest.approx(0.3251, abs=1e-4)
    assert entropy(torch.tensor([0.8, 0.1, 0.1])).item() == pytest.approx(0.6390, abs=1e-4)


def test_least_confidence_normalised_to_unit_interval():
    assert least_confidence(P).item() == pytest.approx((1 - 0.6) * 3 / 2)  # 0.6
    assert least_confidence(torch.full((7,), 1 / 7)).item() == pytest.approx(1.0)
    assert least_confidence(torch.tensor([0.0, 1.0, 0.0])).item() == 0.0


def test_measures_broadcast_over_objects():
    probs = torch.tensor([[0.2, 0.5, 0.3, 0, 0, 0, 0], [0.05, 0.0, 0.0, 0.9, 0.05, 0, 0]])
    cats = category_probs(probs)
    assert cats.shape == (2, 6)
    assert second_max(cats).tolist() == pytest.approx([0.3, 0.05])
    assert margin(cats).tolist() == pytest.approx([0.2, 0.85])


def test_u_reads_categories_without_background_and_without_renormalising():
    """Paper Eq. 4 over the C categories: background 0.5 is not a competitor."""
    probs = torch.tensor([0.5, 0.35, 0.15, 0, 0, 0, 0])
    assert second_max(category_probs(probs)).item() == pytest.approx(0.15)
    assert second_max(probs).item() == pytest.approx(0.35)  # what including background would give


def test_kl_of_known_distributions():
    p, q = torch.tensor([0.5, 0.5]), torch.tensor([0.25, 0.75])
    expected = 0.5 * math.log(0.5 / 0.25) + 0.5 * math.log(0.5 / 0.75)  # 0.1438
    assert kl_divergence(p, q, eps=0.0).item() == pytest.approx(expected, rel=1e-6)
    assert kl_divergence(p, q).item() == pytest.approx(expected, rel=1e-4)
    assert kl_divergence(p, p).item() == 0.0
    # Not symmetric.
    assert kl_divergence(q, p, eps=0.0).item() == pytest.approx(0.25 * math.log(0.5) + 0.75 * math.log(1.5))
    # One-hot against a distribution that gave it zero mass: bounded by eps.
    assert kl_divergence(torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0])).item() == pytest.approx(
        math.log((1 + 1e-6) / 1e-6), rel=1e-6
    )


def test_map_disagreement_restores_background():
    # m_t: chair 0.5 (bg 0.5); M_prev: chair 0.25 (bg 0.75) -> same as the KL above.
    m_t, m_prev = torch.tensor([0.5, 0, 0, 0, 0, 0]), torch.tensor([0.25, 0, 0, 0, 0, 0])
    assert with_background(m_t).tolist() == pytest.approx([0.5, 0.5, 0, 0, 0, 0, 0])
    expected = 0.5 * math.log(2) + 0.5 * math.log(0.5 / 0.75)
    assert map_disagreement(m_t, m_prev).item() == pytest.approx(expected, rel=1e-4)


def test_coverage_gain_and_inconsistent_cells():
    before = torch.zeros(4, 4, dtype=torch.bool)
    after = before.clone()
    after[:2, :3] = True
    assert coverage_gain_m2(before, after, 0.01).item() == pytest.approx(0.06)
    assert coverage_gain_m2(after, after, 0.01).item() == 0.0
    labels = torch.zeros(3, 2, 2, dtype=torch.bool)  # C = 3 categories, 2 x 2 cells
    labels[0, 0, 0] = labels[1, 0, 0] = True  # cell (0, 0): two categories
    labels[2, 1, 1] = True  # cell (1, 1): one
    assert inconsistent_cells(labels).item() == 1


def test_frame_aggregation_and_empty_frames():
    assert aggregate(torch.tensor([0.05, 0.3, 0.2]), 0.1) == pytest.approx((0.3, 0.55 / 3, 2))
    assert aggregate(torch.tensor([]), 0.1) == (0.0, 0.0, 0)


def test_batched_u_max():
    envs = [
        torch.tensor([[0.2, 0.5, 0.3, 0, 0, 0, 0], [0.1, 0.0, 0.0, 0.9, 0.0, 0, 0]]),
        torch.zeros(0, 7),
        torch.tensor([[0.0, 0.4, 0.0, 0.0, 0.35, 0.25, 0.0]]),
    ]
    assert batch_u_max(envs).tolist() == pytest.approx([0.3, 0.0, 0.35])
