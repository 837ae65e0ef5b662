"""torchvision adapter: full distributions kept, COCO classes mapped, checkpoints from a path.
Models are built with random weights (weights=None, weights_backbone=None): nothing is downloaded."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torchvision

from curator.categories import CATEGORY_IDS, NUM_CLASSES_WITH_BG
from curator.detectors import ModelLoadError, load_detector
from curator.detectors.torchvision.adapter import (
    COCO91_TO_CURATOR,
    ClassMap,
    TorchvisionDetector,
    postprocess_with_distributions,
    recognise_architecture,
)

FRAMES = np.random.default_rng(0).integers(0, 256, (2, 120, 160, 3), dtype=np.uint8)


def _favour(model, cls_index: int) -> None:
    """Make the box head predict `cls_index` for every proposal (random weights otherwise)."""
    with torch.no_grad():
        model.roi_heads.box_predictor.cls_score.weight.mul_(0.01)
        model.roi_heads.box_predictor.cls_score.bias.zero_()
        model.roi_heads.box_predictor.cls_score.bias[cls_index] = 4.0
        model.roi_heads.box_predictor.cls_score.bias[0] = 3.0
        model.roi_heads.box_predictor.cls_score.bias[1] = 3.0  # "person": not a curator class


@pytest.fixture(scope="module")
def maskrcnn():
    torch.manual_seed(0)
    model = torchvision.models.detection.maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=91)
    _favour(model, 63)  # COCO "couch"
    return model


def test_coco_91_mapping():
    assert COCO91_TO_CURATOR == {62: 1, 63: 2, 64: 3, 65: 4, 70: 5, 72: 6}
    m = ClassMap.for_model(91).matrix()
    assert m.shape == (91, NUM_CLASSES_WITH_BG) and torch.all(m.sum(1) == 1)
    assert m[1, 0] == 1 and m[67, 0] == 1  # person and dining table fold into background
    assert m[72, CATEGORY_IDS["tv"]] == 1
    assert ClassMap.for_model(7).to_curator == {k: k for k in range(1, 7)}
    with pytest.raises(ModelLoadError, match="class_map"):
        ClassMap.for_model(5)
    assert ClassMap.for_model(5, {3: "bed"}).to_curator == {3: CATEGORY_IDS["bed"]}


def test_postprocess_keeps_full_collapsed_distribution():
    class Heads:  # the few RoIHeads attributes the post-processing reads
        box_coder = torchvision.models.detection._utils.BoxCoder((10.0, 10.0, 5.0, 5.0))
        score_thresh, nms_thresh, detections_per_img = 0.05, 0.5, 100

    logits = torch.full((2, 91), -10.0)
    logits[0, [0, 1, 62, 63]] = torch.tensor([1.0, 1.0, 2.0, 1.5])  # bg, person, chair, couch
    logits[1, [0, 72]] = torch.tensor([0.0, 3.0])  # tv
    proposals = [torch.tensor([[10.0, 10.0, 50.0, 60.0], [70.0, 20.0, 120.0, 80.0]])]
    kept = postprocess_with_distributions(Heads, logits, torch.zeros(2, 91 * 4), proposals, [(120, 160)], ClassMap.for_model(91))
    k = kept[0]
    assert k.labels.tolist() == [CATEGORY_IDS["tv"], CATEGORY_IDS["chair"]]  # best first
    soft = logits.softmax(-1)
    expected_chair = torch.zeros(NUM_CLASSES_WITH_BG)
    expected_chair[1], expected_chair[2] = soft[0, 62], soft[0, 63]
    expected_chair[0] = 1 - expected_chair[1:].sum()  # background + person + every other class
    torch.testing.assert_close(k.probs[1], expected_chair, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(k.scores[1], soft[0, 62])
    assert k.model_labels.tolist() == [72, 62]
    torch.testing.assert_close(k.probs.sum(1), torch.ones(2))


def test_mask_rcnn_returns_full_distributions_and_curator_labels(maskrcnn):
    det = TorchvisionDetector(maskrcnn, min_size=120, max_size=200)
    results = det.predict(FRAMES)
    assert len(results) == 2
    for r in results:
        r.validate()
        assert len(r) > 0
        assert set(r.labels.tolist()) == {CATEGORY_IDS["couch"]}
        assert r.probs.shape[1] == NUM_CLASSES_WITH_BG
        np.testing.assert_allclose(r.probs.sum(1), 1.0, atol=1e-4)
        assert (r.probs[:, 0] > 0.3).all()  # background + person mass is kept, not renormalised away
        np.testing.assert_allclose(r.scores, r.probs[:, CATEGORY_IDS["couch"]], rtol=1e-5)
        assert r.masks.shape == (len(r), 120, 160)
        np.testing.assert_allclose(r.dense_probs.sum(0), 1.0, atol=1e-4)


def test_checkpoint_from_path_and_faster_rcnn_boxes_as_masks(tmp_path, maskrcnn):
    path = tmp_path / "mask_rcnn.pt"
    torch.save(maskrcnn.state_dict(), path)
    loaded = load_detector(path, min_size=120, max_size=200)
    assert loaded.model_id.startswith("torchvision-maskrcnn_resnet50_fpn-")
    a, b = TorchvisionDetector(maskrcnn, min_size=120, max_size=200).predict(FRAMES[:1]), loaded.predict(FRAMES[:1])
    np.testing.assert_allclose(a[0].probs, b[0].probs, atol=1e-5)

    torch.manual_seed(1)
    frcnn = torchvision.models.detection.fasterrcnn_mobilenet_v3_large_fpn(weights=None, weights_backbone=None, num_classes=91)
    _favour(frcnn, 72)  # tv
    path = tmp_path / "faster.pth"
    torch.save({"model": frcnn.state_dict(), "epoch": 3}, path)  # a training checkpoint
    assert recognise_architecture(frcnn.state_dict()) == "fasterrcnn_mobilenet_v3_large_fpn"
    r = load_detector(path, min_size=120, max_size=200).predict(FRAMES[:1])[0].validate()
    assert len(r) > 0 and set(r.labels.tolist()) == {CATEGORY_IDS["tv"]}
    for box, mask in zip(r.boxes, r.masks):  # no mask head: the mask is the filled box
        ys, xs = np.nonzero(mask)
        assert abs(xs.min() - box[0]) <= 1 and abs(xs.max() + 1 - box[2]) <= 1


def test_files_that_are_not_models_get_a_clear_error(tmp_path):
    (tmp_path / "notes.pt").write_text("hello")
    with pytest.raises(ModelLoadError, match="not a torch state dict"):
        load_detector(tmp_path / "notes.pt")
    torch.save({"lr": torch.tensor(0.1)}, tmp_path / "other.pt")
    with pytest.raises(ModelLoadError, match="not a torchvision Faster/Mask R-CNN"):
        load_detector(tmp_path / "other.pt")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(ModelLoadError, match="not a state dict"):
        load_detector(tmp_path / "list.pt")


def test_fine_tune_step_maps_curator_ids_to_model_classes(maskrcnn):
    import copy

    from curator.detectors.torchvision.adapter import torchvision_targets, torchvision_train_step

    det = TorchvisionDetector(copy.deepcopy(maskrcnn), min_size=120, max_size=200)
    masks = np.zeros((2, 120, 160), bool)
    masks[0, 20:60, 30:70] = True
    masks[1, 70:110, 90:150] = True
    target = torchvision_targets(masks, [CATEGORY_IDS["tv"], CATEGORY_IDS["chair"]], det.class_map)
    assert target["labels"].tolist() == [72, 62] and target["boxes"][0].tolist() == [30, 20, 70, 60]
    params = [p for p in det.model.parameters() if p.requires_grad]
    losses = torchvision_train_step(det, torch.optim.SGD(params, lr=1e-3), FRAMES[:1], [target])
    assert np.isfinite(losses["loss"]) and "loss_mask" in losses
    det.predict(FRAMES[:1])[0].validate()
