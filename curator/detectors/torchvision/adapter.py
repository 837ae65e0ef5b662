"""Adapter for torchvision Mask R-CNN / Faster R-CNN checkpoints that users bring themselves.

Load with :func:`load_torchvision_detector` (a state dict saved with ``torch.save``, read with
``weights_only=True``; a ``{"model": state_dict, ...}`` training checkpoint works too). The
architecture is recognised from the state dict's keys:

    maskrcnn_resnet50_fpn / _v2, fasterrcnn_resnet50_fpn / _v2, fasterrcnn_mobilenet_v3_large_fpn

Class mapping. A COCO-trained torchvision model has 91 outputs indexed by COCO's *original*
category ids (0 = background, gaps marked "N/A"; torchvision.models._meta._COCO_CATEGORIES).
curator's six categories are, in that numbering:

    chair = 62, couch = 63, potted plant = 64, bed = 65, toilet = 70, tv = 72

A model with 7 outputs is taken to be in curator's own order (0 = background, 1..6 = curator ids),
e.g. one fine-tuned by curator; any other head needs an explicit ``class_map``.

Full distributions. torchvision's ``RoIHeads.postprocess_detections`` turns each proposal's
softmax into per-class boxes and keeps only the score of the kept class; EITS needs the whole
distribution. :func:`postprocess_with_distributions` re-implements that step so every kept box
carries its proposal's softmax, collapsed to curator's C + 1 entries: the probability of each
target category is the probability of its model class, and background receives the model's
background *plus every non-target class* (a "dining table" is background to curator). Unlike
torchvision, one proposal yields at most one detection — its most likely curator category — so
``label`` is always the argmax of ``probs`` over the categories, as curator's contract says.

Masks: Mask R-CNN's mask head for the kept class, pasted at full resolution and thresholded at
0.5. A Faster R-CNN has no mask head; its mask is the filled box. Boxes come from the box head
(so they can extend slightly beyond the mask). The dense per-pixel distribution is painted from
the instances (higher scores on top; uncovered pixels are background with probability 1): a
two-stage detector has no dense semantic output of its own.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
import torchvision
from torch import nn
from torchvision.models._meta import _COCO_CATEGORIES
from torchvision.models.detection.roi_heads import maskrcnn_inference
from torchvision.ops import boxes as box_ops
from torchvision.ops.misc import FrozenBatchNorm2d

from curator.categories import CATEGORIES, COCO_NAMES, NUM_CLASSES_WITH_BG, category_id
from curator.detectors.builtin.detector import ModelLoadError
from curator.detectors.interface import FrameDetections, check_frames


def _coco91_ids() -> dict[int, int]:
    """torchvision's COCO output index of each curator category -> curator category id."""
    index = {name: i for i, name in enumerate(_COCO_CATEGORIES)}
    return {index[COCO_NAMES[name]]: category_id(name) for name in CATEGORIES}


COCO91_TO_CURATOR: dict[int, int] = _coco91_ids()
"""{62: 1 chair, 63: 2 couch, 64: 3 potted_plant, 65: 4 bed, 70: 5 toilet, 72: 6 tv}."""


@dataclass(frozen=True)
class ClassMap:
    """How a model's output classes map onto curator's (unmapped classes fold into background)."""

    num_model_classes: int
    to_curator: Mapping[int, int]
    """Model class index -> curator category id 1..C."""

    @classmethod
    def for_model(cls, num_model_classes: int, class_map: Mapping[int, int | str] | str | None = None) -> ClassMap:
        """'coco' (91 outputs), 'curator' (7 outputs), an explicit {index: id or name}, or auto."""
        if class_map is None:
            class_map = {91: "coco", NUM_CLASSES_WITH_BG: "curator"}.get(num_model_classes)
            if class_map is None:
                raise ModelLoadError(
                    f"the box head has {num_model_classes} classes; pass class_map "
                    "({model index: curator category}) for heads that are neither COCO (91) nor curator (7)"
                )
        if class_map == "coco":
            mapping = dict(COCO91_TO_CURATOR)
        elif class_map == "curator":
            mapping = {k: k for k in range(1, NUM_CLASSES_WITH_BG)}
        elif isinstance(class_map, Mapping):
            mapping = {int(k): category_id(v) if isinstance(v, str) else int(v) for k, v in class_map.items()}
        else:
            raise ValueError(f"class_map must be 'coco', 'curator' or a mapping, got {class_map!r}")
        bad = [k for k in mapping if not 0 < k < num_model_classes]
        if bad:
            raise ModelLoadError(f"class_map indices {bad} are outside the model's classes 1..{num_model_classes - 1}")
        return cls(num_model_classes, mapping)

    def matrix(self, device: torch.device | str = "cpu") -> torch.Tensor:
        """(M, C+1) 0/1 matrix: model softmax @ matrix = curator distribution."""
        m = torch.zeros(self.num_model_classes, NUM_CLASSES_WITH_BG)
        m[:, 0] = 1.0  # every class folds into background ...
        for k, c in self.to_curator.items():  # ... except the mapped ones
            m[k, 0] = 0.0
            m[k, c] = 1.0
        return m.to(device)


