"""Speed and memory of the 3D semantic distribution map: point cloud + EMA fusion + all measures.

Synthetic input, no simulator: each env is a ray-cast box room (6 m x 5 m x 2.8 m) with a few
box objects; the camera (0.88 m high, pitched down 10 degrees) walks and turns around the room.
Per-pixel distributions are painted from the objects' masks (curator.mapping.dense_from_instances)
with random class distributions, like the detector's output. Frames are made before timing; the
timed loop is what the policy pays per step: ``SemanticVoxelMap.update`` (point cloud, m_t,
disagreement, fusion, coverage, label inconsistency) plus the per-object u / entropy / margin /
least confidence of the frame's instances.

``curator bench map --json``
"""

from __future__ import annotations

import math
import time

import torch

from curator.benchmarks import peak_rss_mb
from curator.categories import NUM_CLASSES_WITH_BG
from curator.geometry import camera_to_world, intrinsics_from_hfov
from curator.mapping import SemanticVoxelMap, dense_from_instances, map_memory_bytes
from curator.measures import category_probs, entropy, least_confidence, margin_uncertainty, second_max

WIDTH, HEIGHT, HFOV = 160, 120, 79.0
ROOM = (6.0, 5.0, 2.8)


def _boxes(gen: torch.Generator, n: int) -> torch.Tensor:
    """``(n, 2, 3)`` random object boxes (min, max) standing on the floor."""
    lo = torch.rand(n, 3, generator=gen) * torch.tensor([ROOM[0] - 1.2, ROOM[1] - 1.2, 0.0]) + 0.3
    size = torch.rand(n, 3, generator=gen) * torch.tensor([0.8, 0.8, 1.0]) + torch.tensor([0.3, 0.3, 0.4])
    return torch.stack([lo, lo + size], dim=1)


