"""Environment tests: the Fetch/mujoco pin, the -1/0 reward wrapper, SB3's env checker."""

from __future__ import annotations

import gymnasium as gym
import gymnasium_robotics
import numpy as np
import pytest
from conftest import MAZE_ID, make_id_env
from stable_baselines3.common.env_checker import check_env

from sb3_ve.envs import MinusOneRewardWrapper

gym.register_envs(gymnasium_robotics)


def test_fetch_reach_builds_resets_and_steps():
    """FetchReach-v4 runs (gymnasium-robotics 1.4.2 Fetch breaks on mujoco >= 3.12, hence the pin)."""
    env = gym.make("FetchReach-v4")
    try:
        obs, _ = env.reset(seed=0)
        assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
        env.action_space.seed(0)
        for _ in range(5):
            obs, reward, _, _, _ = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs)
            assert reward in (-1.0, 0.0)
        goals = np.stack([obs["achieved_goal"]] * 3)
        assert np.shape(env.unwrapped.compute_reward(goals, goals, {})) == (3,)
    finally:
        env.close()


def test_compute_reward_is_vectorised_and_shifted_by_one():
    """Wrapper compute_reward on a batch equals the maze's sparse reward minus 1 (1 -> 0, 0 -> -1)."""
    env = MinusOneRewardWrapper(gym.make(MAZE_ID, max_episode_steps=20))
    rng = np.random.default_rng(0)
    achieved = rng.uniform(-2, 2, size=(50, 2))
    desired = rng.uniform(-2, 2, size=(50, 2))
    desired[:10] = achieved[:10] + 0.1  # reached
    inner = env.unwrapped.compute_reward(achieved, desired, {})
    reward = env.compute_reward(achieved, desired, {})
    assert reward.shape == (50,)
    np.testing.assert_array_equal(reward, inner - 1.0)
    assert set(reward[:10]) == {0.0} and -1.0 in reward[10:]
    shifted = MinusOneRewardWrapper(gym.make(MAZE_ID, max_episode_steps=20), success_reward=2.0)
    np.testing.assert_array_equal(shifted.compute_reward(achieved, desired, {}), inner - 2.0)
    shifted.reset(seed=0)
    assert shifted.step(np.zeros(2))[1] == -2.0  # step reward is shifted by the same success_reward
    env.close()
    shifted.close()


@pytest.mark.parametrize("terminate_on_success", [False, True])
def test_maze_step_reward_and_termination_on_success(terminate_on_success):
    """Maze steps give -1 away from the goal and 0 at it; terminate_on_success ends the episode there."""
    env = MinusOneRewardWrapper(gym.make(MAZE_ID, max_episode_steps=20), terminate_on_success=terminate_on_success)
    obs, _ = env.reset(seed=0)
    _, reward, terminated, _, _ = env.step(np.zeros(2))
    assert np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]) > 1.0  # seeded start far from the goal
    assert (reward, terminated) == (-1.0, False)
    env.unwrapped.goal = obs["achieved_goal"].copy()  # move the goal onto the ball
    obs, reward, terminated, _, info = env.step(np.zeros(2))
    assert info["success"]
    assert reward == 0.0
    assert terminated is terminate_on_success
    env.close()


def test_terminate_on_success_with_controlled_goal_env():
    """On a goal env where the goal is reached at step 3: reward 0 and termination exactly there (if asked)."""
    env = make_id_env(max_steps=10, success_step=3, terminate_on_success=True)
    env.reset(seed=0)
    outcomes = [env.step(np.zeros(1))[1:3] for _ in range(3)]
    assert outcomes == [(-1.0, False), (-1.0, False), (0.0, True)]
    env = make_id_env(max_steps=10, success_step=3, terminate_on_success=False)
    env.reset(seed=0)
    outcomes = [env.step(np.zeros(1))[1:3] for _ in range(4)]
    assert outcomes == [(-1.0, False), (-1.0, False), (0.0, False), (-1.0, False)]


def test_sb3_check_env_passes_on_wrapped_maze():
    """SB3's env checker accepts the wrapped maze (Dict goal observations, vectorised compute_reward)."""
    env = MinusOneRewardWrapper(gym.make(MAZE_ID, max_episode_steps=20))
    check_env(env, warn=True)
    env.close()