@dataclass
class KeptDetections:
    """Per image, what the box stage keeps (model's input coordinates)."""

    boxes: torch.Tensor  # (K, 4)
    scores: torch.Tensor  # (K,)
    labels: torch.Tensor  # (K,) curator category ids
    model_labels: torch.Tensor  # (K,) model class index of the kept box (selects the mask channel)
    probs: torch.Tensor  # (K, C+1)


def postprocess_with_distributions(
    roi_heads,
    class_logits: torch.Tensor,
    box_regression: torch.Tensor,
    proposals: list[torch.Tensor],
    image_shapes: list[tuple[int, int]],
    class_map: ClassMap,
) -> list[KeptDetections]:
    """torchvision's ``postprocess_detections``, keeping each kept box's full class distribution."""
    collapse = class_map.matrix(class_logits.device)
    mapped = torch.tensor(sorted(class_map.to_curator), device=class_logits.device)
    mapped_ids = torch.tensor([class_map.to_curator[int(k)] for k in mapped], device=class_logits.device)

    # 1. decode one box per (proposal, model class); softmax over the model's classes
    boxes_per_image = [len(p) for p in proposals]
    pred_boxes = roi_heads.box_coder.decode(box_regression, proposals)  # (P, M, 4)
    softmax = F.softmax(class_logits, -1)  # (P, M)

    out = []
    for boxes, scores, shape in zip(pred_boxes.split(boxes_per_image), softmax.split(boxes_per_image), image_shapes):
        boxes = box_ops.clip_boxes_to_image(boxes, shape)

        # 2. collapse each proposal's distribution to curator's C + 1 (non-targets -> background)
        probs = scores @ collapse  # (P, C+1)

        # 3. one candidate per proposal: its most likely curator category, scored by that probability
        labels = probs[:, 1:].argmax(dim=1) + 1
        best_score = probs.gather(1, labels[:, None])[:, 0]
        # the box regressed for the most likely model class mapped to that category
        class_scores = torch.where(mapped_ids[None] == labels[:, None], scores[:, mapped], -1.0)
        model_labels = mapped[class_scores.argmax(dim=1)]
        boxes = boxes[torch.arange(len(boxes), device=boxes.device), model_labels]

        # 4. remove low-scoring and empty boxes
        keep = torch.where(best_score > roi_heads.score_thresh)[0]
        keep = keep[box_ops.remove_small_boxes(boxes[keep], min_size=1e-2)]

        # 5. non-maximum suppression per curator category; keep the top detections_per_img
        nms = box_ops.batched_nms(boxes[keep], best_score[keep], labels[keep], roi_heads.nms_thresh)
        keep = keep[nms[: roi_heads.detections_per_img]]

        out.append(KeptDetections(boxes[keep], best_score[keep], labels[keep], model_labels[keep], probs[keep]))
    return out


_ARCHITECTURES = {
    "maskrcnn_resnet50_fpn": torchvision.models.detection.maskrcnn_resnet50_fpn,
    "maskrcnn_resnet50_fpn_v2": torchvision.models.detection.maskrcnn_resnet50_fpn_v2,
    "fasterrcnn_resnet50_fpn": torchvision.models.detection.fasterrcnn_resnet50_fpn,
    "fasterrcnn_resnet50_fpn_v2": torchvision.models.detection.fasterrcnn_resnet50_fpn_v2,
    "fasterrcnn_mobilenet_v3_large_fpn": torchvision.models.detection.fasterrcnn_mobilenet_v3_large_fpn,
}


