"""The pre-trained built-in detector that ships with curator, and how a pretrain stage reuses it.

The paper starts from a COCO-pretrained detector, a download; curator has none to download, so
it pre-trains its own on the simulator's catalog: 20 epochs, 645-785 s in fp32 on two Zen 3 EPYC
cores. The result ships as package data (``curator/detectors/builtin/bundled/``: ``model.safetensors``
in fp32, 7.4 MB, and its ``model_card.json``), so a first run starts from it in a second.

A ``pretrain`` stage reuses the bundle when everything that decides the weights equals what made
it: the stage's params (``bundled`` itself aside), the seed, the image size and the stage's code
version, all recorded in the card's ``bundle`` entry. Otherwise it trains. The stage's cache key
covers the bundle's weights digest, so a new bundle reruns what depends on it.

``curator bundle STAGE_DIR`` writes a new bundle from a pretrain stage's
output (``pipelines/pretrain.yaml`` makes one); tests/test_perception_bundle.py fails when the
code's architecture, the pretrain stage's version or its default params no longer match the
bundle, so a detector change comes with a new bundle.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

BUNDLE_DIR = Path(__file__).parent / "bundled"
"""Where the shipped model lies (a built-in model folder: weights + card)."""
MAX_BUNDLE_BYTES = 8 * 1024 * 1024
"""The shipped weights stay under 8 MB: package data, not a model hub."""


def bundle_weights() -> Path:
    from curator.detectors.builtin.detector import WEIGHTS_FILE

    return BUNDLE_DIR / WEIGHTS_FILE


def bundle_card() -> dict[str, Any]:
    """The shipped model's card ({} when no bundle is installed)."""
    from curator.detectors.builtin.detector import CARD_FILE

    path = BUNDLE_DIR / CARD_FILE
    return json.loads(path.read_text()) if path.is_file() else {}


def bundle_digest() -> str:
    """SHA-256 of the shipped weights ('' without a bundle): part of the pretrain stage's cache
    key, read through the workdir's digest cache (curator.store.digests) like any outside file."""
    from curator.store.digests import file_digest

    weights = bundle_weights()
    return file_digest(weights) if weights.is_file() else ""


def load_bundled(device: str = "cpu", precision: str = "auto", batch_size: int = 32):
    """The shipped pre-trained detector, ready to predict."""
    from curator.detectors.builtin.detector import BuiltinDetector, ModelLoadError

    if not bundle_weights().is_file():
        raise ModelLoadError(f"{BUNDLE_DIR}: no bundled detector installed; run pipelines/pretrain.yaml and "
                             f"`curator bundle runs/pretrain/pretrain`")
    return BuiltinDetector.load(BUNDLE_DIR, device=device, batch_size=batch_size, precision=precision)


def recipe(params: dict[str, Any], seed: int, width: int, height: int, stage_version: str) -> dict[str, Any]:
    """What decides a pretrain stage's weights: its params (``bundled`` aside), seed, image size
    and code version. The bundle reuses when this equals its card's ``bundle.recipe``."""
    return {
        "params": {k: v for k, v in sorted(params.items()) if k != "bundled"},
        "seed": int(seed),
        "image_size": [int(width), int(height)],
        "stage_version": str(stage_version),
    }


def matches(wanted: dict[str, Any]) -> bool:
    """Whether the shipped bundle was made by exactly this recipe."""
    card = bundle_card()
    return bool(card) and bundle_weights().is_file() and card.get("bundle", {}).get("recipe") == json.loads(json.dumps(wanted))


def copy_bundle_to(folder: Path) -> Path:
    """Copy the shipped weights and card into a stage folder; returns the weights' path there."""
    from curator.detectors.builtin.detector import CARD_FILE, WEIGHTS_FILE
    from curator.store.tables import atomic_write_bytes

    folder.mkdir(parents=True, exist_ok=True)
    for name in (WEIGHTS_FILE, CARD_FILE):
        atomic_write_bytes(folder / name, (BUNDLE_DIR / name).read_bytes())
    return folder / WEIGHTS_FILE


def reuse_summary() -> dict:
    """A pretrain stage's summary when it copied the bundle instead of training."""
    card = bundle_card()  # the card's model_id is the weights' own hash (BuiltinDetector.model_id)
    return {"model_id": card["model_id"], "reused": "the bundled pre-trained detector",
            "bundle_commit": card["bundle"]["commit"], **{k: round(v, 4) for k, v in card.get("metrics", {}).items()}}


def write_bundle(stage_dir: Path, params: dict, cache_key: str, written_by: str, version: str, dest: Path = BUNDLE_DIR) -> Path:
    """Make the bundle from a finished pretrain stage folder (weights and card), given its manifest's
    ``params`` and ``cache_key``, the pretrain version that ``written_by`` and this code's ``version``
    (``curator bundle`` reads them from the stage's manifest.json)."""
    from curator.detectors.builtin.detector import CARD_FILE, WEIGHTS_FILE, BuiltinDetector
    from curator.provenance import code_commit, cpu_model

    stage_dir = Path(stage_dir)
    card = json.loads((stage_dir / CARD_FILE).read_text())
    if card.get("bundle"):
        raise ValueError(f"{stage_dir}: this model was itself copied from the bundle; run the pretrain stage with bundled: false")
    if written_by != version:
        raise ValueError(f"{stage_dir}: written by pretrain version {written_by}, this code is version {version}")
    size = card["input_size"]
    bundle = {
        "recipe": recipe(params, card["seed"], size["width"], size["height"], version),
        "commit": code_commit(mark_dirty=True),
        "config_hash": cache_key,
        "cpu": cpu_model(),
        "precision": card.get("training", {}).get("precision"),
        "catalog_val_ap50_bbox": card.get("metrics", {}).get("catalog_val_ap50_bbox"),
        "catalog_val_ap50_segm": card.get("metrics", {}).get("catalog_val_ap50_segm"),
        "train_seconds": card.get("training", {}).get("seconds_this_run"),
    }
    if (stage_dir / WEIGHTS_FILE).stat().st_size > MAX_BUNDLE_BYTES:
        raise ValueError(f"{stage_dir / WEIGHTS_FILE}: over {MAX_BUNDLE_BYTES} bytes, too large to ship")
    detector = BuiltinDetector.load(stage_dir, precision="fp32")
    return detector.save(dest, bundle=bundle)
