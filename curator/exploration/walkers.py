"""Data-collection policies for the simulator: ``random`` and ``random_goal``.

A policy sees one env's observation and ground-truth info (unbatched) and returns an action id.
``make_policy(name, ...)`` is the one place that maps names to policies; learned policies
(PPO, EITS, ...) are added by registering a factory in ``POLICIES``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from curator.exploration import SHIPPED_NAMES
from curator.exploration.planner import FMMPlanner, PlannerConfig, travel_times
from curator.sim.agent import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from curator.sim.topdown import TopDownMap


class Policy(Protocol):
    def reset(self, topdown: TopDownMap, rng: np.random.Generator) -> None:
        """Called at the start of every episode with the house's ground-truth map."""

    def act(self, obs: dict[str, Any], info: dict[str, Any]) -> int:
        """One env's obs (rgb, depth, pose, intrinsics) and info (true_pose, collided, ...)."""


class RandomPolicy:
    """Mostly forward, random turns; turns away after bumping into something. Never stops."""

    def __init__(self, p_forward: float = 0.7):
        self.p_forward = p_forward
        self.rng = np.random.default_rng(0)
        self._turning = 0
        self._turn = TURN_LEFT

    def reset(self, topdown: TopDownMap, rng: np.random.Generator) -> None:
        self.rng = rng
        self._turning = 0

    def act(self, obs: dict[str, Any], info: dict[str, Any]) -> int:
        if info.get("collided"):
            self._turning = int(self.rng.integers(1, 5))
            self._turn = TURN_LEFT if self.rng.random() < 0.5 else TURN_RIGHT
        if self._turning > 0:
            self._turning -= 1
            return self._turn
        if self.rng.random() < self.p_forward:
            return MOVE_FORWARD
        return TURN_LEFT if self.rng.random() < 0.5 else TURN_RIGHT


class RandomGoalPolicy:
    """Walks to random navigable goals along geodesic shortest paths on the ground-truth map.

    A goal is a navigable cell drawn uniformly among those at least ``min_goal_distance`` metres
    away along the floor. The exploration policy's local planner
    (:class:`curator.exploration.planner.FMMPlanner`) drives there, given the house's true obstacles
    instead of predicted ones: navigable cells already keep the body clear of obstacles, so the
    planner inflates nothing. A new goal is drawn within ``reach`` metres of the goal, when the
    goal turns out unreachable, and after three bumps on the way.
    """

    def __init__(self, min_goal_distance: float = 2.0, reach: float = 0.35, turn_deg: float = 30.0):
        self.min_goal_distance, self.reach, self.turn_deg = min_goal_distance, reach, turn_deg
        self.rng = np.random.default_rng(0)
        self.map: TopDownMap | None = None
        self.planner: FMMPlanner | None = None
        self._free = np.zeros((0, 0), bool)  # navigable cells on the planner's grid (axis 0 along x)
        self._blocked = self._free
        self._bumps = 0

    def reset(self, topdown: TopDownMap, rng: np.random.Generator) -> None:
        self.map, self.rng, self._bumps = topdown, rng, 0
        self._free = np.ascontiguousarray(topdown.navigable.T)
        self._blocked = ~self._free
        self.planner = FMMPlanner(PlannerConfig(
            resolution_m=topdown.cell, body_radius_m=0.0, goal_radius_m=self.reach, heading_tolerance_deg=self.turn_deg / 2,
        ))

    def _cell(self, x: float, y: float) -> tuple[float, float]:
        """Float planner cell of world (x, y)."""
        assert self.map is not None
        return (x - self.map.origin[0]) / self.map.cell, (y - self.map.origin[1]) / self.map.cell

    def _new_goal(self, ax: float, ay: float) -> None:
        """A random reachable cell at least ``min_goal_distance`` away (geodesically)."""
        assert self.map is not None and self.planner is not None
        here = np.zeros_like(self._free)
        here[min(max(int(ax), 0), here.shape[0] - 1), min(max(int(ay), 0), here.shape[1] - 1)] = True
        from_here = travel_times(self._free | here, here) * self.map.cell
        ii, jj = np.nonzero(np.isfinite(from_here) & (from_here >= self.min_goal_distance))
        if len(ii) == 0:  # a tiny region: any reachable cell
            ii, jj = np.nonzero(np.isfinite(from_here))
        k = int(self.rng.integers(len(ii)))
        self.planner.set_goal((ii[k] + 0.5, jj[k] + 0.5))
        self._bumps = 0

    def act(self, obs: dict[str, Any], info: dict[str, Any]) -> int:
        if self.planner is None:
            raise RuntimeError("RandomGoalPolicy.act called before reset")
        x, y, yaw = (float(v) for v in info["true_pose"])
        ax, ay = self._cell(x, y)
        if info.get("collided"):
            self._bumps += 1
        if self.planner.goal is None or self._bumps >= 3:
            self._new_goal(ax, ay)
        step = self.planner.step(self._blocked, (ax, ay), yaw)
        if step.reached or not step.reachable:
            self._new_goal(ax, ay)
            step = self.planner.step(self._blocked, (ax, ay), yaw)
        return step.action


def _learned_policy(**kwargs: Any) -> Policy:
    """A ``train_policy`` stage's exploration policy (curator.exploration; needs ``policy_dir``)."""
    from curator.exploration.collect import LearnedExplorationPolicy

    return LearnedExplorationPolicy(**kwargs)


def _shipped_policy(name: str) -> Callable[..., Policy]:
    """A policy that ships with curator (curator.exploration.shipped), by name."""

    def factory(**kwargs: Any) -> Policy:
        from curator.exploration.collect import LearnedExplorationPolicy

        return LearnedExplorationPolicy(shipped=name, **kwargs)

    return factory


POLICIES: dict[str, Callable[..., Policy]] = {
    "random": RandomPolicy,
    "random_goal": RandomGoalPolicy,
    "learned": _learned_policy,
    **{name: _shipped_policy(name) for name in SHIPPED_NAMES},
}


def make_policy(name: str, **kwargs: Any) -> Policy:
    """A data-collection policy by name (``random``, ``random_goal``; more via ``POLICIES``)."""
    try:
        factory = POLICIES[name]
    except KeyError:
        raise ValueError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}") from None
    return factory(**kwargs)
