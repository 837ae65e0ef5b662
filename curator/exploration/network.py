"""The global policy: a small CNN over top-down map channels that picks a long-term goal.

Input (SemExp / Neural SLAM style, on the whole map centred on the episode's start):

========  =====================================================================
channel   content (each max-pooled from the 0.1 m map to ``map_size`` cells)
========  =====================================================================
0         obstacle (the agent's own map, from depth)
1         explored
2         agent position (its cell)
3         past positions (cells visited this episode)
4         distance from the agent (metres / map side; not pooled, exact per cell)
5 .. 5+C  semantic: each category's probability, max over height of the 3D map
5+C       uncertainty: the largest per-voxel u (second-largest category probability) in the
          column (``NetworkConfig.uncertainty_channel``, on by default)
========  =====================================================================

The uncertainty channel is what the EITS reward pays for, given to the network directly: u is
the second-largest of one voxel's category probabilities, which no per-cell function of the
semantic channels recovers (their per-category maxima may come from different voxels).

plus a state vector — the agent's heading as (sin, cos) and the fraction of the episode elapsed —
broadcast as three more input planes and fed to the global features. (The episode has a fixed
length, so how much time is left is part of the state: without it the critic cannot tell an early
state from a late one with a similar map, and learns the value far more slowly.) Output: a categorical distribution over a ``goal_grid x goal_grid`` grid of
long-term goals covering the map (cell centres), and a state value.

Architecture: three 3x3 conv layers (two 2x max-pools) give a ``goal_grid``-sized feature map;
a global vector (mean- and max-pooled features + state -> MLP) feeds the critic and is
broadcast back to every cell, where a 1x1 conv head gives that cell's goal logit. The actor is
thus (nearly) translation-equivariant — "go to the frontier next to me" is one local pattern,
wherever the agent stands — which is what lets it learn from a few hundred global steps. With
``goal_inputs`` the head also reads each goal block's own input channels (their mean and max
over the block, standardised across the blocks), so "this block holds uncertain objects next to
unexplored space" is a few weights away instead of something the conv features must first learn
to carry. The last actor layer starts near zero, so the untrained policy is the uniform
random-goal baseline.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from curator.categories import NUM_CLASSES

NUM_BASE_CHANNELS = 5
"""obstacle, explored, agent position, past positions, distance from the agent."""
NUM_MAP_CHANNELS = NUM_BASE_CHANNELS + NUM_CLASSES
"""Map channels without the uncertainty channel."""
STATE_SIZE = 3
"""sin(yaw), cos(yaw), fraction of the episode elapsed."""


@dataclass(frozen=True)
class NetworkConfig:
    """Shape of the global policy network (stored in checkpoints)."""

    map_size: int = 60
    """Input resolution: the map is max-pooled to map_size x map_size (240 cells -> 60, 0.4 m)."""
    goal_grid: int = 15
    """Long-term goals form a goal_grid x goal_grid grid over the map (1.6 m apart at 24 m)."""
    channels: tuple[int, int, int] = (32, 64, 64)
    """Channels of the three conv layers."""
    hidden: int = 128
    """Width of the global feature vector."""
    egocentric: bool = True
    """Centre the input maps (and the goal grid) on the agent instead of the episode's start."""
    uncertainty_channel: bool = True
    """Add the map's per-column uncertainty u as an input channel (see the module docstring)."""
    goal_inputs: bool = True
    """Feed each goal block's own input channels (mean and max over the block, standardised across
    the blocks: :func:`goal_block_features`) to the actor head."""

    @property
    def in_channels(self) -> int:
        return NUM_MAP_CHANNELS + int(self.uncertainty_channel)

    @property
    def num_actions(self) -> int:
        return self.goal_grid * self.goal_grid

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> NetworkConfig:
        """Rebuild from :meth:`to_dict`; a file written before the uncertainty channel existed
        (it stored ``in_channels`` = 11 instead) loads as a network without the channel."""
        d = dict(d)
        d["channels"] = tuple(d.get("channels", cls.channels))
        in_channels = d.pop("in_channels", None)
        if "uncertainty_channel" not in d and in_channels is not None:
            d["uncertainty_channel"] = int(in_channels) > NUM_MAP_CHANNELS
        d.setdefault("goal_inputs", False)  # files written before the option had no such input
        return cls(**d)


def _init(layer: nn.Module, gain: float) -> nn.Module:
    nn.init.orthogonal_(layer.weight, gain)  # type: ignore[arg-type]
    nn.init.zeros_(layer.bias)  # type: ignore[arg-type]
    return layer


