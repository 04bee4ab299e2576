"""Success-rate evaluation of goal-conditioned policies."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm


def goal_success_rate(model: BaseAlgorithm, env: gym.Env, n_episodes: int = 100, seed: int = 10_000) -> float:
    """
    Share of episodes in which the deterministic policy reaches the goal.

    An episode counts as a success when ``info["is_success"]`` or ``info["success"]`` is true on
    any step (gymnasium-robotics mazes set ``success``, Fetch sets ``is_success``). Episodes run
    until the env terminates or truncates, or stop at the first success.

    :param model: a trained SB3 model
    :param env: a single (non-vectorised) goal-conditioned env with a time limit
    :param n_episodes: number of episodes, each on a random task
    :param seed: seed of the first episode's reset (episode i uses ``seed + i``)
    :return: success rate in [0, 1]
    """
    successes = []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        reached = False
        while not reached:
            obs, _, terminated, truncated, info = env.step(model.predict(obs, deterministic=True)[0])
            reached = bool(info.get("is_success", info.get("success", False)))
            if terminated or truncated:
                break
        successes.append(reached)
    return float(np.mean(successes))
