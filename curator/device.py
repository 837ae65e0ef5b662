"""Choose the torch device once (CUDA when present, else CPU), and the arithmetic to run it in."""

from __future__ import annotations

import contextlib
from typing import Literal, get_args

import torch

Precision = Literal["auto", "fp32", "bf16"]
"""``auto``: bf16 autocast where the hardware runs it fast (see :func:`bf16_is_fast`), else fp32."""
PRECISIONS: tuple[str, ...] = get_args(Precision)


def resolve_device(preference: str = "auto") -> torch.device:
    """'auto' -> cuda if available else cpu; 'cpu' / 'cuda' / 'cuda:N' are taken as given."""
    if preference == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if preference.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"device {preference!r} requested but CUDA is not available; use 'auto' or 'cpu'")
    return torch.device(preference)


def bf16_is_fast(device: torch.device | str) -> bool:
    """True on CUDA GPUs with native bf16 and on CPUs with AMX tiles (oneDNN's bf16 matrix units).

    Without AMX a CPU emulates or half-supports bf16 and autocast is slower than fp32, so ``auto``
    stays in fp32 there (CI's runners, older laptops).
    """
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        try:  # private but stable probes; absent on builds without oneDNN
            return bool(torch.cpu._is_amx_tile_supported()) and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):
            return False
    return False


def resolve_precision(preference: str, device: torch.device | str) -> str:
    """'auto' -> 'bf16' where :func:`bf16_is_fast`, else 'fp32'; 'fp32' / 'bf16' are taken as given."""
    if preference not in PRECISIONS:
        raise ValueError(f"precision {preference!r}: expected one of {', '.join(PRECISIONS)}")
    if preference == "auto":
        return "bf16" if bf16_is_fast(device) else "fp32"
    return preference


def autocast(device: torch.device | str, precision: str) -> contextlib.AbstractContextManager:
    """Mixed-precision context for a resolved ``precision`` ('bf16' autocasts; 'fp32' does nothing)."""
    device = torch.device(device)
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()
