"""curator's built-in detector network: a small RGB-D encoder-decoder with pyramid pooling.

Why this architecture
---------------------
The detector runs at every step of a learned exploration policy and must be pre-trained from
nothing (no weights can be downloaded) on two CPU cores without AMX in about 12 minutes, so it
must learn fast and run at >= 150 frames/s. A two-stage detector (Mask R-CNN) does not fit: its
RPN, RoIAlign and per-box heads cost far more than that on a CPU, and it needs hours to learn
proposals from scratch. A dense network fits. It predicts, for every pixel,

- C + 1 class logits (background + the six categories), and
- one *instance boundary* logit: "this pixel lies where two different objects touch".

Instances are then recovered by post-processing (curator.detectors.builtin.postprocess). Each
instance's class distribution is the mean of the per-pixel softmax over its mask, so it is a
real distribution over C + 1 classes, background included, as EITS needs; the dense per-pixel
distribution for the 3D semantic map comes for free.

What the design rests on (AP50 bbox on 640 frames at random poses in 8 `test` houses; in-domain
= trained on 2,000 frames of 50 `train` houses; 2-core AMD EPYC, fp32):

- Grouping is not the limit: ground-truth semantics through the post-processing score 85.9
  (86.4 with ground-truth boundaries).
- Per-pixel semantics from RGB are: the previous RGB network (0.84 M parameters, stride-16
  encoder, stride-2 decoder) trained in-domain for 6 epochs scored 4.5 (chair IoU 11, couch 4,
  bed and toilet 0; objects over 1,024 px got 18 % of their pixels right, fewer than mid-sized
  ones). It could not fit its own training frames either (same IoUs there): house furniture wears
  a random texture per instance, so shape is the only cue, and from RGB it is slow to learn.
  A deeper ResNet-style RGB encoder did no better (5.5).
- **Depth** gives shape directly: the same small network with a depth channel scored 10.8 against
  3.9 from RGB alone, same 6 epochs (chair IoU 46 vs 10, bed 27 vs 1); 20 epochs in curator's
  trainer: 21.4 in-domain (on ground-truth masks: 49.4), 14.3 pre-trained on the catalog
  (benchmarks/results/archive/2026-12-21_detector_diagnosis.md). The agent always has
  depth (the simulator, ROS bags, TUM), so the built-in model reads it; it is trained with 10 %
  of its images without depth, so an RGB-only input still works (a lower figure).
- **Height above the floor** (the H of the HHA encoding for RGB-D segmentation): each pixel's
  world z, from depth, intrinsics and the camera pose, enters as a channel of its own. A
  convolution cannot compute it from depth (it is depth times a function of the image row and
  the camera's tilt), and it tells furniture apart where textures do not: a bed's top is at
  0.5 m, a TV at 1 m, a chair has a seat and a back. With it: 30.6 in-domain (56.7 on
  ground-truth masks) and 19.1 pre-trained, against 21.4 and 14.3 without (6-epoch in-domain
  runs: 12.4 vs 9.3). 10 % of the training images lose it, so frames without a pose still work.
- A stride-32 stage with PSPNet's pyramid pooling gives every pixel the whole view's context,
  cheaply at 5x4 cells; the top-down path stops at stride 4 (the stride-2 decoder of the old
  network was two thirds of its cost).
- **Small objects** are most of what it misses: of the objects it fails to find, most are
  painted background, and 41 % of all objects are under 100 px (under 25 px, 18 %, none is ever
  found); fragments and wrong classes are 2-5 % each. The loss therefore weighs the pixels of
  objects under 400 px three times (curator.detectors.builtin.configuration.LossConfig.small_instance_weight,
  Panoptic-DeepLab's remedy): pre-trained 19.1 -> 23.7 AP50, 150 random labels +3.9 -> +5.4,
  in-domain after 10 epochs 15.7 -> 19.9 (after 20: 30.6 -> 30.8; after 60: 41.5 -> 47.5). A 320x240 input instead did
  not help at an equal schedule (13.5 against 13.9, at 4.2 times the training time).

Size. Default ModelConfig: encoder 16-32-64-128-192 channels (strides 2-32, residual blocks
0-1-1-2-1), decoder 48 channels, 1.84 M parameters, 168 M multiply-adds per 160x120 frame (the
previous network: 351 M). fp32 on 2 AMD EPYC cores (Zen 4): 237 frames/s batched (network +
post-processing), 10 ms per training image; pre-training 524 s.

What it trades away against Mask R-CNN: no overlapping instances (every pixel belongs to at most
one object, so an occluded object is only its visible part, as in the ground truth); two touching
objects of the same class are split only where the boundary head sees the seam; no per-box
non-maximum suppression or class-specific boxes. The model is composed of four parts —
InputEncoding, Encoder, Decoder, DenseHeads — and its forward pass returns one typed result,
DenseOutput, in train and eval mode alike.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from curator.categories import NUM_CLASSES_WITH_BG

ARCHITECTURE = "curator-fcn"
"""Name written in model cards; loaders refuse weights of another architecture."""


@dataclass(frozen=True)
class ModelConfig:
    """Shape of the built-in network (stored in the model card so weights can be rebuilt)."""

    channels: tuple[int, int, int, int, int] = (16, 32, 64, 128, 192)
    """Encoder channels at strides 2, 4, 8, 16 and 32."""
    blocks: tuple[int, int, int, int, int] = (0, 1, 1, 2, 1)
    """Residual blocks after the strided convolution of each encoder stage."""
    decoder_channels: int = 48
    """Channels of the top-down path (strides 32 -> 4)."""
    num_classes: int = NUM_CLASSES_WITH_BG
    """Class distribution the network outputs per pixel: background + categories."""
    extra_classes: tuple[str, ...] = ()
    """Further classes it was pre-trained to tell apart (the catalog's other furniture: tables,
    cabinets, ...), one logit each after the categories'. At inference and in fine-tuning they are
    folded into background (:func:`fold_extra_classes`), so the output keeps ``num_classes``
    entries; pre-training reads them unfolded. Empty: the six categories and background only."""
    depth_input: bool = True
    """Whether the network reads a depth channel (and its validity mask) besides RGB."""
    height_input: bool = True
    """Whether it also reads each pixel's height above the floor (and its validity mask), from
    depth and the camera pose (curator.geometry.height_above_floor)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        return cls(
            channels=tuple(data["channels"]),
            blocks=tuple(data["blocks"]),
            decoder_channels=int(data["decoder_channels"]),
            num_classes=int(data["num_classes"]),
            depth_input=bool(data["depth_input"]),
            height_input=bool(data.get("height_input", False)),  # cards written before it: no height
            extra_classes=tuple(data.get("extra_classes", ())),  # cards written before it: none
        )

    @property
    def logits(self) -> int:
        """Class logits the head predicts: ``num_classes`` + one per extra class."""
        return self.num_classes + len(self.extra_classes)


