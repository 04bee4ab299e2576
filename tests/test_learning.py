"""Learning, not only running: VESAC solves a small maze within a CPU budget."""

import gymnasium as gym
import gymnasium_robotics
import pytest

from sb3_ve import VESAC, VirtualExperienceReplayBuffer
from sb3_ve.envs import MinusOneRewardWrapper
from sb3_ve.evaluation import goal_success_rate

gym.register_envs(gymnasium_robotics)

# gymnasium-robotics' U maze (1 = wall); start and goal uniform over the free cells
U_MAP = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 0, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]


def make_env() -> gym.Env:
    return MinusOneRewardWrapper(gym.make("PointMaze_UMaze-v3", maze_map=U_MAP, max_episode_steps=50))


@pytest.mark.slow
def test_vesac_learns_pointmaze_u():
    """
    Budget: 5,000 env steps, batch 64, [64, 64] networks, seed 0 (about a minute on one core).
    Measured here: success 0.58 on 50 random tasks for seeds 0 and 1 (SAC+HER at 6,000 steps: 0.60);
    a random policy reaches 0.02. Threshold 0.4: a VESAC whose critic, relabeling or reward
    handling is broken stays near the random policy.
    """
    model = VESAC(
        "MultiInputPolicy",
        make_env(),
        replay_buffer_class=VirtualExperienceReplayBuffer,
        batch_size=64,
        learning_starts=500,
        buffer_size=100_000,
        policy_kwargs=dict(net_arch=[64, 64], subgoal_net_arch=[64, 64]),
        seed=0,
    )
    model.learn(5_000)
    assert goal_success_rate(model, make_env(), n_episodes=50, seed=1000) >= 0.4