def _slab(origin: torch.Tensor, dirs: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    inv = 1.0 / torch.where(dirs.abs() < 1e-9, torch.full_like(dirs, 1e-9), dirs)
    t0, t1 = (lo - origin) * inv, (hi - origin) * inv
    return torch.minimum(t0, t1).amax(-1), torch.maximum(t0, t1).amin(-1)


def render(pose: torch.Tensor, rays: torch.Tensor, boxes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """z-depth ``(H, W)`` and object masks ``(n, H, W)`` of a room with boxes, by ray casting."""
    dirs = rays @ pose[:3, :3].T  # world direction per pixel, scaled so camera z = 1
    origin = pose[:3, 3]
    _, t_room = _slab(origin, dirs, torch.zeros(3), torch.tensor(ROOM))
    depth, hit = t_room.clone(), torch.full(t_room.shape, -1, dtype=torch.int64)
    for i, (lo, hi) in enumerate(boxes):
        t_in, t_out = _slab(origin, dirs, lo, hi)
        closer = (t_in <= t_out) & (t_in > 0) & (t_in < depth)
        depth = torch.where(closer, t_in, depth)
        hit = torch.where(closer, torch.full_like(hit, i), hit)
    masks = torch.stack([hit == i for i in range(len(boxes))]).reshape(len(boxes), HEIGHT, WIDTH)
    return depth.reshape(HEIGHT, WIDTH), masks


def make_frames(num_envs: int, steps: int, seed: int = 0) -> list[dict]:
    """Synthetic trajectories: per step a dict of batched depth, dense probs, poses, instance probs."""
    gen = torch.Generator().manual_seed(seed)
    K = intrinsics_from_hfov(WIDTH, HEIGHT, HFOV)
    from curator.mapping import pixel_rays, intrinsics_tensor

    rays = pixel_rays(intrinsics_tensor(K, 1), HEIGHT, WIDTH)[0]
    scenes = [_boxes(gen, 4) for _ in range(num_envs)]
    class_probs = [torch.distributions.Dirichlet(torch.full((NUM_CLASSES_WITH_BG,), 0.5)).sample((4,)) for _ in range(num_envs)]
    frames = []
    for t in range(steps):
        depth, dense, poses, inst = [], [], [], []
        for e in range(num_envs):
            phase = 2 * math.pi * (t / steps) + e
            x = ROOM[0] / 2 + 1.5 * math.cos(phase)
            y = ROOM[1] / 2 + 1.2 * math.sin(phase)
            pose = torch.tensor(camera_to_world(x, y, phase + math.pi / 2 + 0.3 * t, 0.88, math.radians(-10)), dtype=torch.float32)
            d, masks = render(pose, rays, scenes[e])
            depth.append(d)
            dense.append(dense_from_instances(masks, class_probs[e], HEIGHT, WIDTH))
            poses.append(pose)
            inst.append(class_probs[e][masks.flatten(1).any(1)])
        frames.append({"depth": torch.stack(depth), "dense": torch.stack(dense), "poses": torch.stack(poses), "instances": inst})
    return frames


def object_measures(instance_probs: torch.Tensor) -> torch.Tensor:
    """All per-object measures of one frame, stacked ``(4, N)``."""
    cats = category_probs(instance_probs)
    return torch.stack([second_max(cats), entropy(instance_probs), margin_uncertainty(cats), least_confidence(instance_probs)])


def time_env_count(num_envs: int, steps: int, device: torch.device, repeats: int = 3) -> dict[str, float]:
    """Best of ``repeats`` passes over the same trajectory (the machine is shared: take the
    least disturbed pass). Later passes revisit seen voxels, so they exercise the EMA/KL path."""
    frames = make_frames(num_envs, steps, seed=num_envs)
    vmap = SemanticVoxelMap(num_envs, device=device)
    vmap.reset(origins_xy=torch.tensor([[ROOM[0] / 2, ROOM[1] / 2]]).expand(num_envs, 2))
    K = intrinsics_from_hfov(WIDTH, HEIGHT, HFOV)
    frames = [{k: (v.to(device) if torch.is_tensor(v) else v) for k, v in f.items()} for f in frames]
    for f in frames[:3]:  # warm-up
        vmap.update(f["depth"], f["dense"], f["poses"], K)
    best = float("inf")
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        for f in frames:
            vmap.update(f["depth"], f["dense"], f["poses"], K)
            for probs in f["instances"]:
                object_measures(probs)
        if device.type == "cuda":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - start)
    return {"fps": len(frames) * num_envs / best, "ms_per_step": 1000 * best / len(frames)}


def run(quick: bool = False) -> dict:
    """Frames/s (env-frames per second, best of 3 passes) for 1 and 8 envs at 160x120, peak memory, map size."""
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    steps = 10 if quick else 30
    baseline_rss = peak_rss_mb()
    one = time_env_count(1, steps, device)
    eight = time_env_count(8, steps, device)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a single env gains nothing from intra-op threads (see stages/score.py)
    one_single = time_env_count(1, steps, device)
    eight_single = time_env_count(8, steps, device)
    torch.set_num_threads(threads)
    mem = map_memory_bytes()
    mem16 = map_memory_bytes(storage_dtype=torch.float16)
    out = {
        "fps_160x120_1env": round(one["fps"], 1),
        "fps_160x120_8env_batched": round(eight["fps"], 1),
        "ms_per_step_1env": round(one["ms_per_step"], 2),
        "ms_per_step_8env": round(eight["ms_per_step"], 2),
        "torch_threads": threads,
        "fps_160x120_1env_1thread": round(one_single["fps"], 1),
        "fps_160x120_8env_batched_1thread": round(eight_single["fps"], 1),
        "cuda": int(device.type == "cuda"),
        "map_mb_per_env_24x24x3_float32": round(mem["total"] / 1e6, 1),
        "map_mb_per_env_24x24x3_float16": round(mem16["total"] / 1e6, 1),
        "paper_dense_mb_per_env_24x24x3": round(mem["paper_dense_float32"] / 1e6, 1),
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "rss_before_maps_mb": round(baseline_rss, 1),  # torch itself; the rest is maps + cached frames
    }
    if device.type == "cuda":
        out["peak_cuda_mb"] = round(torch.cuda.max_memory_allocated() / 1e6, 1)
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
