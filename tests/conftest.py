"""Shared fixtures: single-threaded torch, a tiny numpy GoalEnv, a cheap maze, buffer helpers."""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_ve import VirtualExperienceReplayBuffer
from sb3_ve.envs import MinusOneRewardWrapper
from sb3_ve.envs.offscreen import headless_gl_backend

gym.register_envs(gymnasium_robotics)
th.set_num_threads(1)  # also for module-scoped fixtures, which are built before _single_torch_thread

MAZE_ID = "PointMaze_UMaze-v3"
#: episode-id offset of each env column of IdGoalEnv (ids of env j are j * ENV_ID_OFFSET + k)
ENV_ID_OFFSET = 1000
#: why the rendering tests skip where :func:`can_render` is False
NO_OFFSCREEN_GL = "no offscreen OpenGL (install EGL, e.g. Mesa's libegl1)"


@functools.cache
def can_render() -> bool:
    """Whether an offscreen OpenGL context can be made here (EGL on a headless Linux machine); tried once."""
    try:
        with headless_gl_backend():
            renderer = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8)
        renderer.close()
    except Exception:
        return False
    return True


@pytest.fixture(autouse=True)
def _single_torch_thread():
    """Keep torch on one thread (2-core CI machine, xdist friendly)."""
    previous = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(previous)


