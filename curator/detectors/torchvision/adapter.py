"""Adapter for torchvision Mask R-CNN / Faster R-CNN checkpoints that users bring themselves.

Load with :func:`load_torchvision_detector` (a state dict saved with ``torch.save``, read with
``weights_only=True``; a ``{"model": state_dict, ...}`` training checkpoint works too). The
architecture is recognised from the state dict's keys:

    maskrcnn_resnet50_fpn / _v2, fasterrcnn_resnet50_fpn / _v2, fasterrcnn_mobilenet_v3_large_fpn

Class mapping. A COCO-trained torchvision model has 91 outputs indexed by COCO's *original*
category ids (0 = background, gaps marked "N/A"; curator.categories.COCO_2017, which is
torchvision.models._meta._COCO_CATEGORIES).
Each of the run's categories (curator.categories.CategorySet) with a COCO class takes that output;
the paper's six are, in that numbering:

    chair = 62, couch = 63, potted plant = 64, bed = 65, toilet = 70, tv = 72

A category without a COCO class gets no output (its probability is 0) until a fine-tune gives the
model a head for it (:func:`new_category_head`). A model with C + 1 outputs is taken to be in the
run's own order (0 = background, 1..C = category ids), e.g. one fine-tuned by curator, whose card
names its categories (a card's classes are matched to the run's by name); any other head needs an
explicit ``class_map``.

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
from torchvision.models.detection.roi_heads import maskrcnn_inference
from torchvision.ops import boxes as box_ops
from torchvision.ops.misc import FrozenBatchNorm2d

from curator.categories import COCO_2017, PAPER_CATEGORIES, PAPER_NAMES, CategorySet
from curator.detectors.builtin.detector import ModelLoadError
from curator.detectors.interface import FrameDetections, check_frames

COCO_OUTPUTS = len(COCO_2017)
"""91: the outputs of a torchvision COCO head (background, 80 classes, 10 unused ids)."""


def coco_outputs(categories: CategorySet) -> dict[int, int]:
    """torchvision's COCO output index of each category with a COCO class -> its category id."""
    return {coco: i + 1 for i, coco in enumerate(categories.coco_ids) if coco is not None}


COCO91_TO_CURATOR: dict[int, int] = coco_outputs(PAPER_CATEGORIES)
"""{62: 1 chair, 63: 2 couch, 64: 3 potted_plant, 65: 4 bed, 70: 5 toilet, 72: 6 tv}."""


@dataclass(frozen=True)
class ClassMap:
    """How a model's output classes map onto the run's categories (unmapped classes fold into
    background; a category no class maps to has probability 0)."""

    num_model_classes: int
    to_curator: Mapping[int, int]
    """Model class index -> category id 1..C."""
    num_categories: int = PAPER_CATEGORIES.num_classes
    """C of the run's categories."""

    @classmethod
    def for_model(cls, num_model_classes: int, class_map: Mapping[int, int | str] | str | None = None,
                  categories: CategorySet = PAPER_CATEGORIES) -> ClassMap:
        """'coco' (91 outputs), 'curator' (C + 1 outputs in the categories' order), an explicit
        {index: category id or name}, or auto (by the head's size)."""
        own = categories.num_classes_with_bg
        if class_map is None:
            class_map = {COCO_OUTPUTS: "coco", own: "curator"}.get(num_model_classes)
            if class_map is None:
                raise ModelLoadError(
                    f"the box head has {num_model_classes} classes; pass class_map ({{model index: category}}) for heads "
                    f"that are neither COCO ({COCO_OUTPUTS}) nor this run's categories ({own}: background, {categories.describe()})"
                )
        if class_map == "coco":
            mapping = coco_outputs(categories)
        elif class_map == "curator":
            if num_model_classes != own:
                raise ModelLoadError(f"class_map 'curator' needs a head of {own} classes (background, {categories.describe()}), "
                                     f"the model has {num_model_classes}")
            mapping = {k: k for k in range(1, own)}
        elif isinstance(class_map, Mapping):
            mapping = {int(k): _category_of(v, categories) for k, v in class_map.items()}
        else:
            raise ValueError(f"class_map must be 'coco', 'curator' or a mapping, got {class_map!r}")
        bad = [k for k in mapping if not 0 < k < num_model_classes]
        if bad:
            raise ModelLoadError(f"class_map indices {bad} are outside the model's classes 1..{num_model_classes - 1}")
        return cls(num_model_classes, mapping, categories.num_classes)

    def unmapped(self) -> list[int]:
        """Category ids no model class maps to: the model never predicts them."""
        return [c for c in range(1, self.num_categories + 1) if c not in set(self.to_curator.values())]

    def matrix(self, device: torch.device | str = "cpu") -> torch.Tensor:
        """(M, C+1) 0/1 matrix: model softmax @ matrix = curator distribution."""
        m = torch.zeros(self.num_model_classes, self.num_categories + 1)
        m[:, 0] = 1.0  # every class folds into background ...
        for k, c in self.to_curator.items():  # ... except the mapped ones
            m[k, 0] = 0.0
            m[k, c] = 1.0
        return m.to(device)


def _category_of(value: int | str, categories: CategorySet) -> int:
    """A class map's target: a category id 1..C or a category name."""
    if isinstance(value, str):
        try:
            return categories.id_of(value)
        except KeyError as e:
            raise ModelLoadError(f"class_map: {e.args[0]}") from None
    if not 0 < int(value) <= categories.num_classes:
        raise ModelLoadError(f"class_map: category id {value} is not one of 1..{categories.num_classes} ({categories.describe()})")
    return int(value)


