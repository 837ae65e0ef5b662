"""The local policy: Fast Marching on the agent's own obstacle map, then turn-or-go actions.

Neural SLAM / SemExp's deterministic local policy, per agent, in numpy:

1. **Traversable map**: the agent's *predicted* obstacle cells (from its depth, via the semantic
   map; never the simulator's ground truth) dilated by the body radius (0.18 m + half a cell),
   minus the cells its centre bumped into (collision marks, not dilated). Unknown cells count as
   free (optimistic planning). Around the agent only raw obstacles block, so that inflated map
   noise cannot wall it in.
2. **Goal**: the long-term goal cell dilated to a disk (``goal_radius_m``) and restricted to free
   cells; a goal that falls wholly inside an obstacle moves to the nearest free cell.
3. **Fast Marching** (``skfmm.travel_time`` on a masked array: obstacles masked, goal disk 0)
   gives the travel time to the goal of every cell connected to it, at unit speed except in a
   band next to the inflated obstacles (``wall_band_m``, speed ``wall_speed``), so paths keep to
   the middle of doorways instead of grazing their frames. It runs on a window around agent
   and goal (``window_margin_m``), falling back to the bounding box of everything known (exact:
   unknown space is free, so no shortest path leaves it) when the window disconnects them.
4. **Short-term goal**: the cell within ``stg_radius_m`` of the agent with the smallest travel
   time, among cells in a straight traversable line from it (checked cell by cell, plus SemExp's
   ratio test: progress in travel time cannot exceed the Euclidean step divided by the slowest
   speed, else a wall lies between).
5. **Action**: turn left/right while the heading error to the short-term goal exceeds
   ``heading_tolerance_deg`` (15 degrees, half a 30-degree turn), else move forward.
6. **Collisions**: a forward action that moved the agent less than ``collision_threshold_m``
   marks the cells just ahead of it as blocked, and the planner replans. Bumps are weak evidence
   (a grazed door frame), so marks are small, expire after ``collision_memory_steps``, and are
   dropped when they alone would make the goal unreachable (they must not seal a doorway) — at
   most ``max_collision_drops`` times per memory span, so an obstacle the camera cannot see (too
   low, too close) still stops the agent from bumping forever.
7. **Replanning** happens only when the goal changes, after a collision, when the agent leaves the
   planning window, or when newly observed obstacles fall near the next ``replan_lookahead_m`` of
   the stored path. Otherwise the stored distance field is reused (a solve on a 240 x 240 map costs
   ~13 ms; the check costs a few boolean operations on the window). Obstacles discovered far along
   the path wait until the agent comes near them: most are seen again, or matter no more, by then.
8. **Unreachable goals** (no path in the whole map) are reported (``PlannerStep.reachable``); the
   agent then heads for the reachable cell nearest to the goal. Reachability comes from the
   connected components of the traversable map (4-connected, as Fast Marching propagates), so
   either case costs a single solve.

The exploration agent (:mod:`curator.exploration.rollout`) runs it on its predicted map; the
``random_goal`` collect policy (:class:`curator.exploration.walkers.RandomGoalPolicy`) runs it on a
house's ground-truth navigable map (no inflation: ``body_radius_m = 0``). Every Fast Marching
solve goes through :func:`travel_times`.

Grid conventions: ``obstacle[ix, iy]`` with axis 0 along world +x (east) and axis 1 along +y
(north), as :class:`curator.mapping.SemanticVoxelMap` stores its 2D maps; positions are float
cell coordinates (cell ``(i, j)`` spans ``[i, i+1) x [j, j+1)``); yaw as in
:mod:`curator.geometry` (0 faces +x, positive turns left), so a grid angle equals a world angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import skfmm
from scipy import ndimage

from curator.sim.agent import MOVE_FORWARD as FORWARD
from curator.sim.agent import TURN_LEFT, TURN_RIGHT

# The planner's actions are the simulated agent's action ids (the paper's move forward / turn
# left / turn right): what ``step`` returns goes to the environment as it is.


@dataclass(frozen=True)
class PlannerConfig:
    """Knobs of the local planner (all lengths in metres)."""

    resolution_m: float = 0.10
    """Size of one map cell."""
    body_radius_m: float = 0.18
    """Obstacles are dilated by this much so the agent's centre can be planned as a point."""
    goal_radius_m: float = 0.5
    """The goal counts as reached within this distance (the goal cell is dilated to this disk)."""
    stg_radius_m: float = 0.5
    """Radius of the ring on which the short-term goal is picked."""
    heading_tolerance_deg: float = 15.0
    """Turn while the heading error to the short-term goal exceeds this, else go forward."""
    collision_threshold_m: float = 0.05
    """A forward action that moved the agent less than this is a collision."""
    collision_width_m: float = 0.3
    """Width of the strip marked in front of the agent's centre after a collision..."""
    collision_depth_m: float = 0.15
    """...and its depth, from one cell ahead: cells the centre could not enter (not inflated)."""
    collision_memory_steps: int = 100
    """Collision marks expire after this many steps."""
    max_collision_drops: int = 3
    """Marks that cut the goal off are dropped at most this often per memory span; bumping on
    after that means a real obstacle the camera misses, and the marks stay."""
    wall_band_m: float = 0.2
    """Cells this close to the inflated obstacles are slow..."""
    wall_speed: float = 0.5
    """...travelled at this speed (1 elsewhere), which centres paths in doorways."""
    window_margin_m: float = 2.0
    """The planning window is the bounding box of agent and goal grown by this much."""
    replan_margin_m: float = 0.05
    """New obstacles within (body radius + this) of the path ahead trigger a replan..."""
    replan_lookahead_m: float = 2.5
    """...if they lie on the next this-many metres of it (farther ones wait until the agent nears)."""

    def cells(self, metres: float) -> float:
        return metres / self.resolution_m


