"""The paper's 3D semantic distribution map, batched over environments.

Paper layout: ``M`` is ``K x L x W x H`` with ``K = C + 2`` channels: obstacle, explored, then the
C category probabilities; one map per environment, all zeros at reset.

Storage layout here (same information, less memory, O(points) work per step):

* ``classes``: ``(B * L * W * H + 1, C)`` channel-last, ``storage_dtype`` (float32 default,
  float16 halves it). Voxel ``(ix, iy, iz)`` of env ``b`` is row ``b*V + (ix*W + iy)*H + iz``,
  so one voxel's C values are contiguous and a top-down column is H consecutive rows. The one
  extra "trash" row receives pixels without a valid voxel, so no per-step boolean compaction.
* **Background**: the per-pixel distributions have C+1 entries, background at index 0. The map
  keeps only the C category channels; a voxel's background share is ``1 - sum_k M_k``
  (:func:`curator.measures.with_background`). The EMA is linear, so fusing the C channels
  and restoring background afterwards equals fusing all C+1.
* ``explored``: ``(B * V,)`` bool, a surface point landed in the voxel at some step.
* obstacle: not stored; it is ``explored & (obstacle_min_height_m <= voxel centre height <
  obstacle_max_height_m)`` (the band an agent can bump into; the ceiling is not an obstacle)
  (Active Neural SLAM's height band rule), so it costs nothing.

Memory, 24 m x 24 m x 3 m at 0.10 m voxels: 240 x 240 x 30 = 1,728,000 voxels. The paper's dense
float32 K=8 layout is 55.3 MB per environment (442 MB for 8 envs). This layout: float32 classes
41.5 MB + explored 1.7 MB + 2D maps 2.1 MB = 45.3 MB per env (363 MB for 8); with
``storage_dtype=torch.float16`` 24.6 MB per env (see :func:`map_memory_bytes`). Coarser voxels
shrink it cubically (0.2 m: 1/8). A sparse hash of observed voxels would be smaller still (only
surfaces are ever observed) but costs a hash lookup per step; not needed at these sizes.

Per step (:meth:`SemanticVoxelMap.update`):

1. point cloud (depth + intrinsics + pose), invalid depth and points outside the map dropped;
2. ``m_t`` = mean C-channel distribution of the points in each observed voxel (index_add);
3. disagreement ``KL(m_t || M_{t-1})`` on voxels explored before *and* observed now, summed
   per env (per-voxel KL clamped at 0 against float rounding; eps = KL_EPS = 1e-6);
4. fusion ``M_t = lambda * M_{t-1} + (1 - lambda) * m_t`` on observed voxels, first observation
   taken as is (the paper's ``t = 1`` case, per voxel);
5. 2D bookkeeping: explored / obstacle columns (coverage gain in m^2) and the Semantic Curiosity
   label map (inconsistency gain).

Only the observed voxels are read and written; nothing of map size is allocated per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import torch

from curator.categories import NUM_CLASSES
from curator.mapping.pointcloud import IntrinsicsLike, intrinsics_tensor, pixel_rays, valid_depth
from curator.measures import KL_EPS, map_disagreement, second_max

DEFAULT_LAMBDA = 0.3
"""The paper's EMA weight on the old map (Sec. Implementation details)."""
MAP_SIZE_M = 24.0
"""Default side of the square map in x and y, metres, centred on the episode's start: every
simulated house fits with room to spare wherever the agent starts."""
VOXEL_M = 0.10
"""Default voxel edge (and 2D map cell), metres."""


@dataclass(frozen=True)
class MapGrid:
    """Voxel grid of one environment's map: extent, resolution and where its corner sits.

    The map covers x in ``[cx - size/2, cx + size/2)``, y likewise, and z in
    ``[z_min, z_min + height)``; ``z_min`` defaults to ``-voxel/2`` so the floor (z = 0) falls
    in the middle of the lowest voxel layer and voxel centres sit at 0, voxel, 2*voxel, ...
    """

    size_m: float = MAP_SIZE_M
    height_m: float = 3.0
    voxel_m: float = VOXEL_M
    z_min_m: float | None = None

    @property
    def length(self) -> int:  # L, along world x
        return int(round(self.size_m / self.voxel_m))

    @property
    def width(self) -> int:  # W, along world y
        return self.length

    @property
    def layers(self) -> int:  # H, along world z
        return int(round(self.height_m / self.voxel_m))

    @property
    def z_min(self) -> float:
        return -self.voxel_m / 2 if self.z_min_m is None else self.z_min_m

    @property
    def num_voxels(self) -> int:
        return self.length * self.width * self.layers

    @property
    def num_cells(self) -> int:
        return self.length * self.width

    @property
    def cell_area_m2(self) -> float:
        return self.voxel_m * self.voxel_m


