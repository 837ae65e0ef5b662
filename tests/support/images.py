"""Checks on the PNG figures stages write: a file that decodes, of the size the figure was made at,
with axes and data drawn on it (a non-empty file says none of that)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def read_png(path: str | Path) -> np.ndarray:
    """The PNG at ``path`` decoded to (H, W, 3) uint8 RGB; fails on a file that is no PNG or does not decode."""
    import cv2

    path = Path(path)
    assert path.read_bytes()[:8] == PNG_SIGNATURE, f"{path}: not a PNG"
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert image is not None, f"{path}: does not decode"
    return np.ascontiguousarray(image[..., ::-1])


def coloured_pixels(image: np.ndarray, min_chroma: int = 60) -> int:
    """Pixels far from grey: matplotlib draws the background white and axes, ticks and text in black
    (anti-aliased to grey), so these are the data (lines, markers, bars, error bars)."""
    rgb = image.astype(np.int16)
    return int(((rgb.max(axis=2) - rgb.min(axis=2)) >= min_chroma).sum())


def assert_figure(path: str | Path, width: int, height: int, min_data_pixels: int = 20) -> np.ndarray:
    """A matplotlib figure: ``width`` x ``height`` pixels (figsize x dpi), not one flat colour, with
    dark ink (axes, labels) and at least ``min_data_pixels`` coloured pixels (data). Returns the RGB image."""
    image = read_png(path)
    assert image.shape == (height, width, 3), f"{path}: {image.shape[1]}x{image.shape[0]} pixels, expected {width}x{height}"
    assert image.min() < image.max(), f"{path}: one flat colour"
    dark = int((image.max(axis=2) < 100).sum())
    assert dark >= 200, f"{path}: {dark} dark pixels; no axes or labels drawn"
    data = coloured_pixels(image)
    assert data >= min_data_pixels, f"{path}: {data} coloured pixels (< {min_data_pixels}); no data drawn"
    return image