def recognise_architecture(state: Mapping[str, torch.Tensor]) -> str:
    """Which torchvision builder a state dict belongs to (from its key names)."""
    keys = set(state)
    if not any(k.startswith("roi_heads.box_predictor.") for k in keys):
        raise ModelLoadError("state dict has no roi_heads.box_predictor: not a torchvision Faster/Mask R-CNN")
    mask = any(k.startswith("roi_heads.mask_predictor.") for k in keys)
    if "backbone.body.0.0.weight" in keys:  # MobileNetV3 feature blocks (ResNets have body.conv1)
        if mask:
            raise ModelLoadError("Mask R-CNN with a MobileNet backbone is not a torchvision builder")
        return "fasterrcnn_mobilenet_v3_large_fpn"
    if "backbone.body.conv1.weight" not in keys:
        raise ModelLoadError("unrecognised backbone (neither ResNet-50 nor MobileNetV3); pass architecture=")
    v2 = "roi_heads.box_head.0.0.weight" in keys  # v2: conv box head instead of TwoMLPHead
    return f"{'maskrcnn' if mask else 'fasterrcnn'}_resnet50_fpn{'_v2' if v2 else ''}"


def _read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle errors, zip errors, non-tensor objects refused by weights_only
        raise ModelLoadError(f"{path}: not a torch state dict loadable with weights_only=True ({type(exc).__name__}: {exc})") from None
    if isinstance(obj, Mapping) and "model" in obj and isinstance(obj["model"], Mapping):
        obj = obj["model"]  # a training checkpoint {"model": ..., "optimizer": ...}
    if not isinstance(obj, Mapping) or not obj or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ModelLoadError(f"{path}: holds a {type(obj).__name__}, not a state dict of tensors")
    return dict(obj)


class TorchvisionDetector:
    """A torchvision Faster/Mask R-CNN behind curator's Detector interface (full distributions)."""

    def __init__(
        self,
        model: torchvision.models.detection.generalized_rcnn.GeneralizedRCNN,
        class_map: ClassMap | Mapping | str | None = None,
        device: torch.device | str = "cpu",
        batch_size: int = 4,
        model_id: str | None = None,
        min_size: int | None = None,
        max_size: int | None = None,
        score_threshold: float | None = None,
        architecture: str | None = None,
        card: Mapping | None = None,
    ) -> None:
        self.device = torch.device(device)
        self.architecture = architecture
        self.card = dict(card or {})
        """The model card beside the checkpoint (written by curator's finetune), else empty."""
        self.model = model.to(self.device).eval()
        num = model.roi_heads.box_predictor.cls_score.out_features
        self.class_map = class_map if isinstance(class_map, ClassMap) else ClassMap.for_model(num, class_map)
        self.batch_size = batch_size
        if min_size is not None:  # resize so the shorter side is min_size (torchvision default: 800)
            self.model.transform.min_size = (int(min_size),)
        if max_size is not None:
            self.model.transform.max_size = int(max_size)
        if score_threshold is not None:
            self.model.roi_heads.score_thresh = float(score_threshold)
        self.model_id = model_id or f"torchvision-{type(model).__name__.lower()}-{id(model):x}"

    @torch.inference_mode()
    def _predict_batch(self, frames: np.ndarray) -> list[FrameDetections]:
        m = self.model
        original_sizes = [tuple(f.shape[:2]) for f in frames]
        images = [torch.as_tensor(f, device=self.device).permute(2, 0, 1).float() / 255.0 for f in frames]
        images, _ = m.transform(images)  # normalise and resize
        features = m.backbone(images.tensors)
        if isinstance(features, torch.Tensor):
            features = {"0": features}
        proposals, _ = m.rpn(images, features)
        rh = m.roi_heads
        box_features = rh.box_head(rh.box_roi_pool(features, proposals, images.image_sizes))
        class_logits, box_regression = rh.box_predictor(box_features)
        kept = postprocess_with_distributions(rh, class_logits, box_regression, proposals, images.image_sizes, self.class_map)
        results = [{"boxes": k.boxes, "labels": k.model_labels, "scores": k.scores} for k in kept]
        if rh.has_mask():
            mask_features = rh.mask_head(rh.mask_roi_pool(features, [k.boxes for k in kept], images.image_sizes))
            mask_probs = maskrcnn_inference(rh.mask_predictor(mask_features), [k.model_labels for k in kept])
            for r, p in zip(results, mask_probs):
                r["masks"] = p
        results = m.transform.postprocess(results, images.image_sizes, original_sizes)  # back to frame pixels
        return [_to_frame_detections(r, k, size) for r, k, size in zip(results, kept, original_sizes)]

    def predict(self, frames: np.ndarray, depth: np.ndarray | None = None) -> list[FrameDetections]:
        """RGB only: a torchvision detector has no depth input, so ``depth`` is ignored."""
        frames = check_frames(frames)
        out: list[FrameDetections] = []
        for start in range(0, len(frames), self.batch_size):
            out.extend(self._predict_batch(frames[start : start + self.batch_size]))
        return out