@dataclass
class KeptDetections:
    """Per image, what the box stage keeps (model's input coordinates)."""

    boxes: torch.Tensor  # (K, 4)
    scores: torch.Tensor  # (K,)
    labels: torch.Tensor  # (K,) curator category ids
    model_labels: torch.Tensor  # (K,) model class index of the kept box (selects the mask channel)
    probs: torch.Tensor  # (K, C+1)


def _nothing_kept(classes: int, device: torch.device) -> KeptDetections:
    """No detection in an image (C + 1 = ``classes`` distribution entries)."""
    empty = torch.zeros((0,), dtype=torch.int64, device=device)
    return KeptDetections(torch.zeros((0, 4), device=device), torch.zeros((0,), device=device), empty, empty,
                          torch.zeros((0, classes), device=device))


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
    if not class_map.to_curator:  # no output of the model is one of the run's categories: nothing to detect
        return [_nothing_kept(class_map.num_categories + 1, class_logits.device) for _ in proposals]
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
        categories: CategorySet = PAPER_CATEGORIES,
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
        self.categories = categories
        self.class_map = class_map if isinstance(class_map, ClassMap) else ClassMap.for_model(num, class_map, categories)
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
    dense = np.zeros((probs.shape[1], h, w), np.float32)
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
    categories: CategorySet | None = None,
    **kwargs,
) -> TorchvisionDetector:
    """Build the architecture with random weights (no download) and load the checkpoint into it,
    its outputs mapped onto ``categories`` (default: the paper's six).

    Batch norm becomes FrozenBatchNorm2d first (the same outputs in eval mode), so checkpoints
    with or without ``num_batches_tracked`` load, fine-tuned ones included. A model card beside
    the file (curator's finetune writes one) supplies the architecture, class map and input size
    unless they are given here; its class map is matched to ``categories`` by name (classes of
    categories the run does not name fold into background).
    """
    path = Path(path)
    categories = categories or PAPER_CATEGORIES
    state = _read_state_dict(path)
    card = read_card(path)
    if architecture == "auto":
        architecture = card.get("architecture") or recognise_architecture(state)
    if class_map is None and card.get("class_map") is not None:
        class_map = card_class_map(card, categories)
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
                               architecture=arch, card=card, categories=categories, **kwargs)


def card_class_map(card: Mapping, categories: CategorySet) -> dict[int, str]:
    """A model card's {model index: category id} as {model index: name} for the run's ``categories``:
    ids are the card's own categories' (``categories`` in the card; none: the paper's six), so a
    model fine-tuned for one set serves another by name."""
    names = card.get("categories") or PAPER_NAMES
    out = {}
    for k, v in card["class_map"].items():
        if not 0 < int(v) <= len(names):
            raise ModelLoadError(f"model card: class_map {k}: {v} names no category of the card's {list(names)}")
        if names[int(v) - 1] in categories.ids:
            out[int(k)] = names[int(v) - 1]
    return out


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
        "categories": list(detector.categories.names),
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


def needs_new_head(detector: TorchvisionDetector) -> bool:
    """Whether some of the run's categories have no output in the model's head (a COCO head and a
    category COCO lacks): training them needs :func:`new_category_head`."""
    return bool(detector.class_map.unmapped())


def new_category_head(detector: TorchvisionDetector) -> list[str]:
    """Give the model a box (and mask) predictor of C + 1 classes, the run's categories in order, in
    place: each category starts from the weights of the model class that predicted it (background
    from background), the others from torchvision's random initialisation (seed torch first).
    The model's other classes are dropped. Returns the names that start from scratch."""
    from torchvision.models.detection.faster_rcnn import FastRCNNPredictor

    rh = detector.model.roi_heads
    own = detector.categories.num_classes_with_bg
    source = {0: 0, **{c: k for k, c in sorted(detector.class_map.to_curator.items(), reverse=True)}}  # category -> model class
    old = rh.box_predictor
    new = FastRCNNPredictor(old.cls_score.in_features, own).to(old.cls_score.weight.device)
    with torch.no_grad():
        for c, k in source.items():
            new.cls_score.weight[c] = old.cls_score.weight[k]
            new.cls_score.bias[c] = old.cls_score.bias[k]
            new.bbox_pred.weight[4 * c : 4 * c + 4] = old.bbox_pred.weight[4 * k : 4 * k + 4]
            new.bbox_pred.bias[4 * c : 4 * c + 4] = old.bbox_pred.bias[4 * k : 4 * k + 4]
    rh.box_predictor = new
    if rh.has_mask():
        logits = rh.mask_predictor.mask_fcn_logits
        fresh = nn.Conv2d(logits.in_channels, own, 1).to(logits.weight.device)
        nn.init.kaiming_normal_(fresh.weight, mode="fan_out", nonlinearity="relu")  # torchvision's MaskRCNNPredictor init
        with torch.no_grad():
            for c, k in source.items():
                fresh.weight[c] = logits.weight[k]
                fresh.bias[c] = logits.bias[k]
        rh.mask_predictor.mask_fcn_logits = fresh
    fresh_names = [detector.categories.name_of(c) for c in detector.class_map.unmapped()]
    detector.class_map = ClassMap.for_model(own, "curator", detector.categories)
    return fresh_names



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