def map_memory_bytes(
    grid: MapGrid = MapGrid(), num_classes: int = NUM_CLASSES, storage_dtype: torch.dtype = torch.float32
) -> dict[str, int]:
    """Bytes per environment: the paper's dense float32 K-channel tensor vs this layout."""
    v, cells = grid.num_voxels, grid.num_cells
    item = torch.empty((), dtype=storage_dtype).element_size()
    # 2D: explored + obstacle + dirty flags (bool), label map (C bool), semantic projection (C f32),
    # uncertainty projection (f32)
    two_d = cells * (3 + num_classes + 4 * num_classes + 4)
    return {
        "paper_dense_float32": (num_classes + 2) * v * 4,
        "classes": num_classes * v * item,
        "explored": v,
        "maps_2d": two_d,
        "total": num_classes * v * item + v + two_d,
    }


@dataclass
class StepMeasures:
    """What one :meth:`SemanticVoxelMap.update` measured, one value per environment ``(B,)``."""

    disagreement: torch.Tensor
    """r_d: sum over voxels seen before and now of KL(m_t || M_{t-1}) on C+1 distributions, nats
    (eps 1e-6 inside the logs; each voxel's KL clamped at 0 against float rounding)."""
    disagreement_mean: torch.Tensor
    """The same KL averaged over those voxels (0.0 where there were none)."""
    overlap_voxels: torch.Tensor
    """Number of voxels seen before and now (int64)."""
    observed_voxels: torch.Tensor
    """Voxels observed this step (int64)."""
    valid_points: torch.Tensor
    """Points with a valid depth inside the map (int64)."""
    coverage_gain_m2: torch.Tensor
    """Top-down area newly explored this step, m^2 (Active Neural SLAM reward)."""
    coverage_m2: torch.Tensor
    """Total explored top-down area so far, m^2."""
    inconsistency_gain: torch.Tensor
    """Semantic Curiosity reward: increase in the number of cells with > 1 category (int64)."""
    inconsistent_cells: torch.Tensor
    """Cells labelled with more than one category so far (int64)."""

    def to_dict(self, env: int) -> dict[str, float]:
        """Plain floats of one environment (for tables and logs)."""
        return {f.name: float(getattr(self, f.name)[env]) for f in fields(self)}


