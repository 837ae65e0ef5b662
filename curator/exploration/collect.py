"""A trained (or ``random``) exploration policy as a ``collect`` policy for one simulated agent.

``collect`` drives policies one env at a time through curator.exploration.walkers' protocol
(``reset(topdown, rng)`` then ``act(obs, info) -> action``). This adapter wraps a one-env
:class:`curator.exploration.rollout.ExplorationAgent`: it ignores the ground truth it is offered
(``topdown``, ``info``) and builds its map from the observations alone, runs the detector the
policy was trained with when the policy reads semantic channels, and picks a long-term goal every
``local_steps`` steps exactly as in training.

In a pipeline: ``collect`` with ``policy: learned`` and a ``train_policy`` stage among its inputs,
or ``policy: eits`` (``coverage``, ``semantic_curiosity``) for a policy that ships with curator.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from curator.exploration.rewards import SEMANTIC_REWARDS
from curator.exploration.rollout import ExplorationAgent



class LearnedExplorationPolicy:
    """One agent following a ``train_policy`` stage's policy (``policy.pt`` in ``policy_dir``)."""

    def __init__(self, policy_dir: str | Path | None = None, device: str = "cpu", deterministic: bool = False,
                 precision: str = "auto", shipped: str | None = None):
        from curator.device import resolve_device
        from curator.exploration.shipped import load_shipped
        from curator.exploration.train import load_policy

        if (policy_dir is None) == (shipped is None):
            raise ValueError("LearnedExplorationPolicy needs exactly one of policy_dir (a train_policy stage) and shipped (a name)")
        self.shipped = shipped
        self.policy_dir = None if policy_dir is None else Path(policy_dir)
        self.loaded = load_shipped(shipped) if shipped is not None else load_policy(self.policy_dir)
        self.device = str(resolve_device(device))  # 'auto' resolves where the episode runs (a Ray worker's GPU)
        self.precision = precision
        self.deterministic = deterministic
        self.detector = self._detector()
        self.agent: ExplorationAgent | None = None
        self._started = False

    def _detector(self):
        if self.loaded.kind == "random" or self.loaded.reward.name not in SEMANTIC_REWARDS:
            return None
        if self.shipped is not None:  # shipped policies were trained with the bundled detector
            from curator.detectors.builtin.bundle import load_bundled

            return load_bundled(device=self.device, precision=self.precision)
        folder = self.policy_dir / "detector"
        if not folder.exists():
            return None
        from curator.detectors.loading import load_detector

        return load_detector(folder, device=self.device, precision=self.precision)

    def reset(self, topdown: Any, rng: np.random.Generator) -> None:
        """New episode; the ground-truth map is not used. Goal sampling is seeded from ``rng``."""
        generator = torch.Generator().manual_seed(int(rng.integers(0, 2**31 - 1)))
        goal_policy = self.loaded.goal_policy(generator, self.deterministic)
        self.agent = ExplorationAgent(
            1, goal_policy, self.detector, loop=self.loaded.loop, network=self.loaded.network, reward=self.loaded.reward
        )
        self._started = False

    def act(self, obs: dict[str, Any], info: dict[str, Any]) -> int:
        """One env's observation (unbatched) -> the next action id."""
        if self.agent is None:
            raise RuntimeError("LearnedExplorationPolicy.act called before reset")
        batched = {k: np.asarray(v)[None] for k, v in obs.items()}
        if not self._started:
            self.agent.reset(batched)
            self._started = True
        else:
            self.agent.observe(batched)
        return int(self.agent.act()[0])
