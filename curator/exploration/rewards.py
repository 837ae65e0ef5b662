"""Exploration rewards, one per compared method, selected by name in the pipeline YAML.

=====================  ================================================================
``reward``             per local step, per environment
=====================  ================================================================
``eits``               ``w_d * r_d + w_u * r_u`` (the paper), each term divided by its
                       running mean first (``balance``, see :class:`TermBalance`). ``r_d`` = disagreement
                       ``KL(m_t || M_{t-1})`` of the 3D semantic distribution map, summed
                       over the voxels seen before and now (``disagreement: mean``
                       averages instead); ``r_u`` = 1 if some detected object's
                       second-largest category probability ``u`` exceeds ``delta`` (0.1).
``eits_no_rd``         ablation "w/o SDD": ``w_u * r_u`` only.
``eits_no_ru``         ablation "w/o SDU": ``w_d * r_d`` only.
``coverage``           newly explored top-down area in m^2 (Active Neural SLAM).
``semantic_curiosity`` increase in 2D-map cells labelled with more than one category
                       (Chaplot et al. 2020).
``random``             no reward and no training: uniformly random long-term goals.
=====================  ================================================================

The measures come from :class:`curator.mapping.SemanticVoxelMap` (``StepMeasures``) and
:mod:`curator.measures`; nothing is re-derived here. A global step's reward is the sum
of its local steps' rewards, times PPO's ``reward_coef`` (0.02), applied by the rollout.
Every term is also returned on its own, so training curves show all of them whatever is trained.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from curator.measures import category_probs, second_max

SEMANTIC_REWARDS = ("eits", "eits_no_rd", "eits_no_ru", "semantic_curiosity")
"""Rewards computed from the detector's class distributions: training and walking with them needs a detector."""

RewardName = Literal["eits", "eits_no_rd", "eits_no_ru", "coverage", "semantic_curiosity", "random"]
REWARD_NAMES: tuple[str, ...] = RewardName.__args__  # type: ignore[attr-defined]
TERMS = ("r_d", "r_u", "coverage_m2", "inconsistency")
"""Reward terms measured at every step (whichever reward is trained)."""