@dataclass(frozen=True)
class PlannerStep:
    """What :meth:`FMMPlanner.step` decided."""

    action: int
    """FORWARD, TURN_LEFT or TURN_RIGHT."""
    reached: bool
    """The agent is within ``goal_radius_m`` of the (possibly redirected) goal."""
    reachable: bool
    """A path to the requested goal exists on the agent's current map."""
    replanned: bool
    """A Fast Marching solve ran during this call."""
    collided: bool
    """The previous forward action was detected as a collision."""
    distance_m: float
    """Geodesic distance left to the goal in metres (inf when there is no path)."""
    stg: tuple[float, float]
    """The short-term goal, float cell coordinates."""


def travel_times(traversable: np.ndarray, sources: np.ndarray, speed: np.ndarray | None = None) -> np.ndarray:
    """Fast Marching travel time, in cells at unit speed, between ``sources`` (bool, non-empty)
    and every ``traversable`` cell connected to them: 0 on the sources, inf where unreachable.
    ``speed`` (per cell; 1 everywhere when None) turns distances into times.

    The one Fast Marching solve of curator: the planner's distance-to-goal field, and geodesic
    distances from the agent where goals are drawn (:class:`curator.exploration.walkers.RandomGoalPolicy`).
    """
    phi = np.ma.MaskedArray(np.where(sources, 0.0, 1.0), mask=~traversable)
    dist = skfmm.travel_time(phi, np.ones(phi.shape) if speed is None else speed, dx=1.0)
    dist = np.ma.filled(dist, np.inf) if isinstance(dist, np.ma.MaskedArray) else np.asarray(dist)
    return np.where(sources, 0.0, dist)


def _disk(radius_cells: float) -> np.ndarray:
    r = int(math.ceil(radius_cells))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return xx * xx + yy * yy <= radius_cells * radius_cells + 1e-9


def _paint_disk(mask: np.ndarray, cx: float, cy: float, radius_cells: float, value: bool = True) -> None:
    """Set the cells whose centres lie within ``radius_cells`` of (cx, cy) (float cells)."""
    r = int(math.ceil(radius_cells)) + 1
    i0, i1 = max(0, int(cx) - r), min(mask.shape[0], int(cx) + r + 1)
    j0, j1 = max(0, int(cy) - r), min(mask.shape[1], int(cy) + r + 1)
    if i0 >= i1 or j0 >= j1:
        return
    ii, jj = np.mgrid[i0:i1, j0:j1]
    inside = (ii + 0.5 - cx) ** 2 + (jj + 0.5 - cy) ** 2 <= radius_cells * radius_cells
    mask[i0:i1, j0:j1][inside] = value


