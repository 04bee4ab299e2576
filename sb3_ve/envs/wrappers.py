"""Reward-convention wrappers for goal-conditioned envs."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np


class MinusOneRewardWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """
    Convert sparse 1/0 goal rewards (gymnasium-robotics mazes) to the paper's convention (§3.1).

    The paper (and VESAC's distance ``|V(s, g)|``) assumes a reward of -1 per step until the goal and 0
    at the goal, so that ``V`` lies in ``[-1 / (1 - gamma), 0]``. This wrapper subtracts
    ``success_reward`` from both the step reward and the vectorised ``compute_reward`` (which
    replay buffers call when relabeling), so 1 -> 0 and 0 -> -1.

    :param env: a goal-conditioned env whose sparse reward is ``success_reward`` at the goal and 0 elsewhere
    :param success_reward: the wrapped env's reward at the goal
    :param terminate_on_success: end the episode (``terminated=True``) on the step that reaches the goal

    It records its arguments (:class:`gymnasium.utils.RecordConstructorArgs`), so it can be a registered
    id's ``additional_wrappers`` entry and ``gym.make(env.spec)`` re-creates a wrapped env.
    """

    def __init__(self, env: gym.Env, success_reward: float = 1.0, terminate_on_success: bool = False):
        gym.utils.RecordConstructorArgs.__init__(
            self, success_reward=success_reward, terminate_on_success=terminate_on_success
        )
        super().__init__(env)
        self.success_reward = float(success_reward)
        self.terminate_on_success = terminate_on_success

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Vectorised reward in the -1/0 convention."""
        reward = self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)
        return np.asarray(reward, dtype=np.float64) - self.success_reward

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        reward = float(reward) - self.success_reward
        if self.terminate_on_success and reward == 0.0:
            terminated = True
        return obs, reward, terminated, truncated, info


class GoalMethodsWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """
    Expose the wrapped goal env's ``compute_reward``, ``compute_terminated`` and ``compute_truncated``.

    Gymnasium >= 1.0 wrappers do not forward attributes, so after ``gym.make`` (``TimeLimit`` outermost)
    ``env.compute_reward`` is missing; SB3's ``check_env`` and code that relabels goals call it on the
    env they are given. Outermost on a registered id (``additional_wrappers``), this wrapper makes
    them work. It changes nothing else (VecEnvs reach the methods through ``get_wrapper_attr`` anyway).

    :param env: a goal-conditioned env (dict observation with ``achieved_goal`` and ``desired_goal``)
    """

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        super().__init__(env)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> Any:
        """The wrapped env's vectorised reward."""
        return self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> Any:
        """The wrapped env's termination."""
        return self.env.get_wrapper_attr("compute_terminated")(achieved_goal, desired_goal, info)

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> Any:
        """The wrapped env's truncation."""
        return self.env.get_wrapper_attr("compute_truncated")(achieved_goal, desired_goal, info)