class RewardWeights(BaseModel):
    """The reward's weights and options; the ``train_policy`` stage's params embed these fields
    (its ``reward`` key is :attr:`RewardConfig.name`)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    w_d: float = Field(1.0, ge=0, description="EITS weight of the disagreement reward r_d.")
    w_u: float = Field(1.0, ge=0, description="EITS weight of the uncertainty reward r_u.")
    delta: float = Field(0.1, gt=0, lt=1, description="r_u = 1 when some object's second-largest class probability exceeds delta.")
    disagreement: Literal["sum", "mean"] = Field("sum", description="r_d: KL summed over the voxels seen before and now, or averaged.")
    balance: bool = Field(True, description="eits: divide r_d and r_u by their running means before weighting (raw scales differ ~30x).")


def check_reward(name: str, w_d: float, w_u: float) -> None:
    """Reject an ``eits`` reward whose two weights are zero: nothing would be trained."""
    if name == "eits" and w_d == 0 and w_u == 0:
        raise ValueError("eits with w_d = w_u = 0 has no reward; use reward 'random' instead")


class RewardConfig(RewardWeights):
    """Which reward trains the policy, and its weights."""

    name: RewardName = Field("eits", description="eits | eits_no_rd | eits_no_ru | coverage | semantic_curiosity | random.")

    @model_validator(mode="after")
    def _some_weight(self) -> RewardConfig:
        check_reward(self.name, self.w_d, self.w_u)
        return self

    @property
    def trains(self) -> bool:
        """False for ``random`` (nothing to learn)."""
        return self.name != "random"

    def weights(self) -> dict[str, float]:
        """Weight of each term in :data:`TERMS` for this reward."""
        w = dict.fromkeys(TERMS, 0.0)
        if self.name == "eits":
            w["r_d"], w["r_u"] = self.w_d, self.w_u
        elif self.name == "eits_no_rd":
            w["r_u"] = self.w_u
        elif self.name == "eits_no_ru":
            w["r_d"] = self.w_d
        elif self.name == "coverage":
            w["coverage_m2"] = 1.0
        elif self.name == "semantic_curiosity":
            w["inconsistency"] = 1.0
        return w


def uncertainty_reward(instance_probs: Sequence[np.ndarray | torch.Tensor], delta: float) -> torch.Tensor:
    """``(B,)`` r_u: 1.0 where some instance of the frame has ``u = Second_max(P) > delta``.

    ``instance_probs[b]`` is frame b's ``(K, C+1)`` class distributions (K may be 0); ``P`` is the
    category part (background dropped, not renormalised: :func:`category_probs`).
    """
    out = torch.zeros(len(instance_probs))
    for b, probs in enumerate(instance_probs):
        p = torch.as_tensor(probs, dtype=torch.float32)
        if p.ndim == 2 and p.shape[0] > 0:
            out[b] = float(bool((second_max(category_probs(p)) > delta).any()))
    return out


def reward_terms(measures: object, instance_probs: Sequence[np.ndarray | torch.Tensor], config: RewardConfig) -> dict[str, torch.Tensor]:
    """Every term of :data:`TERMS` for one local step, ``(B,)`` float32 each, on the CPU.

    ``measures`` is the :class:`curator.mapping.StepMeasures` of this step's map update.
    """
    disagreement = measures.disagreement if config.disagreement == "sum" else measures.disagreement_mean  # type: ignore[attr-defined]
    return {
        "r_d": disagreement.detach().float().cpu(),
        "r_u": uncertainty_reward(instance_probs, config.delta),
        "coverage_m2": measures.coverage_gain_m2.detach().float().cpu(),  # type: ignore[attr-defined]
        "inconsistency": measures.inconsistency_gain.detach().float().cpu(),  # type: ignore[attr-defined]
    }


class TermBalance:
    """Running mean of each reward term per step, to put the terms of ``eits`` on one scale.

    r_d and r_u come in very different units: with the built-in detector at 128 x 128, r_d
    (KL summed over voxels) is ~10-30 nats per step while r_u (0 or 1) averages ~0.7, so the
    paper's ``r_d + r_u`` taken literally is r_d alone. With ``balance`` on, each term of a
    multi-term reward is divided by its running mean over all steps seen so far (kept in the
    training checkpoint), so ``w_d = w_u = 1`` weighs both equally whatever the detector,
    resolution or voxel size. Single-term rewards are left as they are (PPO normalises the
    advantages anyway).
    """

    def __init__(self) -> None:
        self.sums = dict.fromkeys(TERMS, 0.0)
        self.count = 0

    def update(self, terms: dict[str, torch.Tensor]) -> None:
        for k in TERMS:
            self.sums[k] += float(terms[k].sum())
        self.count += int(terms[TERMS[0]].numel())

    def scale(self, term: str) -> float:
        mean = self.sums[term] / max(self.count, 1)
        return mean if mean > 1e-8 else 1.0

    def state_dict(self) -> dict:
        return {"sums": dict(self.sums), "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.sums, self.count = dict(state["sums"]), int(state["count"])


def combine(terms: dict[str, torch.Tensor], config: RewardConfig, balance: TermBalance | None = None) -> torch.Tensor:
    """The trained reward: the weighted sum of the terms (zeros for ``random``).

    With ``balance`` (and ``config.balance``) the terms of a multi-term reward are first divided
    by their running means (see :class:`TermBalance`); ``balance`` is updated with ``terms`` first.
    """
    w = {k: v for k, v in config.weights().items() if v}
    total = torch.zeros_like(terms["r_d"])
    scaled = balance is not None and config.balance and len(w) > 1
    if balance is not None:
        balance.update(terms)
    for k, weight in w.items():
        total = total + weight * (terms[k] / balance.scale(k) if scaled else terms[k])  # type: ignore[union-attr]
    return total
