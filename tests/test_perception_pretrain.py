"""The pretrain stage on a handful of catalog images: weights + model card in the stage folder,
and a run that fails mid-training resumes from its checkpoint to the same weights."""

from __future__ import annotations

import json

import pytest

import curator.detectors.builtin.train as train_mod
from curator.detectors import load_detector
from support.images import assert_figure
from support.pipelines import run_pipeline

PARAMS = {"images": 32, "val_images": 8, "epochs": 2, "batch_size": 16}


def _spec():
    return {"seed": 5, "stages": [{"name": "pretrain", "type": "pretrain", "params": PARAMS}]}


def test_pretrain_writes_model_and_card_and_resumes(tmp_path, monkeypatch):
    (tmp_path / "clean").mkdir()
    (tmp_path / "killed").mkdir()
    results = run_pipeline(_spec(), tmp_path / "clean")
    folder = tmp_path / "clean" / "work" / "pretrain"
    card = json.loads((folder / "model_card.json").read_text())
    assert card["training_data"]["source"] == "curator.sim.catalog" and card["seed"] == 5
    assert card["classes"] == ["background", "chair", "couch", "potted_plant", "bed", "toilet", "tv"]
    assert "catalog_val_ap50_bbox" in card["metrics"]
    assert_figure(folder / "loss_curve.png", 600, 350, min_data_pixels=200)  # figsize (6, 3.5) at 100 dpi; more than the legend
    assert not (folder / "catalog_cache.npz").exists()
    clean_id = load_detector(folder).model_id
    assert results[0].summary["model_id"] == clean_id

    real = train_mod.Trainer.train_epoch

    def dies_in_epoch_1(self, epoch, on_step=None):
        if epoch == 1:
            raise RuntimeError("killed")
        return real(self, epoch, on_step)

    monkeypatch.setattr(train_mod.Trainer, "train_epoch", dies_in_epoch_1)
    with pytest.raises(RuntimeError, match="killed"):
        run_pipeline(_spec(), tmp_path / "killed")
    assert (tmp_path / "killed" / "work" / "pretrain" / "checkpoint.pt").exists()
    monkeypatch.setattr(train_mod.Trainer, "train_epoch", real)
    results = run_pipeline(_spec(), tmp_path / "killed")
    assert results[0].status == "resumed"
    assert load_detector(tmp_path / "killed" / "work" / "pretrain").model_id == clean_id


def test_pretrain_with_extra_classes_reads_them_as_background(tmp_path):
    import numpy as np

    from curator.detectors.builtin.model import depth_to_tensor, images_to_tensor
    from curator.sim.catalog import EXTRA_CLASSES, catalog_samples

    params = {"images": 16, "val_images": 4, "epochs": 1, "batch_size": 8, "extra_classes": True}
    run_pipeline({"seed": 1, "settings": {"image_width": 64, "image_height": 48},
                  "stages": [{"name": "pretrain", "type": "pretrain", "params": params}]}, tmp_path)
    folder = tmp_path / "work" / "pretrain"
    card = json.loads((folder / "model_card.json").read_text())
    assert card["config"]["extra_classes"] == list(EXTRA_CLASSES) == card["training_data"]["extra_classes"]
    assert card["classes"] == ["background", "chair", "couch", "potted_plant", "bed", "toilet", "tv"]
    detector = load_detector(folder)
    sample = next(catalog_samples(1, 0, width=64, height=48, context=1.0))
    (frame,) = detector.predict(sample.rgb[None], sample.depth[None])
    assert frame.probs.shape[1:] == (7,) or len(frame.probs) == 0
    raw = detector.net(images_to_tensor(sample.rgb[None]), depth_to_tensor(sample.depth[None]), fold=False)
    assert raw.class_logits.shape[1] == 7 + len(EXTRA_CLASSES) and np.isfinite(raw.class_logits.detach().numpy()).all()


def test_augmentation_levels_and_the_older_boolean_form():
    from pydantic import ValidationError

    from curator.detectors.builtin.configuration import AugmentConfig, augment_config
    from curator.stages.pretrain import PretrainParams

    assert PretrainParams().augment == "light" and PretrainParams().homes == 0.8
    assert PretrainParams(augment=True).augment == "full" and PretrainParams(augment=False).augment == "off"
    with pytest.raises(ValidationError, match="augment"):
        PretrainParams(augment="heavy")
    light, full = augment_config("light"), augment_config("full")
    assert full == AugmentConfig() and light.mosaic == 0 and light.erase == 0 and light.flip and light.brightness > 0
    assert not augment_config("off").enabled
    with pytest.raises(ValueError, match="known: light, full, off"):
        augment_config("heavy")