class GlobalPolicyNet(nn.Module):
    """Actor-critic over map channels; ``forward(maps, state) -> (logits, value)``."""

    def __init__(self, config: NetworkConfig = NetworkConfig()) -> None:
        super().__init__()
        self.config = config
        c1, c2, c3 = config.channels
        relu = nn.ReLU()
        g = 2**0.5
        self.encoder = nn.Sequential(
            _init(nn.Conv2d(config.in_channels + STATE_SIZE, c1, 3, padding=1), g), relu, nn.MaxPool2d(2),
            _init(nn.Conv2d(c1, c2, 3, padding=1), g), relu, nn.MaxPool2d(2),
            _init(nn.Conv2d(c2, c3, 3, padding=1), g), relu,
        )
        self.global_mlp = nn.Sequential(_init(nn.Linear(2 * c3 + STATE_SIZE, config.hidden), g), relu)
        head_in = c3 + config.hidden + (2 * config.in_channels if config.goal_inputs else 0)
        self.actor = nn.Sequential(_init(nn.Conv2d(head_in, 32, 1), g), relu, _init(nn.Conv2d(32, 1, 1), 0.01))
        self.critic = _init(nn.Linear(config.hidden, 1), 1.0)

    def forward(self, maps: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, in_channels, S, S)`` maps and ``(B, 3)`` state -> ``(B, G*G)`` logits, ``(B,)`` value."""
        b, _, s, _ = maps.shape
        planes = state[:, :, None, None].expand(b, STATE_SIZE, s, s)
        f = self.encoder(torch.cat([maps, planes], dim=1))
        if f.shape[-1] != self.config.goal_grid:
            f = F.adaptive_max_pool2d(f, self.config.goal_grid)
        glob = self.global_mlp(torch.cat([f.mean(dim=(2, 3)), f.amax(dim=(2, 3)), state], dim=1))
        g = self.config.goal_grid
        head = [f, glob[:, :, None, None].expand(b, glob.shape[1], g, g)]
        if self.config.goal_inputs:
            head.append(goal_block_features(maps, g))
        logits = self.actor(torch.cat(head, dim=1)).flatten(1)
        return logits, self.critic(glob).squeeze(1)

    def get_action_and_value(
        self,
        obs: dict[str, torch.Tensor],
        action: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        deterministic: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample (or score the given) goal index: -> action, log-prob, entropy, value."""
        logits, value = self(obs["maps"], obs["state"])
        dist = torch.distributions.Categorical(logits=logits)
        if action is None:
            if deterministic:
                action = logits.argmax(dim=1)
            else:
                action = torch.multinomial(dist.probs, 1, generator=generator).squeeze(1)
        return action, dist.log_prob(action), dist.entropy(), value


GOAL_FEATURE_EPS = 0.01
"""Floor of the spread in :func:`goal_block_features`: blocks that differ by less stay near 0."""


def goal_block_features(maps: torch.Tensor, goal_grid: int) -> torch.Tensor:
    """``(B, 2 * channels, G, G)``: each goal block's mean and max of every input channel, as
    z-scores across the blocks of the same map.

    Why z-scores: raw block means are tiny for sparse channels (a confused chair fills a few
    cells of a 3.4 m block, so the block's mean u is a few hundredths), and Adam moves a weight by about the
    learning rate per step, so a logit proportional to that mean needs weights no few hundred
    updates reach. Standardised across the grid, "this block stands out in u (or in unexplored
    space)" is a feature of size 1-3 whatever the channel's scale.
    """
    blocks = torch.cat([F.adaptive_avg_pool2d(maps, goal_grid), F.adaptive_max_pool2d(maps, goal_grid)], dim=1)
    mean = blocks.mean(dim=(2, 3), keepdim=True)
    spread = blocks.std(dim=(2, 3), keepdim=True)
    return (blocks - mean) / (spread + GOAL_FEATURE_EPS)


# ----------------------------------------------------------------------------------- inputs