def _to_frame_detections(result: dict, kept: KeptDetections, size: tuple[int, int]) -> FrameDetections:
    h, w = size
    boxes = result["boxes"].float().cpu().numpy().astype(np.float32).reshape(-1, 4)
    if "masks" in result:
        masks = (result["masks"][:, 0] > 0.5).cpu().numpy()
    else:  # Faster R-CNN: the filled box
        masks = np.zeros((len(boxes), h, w), bool)
        for m, (x0, y0, x1, y1) in zip(masks, boxes):
            m[int(np.floor(y0)) : int(np.ceil(y1)), int(np.floor(x0)) : int(np.ceil(x1))] = True
    probs = kept.probs.float().cpu().numpy().astype(np.float32)
    probs /= probs.sum(axis=1, keepdims=True)
    labels = kept.labels.cpu().numpy().astype(np.int32)
    scores = probs[np.arange(len(labels)), labels].astype(np.float32)
    # dense distribution painted from the instances, lowest score first so the best ends on top
    dense = np.zeros((NUM_CLASSES_WITH_BG, h, w), np.float32)
    dense[0] = 1.0
    for i in np.argsort(scores, kind="stable"):
        dense[:, masks[i]] = probs[i][:, None]
    return FrameDetections(boxes=boxes, masks=masks, scores=scores, labels=labels, probs=probs, dense_probs=dense)


CARD_FILE = "model_card.json"
TORCHVISION_WEIGHTS = "model.pt"
CARD_KIND = "torchvision"


def read_card(path: Path) -> dict:
    """The model card curator's finetune writes beside a torchvision checkpoint ({} when none)."""
    card_path = path.parent / CARD_FILE
    if not card_path.is_file():
        return {}
    try:
        card = json.loads(card_path.read_text())
    except json.JSONDecodeError as exc:
        raise ModelLoadError(f"{card_path}: not valid JSON ({exc}); delete it or restore it from the finetune stage") from None
    return card if isinstance(card, dict) and card.get("kind") == CARD_KIND else {}


def load_torchvision_detector(
    path: str | Path,
    architecture: str = "auto",
    class_map: Mapping | str | None = None,
    device: torch.device | str = "cpu",
    **kwargs,
) -> TorchvisionDetector:
    """Build the architecture with random weights (no download) and load the checkpoint into it.

    Batch norm becomes FrozenBatchNorm2d first (the same outputs in eval mode), so checkpoints
    with or without ``num_batches_tracked`` load, fine-tuned ones included. A model card beside
    the file (curator's finetune writes one) supplies the architecture, class map and input size
    unless they are given here.
    """
    path = Path(path)
    state = _read_state_dict(path)
    card = read_card(path)
    if architecture == "auto":
        architecture = card.get("architecture") or recognise_architecture(state)
    if class_map is None and card.get("class_map") is not None:
        class_map = {int(k): int(v) for k, v in card["class_map"].items()}
    for key in ("min_size", "max_size"):
        if kwargs.get(key) is None and card.get("input", {}).get(key) is not None:
            kwargs[key] = card["input"][key]
    arch = architecture
    if arch not in _ARCHITECTURES:
        raise ModelLoadError(f"unknown architecture {arch!r}; known: {', '.join(_ARCHITECTURES)}")
    num_classes = int(state["roi_heads.box_predictor.cls_score.weight"].shape[0])
    model = freeze_batch_norm(_ARCHITECTURES[arch](weights=None, weights_backbone=None, num_classes=num_classes))
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise ModelLoadError(f"{path}: does not fit {arch}: {str(exc)[:500]}") from None
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    return TorchvisionDetector(model, class_map, device=device, model_id=f"torchvision-{arch}-{digest}",
                               architecture=arch, card=card, **kwargs)


