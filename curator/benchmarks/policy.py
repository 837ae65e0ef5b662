"""Loading the shipped exploration policies: seconds per load (digest check, card, network
rebuild, weights) and file size, per policy present in curator.exploration.shipped's folder.

The target is under 1 s per load and 20 MB per file (a policy is package data, read at every
``collect`` unit). The reference in the same run is ``torch.load`` of the same weights saved as a
plain state dict, which skips the card and the digest.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path


def _seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(quick: bool = False) -> dict:
    import torch

    from curator.exploration.shipped import WEIGHTS_FILE, available, folder_of, load_shipped

    repeats = 3 if quick else 20
    names = available()
    result: dict = {"policies": len(names)}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            loaded = load_shipped(name)
            plain = Path(tmp) / f"{name}.pt"
            torch.save(loaded.net.state_dict(), plain)
            result[f"{name}_load_s"] = round(_seconds(lambda: load_shipped(name), repeats), 4)
            result[f"{name}_torch_load_s"] = round(_seconds(lambda: torch.load(plain, weights_only=True), repeats), 4)
            result[f"{name}_file_mb"] = round((folder_of(name) / WEIGHTS_FILE).stat().st_size / 1e6, 3)
    return result
