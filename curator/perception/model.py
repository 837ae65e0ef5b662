"""curator's built-in detector network: a small fully-convolutional encoder-decoder.

Why this architecture
---------------------
The detector runs at every step of a learned exploration policy and must be pre-trained from
nothing (no weights can be downloaded) on two CPU cores, so the budget is ~10 ms per 160x120 frame
for inference and ~15 minutes for pre-training. A two-stage detector (Mask R-CNN) does not fit:
even with a tiny backbone its RPN, RoIAlign and per-box heads cost far more than 10 ms on CPU,
and it needs hours to learn proposals from scratch.

A dense network does fit. It predicts, for every pixel,

- C + 1 class logits (background + the six categories), and
- one *instance boundary* logit: "this pixel lies where two different objects touch".

Instances are then recovered by post-processing (curator.perception.postprocess): foreground
pixels minus predicted boundaries, split into connected components of one predicted class each,
grown back over the boundary pixels. Each instance's class distribution is the mean of the per-pixel softmax over its mask,
so it is a real distribution over C + 1 classes, background included, as EITS needs; the dense
per-pixel distribution for the 3D semantic map comes for free.

Size. Default ModelConfig: encoder 24-48-96-128 channels (strides 2-16), decoder 128-64-32,
0.84 M parameters, ~10-13 ms of CPU per 160x120 frame batched in fp32 (network + post-processing),
i.e. >= 100 frames/s on two cores, and ~35 ms of CPU per training image in fp32. On CPUs with AMX,
bf16 autocast and channels-last weights (curator.device, settings ``precision: auto``) halve both:
6.6 ms of CPU per frame batched (223 frames/s), and the default pre-training (36 epochs over 2000
catalog images) takes about 11 minutes (12 epochs: 229 s). The smaller 16-32-48-64 / 64-48-32 network is 1.7x cheaper but scored
49 vs 63 AP50 on held-out catalog images, with the same (poor) AP50 on houses.

What it trades away against Mask R-CNN: no overlapping instances (every pixel belongs to at most
one object, so an occluded object is only its visible part, as in the ground truth); two touching
objects of the same class are split only where the boundary head sees the seam; no per-box
non-maximum suppression or class-specific boxes; small receptive field compared with a ResNet-50
FPN, hence weaker context. The model is composed of three parts — Encoder, Decoder, DenseHeads —
and its forward pass returns one typed result, DenseOutput, in train and eval mode alike.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from curator.categories import NUM_CLASSES_WITH_BG

ARCHITECTURE = "curator-fcn"
"""Name written in model cards; loaders refuse weights of another architecture."""


@dataclass(frozen=True)
class ModelConfig:
    """Shape of the built-in network (stored in the model card so weights can be rebuilt)."""

    encoder_channels: tuple[int, int, int, int] = (24, 48, 96, 128)
    """Channels at strides 2, 4, 8 and 16."""
    decoder_channels: tuple[int, int, int] = (128, 64, 32)
    """Channels of the top-down path at strides 8, 4 and 2."""
    num_classes: int = NUM_CLASSES_WITH_BG
    """Class logits per pixel: background + categories."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        return cls(
            encoder_channels=tuple(data["encoder_channels"]),
            decoder_channels=tuple(data["decoder_channels"]),
            num_classes=int(data["num_classes"]),
        )


@dataclass
class DenseOutput:
    """What the network predicts, at the input's full resolution."""

    class_logits: torch.Tensor
    """(N, C + 1, H, W) per-pixel class logits."""
    boundary_logits: torch.Tensor
    """(N, 1, H, W) per-pixel logit of lying on a seam between two instances."""


def conv_bn_relu(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class Normalize(nn.Module):
    """uint8-range RGB in [0, 1] -> roughly zero-mean unit-variance input."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor([0.45, 0.45, 0.45]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return (images - self.mean) / self.std


class Encoder(nn.Module):
    """Four stride-2 stages; the last uses dilated convolutions to widen the receptive field."""

    def __init__(self, channels: tuple[int, int, int, int]) -> None:
        super().__init__()
        c2, c4, c8, c16 = channels
        self.stages = nn.ModuleList(
            [
                conv_bn_relu(3, c2, stride=2),
                nn.Sequential(conv_bn_relu(c2, c4, stride=2), conv_bn_relu(c4, c4)),
                nn.Sequential(conv_bn_relu(c4, c8, stride=2), conv_bn_relu(c8, c8)),
                nn.Sequential(
                    conv_bn_relu(c8, c16, stride=2),
                    conv_bn_relu(c16, c16, dilation=2),
                    conv_bn_relu(c16, c16, dilation=4),
                ),
            ]
        )

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features  # strides 2, 4, 8, 16


class Decoder(nn.Module):
    """Top-down path: global context + upsample + lateral skip + 3x3 conv, down to stride 2."""

    def __init__(self, encoder_channels: tuple[int, ...], decoder_channels: tuple[int, int, int]) -> None:
        super().__init__()
        c2, c4, c8, c16 = encoder_channels
        d8, d4, d2 = decoder_channels
        self.context = nn.Sequential(nn.Conv2d(c16, c16, 1), nn.ReLU(inplace=True))
        self.laterals = nn.ModuleList([nn.Conv2d(c, d, 1) for c, d in ((c8, c16), (c4, d8), (c2, d4))])
        self.blocks = nn.ModuleList([conv_bn_relu(c16, d8), conv_bn_relu(d8, d4), conv_bn_relu(d4, d2)])
        self.out_channels = d2

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        *skips, y = features
        y = y + self.context(y.mean(dim=(2, 3), keepdim=True))  # image-level context
        for skip, lateral, block in zip(reversed(skips), self.laterals, self.blocks):
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = block(y + lateral(skip))
        return y  # stride 2


class DenseHeads(nn.Module):
    """1x1 convolutions to class and boundary logits, upsampled to the input size."""

    def __init__(self, in_channels: int, num_classes: int) -> None:
        super().__init__()
        self.num_classes = num_classes
        self.predictor = nn.Conv2d(in_channels, num_classes + 1, 1)

    def forward(self, x: torch.Tensor, size: tuple[int, int]) -> DenseOutput:
        logits = F.interpolate(self.predictor(x), size=size, mode="bilinear", align_corners=False)
        return DenseOutput(class_logits=logits[:, : self.num_classes], boundary_logits=logits[:, self.num_classes :])


class DenseDetectorNet(nn.Module):
    """Normalize -> Encoder -> Decoder -> DenseHeads. Input: (N, 3, H, W) float RGB in [0, 1]."""

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or ModelConfig()
        self.normalize = Normalize()
        self.encoder = Encoder(self.config.encoder_channels)
        self.decoder = Decoder(self.config.encoder_channels, self.config.decoder_channels)
        self.heads = DenseHeads(self.decoder.out_channels, self.config.num_classes)

    def forward(self, images: torch.Tensor) -> DenseOutput:
        x = self.normalize(images)
        features = self.encoder(x)
        fused = self.decoder(features)
        return self.heads(fused, size=images.shape[-2:])


def images_to_tensor(frames, device: torch.device | str = "cpu") -> torch.Tensor:
    """(N, H, W, 3) uint8 numpy/tensor -> (N, 3, H, W) float32 in [0, 1] on device."""
    t = torch.as_tensor(frames).to(device, non_blocking=True)
    return t.permute(0, 3, 1, 2).float().div_(255.0)
