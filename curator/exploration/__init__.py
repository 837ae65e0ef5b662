"""Exploration: how the agent walks. Walkers (random actions, random goals, a learned policy), the
learned policies (Active Neural SLAM coverage, Semantic Curiosity, EITS), their training and the
policies that ship with curator.

- :mod:`curator.exploration.walkers`  the ``collect`` stage's walkers by name, and the shipped policies' names

- :mod:`curator.exploration.planner`  Fast Marching local planner (the agent's own obstacle map; random_goal's true one)
- :mod:`curator.exploration.network`  global policy CNN over egocentric map channels -> long-term goal
- :mod:`curator.exploration.ppo`      compact PPO (GAE, clipped losses, minibatch updates)
- :mod:`curator.exploration.rewards`  eits (r_d + r_u) and ablations, coverage, semantic_curiosity, random
- :mod:`curator.exploration.rollout`  the loop: env -> detector -> 3D map -> rewards -> planner -> policy
- :mod:`curator.exploration.train`    training with resumable checkpoints, evaluation, policy files
- :mod:`curator.exploration.collect`  a trained policy as a ``collect`` policy (``policy: learned``)
- :mod:`curator.exploration.curves`   the ``policy_curves`` table and its plot
- :mod:`curator.exploration.shipped`  the trained policies that ship in ``shipped/``: export, check, load
"""

SHIPPED_NAMES: tuple[str, ...] = ("eits", "coverage", "semantic_curiosity")
"""The exploration policies that ship with curator (``curator/exploration/shipped/<name>/``): the
one list the walkers, the shipped-policy loader and the study presets read."""
