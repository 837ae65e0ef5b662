"""Do the policies that ship with curator walk held-out houses differently from random goals?
Every shipped policy, random long-term goals and random navigable goals walk the same held-out
houses from the same start poses, paired episode by episode: uncertain frames, m² explored, label
inconsistency, objects seen (pipelines/shipped_exploration.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from curator.exploration import SHIPPED_NAMES
from curator.studies.common import RESULTS, generated, stage
from curator.studies.exploration import EXPLORATION


@dataclass(frozen=True)
class ShippedExplorationPreset:
    """How the shipped policies walk held-out houses, paired episode by episode with random goals."""

    workdir: str = "runs/shipped_exploration"
    seeds: tuple[int, ...] = (0, 1, 2)
    """Walk seeds: each seed gives every policy the same start poses in the same houses (the policies
    themselves are the shipped ones, one training seed each)."""
    policies: tuple[str, ...] = SHIPPED_NAMES
    collect: dict[str, Any] = field(default_factory=lambda: dict(EXPLORATION.collect))
    thresholds: tuple[float, ...] = (0.1, 0.2, 0.3)


SHIPPED_EXPLORATION = ShippedExplorationPreset()
SHIPPED_NAMES_SHOWN = {"eits": "EITS (shipped)", "coverage": "Coverage (shipped)", "semantic_curiosity": "Semantic Curiosity (shipped)"}


def build_shipped_exploration(preset: ShippedExplorationPreset = SHIPPED_EXPLORATION) -> dict[str, Any]:
    """pretrain, a 'random' policy file; per seed: collect with random goals on the agent's map (the
    reference), with random navigable goals (the demo's walker) and with each shipped policy on
    held-out houses -> detect -> score; then compare_exploration (u, m², inconsistency, objects seen)."""
    stages: list[dict] = [stage("pretrain", "pretrain", {}),
                          stage("policy_random", "train_policy", {**EXPLORATION.policy, "reward": "random", "env_steps": 1})]
    walkers = {"Random": ("random", {"policy": "learned"}, ["policy_random"]),
               "Random goals (true map)": ("random_goal", {"policy": "random_goal"}, [])}
    walkers |= {SHIPPED_NAMES_SHOWN[p]: (p, {"policy": p}, []) for p in preset.policies}
    rows: dict[str, list[str]] = {}
    collects: dict[str, str] = {}
    for seed in preset.seeds:
        for shown, (tag, policy, inputs) in walkers.items():
            t = f"{tag}_s{seed}"
            stages.append(stage(f"collect_{t}", "collect", {**preset.collect, **policy}, inputs or None, seed))
            stages.append(stage(f"detect_{t}", "detect", None, [f"collect_{t}", "pretrain"], seed))
            stages.append(stage(f"score_{t}", "score", {"u_threshold": preset.thresholds[0]}, [f"collect_{t}", f"detect_{t}"], seed))
            rows.setdefault(shown, []).append(f"score_{t}")
            collects[f"score_{t}"] = f"collect_{t}"
    stages.append(stage("compare", "compare_exploration", {
        "title": "How the shipped exploration policies walk held-out houses",
        "policies": rows, "thresholds": list(preset.thresholds), "reference": "Random", "collects": collects,
        "publish_dir": f"{RESULTS}/shipped_exploration",
    }, [s for names in rows.values() for s in names] + list(collects.values())))
    return {"workdir": preset.workdir, "seed": 0,
            "settings": {"device": "auto", "image_width": 160, "image_height": 120}, "stages": stages}


def render_shipped_exploration(preset: ShippedExplorationPreset = SHIPPED_EXPLORATION) -> str:
    comment = (
        "# do the policies that ship with curator walk differently from random goals? Edit the preset there.\n"
        f"# Per walk seed ({', '.join(map(str, preset.seeds))}), every policy walks the same {preset.collect['scenes']} held-out `test` houses\n"
        f"# x {preset.collect['episodes_per_scene']} episodes x {preset.collect['steps']} steps from the same start poses; the pre-trained detector scores every\n"
        "# frame. The compare stage pairs each policy with Random (random long-term goals on the agent's own\n"
        "# map, the paper's baseline) episode by episode: frames with u > delta, m² explored, label\n"
        "# inconsistency and distinct target objects seen. About 5 min per walk on two CPU cores.\n#\n"
        "#   curator run pipelines/shipped_exploration.yaml\n"
    )
    return generated(__name__, "ShippedExplorationPreset", comment, build_shipped_exploration(preset))
