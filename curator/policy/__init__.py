"""Exploration policies: random goals, Active Neural SLAM coverage, Semantic Curiosity and EITS.

- :mod:`curator.policy.planner`  Fast Marching local planner (the agent's own obstacle map; random_goal's true one)
- :mod:`curator.policy.network`  global policy CNN over egocentric map channels -> long-term goal
- :mod:`curator.policy.ppo`      compact PPO (GAE, clipped losses, minibatch updates)
- :mod:`curator.policy.rewards`  eits (r_d + r_u) and ablations, coverage, semantic_curiosity, random
- :mod:`curator.policy.rollout`  the loop: env -> detector -> 3D map -> rewards -> planner -> policy
- :mod:`curator.policy.train`    training with resumable checkpoints, evaluation, policy files
- :mod:`curator.policy.collect`  a trained policy as a ``collect`` policy (``policy: learned``)
- :mod:`curator.policy.curves`   the ``policy_curves`` table and its plot
"""
