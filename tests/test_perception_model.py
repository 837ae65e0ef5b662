"""Built-in model: targets, augmentation, a short training run that learns, resumable training,
checkpoint round-trip, and clear errors for files that are not models."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from curator.detectors import (
    AugmentConfig,
    BuiltinDetector,
    DenseDetectorNet,
    ModelLoadError,
    TrainConfig,
    Trainer,
    TrainingSet,
    augment,
    fit,
    load_detector,
    make_targets,
)
from curator.device import bf16_is_fast, resolve_precision
from curator.detectors.builtin.augment import mosaic
from curator.detectors.builtin.detector import CARD_FILE, WEIGHTS_FILE
from curator.evaluation.ap import evaluate_detector, objects_from_instance_ids


@dataclass
class Shape:
    rgb: np.ndarray
    instance_ids: np.ndarray
    categories: dict[int, int]


def shapes(count: int, seed: int, width: int = 160, height: int = 120) -> list[Shape]:
    """Synthetic images: each category a shape and colour of its own on a noisy background."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    out = []
    for _ in range(count):
        rgb = np.clip(rng.uniform(60, 200, 3) + rng.normal(0, 10, (height, width, 3)), 0, 255)
        ids = np.zeros((height, width), np.int32)
        cats = {}
        for i in range(1, int(rng.integers(1, 4)) + 1):
            cat = int(rng.integers(1, 7))
            cx, cy, r = rng.uniform(15, width - 15), rng.uniform(15, height - 15), rng.uniform(9, 22)
            dx, dy = xx - cx, yy - cy
            m = {
                1: (abs(dx) < r) & (abs(dy) < r),
                2: (abs(dx) < 2 * r) & (abs(dy) < r / 2),
                3: dx**2 + dy**2 < r**2,
                4: (abs(dx) < r / 2) & (abs(dy) < 1.5 * r),
                5: abs(dx) + abs(dy) < r,
                6: (dx**2 + dy**2 < r**2) & (dx**2 + dy**2 > (r / 2) ** 2),
            }[cat]
            rgb[m] = np.array([(cat * 40) % 255, (cat * 90) % 255, (cat * 150) % 255]) + rng.normal(0, 15, 3)
            ids[m] = i
            cats[i] = cat
        out.append(Shape(rgb.astype(np.uint8), ids, {k: v for k, v in cats.items() if (ids == k).any()}))
    return out


def test_targets_mark_seams_between_target_instances_only():
    ids = np.zeros((10, 12), np.int32)
    ids[2:8, 1:5] = 1  # chair
    ids[2:8, 5:9] = 2  # couch, touching the chair
    ids[2:8, 9:11] = 7  # distractor, touching the couch
    semantic, boundary = make_targets(ids, {1: 1, 2: 2})
    assert semantic[3, 2] == 1 and semantic[3, 6] == 2 and semantic[3, 10] == 0  # distractor = background
    assert boundary[3, 4] == 1 and boundary[3, 5] == 1  # both sides of the chair/couch seam
    assert boundary[3, 8] == 0 and boundary[3, 2] == 0  # not against a distractor, not inside


def test_extra_class_targets_are_kept_and_draw_no_seams():
    ids = np.zeros((10, 12), np.int32)
    ids[2:8, 1:5] = 1  # chair
    ids[2:8, 5:9] = 2  # couch, touching the chair
    ids[2:8, 9:11] = 7  # a table labeled as the first extra class (id 7), touching the couch
    semantic, boundary = make_targets(ids, {1: 1, 2: 2, 7: 7})
    assert semantic[3, 10] == 7 and semantic[3, 6] == 2
    assert boundary[3, 4] == 1 and boundary[3, 8] == 0 and boundary[3, 9] == 0  # seams between the six only


