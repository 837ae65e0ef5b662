"""The exploration loop: environments + frozen detector + semantic map + planners + goal policy.

One local step, for all N environments at once::

    actions = planners(obstacle map, pose)          # Fast Marching, per env (numpy)
    obs, info = env.step(actions)                   # render (batched)
    detections = detector.predict(obs["rgb"])       # frozen, batched
    dense = dense_from_instances(masks, probs)      # per-pixel distributions, as `score` paints them
    measures = vmap.update(depth, dense, poses, K)  # 3D semantic map, batched
    terms = reward_terms(measures, detections)      # r_d, r_u, coverage, inconsistency

and every ``local_steps`` (25) local steps the goal policy picks new long-term goals from the
map channels (:func:`curator.exploration.network.policy_observation`).

:class:`ExplorationAgent` holds the per-episode state (map, planners, visited cells) and is what
``collect`` drives (``reset(obs)`` then ``act(obs)`` per step); :func:`run_episode` is the
training/evaluation loop that also records the global transitions PPO needs.

The agent's map is its own: built from the depth and pose *sensors* (``obs``), never from the
simulator's ground truth. Its vertical extent stops at ``map_height_m`` (1.8 m by default) so
the ceiling and the lintels above doors never enter the obstacle map; a taller map would mark
every doorway as a wall.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from curator.categories import NUM_CLASSES_WITH_BG
from curator.geometry import Intrinsics, camera_to_world, height_above_floor
from curator.mapping import MAP_SIZE_M, VOXEL_M, SemanticVoxelMap, dense_from_instances
from curator.detectors.interface import predict_with_depth, takes_height
from curator.exploration.network import NetworkConfig, goal_cells, policy_observation
from curator.exploration.planner import FMMPlanner, PlannerConfig
from curator.exploration.rewards import TERMS, RewardConfig, TermBalance, combine, reward_terms

CAMERA_HEIGHT_M = 0.88
"""Height of the simulated camera above the floor (curator.sim.agent.AgentConfig)."""


class LoopSettings(BaseModel):
    """How the agent maps and paces its goals (lengths in metres); the ``train_policy`` stage's
    params embed these fields, so each is declared, bounded and described here only."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    episode_steps: int = Field(500, ge=25, le=500, description="Local steps per episode (the paper's 500).")
    local_steps: int = Field(25, ge=1, description="Local steps per long-term goal (global step).")
    map_size_m: float = Field(MAP_SIZE_M, gt=0, description="Side of the agent's square map, centred on its start.")
    map_height_m: float = Field(1.8, gt=0, description="Vertical extent of the 3D map (below door lintels and ceilings).")
    voxel_m: float = Field(VOXEL_M, gt=0, description="Voxel size.")

    @property
    def global_steps(self) -> int:
        """Long-term goals per episode."""
        return self.episode_steps // self.local_steps


class LoopConfig(LoopSettings):
    """:class:`LoopSettings` plus the body and planner details the simulator fixes (not pipeline params)."""

    camera_height_m: float = Field(CAMERA_HEIGHT_M, gt=0, description="Camera height above the floor.")
    planner: PlannerConfig = Field(default_factory=PlannerConfig, description="The local planner's knobs.")


PHASES = ("height", "detect", "paint", "map", "rewards", "planner", "policy")
"""The agent's timed phases per step: height above the floor (the detector's input), the
detector (network + post-processing), painting per-pixel distributions from its instances, the
3D map update with its measures, the reward terms, the local planner and the goal policy (with
its observation)."""

GoalPolicy = Callable[[dict[str, torch.Tensor]], torch.Tensor]
"""Maps the policy observation to ``(N,)`` goal indices (see :class:`RandomGoals`)."""


class RandomGoals:
    """The ``random`` baseline: long-term goals drawn uniformly from the goal grid.

    The paper's Random exploration method: goals on the agent's own map, never the ground truth
    (``collect``'s ``random_goal`` walker, :class:`curator.exploration.walkers.RandomGoalPolicy`, draws
    navigable goals from the house's true map instead; both drive with the same planner).
    """

    def __init__(self, num_actions: int, generator: torch.Generator | None = None):
        self.num_actions = num_actions
        self.generator = generator or torch.Generator().manual_seed(0)

    def __call__(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        n = obs["state"].shape[0]
        return torch.randint(0, self.num_actions, (n,), generator=self.generator)


class ExplorationAgent:
    """N agents' maps, planners and goals; feed it every observation, ask it for actions.

    Example (what ``collect`` does)::

        agent = ExplorationAgent(num_envs, goal_policy, detector=None)
        obs = env.reset(seed=s)
        agent.reset(obs)
        while not done:
            obs, info = env.step(agent.act())
            agent.observe(obs)
    """

    def __init__(
        self,
        num_envs: int,
        goal_policy: GoalPolicy,
        detector: object | None = None,
        *,
        loop: LoopConfig = LoopConfig(),
        network: NetworkConfig = NetworkConfig(),
        reward: RewardConfig = RewardConfig(),
        device: torch.device | str = "cpu",
    ) -> None:
        self.num_envs = num_envs
        self.goal_policy = goal_policy
        self.detector = detector
        self.loop = loop
        self.network = network
        self.reward = reward
        self.device = torch.device(device)
        planner_cfg = loop.planner if loop.planner.resolution_m == loop.voxel_m else PlannerConfig(
            **{**loop.planner.__dict__, "resolution_m": loop.voxel_m}
        )
        self.planners = [FMMPlanner(planner_cfg) for _ in range(num_envs)]
        self.vmap = SemanticVoxelMap(num_envs, size_m=loop.map_size_m, height_m=loop.map_height_m, voxel_m=loop.voxel_m, device=self.device)
        self.cells = self.vmap.grid.length
        self.visited = torch.zeros(num_envs, self.cells, self.cells, dtype=torch.bool)
        self.corner = np.zeros((num_envs, 2))
        self.steps = 0
        self.last_terms: dict[str, torch.Tensor] = {}
        self.last_detections: list | None = None
        self.goals = torch.zeros(num_envs, dtype=torch.long)
        self.timings: dict[str, float] = dict.fromkeys(PHASES, 0.0)
        """Seconds spent in each phase of :data:`PHASES` since the last reset of this dict."""
        self.counts: dict[str, int] = {"frames": 0, "instances": 0}
        """Frames the detector saw and instances it found (the load the timings carry)."""
        self._pose = np.zeros((num_envs, 3))

    # ------------------------------------------------------------------ episode

    def reset(self, obs: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """New episodes for all envs: maps centred on the start positions; ingest the first frame."""
        pose = np.asarray(obs["pose"], dtype=np.float64)
        self.vmap.reset(origins_xy=torch.as_tensor(pose[:, :2], dtype=torch.float32))
        self.corner = pose[:, :2] - self.loop.map_size_m / 2
        self.visited.zero_()
        for p in self.planners:
            p.reset()
        self.steps = 0
        self.observe(obs)
        return self.policy_obs()

    def agent_cells(self) -> np.ndarray:
        """``(N, 2)`` float map cells of the agents (from the pose sensor)."""
        return (self._pose[:, :2] - self.corner) / self.loop.voxel_m

    # ------------------------------------------------------------------ perception + map

    def observe(self, obs: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """Detect, fuse into the map, measure: returns this frame's reward terms ``(N,)`` each."""
        self._pose = np.asarray(obs["pose"], dtype=np.float64)
        n = self.num_envs
        depth = torch.as_tensor(np.asarray(obs["depth"], dtype=np.float32))
        h, w = depth.shape[1:]
        camera_poses = np.stack([camera_to_world(x, y, yaw, self.loop.camera_height_m) for x, y, yaw in self._pose])
        intrinsics = np.asarray(obs["intrinsics"], dtype=np.float32)
        clock = time.perf_counter
        t0 = clock()
        heights = None
        if self.detector is not None and takes_height(self.detector):
            heights = np.stack([height_above_floor(d, Intrinsics(*k, w, h), T) for d, k, T in zip(depth.numpy(), intrinsics, camera_poses)])
        t1 = clock()
        if self.detector is not None:
            dets = predict_with_depth(self.detector, np.array(obs["rgb"]), depth.numpy(), heights)  # type: ignore[arg-type]
            t2 = clock()
            # Per-pixel distributions painted from the instances (background outside masks), as
            # the offline score stage does: both see the same input (curator.mapping.paint).
            dense = torch.stack([dense_from_instances(d.masks, d.probs, h, w) for d in dets])
            instance_probs = [d.probs for d in dets]
            self.counts["instances"] += sum(len(d) for d in dets)
        else:
            dets, t2 = None, clock()
            dense = torch.zeros(n, NUM_CLASSES_WITH_BG, h, w)
            dense[:, 0] = 1.0
            instance_probs = [np.zeros((0, NUM_CLASSES_WITH_BG), np.float32)] * n
        self.counts["frames"] += n
        t3 = clock()
        poses = torch.as_tensor(camera_poses, dtype=torch.float32)
        measures = self.vmap.update(depth, dense, poses, torch.as_tensor(intrinsics))
        cells = self.agent_cells()
        ix = np.clip(cells[:, 0].astype(np.int64), 0, self.cells - 1)
        iy = np.clip(cells[:, 1].astype(np.int64), 0, self.cells - 1)
        self.visited[np.arange(n), ix, iy] = True
        t4 = clock()
        self.last_detections = dets
        self.last_terms = reward_terms(measures, instance_probs, self.reward)
        t5 = clock()
        for phase, seconds in (("height", t1 - t0), ("detect", t2 - t1), ("paint", t3 - t2), ("map", t4 - t3), ("rewards", t5 - t4)):
            self.timings[phase] += seconds
        return self.last_terms

    def policy_obs(self) -> dict[str, torch.Tensor]:
        """The global policy's input for the current state."""
        t0 = time.perf_counter()
        cells = torch.as_tensor(self.agent_cells(), dtype=torch.float32)
        yaw = torch.as_tensor(self._pose[:, 2], dtype=torch.float32)
        obs = policy_observation(
            self.vmap.obstacle_2d().cpu(), self.vmap.explored_2d().cpu(), self.visited, cells,
            self.vmap.semantic_2d().cpu(), yaw, self.network.map_size, self.steps / self.loop.episode_steps,
            egocentric=self.network.egocentric,
            uncertainty=self.vmap.uncertainty_2d().cpu() if self.network.uncertainty_channel else None,
        )
        self.timings["policy"] += time.perf_counter() - t0
        return obs

    # ------------------------------------------------------------------ acting

    def set_goals(self, goals: torch.Tensor) -> None:
        """Long-term goals as goal-grid indices ``(N,)``."""
        self.goals = goals.detach().cpu().long()
        agent = torch.as_tensor(self.agent_cells(), dtype=torch.float32) if self.network.egocentric else None
        xy = goal_cells(self.goals, self.network.goal_grid, self.cells, agent, self.network.map_size).numpy()
        for p, g in zip(self.planners, xy):
            p.set_goal((float(g[0]), float(g[1])))

    def local_actions(self) -> list[int]:
        """One planner action per env for the current map and pose."""
        t0 = time.perf_counter()
        obstacle = self.vmap.obstacle_2d().cpu().numpy()
        cells = self.agent_cells()
        actions = [p.step(obstacle[e], (cells[e, 0], cells[e, 1]), float(self._pose[e, 2])).action for e, p in enumerate(self.planners)]
        self.timings["planner"] += time.perf_counter() - t0
        return actions

    def act(self) -> list[int]:
        """The next actions; asks the goal policy first at every global step boundary."""
        if self.steps % self.loop.local_steps == 0:
            t0 = time.perf_counter()
            with torch.no_grad():
                goals = self.goal_policy(self.policy_obs())
            self.timings["policy"] += time.perf_counter() - t0
            self.set_goals(goals)
        self.steps += 1
        return self.local_actions()


# ----------------------------------------------------------------------------------- episodes


@dataclass
class EpisodeResult:
    """One episode of every env: per global step what PPO needs, and the episode's totals."""

    obs: list[dict[str, torch.Tensor]]
    actions: list[torch.Tensor]
    logprobs: list[torch.Tensor]
    values: list[torch.Tensor]
    rewards: list[torch.Tensor]  # trained reward per global step, raw (before reward_coef)
    final_obs: dict[str, torch.Tensor]
    term_totals: dict[str, torch.Tensor]  # (N,) episode sums of every reward term
    explored_m2: torch.Tensor  # (N,) explored area at the end
    env_steps: int
    seconds: float


def run_episode(
    env: object,
    agent: ExplorationAgent,
    seed: int,
    actor: Callable[[dict[str, torch.Tensor]], tuple[torch.Tensor, torch.Tensor, torch.Tensor]] | None = None,
    balance: TermBalance | None = None,
) -> EpisodeResult:
    """Run one full episode in every env (reset with ``seed``).

    ``actor(obs) -> (goals, logprob, value)`` picks goals (a learned policy being trained);
    without it the agent's own ``goal_policy`` does (values and log-probs are then zeros).
    ``balance`` puts the terms of a multi-term reward on one scale (training keeps one).
    """
    start = time.perf_counter()
    n = agent.num_envs
    obs = env.reset(seed=seed)  # type: ignore[attr-defined]
    pobs = agent.reset(obs)
    result = EpisodeResult([], [], [], [], [], pobs, {k: torch.zeros(n) for k in TERMS}, torch.zeros(n), 0, 0.0)
    for _ in range(agent.loop.global_steps):
        t0 = time.perf_counter()
        with torch.no_grad():
            if actor is not None:
                goals, logprob, value = actor(pobs)
            else:
                goals, logprob, value = agent.goal_policy(pobs), torch.zeros(n), torch.zeros(n)
        agent.timings["policy"] += time.perf_counter() - t0
        agent.set_goals(goals)
        reward = torch.zeros(n)
        for _ in range(agent.loop.local_steps):
            obs, _info = env.step(agent.local_actions())  # type: ignore[attr-defined]
            agent.steps += 1
            terms = agent.observe(obs)
            reward += combine(terms, agent.reward, balance)
            for k, v in terms.items():
                result.term_totals[k] += v
            result.env_steps += n
        result.obs.append(pobs)
        result.actions.append(goals)
        result.logprobs.append(logprob)
        result.values.append(value)
        result.rewards.append(reward)
        pobs = agent.policy_obs()
    result.final_obs = pobs
    result.explored_m2 = agent.vmap.coverage_m2().cpu().clone()
    result.seconds = time.perf_counter() - start
    return result
