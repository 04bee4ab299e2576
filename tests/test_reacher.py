"""Reacher (paper App. F.1) on gymnasium's Pusher arm, and FetchReach-v4 in the test suite."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_ve.envs import Reacher7DoFEnv
from sb3_ve.envs.reacher import ARM_JOINTS

gym.register_envs(gymnasium_robotics)

REACHER_ID = "sb3_ve/Reacher7DoF-v0"


def make_reacher(**kwargs) -> gym.Env:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(REACHER_ID, **kwargs)


def pd_action(obs: dict[str, np.ndarray], target_qpos: np.ndarray) -> np.ndarray:
    """Joint-space PD control toward the configuration whose fingertip is the target."""
    q, qdot = obs["observation"][:7], obs["observation"][7:14]
    return np.clip(10.0 * (target_qpos - q) - qdot, -2.0, 2.0).astype(np.float32)


def test_spaces_and_observation_layout():
    env = make_reacher()
    assert env.spec.max_episode_steps == 100
    assert env.observation_space["observation"].shape == (17,)
    assert env.observation_space["achieved_goal"].shape == env.observation_space["desired_goal"].shape == (3,)
    assert env.action_space.shape == (7,)
    assert np.all(env.action_space.low == -2.0) and np.all(env.action_space.high == 2.0)
    obs, info = env.reset(seed=0)
    unwrapped = env.unwrapped
    model, data = unwrapped.model, unwrapped.data
    joints = [model.joint(name).id for name in ARM_JOINTS]
    assert np.array_equal(obs["observation"][:7], data.qpos[model.jnt_qposadr[joints]])
    assert np.array_equal(obs["observation"][7:14], np.zeros(7))  # starts at rest
    # fingertip = centre of the tips_arm body = midpoint of its two fingertip spheres
    tips = [model.geom("tip_arml").id, model.geom("tip_armr").id]
    assert np.allclose(obs["observation"][14:], data.geom_xpos[tips].mean(axis=0))
    assert np.array_equal(obs["achieved_goal"], obs["observation"][14:])
    assert np.array_equal(obs["desired_goal"], unwrapped.goal)
    low, high = model.jnt_range[joints].T
    assert np.all(obs["observation"][:7] >= low) and np.all(obs["observation"][:7] <= high)
    assert info == {"is_success": False}


def test_random_start_and_target_every_episode_and_seeding():
    env = make_reacher()
    starts, targets = [], []
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        starts.append(obs["observation"][:7])
        targets.append(obs["desired_goal"])
        assert env.unwrapped.data.ncon == 0  # the arm starts clear of the table
        assert np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]) > 0.05  # not solved at reset
    assert len({tuple(s) for s in starts}) == 10 and len({tuple(t) for t in targets}) == 10
    assert np.ptp(np.array(targets), axis=0).min() > 0.3  # targets spread over the 3-D workspace
    first, _ = env.reset(seed=3)
    again, _ = env.reset(seed=3)
    assert all(np.array_equal(first[key], again[key]) for key in first)


def test_targets_are_reachable_within_100_steps():
    env = make_reacher()
    successes = []
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        target_qpos = env.unwrapped.target_qpos
        # the target is the fingertip of target_qpos (forward kinematics)
        reached = False
        for _ in range(100):
            obs, *_, info = env.step(pd_action(obs, target_qpos))
            if info["is_success"]:
                reached = True
                break
        successes.append(reached)
    assert np.mean(successes) >= 0.9


def test_reward_is_minus_one_zero_vectorised():
    env = make_reacher()
    obs, _ = env.reset(seed=0)
    goal = obs["desired_goal"]
    directions = np.random.default_rng(0).normal(size=(6, 4, 3))
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    distances = np.linspace(0.0, 0.1, 24).reshape(6, 4)
    reward = env.compute_reward(goal + distances[..., None] * directions, np.broadcast_to(goal, (6, 4, 3)), None)
    assert reward.shape == (6, 4) and reward.dtype == np.float64
    assert np.array_equal(reward, np.where(distances <= 0.05, 0.0, -1.0))
    assert env.compute_reward(goal, goal, {}) == 0.0
    assert np.signbit(env.compute_reward(goal, goal, {})) == False  # noqa: E712  (0.0, not -0.0)
    vec_env = DummyVecEnv([lambda: env])
    assert vec_env.env_method("compute_reward", goal[None], goal[None] + 1.0, [{}], indices=[0])[0].tolist() == [-1.0]


def test_step_reward_success_termination_and_time_limit():
    for terminate in (False, True):
        env = make_reacher(terminate_on_success=terminate)
        obs, _ = env.reset(seed=1)
        target_qpos = env.unwrapped.target_qpos
        rewards = []
        for _ in range(100):
            obs, reward, terminated, _, info = env.step(pd_action(obs, target_qpos))
            assert isinstance(reward, float)
            assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            assert info["is_success"] == (reward == 0.0)
            rewards.append(reward)
            if reward == 0.0:
                break
        assert rewards[-1] == 0.0 and set(rewards[:-1]) <= {-1.0}
        assert terminated == terminate
    env = make_reacher()
    env.reset(seed=0)
    for step in range(1, 101):
        *_, truncated, _ = env.step(np.zeros(7, dtype=np.float32))
        assert truncated == (step == 100)


def test_env_checkers():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = make_reacher()
        gym_check_env(env.unwrapped, skip_render_check=True)
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env)


def test_pusher_object_is_out_of_the_task():
    env = Reacher7DoFEnv()
    model = env.model
    for body in ("object", "goal"):
        geoms = np.flatnonzero(model.geom_bodyid == model.body(body).id)
        assert np.all(model.geom_contype[geoms] == 0) and np.all(model.geom_conaffinity[geoms] == 0)
    env.reset(seed=0)
    # the target marker sits on the target
    assert np.allclose(env.data.xpos[model.body("goal").id], env.goal)
    clone = pickle.loads(pickle.dumps(Reacher7DoFEnv(distance_threshold=0.02)))
    assert clone.distance_threshold == 0.02
    with pytest.raises(ValueError, match="distance_threshold"):
        Reacher7DoFEnv(distance_threshold=0.0)
    with pytest.raises(ValueError, match="frame_skip"):
        Reacher7DoFEnv(frame_skip=0)


def test_fetch_reach_v4_works():
    """FetchReach-v4 builds and steps (gymnasium-robotics 1.4.2 needs mujoco < 3.12, see setup.cfg)."""
    version = tuple(int(part) for part in mujoco.__version__.split(".")[:2])
    assert version < (3, 12), (
        f"mujoco {mujoco.__version__}: gymnasium-robotics 1.4.2's Fetch envs fail on mujoco >= 3.12 "
        "(joint-type enum vs numpy int assertion in mujoco_utils.set_joint_qpos); install mujoco<3.12."
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make("FetchReach-v4")
        gym_check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs["observation"].shape == (10,) and obs["desired_goal"].shape == (3,)
    for _ in range(3):
        obs, reward, *_, info = env.step(env.action_space.sample())
        assert reward in (-1.0, 0.0) and "is_success" in info
    # Fetch already follows the -1/0 convention, vectorised, as VESAC checks it through a VecEnv
    vec_env = DummyVecEnv([lambda: env])
    goals = np.stack([obs["desired_goal"], obs["desired_goal"] + 1.0])
    rewards = vec_env.env_method("compute_reward", goals, np.stack([obs["desired_goal"]] * 2), [{}, {}], indices=[0])[0]
    assert np.array_equal(rewards, [0.0, -1.0])