class FMMPlanner:
    """Local planner of one agent: ``set_goal`` when the global policy speaks, ``step`` every step.

    Example::

        planner = FMMPlanner(PlannerConfig())
        planner.set_goal((gx, gy))                       # float cells
        s = planner.step(obstacle_map, (ax, ay), yaw)    # bool (L, W), float cells, radians
        env.step(s.action)
    """

    def __init__(self, config: PlannerConfig = PlannerConfig()) -> None:
        self.config = config
        # A cell is blocked for the agent's centre when the body disk reaches into an obstacle
        # cell: centre distance <= radius + half a cell.
        self._kernel = _disk(config.cells(config.body_radius_m) + 0.5).astype(np.uint8)
        self.solves = 0
        self.reset()

    def reset(self) -> None:
        """Forget the goal, the collision map and the stored plan (new episode)."""
        self.goal: tuple[float, float] | None = None
        self._collisions: np.ndarray | None = None  # step at which each cell was bumped (-1: never)
        self._t = 0
        self._drops: list[int] = []  # steps at which collision marks were dropped
        self._last: tuple[float, float, int] | None = None  # x, y, action of the previous step
        self._plan: _Plan | None = None
        self._force_replan = True

    def set_goal(self, goal: tuple[float, float]) -> None:
        """A new long-term goal in float cell coordinates; the next ``step`` replans."""
        goal = (float(goal[0]), float(goal[1]))
        if goal != self.goal:
            self.goal = goal
            self._force_replan = True

    # ------------------------------------------------------------------ step

    def step(self, obstacle: np.ndarray, position: tuple[float, float], yaw: float) -> PlannerStep:
        """One local action towards the current goal.

        Args:
            obstacle: ``(L, W)`` bool, the agent's predicted obstacle cells.
            position: the agent's centre in float cell coordinates.
            yaw: the agent's heading in radians.
        """
        if self.goal is None:
            raise RuntimeError("FMMPlanner.step called before set_goal")
        cfg = self.config
        obstacle = np.asarray(obstacle, dtype=bool)
        if self._collisions is None or self._collisions.shape != obstacle.shape:
            self._collisions = np.full(obstacle.shape, -(10**9), dtype=np.int64)
        self._t += 1
        ax, ay = float(position[0]), float(position[1])

        collided = False
        if self._last is not None and self._last[2] == FORWARD:
            moved = math.hypot(ax - self._last[0], ay - self._last[1])
            if moved < cfg.cells(cfg.collision_threshold_m):
                collided = True
                self._mark_collision(ax, ay, yaw)

        bumped = self._collisions > self._t - cfg.collision_memory_steps
        blocked = obstacle | bumped
        plan = self._plan
        replanned = False
        if (
            self._force_replan or collided or plan is None or not plan.contains(ax, ay)
            or plan.invalidated_by(blocked, ax, ay, cfg.cells(cfg.replan_lookahead_m), cfg.cells(cfg.body_radius_m + cfg.replan_margin_m) + 1)
        ):
            plan = self._plan = self._solve_with_collisions(obstacle, blocked, ax, ay)
            self._force_replan = False
            replanned = True

        dist = plan.distance_at(ax, ay)
        if not np.isfinite(dist):  # e.g. the agent slid into a cell the plan had masked
            plan = self._plan = self._solve_with_collisions(obstacle, blocked, ax, ay)
            replanned = True
            dist = plan.distance_at(ax, ay)
        reached = bool(dist <= 1.0)  # inside the (dilated) goal disk, or next to it
        if reached or not np.isfinite(dist):
            action, stg = TURN_LEFT, (ax, ay)  # at the goal (or walled in): look around
        else:
            stg = plan.short_term_goal(ax, ay, cfg.cells(cfg.stg_radius_m))
            action = self._turn_or_go(ax, ay, yaw, stg)
        self._last = (ax, ay, action)
        return PlannerStep(
            action=action,
            reached=reached,
            reachable=plan.reachable,
            replanned=replanned,
            collided=collided,
            distance_m=float(dist) * cfg.resolution_m if np.isfinite(dist) else math.inf,
            stg=stg,
        )

    def _turn_or_go(self, ax: float, ay: float, yaw: float, stg: tuple[float, float]) -> int:
        angle = math.atan2(stg[1] - ay, stg[0] - ax)
        err = (angle - yaw + math.pi) % (2 * math.pi) - math.pi
        tol = math.radians(self.config.heading_tolerance_deg)
        if err > tol:
            return TURN_LEFT
        if err < -tol:
            return TURN_RIGHT
        return FORWARD

    def _mark_collision(self, ax: float, ay: float, yaw: float) -> None:
        """Mark the strip (collision_width x collision_depth) just ahead of the agent's centre."""
        cfg = self.config
        assert self._collisions is not None
        c, s = math.cos(yaw), math.sin(yaw)
        start, depth = 1.0, cfg.cells(cfg.collision_depth_m)
        half_w = cfg.cells(cfg.collision_width_m) / 2
        for a in np.arange(start, start + depth + 1e-6, 0.5):
            for b in np.arange(-half_w, half_w + 1e-6, 0.5):
                i, j = int(math.floor(ax + a * c - b * s)), int(math.floor(ay + a * s + b * c))
                near_centre = (i + 0.5 - ax) ** 2 + (j + 0.5 - ay) ** 2 < 1.0  # never the agent's own cell
                if 0 <= i < self._collisions.shape[0] and 0 <= j < self._collisions.shape[1] and not near_centre:
                    self._collisions[i, j] = self._t

    # ------------------------------------------------------------------ solving

    def _window(self, shape: tuple[int, int], ax: float, ay: float, gx: float, gy: float, margin: float) -> tuple[slice, slice]:
        m = int(math.ceil(margin))
        i0 = max(0, int(min(ax, gx)) - m)
        i1 = min(shape[0], int(max(ax, gx)) + m + 1)
        j0 = max(0, int(min(ay, gy)) - m)
        j1 = min(shape[1], int(max(ay, gy)) + m + 1)
        return slice(i0, i1), slice(j0, j1)

    def _known_window(self, blocked: np.ndarray, ax: float, ay: float, gx: float, gy: float) -> tuple[slice, slice]:
        """Bounding box of every blocked cell, the agent and the goal, plus the inflation.

        Beyond the blocked cells everything is free (unknown counts as free), so a shortest path
        never leaves this box by more than the body radius: solving in it equals solving in the
        whole map, at a fraction of the cost.
        """
        rows, cols = np.flatnonzero(blocked.any(axis=1)), np.flatnonzero(blocked.any(axis=0))
        xs, ys = [ax, gx], [ay, gy]
        if rows.size:
            xs += [rows[0], rows[-1] + 1]
            ys += [cols[0], cols[-1] + 1]
        margin = self.config.cells(self.config.body_radius_m) + 3
        m = int(math.ceil(margin))
        i0, i1 = max(0, int(min(xs)) - m), min(blocked.shape[0], int(max(xs)) + m + 1)
        j0, j1 = max(0, int(min(ys)) - m), min(blocked.shape[1], int(max(ys)) + m + 1)
        return slice(i0, i1), slice(j0, j1)

    def _solve_with_collisions(self, obstacle: np.ndarray, blocked: np.ndarray, ax: float, ay: float) -> _Plan:
        """Solve on obstacles + collision marks; drop the marks if they alone cut the goal off."""
        marks = blocked & ~obstacle
        plan = self._solve(obstacle, marks, ax, ay)
        if plan.reachable or not marks.any():
            return plan
        recent = [t for t in self._drops if t > self._t - self.config.collision_memory_steps]
        walled_in = plan.distance_at(ax, ay) <= 1.0  # even the nearest reachable cell is where it stands
        if len(recent) < self.config.max_collision_drops or walled_in:
            bare = self._solve(obstacle, np.zeros_like(marks), ax, ay)
            if bare.reachable or walled_in:
                assert self._collisions is not None
                self._collisions[:] = -(10**9)
                self._drops = [*recent, self._t]
                return bare
        return plan

    def _traversable(self, obstacle: np.ndarray, marks: np.ndarray, window: tuple[slice, slice], ax: float, ay: float) -> tuple[np.ndarray, np.ndarray]:
        """Cells the agent's centre may occupy in ``window``, and the blocked cells they came from."""
        cfg = self.config
        i0, j0 = window[0].start, window[1].start
        raw, bumped = obstacle[window], marks[window]
        traversable = cv2.dilate(np.ascontiguousarray(raw, dtype=np.uint8), self._kernel) == 0
        # Never wall the agent in by inflation alone: around it only raw obstacles block.
        near = np.zeros_like(traversable)
        _paint_disk(near, ax - i0, ay - j0, cfg.cells(cfg.body_radius_m) + 0.5)
        traversable |= near & ~raw
        # Marks say where the agent's *centre* could not go: applied after inflation (SemExp).
        traversable &= ~bumped
        _paint_disk(traversable, ax - i0, ay - j0, 0.75)  # the agent stands where it stands
        return traversable, raw | bumped

    def _solve(self, obstacle: np.ndarray, marks: np.ndarray, ax: float, ay: float) -> _Plan:
        """Reachability from connected components (no solve), then one Fast Marching solve.

        The solve runs on the window around agent and target; a second one on the whole known
        window only when the small window cuts the path.
        """
        cfg = self.config
        assert self.goal is not None
        gx = min(max(self.goal[0], 0.0), obstacle.shape[0] - 1e-3)
        gy = min(max(self.goal[1], 0.0), obstacle.shape[1] - 1e-3)
        full = self._known_window(obstacle | marks, ax, ay, gx, gy)
        i0, j0 = full[0].start, full[1].start
        trav, raw = self._traversable(obstacle, marks, full, ax, ay)
        # FMM propagates through edges, not corners: 4-connected components match it.
        _, labels = cv2.connectedComponents(trav.astype(np.uint8), connectivity=4)
        mine = labels == labels[int(ax) - i0, int(ay) - j0]
        radius = max(cfg.cells(cfg.goal_radius_m), 0.75)
        goal = np.zeros_like(trav)
        _paint_disk(goal, gx - i0, gy - j0, radius)
        goal &= trav
        if not goal.any():  # goal deep inside an obstacle: its nearest free cell instead
            _, (ii, jj) = ndimage.distance_transform_edt(~trav, return_indices=True)
            ci = min(max(int(gx) - i0, 0), trav.shape[0] - 1)
            cj = min(max(int(gy) - j0, 0), trav.shape[1] - 1)
            gx, gy = ii[ci, cj] + 0.5 + i0, jj[ci, cj] + 0.5 + j0
            _paint_disk(goal, gx - i0, gy - j0, radius)
            goal &= trav
        reachable = bool((goal & mine).any())
        if not reachable:
            # Head for the cell of the agent's own component closest to the goal, and say so.
            ii, jj = np.nonzero(mine)
            k = int(np.argmin((ii + 0.5 - (gx - i0)) ** 2 + (jj + 0.5 - (gy - j0)) ** 2))
            gx, gy = ii[k] + 0.5 + i0, jj[k] + 0.5 + j0
            goal = np.zeros_like(trav)
            _paint_disk(goal, gx - i0, gy - j0, radius)
        goal &= mine
        near = self._window(obstacle.shape, ax, ay, gx, gy, cfg.cells(cfg.window_margin_m))
        window = tuple(slice(max(a.start, b.start), min(a.stop, b.stop)) for a, b in zip(near, full))
        plan = self._solve_in(trav, raw, goal, full, window, ax, ay)
        if not np.isfinite(plan.distance_at(ax, ay)) and window != full:
            plan = self._solve_in(trav, raw, goal, full, full, ax, ay)
        plan.reachable = reachable
        return plan

    def _solve_in(
        self, trav: np.ndarray, raw: np.ndarray, goal: np.ndarray, full: tuple[slice, slice], window: tuple[slice, slice],
        ax: float, ay: float,
    ) -> _Plan:
        """One travel-time solve on ``window`` (a sub-window of ``full``, which the arrays cover)."""
        cfg = self.config
        sub = (slice(window[0].start - full[0].start, window[0].stop - full[0].start),
               slice(window[1].start - full[1].start, window[1].stop - full[1].start))
        traversable, g = trav[sub], goal[sub]
        plan = _Plan(window=window, dist=np.full(traversable.shape, np.inf), raw_blocked=raw[sub].copy(),
                     traversable=traversable, max_ratio=1.5 / cfg.wall_speed)
        if not g.any():
            return plan
        clearance = cv2.distanceTransform(traversable.astype(np.uint8), cv2.DIST_L2, 3)
        speed = np.where(clearance <= cfg.cells(cfg.wall_band_m), cfg.wall_speed, 1.0)
        self.solves += 1
        plan.dist = travel_times(traversable, g, speed)
        if np.isfinite(plan.distance_at(ax, ay)):
            plan.path = plan.descent_path(ax, ay)
        return plan


