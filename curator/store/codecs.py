"""Image codecs for the frames table: RGB as PNG/JPEG bytes, depth as lossless 16-bit PNG in
millimetres, instance ids as 16-bit PNG. All arrays are (H, W[, 3]); RGB is in RGB order."""

from __future__ import annotations

import cv2
import numpy as np

DEPTH_SCALE_MM = 1000.0
MAX_DEPTH_M = 65.535  # the largest depth a uint16 millimetre PNG can hold


class CodecError(ValueError):
    """Bytes that do not decode to the expected image."""


def encode_rgb(rgb: np.ndarray, fmt: str = "png", jpeg_quality: int = 95) -> bytes:
    """(H, W, 3) uint8 RGB -> PNG or JPEG bytes."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise CodecError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if fmt == "png":
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    elif fmt in ("jpeg", "jpg"):
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    else:
        raise CodecError(f"unknown rgb format {fmt!r}; use 'png' or 'jpeg'")
    if not ok:
        raise CodecError("OpenCV failed to encode the rgb image")
    return buf.tobytes()


def decode_rgb(data: bytes) -> np.ndarray:
    """PNG/JPEG bytes -> (H, W, 3) uint8 RGB."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise CodecError("rgb bytes are not a readable PNG/JPEG image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Float metres -> uint16 millimetres (rounded); invalid (NaN, <= 0) and out of range -> 0."""
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    d = np.where((d > 0) & (d <= MAX_DEPTH_M), d, 0.0)
    return np.round(d * DEPTH_SCALE_MM).astype(np.uint16)


def encode_depth(depth_m: np.ndarray) -> bytes:
    """(H, W) float metres -> lossless 16-bit PNG in millimetres (0 = no reading)."""
    return encode_u16(depth_to_mm(depth_m))


def decode_depth(data: bytes, shape: tuple[int, int] | None = None) -> np.ndarray:
    """16-bit PNG millimetres -> (H, W) float32 metres (0 where there was no reading).

    Empty ``data`` is a frame from a source without depth: all zeros of ``shape`` (height,
    width), which callers that may meet such frames pass."""
    if len(data) == 0:
        if shape is None:
            raise CodecError("the frame has no depth image (its source records none)")
        return np.zeros(shape, np.float32)
    return decode_u16(data).astype(np.float32) / np.float32(DEPTH_SCALE_MM)


def encode_u16(image: np.ndarray) -> bytes:
    """(H, W) uint16 -> lossless 16-bit PNG."""
    if image.dtype != np.uint16 or image.ndim != 2:
        raise CodecError(f"expected (H, W) uint16, got {image.shape} {image.dtype}")
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise CodecError("OpenCV failed to encode a 16-bit PNG")
    return buf.tobytes()


def decode_u16(data: bytes) -> np.ndarray:
    """16-bit PNG -> (H, W) uint16."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 2 or img.dtype != np.uint16:
        raise CodecError("bytes are not a single-channel 16-bit PNG")
    return img


def encode_ids(ids: np.ndarray) -> bytes:
    """(H, W) instance ids (0 = none, < 65536) -> 16-bit PNG."""
    ids = np.asarray(ids)
    if ids.size and (ids.min() < 0 or ids.max() > 65535):
        raise CodecError("instance ids must lie in [0, 65535]")
    return encode_u16(ids.astype(np.uint16))


def decode_ids(data: bytes) -> np.ndarray:
    """16-bit PNG -> (H, W) int32 instance ids."""
    return decode_u16(data).astype(np.int32)