def save_torchvision_detector(detector: TorchvisionDetector, folder: str | Path, **card: object) -> str:
    """Write ``model.pt`` (the state dict) and ``model_card.json`` into ``folder``; the model id
    (what ``load_torchvision_detector`` gives the saved file). ``card`` adds entries to the card."""
    from curator.store.tables import atomic_path, atomic_write_bytes

    if detector.architecture is None:
        raise ValueError("the detector's architecture is unknown: load it with load_torchvision_detector to save it")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / TORCHVISION_WEIGHTS) as tmp:
        torch.save(detector.model.state_dict(), tmp)
    digest = hashlib.sha256((folder / TORCHVISION_WEIGHTS).read_bytes()).hexdigest()
    transform = detector.model.transform
    model_card = {
        "kind": CARD_KIND,
        "architecture": detector.architecture,
        "model_id": f"torchvision-{detector.architecture}-{digest[:12]}",
        "weights": {"file": TORCHVISION_WEIGHTS, "sha256": digest},
        "num_classes": int(detector.class_map.num_model_classes),
        "class_map": {str(k): int(v) for k, v in sorted(detector.class_map.to_curator.items())},
        "input": {"min_size": int(transform.min_size[0]), "max_size": int(transform.max_size)},
        **card,
    }
    atomic_write_bytes(folder / CARD_FILE, json.dumps(model_card, indent=1, default=str).encode())
    return model_card["model_id"]


def freeze_batch_norm(module: nn.Module) -> nn.Module:
    """Replace every BatchNorm2d below ``module`` by a FrozenBatchNorm2d with its statistics (in
    place; eval outputs are unchanged). A FrozenBatchNorm2d loads state dicts with or without
    ``num_batches_tracked``, so checkpoints of either kind load into the result."""
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            frozen = FrozenBatchNorm2d(child.num_features, eps=child.eps)
            frozen.weight.copy_(child.weight.detach())
            frozen.bias.copy_(child.bias.detach())
            frozen.running_mean.copy_(child.running_mean)
            frozen.running_var.copy_(child.running_var)
            setattr(module, name, frozen)
        else:
            freeze_batch_norm(child)
    return module


# -- fine-tuning -------------------------------------------------------------------------------


def torchvision_targets(masks: np.ndarray, category_ids, class_map: ClassMap) -> dict[str, torch.Tensor]:
    """One labeled frame's (K, H, W) masks + curator category ids -> a torchvision target dict.

    Each curator id goes to the model class that maps to it (for a COCO head: chair -> 62, ...).
    Empty masks are dropped (torchvision rejects zero-size boxes).
    """
    to_model = {c: k for k, c in sorted(class_map.to_curator.items(), reverse=True)}
    masks = np.asarray(masks, bool).reshape(-1, *np.shape(masks)[-2:])
    keep = [i for i, m in enumerate(masks) if m.any()]
    boxes = []
    for i in keep:
        ys, xs = np.nonzero(masks[i])
        boxes.append([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])
    cats = list(category_ids)
    return {
        "boxes": torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4),
        "labels": torch.tensor([to_model[int(cats[i])] for i in keep], dtype=torch.int64),
        "masks": torch.as_tensor(masks[keep], dtype=torch.uint8),
    }


def torchvision_train_step(
    detector: TorchvisionDetector, optimizer: torch.optim.Optimizer, frames: np.ndarray, targets: list[dict]
) -> dict[str, float]:
    """One optimisation step of the wrapped torchvision model on (N, H, W, 3) uint8 frames.

    ``targets`` from :func:`torchvision_targets`. Returns torchvision's loss terms and their sum
    under 'loss'. The model is left in eval mode, ready for ``predict``.
    """
    m = detector.model
    m.train()
    images = [torch.as_tensor(f, device=detector.device).permute(2, 0, 1).float() / 255.0 for f in frames]
    targets = [{k: v.to(detector.device) for k, v in t.items()} for t in targets]
    losses = m(images, targets)
    total = sum(losses.values())
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    optimizer.step()
    m.eval()
    return {"loss": float(total.detach()), **{k: float(v.detach()) for k, v in losses.items()}}