def test_small_instances_are_marked_and_weigh_more_in_the_loss():
    from curator.detectors.builtin.model import DenseOutput
    from curator.detectors.builtin.configuration import LossConfig
    from curator.detectors.builtin.data import TrainingBatch, small_instance_map
    from curator.detectors.builtin.train import dense_loss

    ids = np.zeros((30, 40), np.int32)
    ids[2:6, 2:6] = 1  # a 16 px chair: small
    ids[8:28, 10:35] = 2  # a 500 px couch: not small
    ids[2:5, 30:33] = 3  # a 9 px distractor: not a target, never marked
    small = small_instance_map(ids, {1: 1, 2: 2}, max_area=400)
    assert small[3, 3] == 1 and small[10, 20] == 0 and small[3, 31] == 0 and small[0, 0] == 0
    assert small_instance_map(ids, {}).sum() == 0

    semantic, boundary = make_targets(ids, {1: 1, 2: 2})
    batch = TrainingBatch(images=torch.zeros(1, 3, 30, 40), semantic=torch.as_tensor(semantic).long()[None],
                          boundary=torch.as_tensor(boundary).float()[None], small=torch.as_tensor(small).bool()[None])
    logits = torch.zeros(1, 7, 30, 40)
    logits[:, 0] = 2.0  # everything called background: the small chair is missed like the couch
    output = DenseOutput(class_logits=logits, boundary_logits=torch.zeros(1, 1, 30, 40))
    plain = dense_loss(output, batch, LossConfig(small_instance_weight=1.0))["loss_class"]
    weighted = dense_loss(output, batch, LossConfig(small_instance_weight=3.0))["loss_class"]
    # the weighted mean by hand: background 0.3, couch 1, chair 1 x 3
    per_pixel = torch.nn.functional.cross_entropy(logits, batch.semantic, reduction="none")[0]
    w = torch.where(batch.semantic[0] == 0, 0.3, 1.0) * torch.where(batch.small[0], 3.0, 1.0)
    torch.testing.assert_close(weighted, (per_pixel * w).sum() / w.sum())
    assert weighted > plain  # missed small-object pixels cost more
    no_small = TrainingBatch(images=batch.images, semantic=batch.semantic, boundary=batch.boundary, small=torch.zeros_like(batch.small))
    torch.testing.assert_close(dense_loss(output, no_small, LossConfig(small_instance_weight=3.0))["loss_class"], plain)


def test_extra_classes_fold_into_background_at_inference_and_train_unfolded(tmp_path):
    from curator.detectors.builtin.model import ModelConfig, fold_extra_classes
    from curator.detectors.builtin.configuration import TrainConfig
    from curator.detectors.builtin.data import TrainingSet
    from curator.detectors.builtin.train import fit

    logits = torch.randn(2, 10, 4, 5)
    p, q = logits.softmax(1), fold_extra_classes(logits, 7).softmax(1)
    assert q.shape == (2, 7, 4, 5)
    torch.testing.assert_close(q[:, 0], p[:, 0] + p[:, 7:].sum(1))
    torch.testing.assert_close(q[:, 1:], p[:, 1:7])
    six = logits[:, :7]
    assert fold_extra_classes(six, 7) is six

    # images whose shapes are an extra class (id 8) wherever they would have been a tv (6)
    samples = shapes(8, 11, width=48, height=40)
    for s in samples:
        s.categories = {i: 8 if c == 6 else c for i, c in s.categories.items()}
    torch.manual_seed(0)
    net = DenseDetectorNet(ModelConfig(extra_classes=("table", "lamp", "rug")))
    data = TrainingSet.from_samples(samples)
    assert (data.semantic == 8).any()
    fit(net, data, TrainConfig(epochs=30, batch_size=8, lr=1e-2, warmup_steps=5, precision="fp32", extra_class_targets=True))
    batch = data.batch(np.arange(len(data)))
    net.eval()
    with torch.no_grad():
        raw = net(batch.images, batch.depth, batch.height, fold=False).class_logits
        folded = net(batch.images, batch.depth, batch.height).class_logits
    assert raw.shape[1] == 10 and folded.shape[1] == 7
    extra_px = batch.semantic == 8
    assert (raw.argmax(1)[extra_px] == 8).float().mean() > 0.5  # it learned the extra class...
    assert (folded.argmax(1)[extra_px] == 0).float().mean() > 0.5  # ...which reads as background

    det = BuiltinDetector(net)
    det.save(tmp_path / "model")
    card = json.loads((tmp_path / "model" / CARD_FILE).read_text())
    assert card["config"]["extra_classes"] == ["table", "lamp", "rug"] and card["classes"][-1] == "tv"
    loaded = load_detector(tmp_path / "model")
    assert loaded.net.config.extra_classes == ("table", "lamp", "rug") and loaded.model_id == det.model_id
    frames = np.stack([s.rgb for s in samples[:2]])
    for a, b in zip(det.predict(frames), loaded.predict(frames)):
        assert a.probs.shape[1:] == (7,)
        np.testing.assert_allclose(a.probs, b.probs, atol=1e-6)