@dataclass
class _Plan:
    """A distance field on a window of the map, and what it was computed from."""

    window: tuple[slice, slice]
    dist: np.ndarray  # geodesic cells to the goal, inf where unreachable
    raw_blocked: np.ndarray  # blocked cells (before inflation) when solved
    traversable: np.ndarray
    reachable: bool = False
    max_ratio: float = 1.5  # largest believable travel-time progress per cell of straight step
    path: np.ndarray | None = None  # (n, 2) window cells of the steepest-descent path to the goal

    def _local(self, x: float, y: float) -> tuple[int, int]:
        return int(math.floor(x)) - self.window[0].start, int(math.floor(y)) - self.window[1].start

    def contains(self, x: float, y: float) -> bool:
        i, j = self._local(x, y)
        return 0 <= i < self.dist.shape[0] and 0 <= j < self.dist.shape[1]

    def distance_at(self, x: float, y: float) -> float:
        i, j = self._local(x, y)
        if not (0 <= i < self.dist.shape[0] and 0 <= j < self.dist.shape[1]):
            return math.inf
        return float(self.dist[i, j])

    def invalidated_by(self, blocked: np.ndarray, x: float, y: float, lookahead: float, radius: float) -> bool:
        """New obstacles within ``radius`` cells of the next ``lookahead`` cells of the path."""
        if self.path is None or len(self.path) == 0:
            return False
        i, j = self._local(x, y)
        k = int(np.argmin(((self.path - (i, j)) ** 2).sum(axis=1)))
        end = self.path[-1]
        if k + lookahead >= len(self.path) and self.dist[end[0], end[1]] > 0:
            return True  # walked past the stored stretch of path: refresh it
        new = blocked[self.window] & ~self.raw_blocked
        if not new.any():
            return False
        ahead = self.path[k : k + int(math.ceil(lookahead)) + 1]
        r = int(math.ceil(radius))
        i0, j0 = max(0, int(ahead[:, 0].min()) - r), max(0, int(ahead[:, 1].min()) - r)
        ii, jj = np.nonzero(new[i0 : int(ahead[:, 0].max()) + r + 1, j0 : int(ahead[:, 1].max()) + r + 1])
        if ii.size == 0:
            return False
        d2 = (ii[:, None] + i0 - ahead[None, :, 0]) ** 2 + (jj[:, None] + j0 - ahead[None, :, 1]) ** 2
        return bool((d2 <= radius * radius).any())

    def descent_path(self, x: float, y: float, max_cells: int = 80) -> np.ndarray:
        """``(n, 2)`` cells from (x, y) down the distance field (8-neighbour steepest descent),
        at most ``max_cells`` of them (the replanning check only looks a few metres ahead)."""
        i, j = self._local(x, y)
        h, w = self.dist.shape
        cells = []
        for _ in range(max_cells):
            cells.append((i, j))
            if self.dist[i, j] <= 0:
                break
            i0, i1, j0, j1 = max(0, i - 1), min(h, i + 2), max(0, j - 1), min(w, j + 2)
            block = self.dist[i0:i1, j0:j1]
            k = int(np.argmin(block))
            if block.flat[k] >= self.dist[i, j]:
                break
            i, j = i0 + k // block.shape[1], j0 + k % block.shape[1]
        return np.array(cells, dtype=np.int64)

    def short_term_goal(self, x: float, y: float, radius_cells: float) -> tuple[float, float]:
        """The cell within ``radius_cells`` of (x, y) with the least travel time left, among cells
        the agent sees in a straight traversable line (and that pass SemExp's ratio test)."""
        i, j = self._local(x, y)
        lx, ly = x - self.window[0].start, y - self.window[1].start
        r = int(math.ceil(radius_cells))
        h, w = self.dist.shape
        i0, i1, j0, j1 = max(0, i - r), min(h, i + r + 1), max(0, j - r), min(w, j + r + 1)
        ii, jj = np.mgrid[i0:i1, j0:j1]
        euclid = np.hypot(ii - i, jj - j)
        sub = self.dist[i0:i1, j0:j1]
        here = self.dist[i, j]
        ring = (euclid <= radius_cells + 1e-6) & (euclid > 0) & np.isfinite(sub)
        # SemExp's test: progress bigger than the straight step means a wall between.
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = (sub - here) / np.where(euclid > 0, euclid, 1.0)
        ring &= ratio >= -self.max_ratio
        candidates = np.flatnonzero(ring)
        if candidates.size == 0:
            return (x, y)
        # Straight-line check of every candidate at once (2 samples per cell of length).
        ci, cj = ii.flat[candidates] + 0.5, jj.flat[candidates] + 0.5
        t = np.linspace(0.0, 1.0, 2 * r + 2)[1:]
        pi = np.floor(lx + t[None, :] * (ci[:, None] - lx)).astype(np.int64)
        pj = np.floor(ly + t[None, :] * (cj[:, None] - ly)).astype(np.int64)
        clear = self.traversable[pi.clip(0, h - 1), pj.clip(0, w - 1)].all(axis=1)
        pool = candidates[clear] if clear.any() else candidates
        k = pool[int(np.argmin(sub.flat[pool]))]
        return (ii.flat[k] + 0.5 + self.window[0].start, jj.flat[k] + 0.5 + self.window[1].start)