class IdGoalEnv(gym.Env):
    """
    Tiny goal env whose achieved goal ``[episode_id, t]`` tells which episode and step it comes from.

    * ``achieved_goal = [episode_id, t]`` after ``t`` steps (``t = 0`` at reset);
    * ``desired_goal = [episode_id, success_step]`` (``success_step = -1``: never reached);
    * sparse 1/0 reward (gymnasium-robotics convention) that only compares the *step* coordinate,
      ``1`` iff ``|ag[1] - dg[1]| < 0.5``, so goals taken from other episodes can be reached too.
      Vectorised over leading dimensions (or a scalar with ``scalar_reward=True``, a broken env);
    * the episode never terminates by itself; wrap it in :class:`MinusOneRewardWrapper` with
      ``terminate_on_success=True`` to end episodes at ``success_step``; a :class:`TimeLimit` of
      ``max_steps`` truncates it.

    Episode ids are ``env_id * ENV_ID_OFFSET + k`` for the k-th reset, so ids are unique across env columns.

    :param success_step: step at which the goal is reached, or None for never
    :param success_every: only episodes with ``k % success_every == 0`` have a reachable goal
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        env_id: int = 0,
        success_step: int | None = None,
        success_every: int = 1,
        scalar_reward: bool = False,
    ):
        box = spaces.Box(-1e6, 1e6, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.env_id = env_id
        self.success_step = success_step
        self.success_every = success_every
        self.scalar_reward = scalar_reward
        self.k = -1
        self.t = 0

    @property
    def episode_id(self) -> int:
        return self.env_id * ENV_ID_OFFSET + self.k

    def _goal_step(self) -> int:
        if self.success_step is None or self.k % self.success_every != 0:
            return -1
        return self.success_step

    def _obs(self) -> dict[str, np.ndarray]:
        ag = np.array([self.episode_id, self.t], dtype=np.float32)
        dg = np.array([self.episode_id, self._goal_step()], dtype=np.float32)
        return {"observation": ag.copy(), "achieved_goal": ag, "desired_goal": dg}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.k += 1
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        obs = self._obs()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], {}))
        return obs, reward, False, False, {}

    def compute_reward(self, achieved_goal, desired_goal, info):
        reached = np.abs(np.asarray(achieved_goal)[..., 1] - np.asarray(desired_goal)[..., 1]) < 0.5
        if self.scalar_reward:
            return float(np.all(reached))  # broken: one number for a whole batch
        return reached.astype(np.float64)


def make_id_env(max_steps: int = 10, terminate_on_success: bool = False, env_id: int = 0, **kwargs: Any) -> gym.Env:
    """IdGoalEnv in a TimeLimit and the -1/0 reward wrapper."""
    env = TimeLimit(IdGoalEnv(env_id=env_id, **kwargs), max_episode_steps=max_steps)
    return MinusOneRewardWrapper(env, terminate_on_success=terminate_on_success)


def make_id_vec_env(n_envs: int = 1, **kwargs: Any) -> DummyVecEnv:
    """DummyVecEnv of ``n_envs`` IdGoalEnvs with distinct episode ids per column."""
    vec_env = DummyVecEnv([lambda i=i: make_id_env(env_id=i, **kwargs) for i in range(n_envs)])
    vec_env.seed(0)
    vec_env.action_space.seed(0)
    return vec_env


def make_maze_vec_env(max_episode_steps: int = 30, n_envs: int = 1, **wrapper_kwargs: Any) -> DummyVecEnv:
    """DummyVecEnv of the -1/0 PointMaze_UMaze (float64 observations, vectorised compute_reward)."""
    vec_env = DummyVecEnv(
        [lambda: MinusOneRewardWrapper(gym.make(MAZE_ID, max_episode_steps=max_episode_steps), **wrapper_kwargs)] * n_envs
    )
    vec_env.seed(0)
    vec_env.action_space.seed(0)
    return vec_env


def make_buffer(vec_env: VecEnv, buffer_size: int = 1000, buffer_class: type = VirtualExperienceReplayBuffer, **kwargs: Any):
    """A replay buffer (VE by default) for ``vec_env`` on the CPU."""
    return buffer_class(
        buffer_size,
        vec_env.observation_space,
        vec_env.action_space,
        env=vec_env,
        device="cpu",
        n_envs=vec_env.num_envs,
        **kwargs,
    )


def collect(buffers: Any | Sequence[Any], vec_env: VecEnv, n_steps: int) -> None:
    """
    Step ``vec_env`` with random actions and add every transition to each buffer.

    Mirrors ``OffPolicyAlgorithm._store_transition``: on ``done`` the next observation is the
    ``terminal_observation`` of the info dict.
    """
    if not isinstance(buffers, (list, tuple)):
        buffers = [buffers]
    obs = vec_env.reset()
    for _ in range(n_steps):
        action = np.stack([vec_env.action_space.sample() for _ in range(vec_env.num_envs)])
        new_obs, rewards, dones, infos = vec_env.step(action)
        next_obs = {key: value.copy() for key, value in new_obs.items()}
        for i, done in enumerate(dones):
            if done:
                for key in next_obs:
                    next_obs[key][i] = infos[i]["terminal_observation"][key]
        for buffer in buffers:
            buffer.add(obs, next_obs, action, rewards, dones, infos)
        obs = new_obs


@pytest.fixture
def id_vec_env() -> Callable[..., DummyVecEnv]:
    """Factory: ``id_vec_env(n_envs=1, max_steps=10, terminate_on_success=False, success_step=None, ...)``."""
    return make_id_vec_env


@pytest.fixture
def maze_vec_env() -> Callable[..., DummyVecEnv]:
    """Factory: ``maze_vec_env(max_episode_steps=30, n_envs=1, **wrapper_kwargs)``."""
    return make_maze_vec_env


@pytest.fixture
def filled_id_buffer(id_vec_env):
    """
    Factory: a VE buffer on IdGoalEnv filled with random-action transitions.

    ``filled_id_buffer(n_steps=75, max_steps=10, n_envs=1, env_kwargs=None, **buffer_kwargs)``
    returns ``(buffer, vec_env)``; with the defaults episodes 0..6 are finished and episode 7 is
    5 steps in (unfinished).
    """

    def factory(n_steps: int = 75, max_steps: int = 10, n_envs: int = 1, env_kwargs: dict | None = None, **buffer_kwargs):
        vec_env = id_vec_env(n_envs=n_envs, max_steps=max_steps, **(env_kwargs or {}))
        buffer = make_buffer(vec_env, **buffer_kwargs)
        collect(buffer, vec_env, n_steps)
        return buffer, vec_env

    return factory