def test_augment_is_seeded_and_keeps_targets_aligned():
    data = TrainingSet.from_samples(shapes(4, 0))
    data.small = ((data.semantic % 2) == 1).astype(np.uint8)  # marks on some objects only, to follow through the warp
    batch = data.batch(np.arange(4))
    a = augment(batch, AugmentConfig(), torch.Generator().manual_seed(3))
    b = augment(batch, AugmentConfig(), torch.Generator().manual_seed(3))
    assert torch.equal(a.images, b.images) and torch.equal(a.semantic, b.semantic)
    assert a.images.shape == batch.images.shape and a.semantic.dtype == torch.int64
    assert set(a.semantic.unique().tolist()) <= set(range(7))
    no_photo = AugmentConfig(
        mosaic=0, erase=0, brightness=0, contrast=0, saturation=0, channel_gain=0, noise=0, scale=(1, 1), shift=0
    )
    flipped = augment(batch, no_photo, torch.Generator().manual_seed(0))
    unflipped = 0
    for i in range(4):  # with only flips left, each image is itself or its mirror, targets alike
        same = torch.allclose(flipped.images[i], batch.images[i], atol=1e-4)
        assert same or torch.allclose(flipped.images[i], batch.images[i].flip(-1), atol=1e-4)
        assert torch.equal(flipped.semantic[i], batch.semantic[i] if same else batch.semantic[i].flip(-1))
        assert torch.equal(flipped.small[i], batch.small[i] if same else batch.small[i].flip(-1))
        unflipped += same
    assert 0 < unflipped < 4  # seed 0 mirrors some images and not others: both cases above were checked
    # mosaics: image i's top-right quadrant is image i+1 at half size, labels alike
    m_img, m_sem, *_ = mosaic(batch.images, batch.semantic, batch.boundary, batch.depth, batch.height, 2)
    h2, w2 = batch.images.shape[-2] // 2, batch.images.shape[-1] // 2
    torch.testing.assert_close(m_sem[0, :h2, w2:], batch.semantic[1, ::2, ::2])
    assert abs(float(m_img[0, :, :h2, w2:].mean() - batch.images[1].mean())) < 0.02


@pytest.fixture(scope="module")
def trained():
    """A short training run on 160 small catalog images (the same frames are scored before and
    after; no augmentation, so that a hundred steps are enough to learn them)."""
    from curator.sim import catalog_samples

    samples = list(catalog_samples(160, 1, width=96, height=72))
    torch.manual_seed(0)
    untrained = DenseDetectorNet()
    net = DenseDetectorNet()
    net.load_state_dict(untrained.state_dict())
    config = TrainConfig(epochs=12, batch_size=16, lr=5e-3, warmup_steps=10, augment=AugmentConfig(enabled=False))
    result = fit(net, TrainingSet.from_samples(samples), config)
    return samples, untrained, net, result


