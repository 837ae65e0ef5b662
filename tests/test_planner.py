"""The Fast Marching local planner on small hand-made grids with a kinematic agent."""

from __future__ import annotations

import math

import numpy as np
import pytest

from curator.exploration.planner import FORWARD, TURN_LEFT, TURN_RIGHT, FMMPlanner, PlannerConfig

RES = 0.1
STEP_M, TURN = 0.25, math.radians(30)


class GridAgent:
    """Point agent with a 0.18 m body on a ground-truth occupancy grid (cells of 0.1 m)."""

    def __init__(self, occupancy: np.ndarray, x: float, y: float, yaw: float = 0.0, radius: float = 0.18):
        self.occ, self.x, self.y, self.yaw, self.radius = occupancy, x, y, yaw, radius

    def free(self, x: float, y: float) -> bool:
        r = self.radius / RES
        i0, i1 = int(x - r), int(x + r) + 1
        j0, j1 = int(y - r), int(y + r) + 1
        if i0 < 0 or j0 < 0 or i1 > self.occ.shape[0] or j1 > self.occ.shape[1]:
            return False
        ii, jj = np.mgrid[i0:i1, j0:j1]
        near = (ii + 0.5 - x) ** 2 + (jj + 0.5 - y) ** 2 <= r * r
        return not self.occ[i0:i1, j0:j1][near].any()

    def act(self, action: int) -> None:
        if action == TURN_LEFT:
            self.yaw += TURN
        elif action == TURN_RIGHT:
            self.yaw -= TURN
        else:
            nx = self.x + STEP_M / RES * math.cos(self.yaw)
            ny = self.y + STEP_M / RES * math.sin(self.yaw)
            if self.free(nx, ny):
                self.x, self.y = nx, ny


def two_rooms(door: bool = True) -> np.ndarray:
    """6 m x 4 m box split by a wall at x = 3 m with a 0.9 m door (or none)."""
    occ = np.zeros((60, 40), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    occ[30, :] = True
    if door:
        occ[30, 15:24] = False
    return occ


def drive(planner: FMMPlanner, agent: GridAgent, seen, max_steps: int = 300):
    steps = []
    for _ in range(max_steps):
        s = planner.step(seen(agent), (agent.x, agent.y), agent.yaw)
        steps.append(s)
        if s.reached:
            break
        agent.act(s.action)
    return steps


def test_reaches_goal_in_other_room_with_known_map():
    occ = two_rooms()
    agent = GridAgent(occ, 10.5, 30.5)
    planner = FMMPlanner(PlannerConfig())
    planner.set_goal((50.5, 8.5))
    steps = drive(planner, agent, lambda a: occ)
    assert steps[-1].reached and steps[-1].reachable
    assert math.hypot(agent.x - 50.5, agent.y - 8.5) * RES <= 0.5 + 1e-6
    assert {s.action for s in steps} >= {FORWARD} and len(steps) < 120
    # Static map, fixed goal: one solve, then the stored distance field is reused.
    assert sum(s.replanned for s in steps) == 1


def test_reaches_goal_when_walls_are_discovered_on_the_way():
    """Unknown cells are free; obstacles appear within 1.5 m of the agent as it moves."""
    occ = two_rooms()
    agent = GridAgent(occ, 10.5, 30.5)
    ii, jj = np.mgrid[: occ.shape[0], : occ.shape[1]]
    known = np.zeros_like(occ)

    def seen(a: GridAgent) -> np.ndarray:
        known[(occ & ((ii + 0.5 - a.x) ** 2 + (jj + 0.5 - a.y) ** 2 <= 15**2))] = True
        return known.copy()

    planner = FMMPlanner(PlannerConfig())
    planner.set_goal((50.5, 8.5))
    steps = drive(planner, agent, seen)
    assert steps[-1].reached
    n_replans = sum(s.replanned for s in steps)
    assert 1 < n_replans < len(steps) / 2  # replans on new obstacles only, not at every step


def test_collision_marks_cells_and_replans_around_an_unseen_obstacle():
    occ = np.zeros((60, 40), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    occ[25:35, 12:28] = True  # a table the depth camera never sees (too low)
    agent = GridAgent(occ, 10.5, 20.5)
    planner = FMMPlanner(PlannerConfig())
    planner.set_goal((50.5, 20.5))
    walls = occ.copy()
    walls[25:35, 12:28] = False  # the planner only knows the outer walls
    steps = drive(planner, agent, lambda a: walls)
    assert steps[-1].reached
    assert any(s.collided for s in steps)
    assert planner._collisions is not None and (planner._collisions[20:36, 10:30] > 0).any()


def test_reports_unreachable_goal_and_goes_to_nearest_reachable_cell():
    occ = two_rooms(door=False)
    agent = GridAgent(occ, 10.5, 20.5)
    planner = FMMPlanner(PlannerConfig())
    planner.set_goal((45.5, 20.5))
    steps = drive(planner, agent, lambda a: occ)
    assert not any(s.reachable for s in steps)
    assert steps[-1].reached  # reached the redirected goal
    assert 2.0 < agent.x * RES < 3.0  # stopped at the wall, on its own side


def test_goal_inside_an_obstacle_moves_to_the_nearest_free_cell():
    occ = two_rooms()
    occ[45:55, 5:15] = True  # a solid block around the goal
    agent = GridAgent(occ, 10.5, 30.5)
    planner = FMMPlanner(PlannerConfig(goal_radius_m=0.3))
    planner.set_goal((50.5, 10.5))
    steps = drive(planner, agent, lambda a: occ)
    assert steps[-1].reached and steps[-1].reachable


@pytest.mark.parametrize("yaw, expected", [(0.0, FORWARD), (math.pi / 2, TURN_RIGHT), (-math.pi / 2, TURN_LEFT)])
def test_turns_towards_the_goal_beyond_15_degrees(yaw, expected):
    occ = np.zeros((40, 40), bool)
    planner = FMMPlanner(PlannerConfig())
    planner.set_goal((35.5, 20.5))
    assert planner.step(occ, (5.5, 20.5), yaw).action == expected
    planner.reset()
    planner.set_goal((35.5, 20.5))
    assert planner.step(occ, (5.5, 20.5), math.radians(10)).action == FORWARD


def test_bumps_in_a_doorway_never_seal_it():
    """Bumps inside a 0.9 m door (a wider body grazing the frames) mark cells across it."""
    occ = two_rooms()
    planner = FMMPlanner(PlannerConfig())
    planner.set_goal((50.5, 19.5))
    x, y = 29.0, 19.5  # in the doorway, facing the next room
    for k in range(4):
        yaw = math.radians((-40, 0, 40)[k % 3])
        s = planner.step(occ, (x, y), yaw)
        assert s.reachable
        planner._last = (x, y, FORWARD)  # the forward move did not happen: a collision next step
    assert planner.step(occ, (x, y), 0.0).reachable
    agent = GridAgent(occ, x, y)
    steps = drive(planner, agent, lambda a: occ)
    assert steps[-1].reached


def test_collision_marks_expire():
    occ = np.zeros((40, 40), bool)
    planner = FMMPlanner(PlannerConfig(collision_memory_steps=5))
    planner.set_goal((35.5, 20.5))
    planner.step(occ, (5.5, 20.5), 0.0)
    planner._last = (5.5, 20.5, FORWARD)
    assert planner.step(occ, (5.5, 20.5), 0.0).collided
    marked = planner._collisions > 0
    assert marked[7:9, 19:22].any()
    for _ in range(5):
        planner.step(occ, (5.5, 20.5), math.pi)
    assert not (planner._collisions > planner._t - 5).any()
