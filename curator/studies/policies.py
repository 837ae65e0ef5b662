"""Which exploration policies ship with curator, and how were they trained? One PPO run per
trained reward (EITS, coverage, Semantic Curiosity) on the exploration study's settings, at the
budget that study showed to pay (pipelines/policies.yaml; ``python -m curator.exploration.shipped``
copies the results into the package)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from curator.exploration import SHIPPED_NAMES
from curator.studies.common import generated, stage
from curator.studies.exploration import EXPLORATION


@dataclass(frozen=True)
class PoliciesPreset:
    """The exploration policies that ship with curator (curator/exploration/shipped/): one per trained
    reward, on the exploration comparison's settings, at a budget the comparison showed to pay."""

    workdir: str = "runs/policies"
    seed: int = 0
    rewards: tuple[str, ...] = SHIPPED_NAMES
    """Trained in this order: EITS first (the paper's method), coverage next (no detector, the fastest)."""
    env_steps: int = 300_000
    """At 300k env steps EITS (one seed) collected +8.15 +- 2.78 more frames with u > 0.1 per held-out
    episode than random goals; at 60k it did not differ (benchmarks/results/archive/2026-12-22_exploration.md)."""
    delta: float = EXPLORATION.delta


SHIPPED_POLICIES = PoliciesPreset()


def build_policies(preset: PoliciesPreset = SHIPPED_POLICIES) -> dict[str, Any]:
    """pretrain -> one train_policy stage per reward (``policy_<reward>``), each resumable update by update."""
    stages: list[dict] = [stage("pretrain", "pretrain", {})]
    for reward in preset.rewards:
        params = {**EXPLORATION.policy, "reward": reward, **({"delta": preset.delta} if reward.startswith("eits") else {}),
                  "env_steps": preset.env_steps}
        stages.append(stage(f"policy_{reward}", "train_policy", params, ["pretrain"], preset.seed))
    return {"workdir": preset.workdir, "seed": 0,
            "settings": {"device": "auto", "image_width": 160, "image_height": 120}, "stages": stages}


def render_policies(preset: PoliciesPreset = SHIPPED_POLICIES) -> str:
    comment = (
        "# trains the exploration policies that ship with curator. Edit the preset there, not this file.\n"
        "# Two CPU cores: about 47 min for EITS and for Semantic Curiosity each (107 steps/s), less for\n"
        "# coverage (no detector). Every PPO update is checkpointed, so a killed run goes on where it stopped:\n#\n"
        "#   curator run pipelines/policies.yaml\n"
        "#   python -m curator.exploration.shipped runs/policies    # copy the trained policies into the package\n"
    )
    return generated(__name__, "PoliciesPreset", comment, build_policies(preset))