def test_short_training_lowers_the_loss_and_beats_the_untrained_model(trained):
    """Scored with the depth and height it was trained with: without them the same network scored
    5.1 bbox on an AMD EPYC in fp32 and 3.0 in bf16 (with them 33.2 and 33.7; untrained 0)."""
    from curator.detectors.builtin.data import sample_height

    samples, untrained, net, result = trained
    assert result.epoch_losses[-1] < 0.4 * result.epoch_losses[0]
    frames = np.stack([s.rgb for s in samples[:80]])
    inputs = {"depths": np.stack([s.depth for s in samples[:80]]), "heights": np.stack([sample_height(s) for s in samples[:80]])}
    truths = [objects_from_instance_ids(s.instance_ids, s.categories) for s in samples[:80]]
    before = evaluate_detector(BuiltinDetector(untrained), frames, truths, **inputs)
    after = evaluate_detector(BuiltinDetector(net), frames, truths, **inputs)
    assert after.bbox > before.bbox + 15 and after.segm > before.segm + 15, (before.ap50, after.ap50)


def test_checkpoint_round_trip(tmp_path, trained):
    _, _, net, _ = trained
    det = BuiltinDetector(net)
    det.save(tmp_path / "model", seed=0, metrics={"ap50": 1.0}, training_data={"source": "shapes"})
    card = json.loads((tmp_path / "model" / CARD_FILE).read_text())
    assert card["classes"][0] == "background" and len(card["classes"]) == 7
    assert card["input_size"] == {"width": 160, "height": 120} and card["seed"] == 0
    assert card["model_id"] == det.model_id
    frames = np.stack([s.rgb for s in shapes(3, 5, width=96, height=72)])
    for path in (tmp_path / "model", tmp_path / "model" / WEIGHTS_FILE):
        loaded = load_detector(path)
        assert loaded.model_id == det.model_id and loaded.card["metrics"] == {"ap50": 1.0}
        for a, b in zip(det.predict(frames), loaded.predict(frames)):
            np.testing.assert_array_equal(a.masks, b.masks)
            np.testing.assert_allclose(a.probs, b.probs, atol=1e-6)


def test_training_resumes_from_its_checkpoint_exactly(tmp_path):
    data = TrainingSet.from_samples(shapes(24, 2))
    config = TrainConfig(epochs=2, batch_size=8, checkpoint_every=2, warmup_steps=2)
    torch.manual_seed(0)
    straight = DenseDetectorNet()
    init = {k: v.clone() for k, v in straight.state_dict().items()}
    fit(straight, data, config)
    # the same run, "killed" after the first epoch and resumed by a fresh process-like Trainer
    first = DenseDetectorNet()
    first.load_state_dict(init)
    Trainer(first, data, config, checkpoint_path=tmp_path / "ckpt.pt").train_epoch(0)
    resumed = DenseDetectorNet()
    trainer = Trainer(resumed, data, config, checkpoint_path=tmp_path / "ckpt.pt")
    assert trainer.resumed_from_step == 3
    trainer.train_epoch(1)
    for k, v in straight.state_dict().items():
        torch.testing.assert_close(resumed.state_dict()[k], v, atol=1e-5, rtol=1e-5)
    assert len(trainer.result().epoch_losses) == 2


def test_files_that_are_not_models_get_a_clear_error(tmp_path):
    (tmp_path / "junk.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(ModelLoadError, match="not a safetensors file"):
        load_detector(tmp_path / "junk.safetensors")
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(2)}, str(tmp_path / "plain.safetensors"))
    with pytest.raises(ModelLoadError, match="without a curator model card"):
        load_detector(tmp_path / "plain.safetensors")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ModelLoadError, match="folder without model.safetensors"):
        load_detector(tmp_path / "empty")
    with pytest.raises(ModelLoadError, match="no such file"):
        load_detector(tmp_path / "missing.pt")
    # weights that do not match the card's architecture
    det = BuiltinDetector()
    det.save(tmp_path / "m")
    card = json.loads((tmp_path / "m" / CARD_FILE).read_text())
    from safetensors.torch import load_file

    state = load_file(str(tmp_path / "m" / WEIGHTS_FILE))
    state.pop("heads.predictor.weight")
    save_file(state, str(tmp_path / "m" / WEIGHTS_FILE), metadata={"curator.model_card": json.dumps(card)})
    with pytest.raises(ModelLoadError, match="do not match"):
        load_detector(tmp_path / "m")