class SemanticVoxelMap:
    """B 3D semantic distribution maps updated together from depth + per-pixel distributions.

    Example (the exploration policy's loop)::

        vmap = SemanticVoxelMap(num_envs=8, device="cuda")
        vmap.reset(origins_xy=start_xy)                  # (8, 2) map centres, world metres
        m = vmap.update(depth, dense_probs, poses, K)    # (8,H,W), (8,C+1,H,W), (8,4,4), Intrinsics
        reward = m.disagreement + m.coverage_gain_m2
        obstacle, explored = vmap.obstacle_2d(), vmap.explored_2d()   # (8, L, W) bool
        semantic = vmap.semantic_2d()                                 # (8, C, L, W) float32

    Map axis 0 (L) runs along world +x (east), axis 1 (W) along +y (north), axis 2 (H) up.

    Speed (160x120, 2-core CPU): ~2 ms per step for one env, ~11-16 ms for 8 batched envs. Batch
    envs rather than looping; a single env is fastest with ``torch.set_num_threads(1)``.
    """

    def __init__(
        self,
        num_envs: int,
        size_m: float = MAP_SIZE_M,
        height_m: float = 3.0,
        voxel_m: float = VOXEL_M,
        device: torch.device | str = "cpu",
        *,
        num_classes: int = NUM_CLASSES,
        ema_lambda: float = DEFAULT_LAMBDA,
        max_depth_m: float = 10.0,
        z_min_m: float | None = None,
        obstacle_min_height_m: float = 0.2,
        obstacle_max_height_m: float = 1.6,
        storage_dtype: torch.dtype = torch.float32,
        kl_eps: float = KL_EPS,
    ) -> None:
        if not 0.0 <= ema_lambda < 1.0:
            raise ValueError(f"ema_lambda must lie in [0, 1), got {ema_lambda}")
        self.grid = MapGrid(size_m=size_m, height_m=height_m, voxel_m=voxel_m, z_min_m=z_min_m)
        self.num_envs = num_envs
        self.num_classes = num_classes
        self.device = torch.device(device)
        self.ema_lambda = ema_lambda
        self.max_depth_m = max_depth_m
        self.kl_eps = kl_eps
        g = self.grid
        self._L, self._W, self._H = g.length, g.width, g.layers
        self._V = g.num_voxels
        # First voxel layer whose centre is at or above the obstacle height.
        self._obstacle_iz = max(0, math.ceil((obstacle_min_height_m - g.z_min) / g.voxel_m - 0.5 - 1e-9))
        # ... and the first layer above the band: the ceiling (and lamps hanging from it) must not
        # block the 2D obstacle map a planner reads.
        self._obstacle_iz_end = max(self._obstacle_iz + 1, math.ceil((obstacle_max_height_m - g.z_min) / g.voxel_m - 0.5 - 1e-9))
        dev = self.device
        # One spare "trash" row at the end receives the pixels that fall outside the map.
        self._trash = num_envs * self._V
        self._index_dtype = torch.int32 if self._trash < 2**31 - 1 else torch.int64
        self._env_offset = (torch.arange(num_envs, device=dev, dtype=self._index_dtype) * self._V)[:, None]
        self._classes = torch.zeros(self._trash + 1, num_classes, dtype=storage_dtype, device=dev)
        self._explored = torch.zeros(self._trash + 1, dtype=torch.bool, device=dev)
        cells = num_envs * g.num_cells
        self._explored2d = torch.zeros(cells, dtype=torch.bool, device=dev)
        self._obstacle2d = torch.zeros(cells, dtype=torch.bool, device=dev)
        self._labels2d = torch.zeros(cells, num_classes, dtype=torch.bool, device=dev)
        self._semantic2d = torch.zeros(cells, num_classes, dtype=torch.float32, device=dev)
        self._uncertainty2d = torch.zeros(cells, dtype=torch.float32, device=dev)
        self._dirty2d = torch.zeros(cells, dtype=torch.bool, device=dev)
        self._explored_cells = torch.zeros(num_envs, dtype=torch.int64, device=dev)
        self._inconsistent = torch.zeros(num_envs, dtype=torch.int64, device=dev)
        self._corner = torch.zeros(num_envs, 3, dtype=torch.float32, device=dev)
        self._rays_key: tuple | None = None
        self._rays: torch.Tensor | None = None
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self, env_ids: torch.Tensor | list[int] | None = None, origins_xy: torch.Tensor | None = None) -> None:
        """Clear the maps of ``env_ids`` (default: all) and centre them on ``origins_xy`` ``(n, 2)``.

        Origins default to (0, 0). The paper starts the agent at the map centre, so pass the
        agent's start position. Writes in place (no allocation of map size).
        """
        ids = self._env_ids(env_ids)
        b = self.num_envs
        self._classes[: self._trash].view(b, self._V, -1)[ids] = 0
        self._explored[: self._trash].view(b, self._V)[ids] = False
        for t in (self._explored2d, self._obstacle2d, self._dirty2d):
            t.view(b, -1)[ids] = False
        self._labels2d.view(b, self.grid.num_cells, -1)[ids] = False
        self._semantic2d.view(b, self.grid.num_cells, -1)[ids] = 0
        self._uncertainty2d.view(b, -1)[ids] = 0
        self._explored_cells[ids] = 0
        self._inconsistent[ids] = 0
        centre = torch.zeros(len(ids), 2, device=self.device)
        if origins_xy is not None:
            centre = torch.as_tensor(origins_xy, dtype=torch.float32, device=self.device).reshape(len(ids), 2)
        half = self.grid.size_m / 2
        self._corner[ids, 0] = centre[:, 0] - half
        self._corner[ids, 1] = centre[:, 1] - half
        self._corner[ids, 2] = self.grid.z_min

    def _env_ids(self, env_ids: torch.Tensor | list[int] | None) -> torch.Tensor:
        if env_ids is None:
            return torch.arange(self.num_envs, device=self.device)
        return torch.as_tensor(env_ids, dtype=torch.int64, device=self.device).reshape(-1)

    # ------------------------------------------------------------------ update

    def _cached_rays(self, intrinsics: IntrinsicsLike, b: int, h: int, w: int) -> torch.Tensor:
        k = intrinsics_tensor(intrinsics, b, self.device)
        key = (h, w, tuple(k.flatten().tolist()))
        if key != self._rays_key:
            self._rays_key, self._rays = key, pixel_rays(k, h, w)
        assert self._rays is not None
        return self._rays

    def voxel_rows(
        self, depth: torch.Tensor, poses: torch.Tensor, intrinsics: IntrinsicsLike
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Depth ``(B, H, W)`` -> flat voxel row of every pixel ``(B*H*W,)`` and the ``(B, H*W)``
        mask of pixels kept (valid depth, inside the map).

        Pixels not kept get the trash row ``B*V`` (one spare row at the end of the storage), so
        that nothing downstream needs boolean compaction. Same maths as
        :func:`curator.mapping.point_cloud`, with the world -> voxel scaling folded into the pose.
        """
        b, h, w = depth.shape
        rays = self._cached_rays(intrinsics, b, h, w)
        d = depth.reshape(b, h * w).to(torch.float32)
        valid = valid_depth(d, self.max_depth_m)
        cam = rays * torch.where(valid, d, 0.0)[..., None]
        poses = poses.to(device=self.device, dtype=torch.float32)
        scale = 1.0 / self.grid.voxel_m
        rot = poses[:, :3, :3].transpose(1, 2) * scale
        offset = (poses[:, :3, 3] - self._corner) * scale
        idx = torch.floor(torch.bmm(cam, rot).add_(offset[:, None, :])).to(self._index_dtype)
        ix, iy, iz = idx.unbind(-1)
        inside = valid & (ix >= 0) & (ix < self._L) & (iy >= 0) & (iy < self._W) & (iz >= 0) & (iz < self._H)
        rows = (ix * self._W + iy) * self._H + iz + self._env_offset
        rows = torch.where(inside, rows, self._trash)
        return rows.reshape(-1), inside

    def _group(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``torch.unique(rows, return_inverse=True)``, about 4x faster on pixel-ordered rows.

        Neighbouring pixels of an image row mostly fall in the same voxel, so runs are collapsed
        first (cheap) and only the run keys are sorted.
        """
        runs, run_inverse = torch.unique_consecutive(rows, return_inverse=True)
        voxels, voxel_of_run = torch.unique(runs, return_inverse=True)
        return voxels, voxel_of_run[run_inverse]

    @torch.no_grad()
    def update(
        self,
        depth: torch.Tensor,
        dense_probs: torch.Tensor,
        poses: torch.Tensor,
        intrinsics: IntrinsicsLike,
    ) -> StepMeasures:
        """Fuse one frame per environment and measure it.

        Args:
            depth: ``(B, H, W)`` z-depth in metres (0 / NaN / > max_depth_m ignored). An env
                that did not move this step can pass all zeros: nothing changes for it.
            dense_probs: ``(B, C+1, H, W)`` per-pixel distributions, background first
                (:func:`curator.mapping.dense_from_instances`).
            poses: ``(B, 4, 4)`` camera-to-world (camera height and pitch included).
            intrinsics: ``Intrinsics``, ``(fx, fy, cx, cy)`` or ``(B, 4)``.
        """
        b, h, w = depth.shape
        if b != self.num_envs:
            raise ValueError(f"got {b} depth images for {self.num_envs} environments")
        if dense_probs.shape != (b, self.num_classes + 1, h, w):
            raise ValueError(f"dense_probs must be {(b, self.num_classes + 1, h, w)}, got {tuple(dense_probs.shape)}")
        dev = self.device
        depth, dense_probs, poses = depth.to(dev), dense_probs.to(dev), torch.as_tensor(poses).to(dev)
        rows, inside = self.voxel_rows(depth, poses, intrinsics)
        # Per-pixel category mass (C channels; background is 1 - sum), pixel-major.
        flat = dense_probs.reshape(b, self.num_classes + 1, h * w).to(torch.float32)
        probs = flat[:, 1:].transpose(1, 2).reshape(b * h * w, self.num_classes)

        # m_t: mean distribution of the points in each observed voxel (trash row dropped).
        voxels, inverse = self._group(rows)
        counts = torch.bincount(inverse, minlength=voxels.numel()).to(torch.float32)
        m_t = torch.zeros(voxels.numel(), self.num_classes, device=dev).index_add_(0, inverse, probs)
        n = voxels.numel() - int(voxels[-1] == self._trash) if voxels.numel() else 0
        voxels, m_t = voxels[:n].to(torch.int64), m_t[:n] / counts[:n, None]
        voxel_env = voxels // self._V

        # Disagreement on voxels seen before and now, then EMA fusion (first observation as is).
        seen = self._explored[voxels]
        m_prev = self._classes[voxels].to(torch.float32)
        overlap = torch.bincount(voxel_env[seen], minlength=b)
        # Voxels that are pure background now and before have KL = 0 exactly: skip them.
        has_mass = seen & ((m_t.sum(dim=1) > 0) | (m_prev.sum(dim=1) > 0))
        kl = map_disagreement(m_t[has_mass], m_prev[has_mass], self.kl_eps).clamp_min(0.0)
        disagreement = torch.zeros(b, device=dev).index_add_(0, voxel_env[has_mass], kl)
        lam = self.ema_lambda
        fused = torch.where(seen[:, None], lam * m_prev + (1.0 - lam) * m_t, m_t)
        self._classes[voxels] = fused.to(self._classes.dtype)
        self._explored[voxels] = True

        coverage_gain, columns = self._update_columns(voxels, b)
        # Semantic Curiosity labels: pixels where a category beats background (C+1 argmax,
        # ties to background). Background >= 0.5 rules a pixel out, so only candidates are read.
        candidates = (inside.reshape(-1) & (flat[:, 0].reshape(-1) < 0.5)).nonzero().squeeze(1)
        inconsistency_gain = self._update_labels(rows, probs, flat[:, 0].reshape(-1), candidates, columns, b)
        return StepMeasures(
            disagreement=disagreement,
            disagreement_mean=disagreement / overlap.clamp_min(1),
            overlap_voxels=overlap,
            observed_voxels=torch.bincount(voxel_env, minlength=b),
            valid_points=inside.sum(dim=1),
            coverage_gain_m2=coverage_gain,
            coverage_m2=self._explored_cells.to(torch.float32) * self.grid.cell_area_m2,
            inconsistency_gain=inconsistency_gain,
            inconsistent_cells=self._inconsistent.clone(),
        )

    def _update_columns(self, voxels: torch.Tensor, b: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Mark explored / obstacle columns of the observed voxels.

        Returns the per-env m^2 newly explored and the (unique) observed columns.
        """
        cols = voxels // self._H  # sorted, because voxels are
        ucols = torch.unique_consecutive(cols)
        new = ~self._explored2d[ucols]
        new_cells = torch.bincount(ucols[new] // self.grid.num_cells, minlength=b)
        self._explored_cells += new_cells
        self._explored2d[ucols] = True
        self._dirty2d[ucols] = True
        iz = voxels % self._H
        obstacle = (iz >= self._obstacle_iz) & (iz < self._obstacle_iz_end)
        self._obstacle2d[cols[obstacle]] = True
        return new_cells.to(torch.float32) * self.grid.cell_area_m2, ucols

    def _update_labels(
        self,
        rows: torch.Tensor,
        probs: torch.Tensor,
        background: torch.Tensor,
        candidates: torch.Tensor,
        columns: torch.Tensor,
        b: int,
    ) -> torch.Tensor:
        """Semantic Curiosity label map: mark each labelled pixel's category in its column.

        ``columns`` are this step's unique observed columns (a superset of the labelled ones).
        Returns the per-env increase in the number of cells with more than one category.
        """
        gain = torch.zeros(b, dtype=torch.int64, device=self.device)
        pmax, label = probs[candidates].max(dim=1)
        labelled = candidates[pmax > background[candidates]]
        if labelled.numel() == 0:
            return gain
        before = self._labels2d[columns].sum(dim=1) > 1
        self._labels2d[rows[labelled].to(torch.int64) // self._H, label[pmax > background[candidates]]] = True
        after = self._labels2d[columns].sum(dim=1) > 1
        gain.index_add_(0, columns // self.grid.num_cells, (after & ~before).to(torch.int64))
        self._inconsistent += gain
        return gain

    # ------------------------------------------------------------------ accessors

    def explored_2d(self) -> torch.Tensor:
        """``(B, L, W)`` bool: a column holds at least one observed voxel (floor included)."""
        return self._explored2d.view(self.num_envs, self._L, self._W)

    def obstacle_2d(self) -> torch.Tensor:
        """``(B, L, W)`` bool: a column holds an observed voxel inside the obstacle height band."""
        return self._obstacle2d.view(self.num_envs, self._L, self._W)

    def label_map_2d(self) -> torch.Tensor:
        """``(B, C, L, W)`` bool Semantic Curiosity map: category k predicted in cell (x, y) so far."""
        return self._labels2d.view(self.num_envs, self._L, self._W, -1).permute(0, 3, 1, 2)

    def semantic_2d(self) -> torch.Tensor:
        """``(B, C, L, W)`` float32: the category channels max-pooled over height.

        Columns touched since the last call are recomputed from their H voxels (exact, and
        only for those columns). Returns a view of internal state: clone it to keep it.
        """
        self._refresh_columns()
        return self._semantic2d.view(self.num_envs, self._L, self._W, -1).permute(0, 3, 1, 2)

    def uncertainty_2d(self) -> torch.Tensor:
        """``(B, L, W)`` float32: the largest per-voxel u (second-largest category probability,
        the paper's Eq. 4) in each column.

        Not derivable from :meth:`semantic_2d`, whose per-category maxima may come from different
        voxels: this is where the map itself holds a confused voxel, which is what the EITS reward
        pays for. Same lazy per-column update and view semantics as :meth:`semantic_2d`.
        """
        self._refresh_columns()
        return self._uncertainty2d.view(self.num_envs, self._L, self._W)

    def _refresh_columns(self) -> None:
        """Recompute the top-down channels of the columns touched since the last refresh."""
        dirty = self._dirty2d.nonzero().squeeze(1)
        if dirty.numel():
            columns = self._classes[: self._trash].view(-1, self._H, self.num_classes)[dirty].to(torch.float32)
            self._semantic2d[dirty] = columns.amax(dim=1)
            self._uncertainty2d[dirty] = second_max(columns).amax(dim=1)
            self._dirty2d[dirty] = False

    def coverage_m2(self) -> torch.Tensor:
        """``(B,)`` explored top-down area in m^2."""
        return self._explored_cells.to(torch.float32) * self.grid.cell_area_m2

    def world_to_cell(self, xy: torch.Tensor) -> torch.Tensor:
        """``(B, 2)`` world x, y -> ``(B, 2)`` int64 map cell (ix, iy); may fall outside the map."""
        xy = torch.as_tensor(xy, dtype=torch.float32, device=self.device)
        return torch.floor((xy - self._corner[:, :2]) / self.grid.voxel_m).to(torch.int64)

    def voxel_centre(self, env: int, index: torch.Tensor) -> torch.Tensor:
        """``(n, 3)`` voxel (ix, iy, iz) of one env -> ``(n, 3)`` world coordinates of the centres."""
        return self._corner[env] + (torch.as_tensor(index, device=self.device).to(torch.float32) + 0.5) * self.grid.voxel_m

    def classes(self, env: int) -> torch.Tensor:
        """``(L, W, H, C)`` view of one env's category channels (0 where unexplored)."""
        return self._classes[: self._trash].view(self.num_envs, self._L, self._W, self._H, -1)[env]

    def explored(self, env: int) -> torch.Tensor:
        """``(L, W, H)`` bool view of one env's explored voxels."""
        return self._explored[: self._trash].view(self.num_envs, self._L, self._W, self._H)[env]

    def dense(self, env: int) -> torch.Tensor:
        """The paper's ``(K, L, W, H)`` float32 tensor of one env: obstacle, explored, C classes.

        Allocates a full map: for inspection and tests, not for the per-step loop.
        """
        explored = self.explored(env)
        iz = torch.arange(self._H, device=self.device)
        obstacle = explored & (iz >= self._obstacle_iz) & (iz < self._obstacle_iz_end)
        cls = self.classes(env).to(torch.float32).permute(3, 0, 1, 2)
        return torch.cat([obstacle[None].float(), explored[None].float(), cls], dim=0)

    def export_sparse(self, env: int) -> dict[str, np.ndarray]:
        """One env's map as small numpy arrays (the ``score`` stage's npz): observed voxels only.

        ``voxel_index`` (n, 3) int16 (ix, iy, iz), ``class_probs`` (n, C) float16, the 2D maps,
        ``corner`` (world xyz of voxel (0, 0, 0)'s lower corner) and ``voxel_m``.
        """
        explored = self.explored(env)
        index = explored.nonzero()
        probs = self.classes(env)[explored]
        return {
            "voxel_index": index.to(torch.int16).cpu().numpy(),
            "class_probs": probs.to(torch.float16).cpu().numpy(),
            "explored_2d": self.explored_2d()[env].cpu().numpy(),
            "obstacle_2d": self.obstacle_2d()[env].cpu().numpy(),
            "semantic_2d": self.semantic_2d()[env].to(torch.float16).cpu().numpy(),
            "label_map_2d": self.label_map_2d()[env].cpu().numpy(),
            "corner": self._corner[env].cpu().numpy(),
            "voxel_m": np.float32(self.grid.voxel_m),
        }
