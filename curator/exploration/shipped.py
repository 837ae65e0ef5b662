"""Exploration policies that ship with curator, loadable by name (``eits``, ``coverage``, ``semantic_curiosity``).

Training a policy that walks better than random goals takes about 300k env steps, 47 minutes on
two CPU cores; shipping the result lets ``collect`` use ``policy: eits`` at once, and lets
``train_policy`` start from it (``init_policy: eits``). Each policy is a folder::

    curator/exploration/shipped/<name>/
        policy.safetensors   the network's weights (fp32)
        card.json            reward, env steps, seed, map and network settings, class set,
                             detector digest, training curve, the runs it was trained in,
                             commit, and the SHA-256 of policy.safetensors

``pipelines/policies.yaml`` trains them; ``python -m curator.exploration.shipped runs/policies`` copies
each ``policy_<name>`` stage of that workdir here. ``CURATOR_POLICY_DIR`` points curator at
another folder of the same layout (a team's own policies).

Loading checks what the weights cannot say for themselves: the file's digest against the card
(a replaced or truncated file), the class set against :data:`curator.categories.CATEGORIES`, and,
when the policy starts a training run, its map and network settings against the run's.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

from curator.categories import CATEGORIES
from curator.exploration import SHIPPED_NAMES
from curator.exploration.train import PolicyLoadError

SHIPPED_DIR = Path(__file__).parent / "shipped"
WEIGHTS_FILE = "policy.safetensors"
CARD_FILE = "card.json"
CARD_FORMAT = "curator-shipped-policy"
CARD_VERSION = 1
MAX_POLICY_BYTES = 20 * 1024 * 1024
"""A shipped policy stays under 20 MB: package data, not a model hub."""
CURVE_KEYS = ("update", "env_steps", "episode_return", "explored_m2", "r_d_per_episode", "r_u_per_episode",
              "coverage_m2_per_episode", "inconsistency_per_episode", "steps_per_s", "wall_s")
"""The columns of each update's row kept on the card's training curve."""


class PolicyMismatchError(PolicyLoadError):
    """A shipped policy that does not fit where it is used (class set, map or network settings)."""


def policy_dir() -> Path:
    """Where shipped policies are read from: ``$CURATOR_POLICY_DIR`` or the package's folder."""
    return Path(os.environ.get("CURATOR_POLICY_DIR") or SHIPPED_DIR)


def available(root: Path | None = None) -> list[str]:
    """Names of the policies present in ``root`` (default :func:`policy_dir`): folders with a card."""
    root = root or policy_dir()
    return sorted(p.name for p in root.iterdir() if (p / CARD_FILE).is_file()) if root.is_dir() else []


def folder_of(name: str, root: Path | None = None) -> Path:
    """The folder of shipped policy ``name``; an error that lists what is there when it is absent."""
    root = root or policy_dir()
    folder = root / name
    if not (folder / CARD_FILE).is_file():
        have = ", ".join(available(root)) or "none"
        raise PolicyLoadError(
            f"no shipped policy {name!r} in {root} (present: {have}); train it with "
            f"`curator run pipelines/policies.yaml` and `python -m curator.exploration.shipped runs/policies`"
        )
    return folder


def read_card(name: str, root: Path | None = None) -> dict[str, Any]:
    path = folder_of(name, root) / CARD_FILE
    try:
        card = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise PolicyLoadError(f"{path}: not JSON ({exc}); restore it from the package or re-export the policy") from None
    if card.get("format") != CARD_FORMAT or int(card.get("format_version", 0)) > CARD_VERSION:
        raise PolicyLoadError(f"{path}: format {card.get('format')!r} version {card.get('format_version')!r}; "
                              f"this curator reads {CARD_FORMAT!r} up to version {CARD_VERSION}")
    return card


def check_class_set(card: dict[str, Any], name: str) -> None:
    ours, theirs = list(CATEGORIES), list(card.get("categories", []))
    if theirs != ours:
        raise PolicyMismatchError(f"shipped policy {name!r} was trained for classes {theirs}; this curator's are {ours}: "
                                  f"retrain it with pipelines/policies.yaml")