def test_precision_auto_follows_the_hardware_and_unknown_names_are_refused():
    assert resolve_precision("fp32", "cpu") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    assert resolve_precision("auto", "cpu") == ("bf16" if bf16_is_fast("cpu") else "fp32")
    with pytest.raises(ValueError, match="expected one of auto, fp32, bf16"):
        resolve_precision("fp16", "cpu")


def test_bf16_inference_keeps_fp32_distributions_close_to_fp32_ones(trained):
    samples, _, net, _ = trained
    frames = np.stack([s.rgb for s in samples[:16]])
    full, half = BuiltinDetector(net, precision="fp32"), BuiltinDetector(net, precision="bf16")
    a, b = full.forward(frames), half.forward(frames)
    assert b.class_logits.dtype == torch.float32
    pa, pb = a.class_logits.softmax(1), b.class_logits.softmax(1)
    assert float((pa - pb).abs().max()) < 0.15
    assert float((pa.argmax(1) == pb.argmax(1)).float().mean()) > 0.98
    for det in half.predict(frames):
        np.testing.assert_allclose(det.probs.sum(axis=1), 1.0, atol=1e-5)
        np.testing.assert_allclose(det.dense_probs.sum(axis=0), 1.0, atol=1e-5)


def test_bf16_training_lowers_the_loss():
    data = TrainingSet.from_samples(shapes(24, 2))
    torch.manual_seed(0)
    config = TrainConfig(epochs=4, batch_size=8, lr=5e-3, warmup_steps=2, precision="bf16", augment=AugmentConfig(enabled=False))
    result = fit(DenseDetectorNet(), data, config)
    assert result.epoch_losses[-1] < 0.7 * result.epoch_losses[0], result.epoch_losses


def test_height_above_the_floor_is_an_input_and_unknown_height_is_a_known_input():
    from curator.detectors.builtin.model import InputEncoding

    enc = InputEncoding(depth_input=True, height_input=True)
    images, depth = torch.rand(2, 3, 12, 16), torch.full((2, 12, 16), 2.0)
    height = torch.full((2, 12, 16), 0.4)
    height[1] = float("nan")  # no camera pose for the second image
    x = enc(images, depth, height)
    assert x.shape[1] == enc.channels == 7 and torch.isfinite(x).all()
    torch.testing.assert_close(x[0, 5], torch.full((12, 16), 0.4 / 0.8 - 1.0))
    assert float(x[0, 6].min()) == 1.0 and float(x[1, 5:].abs().max()) == 0.0
    assert float(enc(images, depth, None)[:, 5:].abs().max()) == 0.0
    # the network's output depends on height
    torch.manual_seed(0)
    net = DenseDetectorNet().eval()
    with torch.no_grad():
        a = net(images, depth, height[:1].expand(2, -1, -1)).class_logits
        b = net(images, depth, height[:1].expand(2, -1, -1) + 0.5).class_logits
    assert not torch.allclose(a, b)


