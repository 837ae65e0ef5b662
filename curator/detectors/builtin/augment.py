"""Augmentation of a training batch: mosaics, random erasing, flips, zoom, shifts, colour jitter,
noise and depth / height dropout, drawn from a seeded generator (``AugmentConfig`` says how much)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from curator.detectors.builtin.configuration import AugmentConfig
from curator.detectors.builtin.data import TrainingBatch


def mosaic(
    img: torch.Tensor, sem: torch.Tensor, bnd: torch.Tensor, depth: torch.Tensor, height: torch.Tensor, n: int = 2,
    small_map: torch.Tensor | None = None,
) -> tuple[torch.Tensor, ...]:
    """n x n mosaics of 1/n-size images: output i tiles inputs i, i+1, ..., i+n*n-1 (mod batch).

    Returns the mosaics of (image, semantic, boundary, depth, height), and of ``small_map`` (the
    small-instance map, tiled like the semantic map) when given; a shrunk view keeps its depths
    and heights (its objects look smaller, as in a wider view)."""
    h, w = img.shape[-2:]
    th, tw = h // n, w // n
    small = F.interpolate(img, size=(th, tw), mode="bilinear", align_corners=False, antialias=True)
    small_sem = F.interpolate(sem[:, None].float(), size=(th, tw), mode="nearest")[:, 0]
    small_bnd = F.adaptive_max_pool2d(bnd[:, None], (th, tw))[:, 0]  # keep thin seams

    def tile(x: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        for k in range(n * n):
            ys, xs = (k // n) * th, (k % n) * tw
            out[..., ys : ys + th, xs : xs + tw] = x.roll(-k, dims=0)
        return out

    m_img = tile(small, img.clone())  # sizes not divisible by n keep a strip of the original
    m_sem = tile(small_sem, torch.zeros_like(sem, dtype=torch.float32)).long()
    m_bnd = tile(small_bnd, torch.zeros_like(bnd))
    shrunk = F.interpolate(torch.stack([depth, height], 1), size=(th, tw), mode="nearest")
    out = (m_img, m_sem, m_bnd, tile(shrunk[:, 0], depth.clone()), tile(shrunk[:, 1], height.clone()))
    if small_map is None:
        return out
    shrunk_map = F.interpolate(small_map[:, None].float(), size=(th, tw), mode="nearest")[:, 0]
    return (*out, tile(shrunk_map, torch.zeros_like(small_map, dtype=torch.float32)).to(small_map.dtype))


def random_erase(
    img: torch.Tensor, sem: torch.Tensor, bnd: torch.Tensor, depth: torch.Tensor, height: torch.Tensor, p: float,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """With probability ``p`` per image, paint 1-3 rectangles (flat, striped or checked) as background
    (a flat occluder: its depth is one value nearer than the median of what it covers, its height
    unknown)."""
    b, _, h, w = img.shape
    img, sem, bnd, depth, height = img.clone(), sem.clone(), bnd.clone(), depth.clone(), height.clone()
    r = torch.rand(b, 3, 9, generator=generator).tolist()  # all random numbers drawn up front
    yy = torch.arange(h, device=img.device).view(h, 1)
    xx = torch.arange(w, device=img.device).view(1, w)
    for i in range(b):
        if r[i][0][0] >= p:
            continue
        for k in range(1 + int(r[i][0][1] * 3)):
            u = r[i][k]
            rh, rw = int(h * (0.1 + 0.4 * u[2])), int(w * (0.1 + 0.4 * u[3]))
            y0, x0 = int((h - rh) * u[4]), int((w - rw) * u[5])
            colour = torch.tensor([u[6], u[7], u[8]], device=img.device).view(3, 1, 1)
            patch = colour.expand(3, rh, rw).clone()
            period = 2 + int(u[4] * 10)
            kind = int(u[1] * 3)  # 0 flat, 1 stripes, 2 checks
            if kind:
                ys, xs = yy[y0 : y0 + rh] // period, xx[:, x0 : x0 + rw] // period
                on = (xs % 2 == 0) if kind == 1 else ((ys + xs) % 2 == 0)
                patch = torch.where(on.expand(rh, rw), patch, patch * 0.6)
            img[i, :, y0 : y0 + rh, x0 : x0 + rw] = patch
            sem[i, y0 : y0 + rh, x0 : x0 + rw] = 0
            bnd[i, y0 : y0 + rh, x0 : x0 + rw] = 0
            covered = depth[i, y0 : y0 + rh, x0 : x0 + rw]
            depth[i, y0 : y0 + rh, x0 : x0 + rw] = torch.where(covered > 0, covered.median() * (0.5 + 0.4 * u[6]), covered)
            height[i, y0 : y0 + rh, x0 : x0 + rw] = float("nan")
    return img, sem, bnd, depth, height


def augment(batch: TrainingBatch, config: AugmentConfig, generator: torch.Generator) -> TrainingBatch:
    """Same random geometric warp for image and targets; photometric jitter for the image only."""
    if not config.enabled:
        return batch
    img, sem, bnd = batch.images, batch.semantic, batch.boundary
    depth = batch.depth if batch.depth is not None else torch.zeros_like(bnd)
    height = batch.height if batch.height is not None else torch.full_like(bnd, float("nan"))
    small = batch.small.long() if batch.small is not None else torch.zeros_like(sem)
    b, device = img.shape[0], img.device

    def uniform(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return (torch.rand(*(shape or (b,)), generator=generator) * (hi - lo) + lo).to(device)

    # mosaic: image i becomes the next n*n images of the batch at 1/n size (n = 2 or 3 per batch)
    if config.mosaic > 0 and b > 1:
        use = uniform(0, 1) < config.mosaic
        n = 2 + int(torch.rand((), generator=generator) < config.mosaic3)
        if use.any():
            m_img, m_sem, m_bnd, m_depth, m_height, m_small = mosaic(img, sem, bnd, depth, height, n, small)
            img = torch.where(use.view(b, 1, 1, 1), m_img, img)
            small = torch.where(use.view(b, 1, 1), m_small, small)
            sem = torch.where(use.view(b, 1, 1), m_sem, sem)
            bnd = torch.where(use.view(b, 1, 1), m_bnd, bnd)
            depth = torch.where(use.view(b, 1, 1), m_depth, depth)
            height = torch.where(use.view(b, 1, 1), m_height, height)

    # geometric: one affine warp per image (zoom, shift, flip); nearest for targets
    zoom = torch.exp(uniform(math.log(config.scale[0]), math.log(config.scale[1])))
    flip = torch.where(uniform(0, 1) < 0.5, -1.0, 1.0) if config.flip else torch.ones(b, device=device)
    theta = torch.zeros(b, 2, 3, device=device)
    theta[:, 0, 0] = flip / zoom
    theta[:, 1, 1] = 1.0 / zoom
    theta[:, 0, 2] = uniform(-config.shift, config.shift) * 2
    theta[:, 1, 2] = uniform(-config.shift, config.shift) * 2
    grid = F.affine_grid(theta, list(img.shape), align_corners=False)
    # outside the frame both image and targets are mirrored, so labels stay consistent
    img = F.grid_sample(img, grid, mode="bilinear", padding_mode="reflection", align_corners=False)
    # depth and height warp like the targets (nearest: no blend across an object's silhouette);
    # zooming in by z brings the scene z times nearer, so depth is divided by the zoom (heights
    # above the floor stay)
    targets = torch.stack([sem.float(), bnd, depth, height, small.float()], 1)
    targets = F.grid_sample(targets, grid, mode="nearest", padding_mode="reflection", align_corners=False)
    sem, bnd, depth, height = targets[:, 0].long(), targets[:, 1], targets[:, 2] / zoom.view(b, 1, 1), targets[:, 3]
    small = targets[:, 4] > 0

    # random erasing: patterned rectangles that occlude objects and count as background
    if config.erase > 0:
        img, sem, bnd, depth, height = random_erase(img, sem, bnd, depth, height, config.erase, generator)

    # depth dropout: some images without depth (nor height), so RGB alone still works; height
    # dropout: some with depth but no camera pose
    if config.depth_dropout > 0:
        keep = (uniform(0, 1) >= config.depth_dropout).to(depth.dtype)
        depth = depth * keep.view(b, 1, 1)
        height = torch.where(keep.view(b, 1, 1) > 0, height, float("nan"))
    if config.height_dropout > 0:
        height = torch.where((uniform(0, 1) >= config.height_dropout).view(b, 1, 1), height, float("nan"))

    # photometric: brightness, contrast, saturation, white balance, noise
    img = img * uniform(1 - config.brightness, 1 + config.brightness).view(b, 1, 1, 1)
    mean = img.mean(dim=(1, 2, 3), keepdim=True)
    img = (img - mean) * uniform(1 - config.contrast, 1 + config.contrast).view(b, 1, 1, 1) + mean
    gray = img.mean(dim=1, keepdim=True)
    img = (img - gray) * uniform(1 - config.saturation, 1 + config.saturation).view(b, 1, 1, 1) + gray
    img = img * uniform(1 - config.channel_gain, 1 + config.channel_gain, b, 3).view(b, 3, 1, 1)
    if config.channel_shuffle > 0:
        perm = torch.argsort(torch.rand(b, 3, generator=generator), dim=1).to(device)
        shuffled = img.gather(1, perm.view(b, 3, 1, 1).expand_as(img))
        img = torch.where((uniform(0, 1) < config.channel_shuffle).view(b, 1, 1, 1), shuffled, img)
    if config.grayscale > 0:
        grey = img.mean(dim=1, keepdim=True).expand_as(img)
        img = torch.where((uniform(0, 1) < config.grayscale).view(b, 1, 1, 1), grey, img)
    if config.noise > 0:
        img = img + torch.randn(img.shape, generator=generator).to(device) * config.noise
    return TrainingBatch(images=img.clamp(0, 1), semantic=sem, boundary=bnd, depth=depth, height=height, small=small)