def load_shipped(name: str):
    """Shipped policy ``name`` as a :class:`curator.exploration.train.LoadedPolicy` (digest and class set checked)."""
    import torch
    from safetensors.torch import load_file

    from curator.store.digests import sha256_file
    from curator.exploration.network import GlobalPolicyNet, NetworkConfig
    from curator.exploration.planner import PlannerConfig
    from curator.exploration.rewards import RewardConfig
    from curator.exploration.rollout import LoopConfig
    from curator.exploration.train import LoadedPolicy

    card = read_card(name)
    check_class_set(card, name)
    weights = folder_of(name) / WEIGHTS_FILE
    if not weights.is_file():
        raise PolicyLoadError(f"{weights}: missing (the card is there, the weights are not); re-export the policy")
    digest = sha256_file(weights)
    if digest != card["sha256"]:
        raise PolicyLoadError(f"{weights}: SHA-256 {digest[:16]} does not match its card's {card['sha256'][:16]}; "
                              f"the file was replaced or damaged: restore it or re-export the policy")
    network = NetworkConfig.from_dict(card["network"])
    loop_d = dict(card["loop"])
    loop = LoopConfig(**{**loop_d, "planner": PlannerConfig(**loop_d["planner"])})
    with torch.device("meta"):  # no random init to overwrite: its QR decompositions took 1.1 s on two busy cores
        net = GlobalPolicyNet(network)
    net.load_state_dict(load_file(weights), assign=True)
    return LoadedPolicy(net.eval(), network, loop, RewardConfig(**card["reward"]), "learned")


def check_shipped(name: str) -> str | None:
    """Load shipped policy ``name`` as ``collect`` would, so a file, class set or map that does not
    hold up raises PolicyLoadError before any episode runs; a warning when the bundled detector is
    not the one it was trained with (it still walks, on other inputs), else None."""
    from curator.detectors.builtin.bundle import bundle_digest
    from curator.exploration.rewards import SEMANTIC_REWARDS

    card = read_card(name)
    load_shipped(name)
    trained_with = (card.get("detector") or {}).get("sha256")
    if card["reward"]["name"] in SEMANTIC_REWARDS and trained_with != bundle_digest():
        return (f"shipped policy {name!r} was trained with detector {str(trained_with)[:16]}, the bundled one is "
                f"{bundle_digest()[:16]}: its walks may differ from its card's figures")
    return None


def check_fits(card: dict[str, Any], name: str, network: dict[str, Any], loop: dict[str, Any]) -> None:
    """A shipped policy may start a training run only with that run's map and network settings."""
    check_class_set(card, name)
    keys = [("network", k) for k in ("map_size", "goal_grid", "channels", "hidden", "egocentric", "uncertainty_channel", "goal_inputs")]
    keys += [("loop", k) for k in ("map_size_m", "map_height_m", "voxel_m")]
    wanted = {"network": network, "loop": loop}
    differ = [f"{part}.{k}: policy {card[part].get(k)!r}, this run {wanted[part].get(k)!r}"
              for part, k in keys if _plain(card[part].get(k)) != _plain(wanted[part].get(k))]
    if differ:
        raise PolicyMismatchError(f"shipped policy {name!r} does not fit this run ({'; '.join(differ)}): "
                                  f"set the train_policy params to the policy's values or leave init_policy out")


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


# ----------------------------------------------------------------------------------- export


def export(stage_dir: Path, name: str, dest: Path | None = None) -> Path:
    """Write a ``train_policy`` stage folder's policy as shipped policy ``name``; returns its folder."""
    import torch
    from safetensors.torch import save_file

    from curator.provenance import code_commit
    from curator.detectors.builtin.detector import CARD_FILE as DETECTOR_CARD
    from curator.detectors.builtin.detector import WEIGHTS_FILE as DETECTOR_WEIGHTS
    from curator.store.digests import sha256_file
    from curator.exploration.train import CHECKPOINT_FILE, load_policy

    stage_dir = Path(stage_dir)
    loaded = load_policy(stage_dir)
    if loaded.kind != "learned":
        raise PolicyLoadError(f"{stage_dir}: a 'random' policy has nothing to ship")
    ckpt = stage_dir / CHECKPOINT_FILE
    if not ckpt.is_file():
        raise PolicyLoadError(f"{ckpt}: missing; export needs the training checkpoint for the card's curve and settings")
    saved = torch.load(ckpt, weights_only=True)
    cfg = saved["config"]
    if saved["update"] < _num_updates(cfg):
        raise PolicyLoadError(f"{stage_dir}: {saved['update']} of {_num_updates(cfg)} PPO updates done; finish the run first")
    detector = stage_dir / "detector"
    detector_card = json.loads((detector / DETECTOR_CARD).read_text()) if (detector / DETECTOR_CARD).is_file() else {}
    folder = Path(dest or policy_dir()) / name
    folder.mkdir(parents=True, exist_ok=True)
    weights = folder / WEIGHTS_FILE
    state = {k: v.detach().contiguous() for k, v in loaded.net.state_dict().items()}
    save_file(state, str(weights), metadata={"format": CARD_FORMAT, "name": name})
    curve = [{k: row[k] for k in CURVE_KEYS if k in row} for row in saved["curves"]]
    card = {
        "format": CARD_FORMAT, "format_version": CARD_VERSION, "name": name,
        "reward": loaded.reward.model_dump(),
        "env_steps": int(saved["env_steps"]), "updates": int(saved["update"]), "seed": int(cfg["seed"]),
        "train_scenes": list(cfg["scenes"]), "num_envs": int(cfg["num_envs"]), "image_size": [cfg["width"], cfg["height"]],
        "ppo": cfg["ppo"], "network": loaded.network.to_dict(), "loop": loaded.loop.model_dump(),
        "map": {"size_m": loaded.loop.map_size_m, "height_m": loaded.loop.map_height_m, "voxel_m": loaded.loop.voxel_m,
                "policy_input_cells": loaded.network.map_size, "goal_grid": loaded.network.goal_grid},
        "categories": list(CATEGORIES),
        "detector": {"model_id": detector_card.get("model_id"),
                     "sha256": sha256_file(detector / DETECTOR_WEIGHTS) if (detector / DETECTOR_WEIGHTS).is_file() else None},
        "training": {"runs": list(saved.get("runs") or []), "seconds": round(float(saved["seconds"]), 1),
                     "resumed": len(saved.get("runs") or []) > 1},
        "training_curve": curve,
        "exported": {"commit": code_commit(mark_dirty=True), "date": time.strftime("%Y-%m-%d"), "from": str(stage_dir)},
        "sha256": sha256_file(weights), "bytes": weights.stat().st_size,
    }
    if card["bytes"] > MAX_POLICY_BYTES:
        raise PolicyLoadError(f"{weights}: {card['bytes']:,} bytes, over the {MAX_POLICY_BYTES:,} a shipped policy may take")
    (folder / CARD_FILE).write_text(json.dumps(card, indent=1) + "\n")
    return folder


