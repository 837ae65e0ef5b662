"""Speed and memory of the built-in simulator (curator.sim).

``fps_<W>x<H>_single`` / ``_batched``: frames per second through ``VectorEnv.step`` (agent
motion + one render pass giving RGB, depth and instance ids + depth processing), for one env and
for a batch of envs rendered in one call (16 envs at 128x128 and 160x120, 4 at 640x480), over
different houses, random actions. ``render_fps_*``: the renderer alone on the same views.
``cpu_ms_per_frame_*``: process CPU time (all threads) per frame, a figure that other load on
a shared machine disturbs less than wall-clock fps; on an otherwise idle machine with N cores
the fps is at most about N * 1000 / cpu_ms. Also: house generation time, catalog images per
second, peak resident memory. Timings are wall-clock on whatever the machine has (2 CPU cores
with Mesa llvmpipe in CI); ``load_avg_1min`` says how busy it was.

``curator bench sim --json``
"""

from __future__ import annotations

import os
import time

import numpy as np

from curator.benchmarks import peak_rss_mb

SIZES = [(128, 128, 16), (160, 120, 16), (640, 480, 4)]


def _env_fps(scene_ids: list[str], width: int, height: int, seconds: float) -> tuple[float, float]:
    """(frames per wall second, CPU milliseconds per frame summed over all threads)."""
    from curator.sim.env import VectorEnv

    env = VectorEnv(scene_ids, width, height, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    env.step(rng.integers(0, 3, env.num_envs))  # warm-up (shader compile, uploads)
    frames, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        env.step(rng.integers(0, 3, env.num_envs))
        frames += env.num_envs
    return frames / (time.perf_counter() - t0), (time.process_time() - c0) / frames * 1000


def _render_fps(scene_ids: list[str], width: int, height: int, seconds: float) -> float:
    from curator.geometry import camera_to_world, intrinsics_from_hfov
    from curator.sim.house import load_house
    from curator.sim.render import shared_renderer

    houses = [load_house(s) for s in scene_ids]
    renderer = shared_renderer(width, height, len(scene_ids))
    K = intrinsics_from_hfov(width, height, 79.0)
    rng = np.random.default_rng(1)
    views = []
    for _ in range(8):
        poses = []
        for h in houses:
            x, y = h.topdown.navigable_points(rng, 1)[0]
            poses.append(camera_to_world(float(x), float(y), float(rng.uniform(-3.14, 3.14)), 0.88))
        views.append(poses)
    scenes = [h.scene for h in houses]
    renderer.render(scenes, views[0], K)
    frames, t0, k = 0, time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        renderer.render(scenes, views[k % len(views)], K)
        frames += len(scenes)
        k += 1
    return frames / (time.perf_counter() - t0)


def run(quick: bool = False) -> dict:
    from curator.sim.catalog import catalog_samples
    from curator.sim.house import build_house, scene_ids, scene_seed

    seconds = 0.5 if quick else 3.0
    result: dict = {"cpu_count": os.cpu_count() or 0, "load_avg_1min": round(os.getloadavg()[0], 2)}
    t0 = time.perf_counter()
    n_houses = 2 if quick else 6
    for sid in scene_ids("test", n_houses, start=500):
        build_house(sid, scene_seed(sid))
    result["house_build_ms"] = round((time.perf_counter() - t0) / n_houses * 1000, 1)
    for width, height, batch in SIZES if not quick else SIZES[:2]:
        name = f"{width}x{height}"
        sids = scene_ids("train", batch)
        for label, ids in (("single", sids[:1]), ("batched", sids)):
            fps, cpu_ms = _env_fps(ids, width, height, seconds)
            result[f"fps_{name}_{label}"] = round(fps, 1)
            result[f"cpu_ms_per_frame_{name}_{label}"] = round(cpu_ms, 2)
        result[f"render_fps_{name}_batched"] = round(_render_fps(sids, width, height, seconds), 1)
        result[f"batch_envs_{name}"] = batch
    t0 = time.perf_counter()
    n = 16 if quick else 64
    for _ in catalog_samples(n, seed=0):
        pass
    result["catalog_images_per_s_160x120"] = round(n / (time.perf_counter() - t0), 1)
    result["peak_rss_mb"] = round(peak_rss_mb(), 1)
    return result


if __name__ == "__main__":
    import json

    print(json.dumps(run()))
