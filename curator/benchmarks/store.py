"""Frames-table throughput of the store: rows/s written and read back for 160x120 frames, and
peak memory while streaming (it should stay flat: readers go shard by shard)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from curator.benchmarks import peak_rss_mb
from curator.store import codecs
from curator.store.schemas import FRAMES
from curator.store.tables import ShardWriter, TableReader


def _frame_row(i: int, rgb: bytes, depth: bytes, ids: bytes) -> dict:
    return {
        "source": "bench", "scene_id": "bench-0000", "episode_index": 0, "frame_index": i, "timestamp": i * 0.1,
        "pose_x": 0.0, "pose_y": 0.0, "pose_z": 0.88, "pose_yaw": 0.0, "pose_matrix": [0.0] * 16,
        "fx": 100.0, "fy": 100.0, "cx": 80.0, "cy": 60.0, "width": 160, "height": 120,
        "rgb": rgb, "rgb_format": "png", "depth": depth, "instance_ids": ids, "action": "move_forward",
    }


def run(quick: bool = False) -> dict:
    n = 300 if quick else 3000
    rng = np.random.default_rng(0)
    gx, gy = np.meshgrid(np.arange(160), np.arange(120))
    base = np.dstack([gx, gy, (gx + gy) // 2]).astype(np.uint8)
    # distinct frames (a shared image would be deduplicated by Parquet and flatter the figures)
    rgbs = [codecs.encode_rgb(base + rng.integers(0, 8, (120, 160, 3), dtype=np.uint8)) for _ in range(n)]
    depth = codecs.encode_depth(rng.uniform(0.5, 5, (120, 160)).astype(np.float32))
    ids = codecs.encode_ids((gx // 40 + 4 * (gy // 40)).astype(np.uint16))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        w = ShardWriter(d, FRAMES, unit_pos=0, max_bytes=16 * 1024 * 1024)
        for start in range(0, n, 100):
            w.write([_frame_row(i, rgbs[i], depth, ids) for i in range(start, min(n, start + 100))])
        w.flush()
        write_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        rows = sum(b.num_rows for b in TableReader(d, FRAMES, [s.file for s in w.shards]).iter_batches(batch_size=64))
        read_s = time.perf_counter() - t0
        size_mb = sum(s.bytes for s in w.shards) / 2**20
    assert rows == n
    return {
        "frames": n,
        "write_rows_per_s_160x120": round(n / write_s, 1),
        "read_rows_per_s_160x120_streamed": round(n / read_s, 1),
        "bytes_per_frame_160x120": round(size_mb * 2**20 / n),
        "shards": len(w.shards),
        "peak_rss_mb": round(peak_rss_mb(), 1),
    }