def policy_observation(
    obstacle: torch.Tensor,
    explored: torch.Tensor,
    visited: torch.Tensor,
    agent_cells: torch.Tensor,
    semantic: torch.Tensor,
    yaw: torch.Tensor,
    map_size: int,
    progress: torch.Tensor | float = 0.0,
    egocentric: bool = False,
    uncertainty: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """The network's input from full-resolution 2D maps.

    ``egocentric``: shift the (pooled) maps so that the agent's cell is at the centre, zeros
    outside the map (no rotation; the heading is an input). Goals are then offsets from the agent
    (:func:`goal_cells`), and "unexplored space just beyond that door" looks the same wherever
    the agent stands.

    Args:
        obstacle, explored, visited: ``(B, L, W)`` bool.
        agent_cells: ``(B, 2)`` float cell coordinates of the agent.
        semantic: ``(B, C, L, W)`` float (max over height of the 3D map).
        yaw: ``(B,)`` heading in radians.
        progress: fraction of the episode elapsed, ``(B,)`` or one number.
        uncertainty: ``(B, L, W)`` float, the map's per-column u, appended as the last channel
            (for networks with ``uncertainty_channel``); None: no such channel.
    Returns ``{"maps": (B, 5 + C [+ 1], S, S), "state": (B, 3)}`` float32.
    """
    b, L, W = obstacle.shape
    dev = obstacle.device
    agent = torch.zeros(b, L, W, dtype=torch.bool, device=dev)
    ix = agent_cells[:, 0].floor().long().clamp(0, L - 1)
    iy = agent_cells[:, 1].floor().long().clamp(0, W - 1)
    agent[torch.arange(b, device=dev), ix, iy] = True
    planes = [torch.stack([obstacle, explored, agent, visited], dim=1).to(torch.float32), semantic.to(torch.float32)]
    if uncertainty is not None:
        planes.append(uncertainty.to(torch.float32)[:, None])
    full = torch.cat(planes, dim=1)
    maps = F.adaptive_max_pool2d(full, map_size) if L != map_size or W != map_size else full
    if egocentric:
        pa = _pooled_agent(agent_cells, L, map_size)
        half = map_size // 2
        padded = F.pad(maps, (half, half, half, half))
        maps = torch.stack([padded[k, :, pa[k, 0] : pa[k, 0] + map_size, pa[k, 1] : pa[k, 1] + map_size] for k in range(b)])
        agent_cells = torch.full((b, 2), (half + 0.5) * (L / map_size), device=dev)  # now at the centre
    # Distance of each pooled cell's centre from the agent, as a fraction of the map side.
    centres = (torch.arange(map_size, device=dev, dtype=torch.float32) + 0.5) / map_size
    ax, ay = (agent_cells[:, 0] / L).to(dev), (agent_cells[:, 1] / W).to(dev)
    distance = torch.sqrt((centres[None, :, None] - ax[:, None, None]) ** 2 + (centres[None, None, :] - ay[:, None, None]) ** 2)
    maps = torch.cat([maps[:, :4], distance[:, None], maps[:, 4:]], dim=1)
    progress_t = torch.as_tensor(progress, dtype=torch.float32).expand(b).to(yaw.device)
    state = torch.stack([torch.sin(yaw), torch.cos(yaw), progress_t], dim=1).to(torch.float32)
    return {"maps": maps, "state": state}


def observation_shapes(config: NetworkConfig) -> dict[str, tuple[int, ...]]:
    return {"maps": (config.in_channels, config.map_size, config.map_size), "state": (STATE_SIZE,)}


def _pooled_agent(agent_cells: torch.Tensor, map_cells: int, map_size: int) -> torch.Tensor:
    """``(B, 2)`` int64: the pooled cell holding each agent."""
    return (agent_cells / (map_cells / map_size)).floor().long().clamp(0, map_size - 1)


def goal_cells(
    actions: torch.Tensor, goal_grid: int, map_cells: int, agent_cells: torch.Tensor | None = None, map_size: int | None = None
) -> torch.Tensor:
    """Goal indices ``(B,)`` -> ``(B, 2)`` float map cells: the centres of the goal-grid blocks.

    With ``agent_cells`` (and the network's ``map_size``), the grid is the egocentric one of
    :func:`policy_observation`: centred on the agent's pooled cell. Goals may then fall outside
    the map; the planner clips them to its edge.
    """
    block = map_cells / goal_grid
    gi = torch.div(actions, goal_grid, rounding_mode="floor").to(torch.float32)
    gj = (actions % goal_grid).to(torch.float32)
    cells = torch.stack([(gi + 0.5) * block, (gj + 0.5) * block], dim=1)
    if agent_cells is None:
        return cells
    if map_size is None:
        raise ValueError("egocentric goals need the network's map_size")
    f = map_cells / map_size
    origin = (_pooled_agent(agent_cells, map_cells, map_size).to(torch.float32) - map_size // 2) * f
    return origin + cells
