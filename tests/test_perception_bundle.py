"""The pre-trained detector that ships with curator: it matches the code, and pretrain reuses it.

When one of these fails, the detector's code moved away from the shipped weights (architecture,
pretrain stage version or default params): run ``curator run pipelines/pretrain.yaml`` and
``curator bundle runs/pretrain/pretrain`` to make a new bundle.
"""

from __future__ import annotations

import json
from dataclasses import asdict

import pytest
from safetensors.torch import load_file

from curator.detectors.builtin import bundle
from curator.detectors.builtin.detector import ARCHITECTURE, CARD_VERSION, BuiltinDetector
from curator.detectors.builtin.model import DenseDetectorNet, ModelConfig
from curator.stages.pretrain import VERSION, PretrainParams, pack_bundle
from support.pipelines import run_pipeline


def test_bundle_is_small_and_matches_the_code():
    weights = bundle.bundle_weights()
    assert weights.is_file(), "no bundled detector: see this module's docstring"
    assert weights.stat().st_size <= bundle.MAX_BUNDLE_BYTES
    card = bundle.bundle_card()
    assert card["architecture"] == ARCHITECTURE and card["format_version"] == CARD_VERSION
    assert card["config"] == json.loads(json.dumps(asdict(ModelConfig()))), "the default architecture changed"
    DenseDetectorNet().load_state_dict(load_file(str(weights)))  # every tensor's name and shape
    defaults = PretrainParams().model_dump(mode="json")
    assert bundle.matches(bundle.recipe(defaults, 0, 160, 120, VERSION)), (
        "the pretrain stage's version or default params no longer make the bundled weights")
    made = card["bundle"]
    assert made["commit"] and made["config_hash"] and made["cpu"] and made["catalog_val_ap50_bbox"] > 0


def test_bundle_recipe_is_exact():
    defaults = PretrainParams().model_dump(mode="json")
    assert not bundle.matches(bundle.recipe({**defaults, "epochs": 19}, 0, 160, 120, VERSION))
    assert not bundle.matches(bundle.recipe(defaults, 1, 160, 120, VERSION))
    assert not bundle.matches(bundle.recipe(defaults, 0, 128, 128, VERSION))
    assert not bundle.matches(bundle.recipe(defaults, 0, 160, 120, VERSION + "x"))
    assert bundle.matches(bundle.recipe({**defaults, "bundled": False}, 0, 160, 120, VERSION))  # not a recipe field


@pytest.mark.timeout(120)
def test_pretrain_with_default_params_reuses_the_bundle(tmp_path):
    spec = {"seed": 0, "settings": {"image_width": 160, "image_height": 120},
            "stages": [{"name": "pretrain", "type": "pretrain"}]}
    result = run_pipeline(spec, tmp_path)[0]
    assert result.summary["reused"] == "the bundled pre-trained detector"
    model = BuiltinDetector.load(tmp_path / "work" / "pretrain")
    assert model.model_id == bundle.load_bundled().model_id
    # the bundle's digest is in the cache key: a new bundle reruns what depends on it
    from curator.pipeline.registry import get_stage_type

    assert get_stage_type("pretrain").fingerprint(PretrainParams()) == f"bundle:{bundle.bundle_digest()}"
    assert get_stage_type("pretrain").fingerprint(PretrainParams(bundled=False)) == ""
    # packing it again as a bundle is refused with the fix; so is a folder that is no pretrain stage
    with pytest.raises(ValueError, match="bundled: false"):
        pack_bundle(tmp_path / "work" / "pretrain", dest=tmp_path / "new_bundle")
    with pytest.raises(ValueError, match="not a finished pretrain stage"):
        pack_bundle(tmp_path, dest=tmp_path / "new_bundle")
    assert not (tmp_path / "new_bundle").exists()
