"""The built-in detector: DenseDetectorNet + post-processing + a model card, saved as safetensors.

On disk a built-in model is two files side by side (a pretrain or finetune stage folder holds them):

    model.safetensors    weights; its metadata repeats the model card, so the file alone loads
    model_card.json      classes, input size, architecture config, training data, seed, metrics

``model_id`` is ``curator-fcn-<first 12 hex of the weights' SHA-256>``: the same weights always
get the same id, whatever folder they sit in.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from curator.categories import CATEGORIES
from curator.detectors.builtin.model import (
    ARCHITECTURE,
    DenseDetectorNet,
    DenseOutput,
    ModelConfig,
    depth_to_tensor,
    images_to_tensor,
)
from curator.detectors.builtin.postprocess import PostprocessConfig, postprocess_batch
from curator.detectors.interface import FrameDetections, check_depth, check_frames
from curator.device import autocast, resolve_precision
from curator.store.tables import atomic_path, atomic_write_bytes

WEIGHTS_FILE = "model.safetensors"
CARD_FILE = "model_card.json"
CARD_FORMAT = "curator-detector"
CARD_VERSION = 4
"""4: the config lists the extra classes it was pre-trained on (``extra_classes``, folded into
background at inference); 3: whether the network reads height above the floor (``height_input``);
2: the RGB-D encoder-decoder without it (still loaded); 1: the older RGB network (refused)."""
OLDEST_CARD_VERSION = 2


class ModelLoadError(ValueError):
    """A path that does not hold a model curator can load; the message says what was found."""


def weights_hash(state: dict[str, torch.Tensor]) -> str:
    """SHA-256 over the weights (names, shapes and bytes, in name order)."""
    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().cpu().contiguous()
        h.update(name.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return h.hexdigest()


class BuiltinDetector:
    """curator's own detector (see curator.detectors.builtin.model for the architecture and why)."""

    def __init__(
        self,
        net: DenseDetectorNet | None = None,
        postprocess: PostprocessConfig | None = None,
        card: dict | None = None,
        device: torch.device | str = "cpu",
        batch_size: int = 32,
        precision: str = "auto",
    ) -> None:
        self.device = torch.device(device)
        self.precision = resolve_precision(precision, self.device)
        """'bf16' or 'fp32': the network's arithmetic ('auto' resolved; see curator.device)."""
        self.net = (net or DenseDetectorNet()).to(self.device, memory_format=torch.channels_last).eval()
        self.postprocess = postprocess or PostprocessConfig()
        self.card = dict(card or {})
        self.batch_size = batch_size
        self.timings: dict[str, float] = {"network": 0.0, "postprocess": 0.0}
        """Seconds :meth:`predict` spent in the network and in post-processing (for benchmarks)."""

    @property
    def model_id(self) -> str:
        return f"{ARCHITECTURE}-{weights_hash(self.net.state_dict())[:12]}"

    # -- inference ---------------------------------------------------------------------------

    @torch.inference_mode()
    def forward(self, frames: np.ndarray, depth: np.ndarray | None = None, height: np.ndarray | None = None) -> DenseOutput:
        """(N, H, W, 3) uint8 (+ (N, H, W) depth and height above the floor, metres) -> raw
        network output (eval mode), fp32 whatever the arithmetic."""
        self.net.eval()
        frames = check_frames(frames)
        images = images_to_tensor(frames, self.device).contiguous(memory_format=torch.channels_last)
        depth_t = depth_to_tensor(check_depth(depth, frames), self.device)
        height_t = depth_to_tensor(check_depth(height, frames, "height"), self.device)
        with autocast(self.device, self.precision):
            output = self.net(images, depth_t, height_t)
        return DenseOutput(class_logits=output.class_logits.float(), boundary_logits=output.boundary_logits.float())

    def predict(
        self, frames: np.ndarray, depth: np.ndarray | None = None, height: np.ndarray | None = None
    ) -> list[FrameDetections]:
        """(N, H, W, 3) uint8 RGB (+ (N, H, W) depth in metres, 0 = no reading, and height above
        the floor in metres, NaN = unknown) -> one FrameDetections per frame (batched by
        ``batch_size``). Without depth (or height) the network sees "no reading" everywhere, as it
        does for the share of training images it gets without."""
        frames = check_frames(frames)
        depth, height = check_depth(depth, frames), check_depth(height, frames, "height")
        results: list[FrameDetections] = []
        for start in range(0, len(frames), self.batch_size):
            chunk = slice(start, start + self.batch_size)
            t0 = time.perf_counter()
            output = self.forward(frames[chunk], None if depth is None else depth[chunk], None if height is None else height[chunk])
            t1 = time.perf_counter()
            results.extend(postprocess_batch(output, self.postprocess))
            self.timings["network"] += t1 - t0
            self.timings["postprocess"] += time.perf_counter() - t1
        return results

    # -- persistence -------------------------------------------------------------------------

    def model_card(self, **extra) -> dict:
        """The card written beside the weights (``extra`` entries override stored ones)."""
        card = {
            **self.card,
            "format": CARD_FORMAT,
            "format_version": CARD_VERSION,
            "architecture": ARCHITECTURE,
            "model_id": self.model_id,
            "classes": ["background", *CATEGORIES],
            "config": self.net.config.to_dict(),
            "postprocess": asdict(self.postprocess),
        }
        card.setdefault("input_size", {"width": 160, "height": 120})
        card.update(extra)
        return card

    def save(self, folder: str | Path, **card_entries) -> Path:
        """Write model.safetensors + model_card.json into ``folder``; return the weights path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.card = self.model_card(**card_entries)
        state = {k: v.detach().cpu().contiguous() for k, v in self.net.state_dict().items()}
        weights = folder / WEIGHTS_FILE
        with atomic_path(weights) as tmp:
            save_file(state, str(tmp), metadata={"curator.model_card": json.dumps(self.card)})
        atomic_write_bytes(folder / CARD_FILE, (json.dumps(self.card, indent=2) + "\n").encode())
        return weights

    @classmethod
    def load(
        cls, path: str | Path, device: torch.device | str = "cpu", batch_size: int = 32, precision: str = "auto"
    ) -> BuiltinDetector:
        """Load from a folder holding model.safetensors or from the .safetensors file itself."""
        path = Path(path)
        weights = path / WEIGHTS_FILE if path.is_dir() else path
        if not weights.is_file():
            raise ModelLoadError(f"{path}: no {WEIGHTS_FILE} here (expected a pretrain/finetune stage folder)")
        card = _read_card(weights)
        if card.get("format") != CARD_FORMAT or card.get("architecture") != ARCHITECTURE:
            raise ModelLoadError(
                f"{weights}: model card says format={card.get('format')!r}, architecture="
                f"{card.get('architecture')!r}; expected {CARD_FORMAT!r} / {ARCHITECTURE!r}"
            )
        if int(card.get("format_version", 0)) > CARD_VERSION:
            raise ModelLoadError(
                f"{weights}: model card format_version {card['format_version']} is newer than this "
                f"curator ({CARD_VERSION}); upgrade curator"
            )
        if int(card.get("format_version", 0)) < OLDEST_CARD_VERSION:
            raise ModelLoadError(
                f"{weights}: model card format_version {card.get('format_version')} holds the older RGB-only network, "
                f"which this curator no longer builds; pre-train again (a pretrain stage) or use an older curator"
            )
        if card.get("classes") != ["background", *CATEGORIES]:
            raise ModelLoadError(f"{weights}: classes {card.get('classes')} differ from curator's {list(CATEGORIES)}")
        net = DenseDetectorNet(ModelConfig.from_dict(card["config"]))
        try:
            net.load_state_dict(load_file(str(weights)))
        except RuntimeError as exc:
            raise ModelLoadError(f"{weights}: weights do not match the card's architecture config: {exc}") from None
        known = {f.name for f in fields(PostprocessConfig)}
        post = PostprocessConfig(**{k: v for k, v in card.get("postprocess", {}).items() if k in known})
        return cls(net, post, card, device=device, batch_size=batch_size, precision=precision)


def _read_card(weights: Path) -> dict:
    """The model card stored in a safetensors file's metadata; ModelLoadError if there is none."""
    from safetensors import safe_open

    try:
        with safe_open(str(weights), framework="pt") as f:
            meta = f.metadata() or {}
    except (SafetensorError, OSError, ValueError) as exc:
        raise ModelLoadError(f"{weights}: not a safetensors file ({exc})") from None
    if "curator.model_card" not in meta:
        raise ModelLoadError(f"{weights}: safetensors file without a curator model card; not a curator model")
    try:
        return json.loads(meta["curator.model_card"])
    except json.JSONDecodeError as exc:
        raise ModelLoadError(f"{weights}: unreadable model card ({exc})") from None