def _num_updates(cfg: dict[str, Any]) -> int:
    import math

    per_update = cfg["ppo"]["num_steps"] * cfg["loop"]["local_steps"] * cfg["num_envs"]
    return max(1, math.ceil(cfg["total_env_steps"] / per_update))


def shipped_weights(name: str, cfg) -> dict:
    """The weights of shipped policy ``name`` for a training run of TrainConfig ``cfg``; PolicyLoadError
    unless its map and network settings are the run's."""
    card = read_card(name)
    check_fits(card, name, cfg.network.to_dict(), cfg.loop.model_dump())
    return load_shipped(name).net.state_dict()


def cards_markdown(names: list[str], root: Path | None = None) -> str:
    """A stamped table of the shipped policies' cards: how each was trained and how its curves ended."""
    from curator.provenance import code_commit, run_stamp

    lines = ["# The shipped exploration policies", "",
             f"> {run_stamp('-', code_commit(mark_dirty=True))} (the commit that wrote this table; each card names its own)", "",
             "| policy | reward | env steps | PPO updates | training runs (first update @ commit) | training time | "
             "explored m²/episode, first → last 10 updates | return, first → last 10 | r_u per episode, first → last 10 | file |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name in names:
        card = read_card(name, root)
        curve = card["training_curve"]

        def ends(key: str) -> str:
            vals = [row[key] for row in curve if key in row]
            first, last = vals[:10], vals[-10:]
            return f"{sum(first) / len(first):.1f} → {sum(last) / len(last):.1f}" if vals else "-"

        runs = ", ".join(f"{r['first_update']} @ {r['commit']}" for r in card["training"]["runs"]) or "-"
        lines.append(f"| {name} | {card['reward']['name']}" + (f" (delta {card['reward']['delta']:g})" if name.startswith("eits") else "")
                     + f" | {card['env_steps']:,} | {card['updates']} | {runs} | {card['training']['seconds'] / 60:.1f} min | "
                     f"{ends('explored_m2')} | {ends('episode_return')} | {ends('r_u_per_episode')} | "
                     f"{card['bytes'] / 1e6:.2f} MB, sha256 {card['sha256'][:12]} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Copy the trained policies of a pipelines/policies.yaml workdir into the package.")
    ap.add_argument("workdir", type=Path, help="the workdir of pipelines/policies.yaml (its policy_<name> stages)")
    ap.add_argument("--names", nargs="*", default=list(SHIPPED_NAMES), help="which policies (default: all)")
    ap.add_argument("--dest", type=Path, default=None, help="target folder (default: the package's, or $CURATOR_POLICY_DIR)")
    ap.add_argument("--report", type=Path, default=None, help="also write a Markdown table of every shipped policy's card here")
    args = ap.parse_args(argv)
    for name in args.names:
        stage = args.workdir / f"policy_{name}"
        if not stage.is_dir():
            print(f"skip {name}: {stage} does not exist")
            continue
        try:
            folder = export(stage, name, args.dest)
        except PolicyLoadError as exc:
            print(f"skip {name}: {exc}")
            continue
        card = json.loads((folder / CARD_FILE).read_text())
        print(f"wrote {folder}: {card['env_steps']:,} env steps, {card['bytes'] / 1e6:.2f} MB, "
              f"{len(card['training']['runs'])} training run(s)")
    if args.report is not None:
        args.report.write_text(cards_markdown(available(args.dest), args.dest))
        print(f"wrote {args.report}")


if __name__ == "__main__":
    main()