def test_a_card_without_height_input_loads_the_rgbd_network_without_it(tmp_path):
    from curator.detectors.builtin.model import ModelConfig

    det = BuiltinDetector(DenseDetectorNet(ModelConfig(height_input=False)))
    det.save(tmp_path / "model")
    card = json.loads((tmp_path / "model" / CARD_FILE).read_text())
    del card["config"]["height_input"]  # as cards of format 2 were written
    card["format_version"] = 2
    (tmp_path / "model" / CARD_FILE).write_text(json.dumps(card))
    from safetensors.torch import load_file, save_file

    weights = tmp_path / "model" / WEIGHTS_FILE
    save_file(load_file(str(weights)), str(weights), metadata={"curator.model_card": json.dumps(card)})
    loaded = load_detector(tmp_path / "model")
    assert loaded.net.encoding.channels == 5 and loaded.model_id == det.model_id
    frames = np.stack([s.rgb for s in shapes(2, 3, width=64, height=48)])
    depth = np.full(frames.shape[:3], 2.0, np.float32)
    for a, b in zip(det.predict(frames, depth), loaded.predict(frames, depth, np.full(depth.shape, 0.5, np.float32))):
        np.testing.assert_allclose(a.probs, b.probs, atol=1e-6)


def test_far_background_of_incomplete_labels_is_ignored_by_both_loss_terms():
    from curator.detectors.builtin.model import DenseOutput
    from curator.detectors.builtin.train import IGNORE_ID, dense_loss, ignore_far_background
    from curator.detectors.builtin.configuration import LossConfig, AugmentConfig
    from curator.detectors.builtin.data import TrainingBatch
    from curator.detectors.builtin.augment import augment

    semantic = np.zeros((1, 20, 30), np.uint8)
    semantic[0, 5:10, 5:10] = 2
    out = ignore_far_background(semantic, margin=2)
    assert (out[0, 5:10, 5:10] == 2).all()  # the object stays
    assert out[0, 3, 7] == 0 and out[0, 7, 11] == 0  # its 2-pixel ring stays background
    assert out[0, 7, 13] == IGNORE_ID and out[0, 19, 29] == IGNORE_ID  # the rest is unknown
    assert (ignore_far_background(np.zeros((1, 4, 4), np.uint8), 2) == IGNORE_ID).all()  # no object: nothing known

    target = torch.as_tensor(out).long()
    batch = TrainingBatch(images=torch.zeros(1, 3, 20, 30), semantic=target, boundary=torch.zeros(1, 20, 30),
                          small=torch.zeros(1, 20, 30, dtype=torch.bool))
    logits = torch.randn(1, 7, 20, 30, generator=torch.Generator().manual_seed(0))
    seams = torch.randn(1, 1, 20, 30, generator=torch.Generator().manual_seed(1))
    loss = dense_loss(DenseOutput(class_logits=logits, boundary_logits=seams), batch, LossConfig(small_instance_weight=1.0))
    known = target[0] != IGNORE_ID
    per_pixel = torch.nn.functional.cross_entropy(logits, torch.where(target == IGNORE_ID, 0, target), reduction="none")[0]
    w = torch.where(target[0] == 0, 0.3, 1.0) * known
    torch.testing.assert_close(loss["loss_class"], (per_pixel * w).sum() / w.sum())
    # what the ignored pixels predict changes nothing
    changed = logits.clone()
    changed[..., ~known] = 50.0
    changed_seams = seams.clone()
    changed_seams[..., ~known] = -50.0
    again = dense_loss(DenseOutput(class_logits=changed, boundary_logits=changed_seams), batch, LossConfig(small_instance_weight=1.0))
    torch.testing.assert_close(again["loss"], loss["loss"])
    # an all-unknown batch trains nothing and is finite
    nothing = TrainingBatch(images=batch.images, semantic=torch.full_like(target, IGNORE_ID), boundary=batch.boundary)
    assert float(dense_loss(DenseOutput(class_logits=logits, boundary_logits=seams), nothing)["loss"]) == 0.0
    # the unknown id survives the augmentations' warps and mosaics
    big = TrainingBatch(images=torch.rand(4, 3, 20, 30), semantic=target.repeat(4, 1, 1), boundary=torch.zeros(4, 20, 30))
    warped = augment(big, AugmentConfig(erase=0.0), torch.Generator().manual_seed(3))
    assert set(warped.semantic.unique().tolist()) <= {0, 2, IGNORE_ID} and (warped.semantic == IGNORE_ID).any()