@dataclass
class DenseOutput:
    """What the network predicts, at the input's full resolution."""

    class_logits: torch.Tensor
    """(N, C + 1, H, W) per-pixel class logits ((N, C + 1 + E, H, W) unfolded, see ModelConfig.extra_classes)."""
    boundary_logits: torch.Tensor
    """(N, 1, H, W) per-pixel logit of lying on a seam between two instances."""


def conv_bn_relu(cin: int, cout: int, stride: int = 1, kernel: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride, padding=kernel // 2, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with an identity shortcut (ResNet's basic block)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            conv_bn_relu(channels, channels),
            nn.Conv2d(channels, channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(channels),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.body(x), inplace=True)


DEPTH_SCALE_M = 2.5
"""Depth d (metres) enters the network as d / 2.5 - 1 (about -1..1 over the sensor's 0.5-5 m)."""
HEIGHT_SCALE_M = 0.8
"""Height h above the floor (metres) enters as h / 0.8 - 1 (-1 on the floor, 1 at 1.6 m)."""


class InputEncoding(nn.Module):
    """RGB in [0, 1] -> roughly zero-mean unit-variance; depth (metres, 0 = no reading) -> a
    scaled depth channel and a validity channel, so frames without depth are a known input; height
    above the floor (metres, NaN = unknown: no depth or no camera pose) -> the same pair."""

    def __init__(self, depth_input: bool, height_input: bool = False) -> None:
        super().__init__()
        self.depth_input = depth_input
        self.height_input = depth_input and height_input
        self.register_buffer("mean", torch.tensor([0.45, 0.45, 0.45]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1), persistent=False)

    @property
    def channels(self) -> int:
        return 3 + 2 * self.depth_input + 2 * self.height_input

    def forward(self, images: torch.Tensor, depth: torch.Tensor | None, height: torch.Tensor | None = None) -> torch.Tensor:
        rgb = (images - self.mean) / self.std
        if not self.depth_input:
            return rgb
        parts = [rgb, *_scaled_with_validity(depth, images, DEPTH_SCALE_M, lambda d: d > 0)]
        if self.height_input:
            parts += _scaled_with_validity(height, images, HEIGHT_SCALE_M, torch.isfinite)
        return torch.cat(parts, dim=1)


def _scaled_with_validity(values: torch.Tensor | None, images: torch.Tensor, scale: float, is_valid) -> list[torch.Tensor]:
    """(N, H, W) or (N, 1, H, W) metres (None: nothing known) -> [values / scale - 1 where valid
    else 0, validity], each (N, 1, H, W) in the images' dtype."""
    if values is None:
        zeros = torch.zeros_like(images[:, :1])
        return [zeros, zeros]
    if values.dim() == 3:
        values = values[:, None]
    values = values.to(images.dtype)
    valid = is_valid(values)
    scaled = torch.where(valid, values / scale - 1.0, torch.zeros_like(values))
    return [scaled, valid.to(images.dtype)]


class Encoder(nn.Module):
    """Five stages, each a stride-2 3x3 convolution and residual blocks (strides 2 to 32)."""

    def __init__(self, in_channels: int, channels: tuple[int, ...], blocks: tuple[int, ...]) -> None:
        super().__init__()
        cins = (in_channels, *channels[:-1])
        self.stages = nn.ModuleList(
            nn.Sequential(conv_bn_relu(cin, cout, stride=2), *[ResidualBlock(cout) for _ in range(n)])
            for cin, cout, n in zip(cins, channels, blocks)
        )

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features  # strides 2, 4, 8, 16, 32


class PyramidPooling(nn.Module):
    """PSPNet's context module: the stride-32 features pooled to 1x1, 2x2 and 4x4 grids and
    appended, so every pixel sees the whole view (what tells a bed from a floor up close)."""

    def __init__(self, channels: int, bins: tuple[int, ...] = (1, 2, 4)) -> None:
        super().__init__()
        self.bins = bins
        branch = max(channels // 4, 8)
        self.branches = nn.ModuleList(conv_bn_relu(channels, branch, kernel=1) for _ in bins)
        self.project = conv_bn_relu(channels + branch * len(bins), channels, kernel=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        pooled = [
            F.interpolate(branch(F.adaptive_avg_pool2d(x, b)), size=size, mode="bilinear", align_corners=False)
            for b, branch in zip(self.bins, self.branches)
        ]
        return self.project(torch.cat([x, *pooled], dim=1))


class Decoder(nn.Module):
    """FPN-style top-down path: 1x1 laterals, upsample + add + 3x3 conv, from stride 32 to 4."""

    def __init__(self, encoder_channels: tuple[int, ...], channels: int) -> None:
        super().__init__()
        self.context = PyramidPooling(encoder_channels[-1])
        self.laterals = nn.ModuleList(nn.Conv2d(c, channels, 1) for c in encoder_channels[1:])  # strides 4..32
        self.blocks = nn.ModuleList(conv_bn_relu(channels, channels) for _ in encoder_channels[1:-1])
        self.out_channels = channels

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        skips = features[1:]  # strides 4, 8, 16, 32
        y = self.laterals[-1](self.context(skips[-1]))
        for skip, lateral, block in zip(reversed(skips[:-1]), reversed(self.laterals[:-1]), reversed(self.blocks)):
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = block(y + lateral(skip))
        return y  # stride 4


class DenseHeads(nn.Module):
    """1x1 convolution to class and boundary logits, upsampled to the input size."""

    def __init__(self, in_channels: int, num_classes: int) -> None:
        super().__init__()
        self.num_classes = num_classes
        self.predictor = nn.Conv2d(in_channels, num_classes + 1, 1)

    def forward(self, x: torch.Tensor, size: tuple[int, int]) -> DenseOutput:
        logits = F.interpolate(self.predictor(x), size=size, mode="bilinear", align_corners=False)
        return DenseOutput(class_logits=logits[:, : self.num_classes], boundary_logits=logits[:, self.num_classes :])


def fold_extra_classes(class_logits: torch.Tensor, num_classes: int) -> torch.Tensor:
    """(N, C + 1 + E, H, W) logits -> (N, C + 1, H, W) whose softmax gives background the summed
    probability of background and the E extra classes (their logsumexp) and leaves the categories'
    probabilities as they were: a detector of more classes, read as one of the six."""
    if class_logits.shape[1] == num_classes:
        return class_logits
    background = torch.logsumexp(torch.cat([class_logits[:, :1], class_logits[:, num_classes:]], 1), 1, keepdim=True)
    return torch.cat([background, class_logits[:, 1:num_classes]], 1)


class DenseDetectorNet(nn.Module):
    """InputEncoding -> Encoder -> Decoder -> DenseHeads.

    Input: (N, 3, H, W) float RGB in [0, 1] and, optionally, (N, H, W) depth in metres (0 where
    the sensor has no reading; ``None``: no depth at all, as for an RGB-only photo) and (N, H, W)
    height above the floor in metres (NaN where unknown; ``None``: unknown everywhere).
    """

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or ModelConfig()
        self.encoding = InputEncoding(self.config.depth_input, self.config.height_input)
        self.encoder = Encoder(self.encoding.channels, self.config.channels, self.config.blocks)
        self.decoder = Decoder(self.config.channels, self.config.decoder_channels)
        self.heads = DenseHeads(self.decoder.out_channels, self.config.logits)

    def forward(self, images: torch.Tensor, depth: torch.Tensor | None = None, height: torch.Tensor | None = None,
                fold: bool = True) -> DenseOutput:
        """``fold``: extra classes folded into background (C + 1 class logits); False: all of them."""
        x = self.encoding(images, depth, height)
        features = self.encoder(x)
        fused = self.decoder(features)
        out = self.heads(fused, size=images.shape[-2:])
        if fold:
            out.class_logits = fold_extra_classes(out.class_logits, self.config.num_classes)
        return out


def images_to_tensor(frames, device: torch.device | str = "cpu") -> torch.Tensor:
    """(N, H, W, 3) uint8 numpy/tensor -> (N, 3, H, W) float32 in [0, 1] on device."""
    t = torch.as_tensor(frames).to(device, non_blocking=True)
    return t.permute(0, 3, 1, 2).float().div_(255.0)


def depth_to_tensor(depth, device: torch.device | str = "cpu") -> torch.Tensor | None:
    """(N, H, W) metres (numpy/tensor, any float dtype: depth or height) -> float32 tensor on
    device; None stays None."""
    if depth is None:
        return None
    return torch.as_tensor(np.asarray(depth, dtype=np.float32)).to(device, non_blocking=True)
