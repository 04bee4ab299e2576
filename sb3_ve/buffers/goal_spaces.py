"""
Goal spaces of the replay buffer: which observation keys hold the goals, their task-density features, and the
``compute_reward`` convention that relabeling relies on (one vectorised call per batch, as in SB3's
:class:`~stable_baselines3.her.HerReplayBuffer`), with the checks that name the fix when an env breaks it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_obs_shape, is_image_space
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

#: The goal keys of a goal-conditioned observation: relabeling writes an ``achieved_goal`` into ``desired_goal``
GOAL_KEYS = ("achieved_goal", "desired_goal")
#: Paired goal states of envs whose goals are images (e.g. ``sb3_ve/PixelPush-v0``): the buffer relabels
#: them together with the goal images, from the same source transition, and rewards are computed on them.
GOAL_STATE_KEYS = ("achieved_goal_state", "desired_goal_state")


def check_goal_observation_space(observation_space: spaces.Space, vector_goals: bool = True) -> spaces.Dict:
    """
    Check that an observation space is a goal-conditioned Dict space.

    The buffer takes what SB3's ``HerReplayBuffer`` takes: ``achieved_goal`` and ``desired_goal`` of
    any space (``Box`` of any shape, images, ``MultiBinary``, ``Discrete``, ``MultiDiscrete``) that
    the env's ``compute_reward`` works on, of equal shape. ``vector_goals=True`` also asks for the
    goals that ``compute_reward`` takes (:func:`reward_goal_keys`) to be vectors: VESAC's requirement
    (it plans subgoals in goal space), not the buffer's.

    :param observation_space: the space to check
    :param vector_goals: also require the reward goals to be a 1-D ``Box``: vector goals, or image
        goals with paired goal states (:data:`GOAL_STATE_KEYS`). The buffer passes False
    :return: the space, typed as a Dict
    :raises TypeError: if it is not a Dict space
    :raises ValueError: if ``achieved_goal`` / ``desired_goal`` are missing or differ in shape, if only
        one of the paired goal state keys exists, or (``vector_goals``) if the reward goals are not vectors
    """
    if not isinstance(observation_space, spaces.Dict):
        raise TypeError(
            f"VirtualExperienceReplayBuffer needs a goal-conditioned Dict observation space with keys "
            f"'observation', 'achieved_goal' and 'desired_goal', got {observation_space}. Use a "
            "gymnasium-robotics GoalEnv, or wrap your env so that it returns such a dict."
        )
    missing = [key for key in GOAL_KEYS if key not in observation_space.spaces]
    if missing:
        raise ValueError(
            f"The observation space is missing the key(s) {missing}; it has {list(observation_space.spaces)}. "
            "Goal relabeling replaces 'desired_goal' with an 'achieved_goal' of another step, so both must exist."
        )
    paired = [key for key in GOAL_STATE_KEYS if key in observation_space.spaces]
    if len(paired) == 1:
        raise ValueError(
            f"The observation space has {paired[0]!r} but not its pair: paired goal states need both {GOAL_STATE_KEYS}."
        )
    pairs = [GOAL_KEYS] + ([GOAL_STATE_KEYS] if paired else [])
    for achieved_key, desired_key in pairs:
        ag_shape = observation_space.spaces[achieved_key].shape
        dg_shape = observation_space.spaces[desired_key].shape
        if ag_shape != dg_shape:
            raise ValueError(
                f"{achieved_key!r} {ag_shape} and {desired_key!r} {dg_shape} must have the same shape: an achieved goal "
                "is used as a desired goal when relabeling."
            )
    reward_goal = observation_space.spaces[reward_goal_keys(observation_space)[1]]
    if vector_goals and (not isinstance(reward_goal, spaces.Box) or len(reward_goal.shape) != 1):
        raise ValueError(
            f"Vector goals are needed here, but 'desired_goal' is {reward_goal}. For image goals, also return the "
            f"paired low-dimensional goal states under the keys {GOAL_STATE_KEYS}: the buffer relabels them with the "
            "images and computes rewards on them, see sb3_ve/PixelPush-v0. (VirtualExperienceReplayBuffer alone takes "
            "any goal space that HerReplayBuffer takes, with any SB3 off-policy algorithm.)"
        )
    return observation_space


def reward_goal_keys(observation_space: spaces.Dict) -> tuple[str, str]:
    """
    The observation keys whose values ``compute_reward(achieved, desired, info)`` takes.

    :param observation_space: goal-conditioned Dict observation space
    :return: :data:`GOAL_STATE_KEYS` where the space has them (image goals with paired states),
        else ``("achieved_goal", "desired_goal")``
    """
    return GOAL_STATE_KEYS if GOAL_STATE_KEYS[0] in observation_space.spaces else GOAL_KEYS


def sample_stored_goals(goal_space: spaces.Space, n: int) -> np.ndarray:
    """
    ``n`` random goals of ``goal_space`` in the layout the buffer stores (and passes to
    ``compute_reward``): shape ``(n, *get_obs_shape(goal_space))`` in the space's dtype, i.e.
    ``(n, 1)`` integers for ``Discrete`` goals.

    :param goal_space: the goal space
    :param n: number of goals
    :return: the goals
    """
    shape = get_obs_shape(goal_space)
    goals = np.array([goal_space.sample() for _ in range(n)])
    return goals.reshape((n, *shape)).astype(goal_space.dtype)  # type: ignore[arg-type]


def env_compute_reward(
    env: VecEnv, achieved_goal: np.ndarray, desired_goal: np.ndarray, infos: list[dict[str, Any]] | None = None
) -> np.ndarray:
    """
    Rewards of a batch of goals from the first env's vectorised ``compute_reward``.

    The goals are passed as the buffer stores them (``(batch, *goal_shape)``, the goal space's
    dtype), as ``HerReplayBuffer`` does. As in HerReplayBuffer, all envs of the VecEnv are assumed to
    share one reward function.

    :param env: the (vectorised) env
    :param achieved_goal: (batch, ...) achieved goals
    :param desired_goal: (batch, ...) desired goals
    :param infos: one info dict per row (empty dicts if None)
    :return: float32 rewards, (batch,) for a vectorised ``compute_reward`` (a (batch, 1) result is
        flattened)
    """
    if infos is None:
        infos = [{} for _ in range(len(achieved_goal))]
    rewards = np.asarray(
        env.env_method("compute_reward", achieved_goal, desired_goal, infos, indices=[0])[0], dtype=np.float32
    )
    if rewards.shape == (len(achieved_goal), 1):
        rewards = rewards.reshape(-1)
    return rewards


def _compute_reward_hint(goals: np.ndarray) -> str:
    return (
        "VirtualExperienceReplayBuffer, like HerReplayBuffer, calls env.compute_reward(achieved_goal, desired_goal, infos) "
        f"once per batch with the goals as the buffer stores them (here arrays of shape {goals.shape} and dtype "
        f"{goals.dtype}) and a list of info dicts, and needs an array of shape (batch,) back, as gymnasium-robotics "
        "envs do (e.g. np.linalg.norm(a - d, axis=-1) instead of np.linalg.norm(a - d))."
    )


def checked_compute_reward(
    env: VecEnv, achieved_goal: np.ndarray, desired_goal: np.ndarray, infos: list[dict[str, Any]] | None = None
) -> np.ndarray:
    """
    :func:`env_compute_reward`, checked: one reward per row, and an error that says what
    ``compute_reward`` is given and must return.

    :param env: the (vectorised) env
    :param achieved_goal: (batch, ...) achieved goals, as stored
    :param desired_goal: (batch, ...) desired goals, as stored
    :param infos: one info dict per row (empty dicts if None)
    :return: (batch,) float32 rewards
    :raises ValueError: if ``compute_reward`` raises or does not return shape (batch,)
    """
    batch = len(achieved_goal)
    if batch == 0:  # no relabeled rows (e.g. a tiny batch): nothing to ask the env
        return np.zeros(0, dtype=np.float32)
    try:
        rewards = env_compute_reward(env, achieved_goal, desired_goal, infos)
    except Exception as error:
        raise ValueError(
            f"compute_reward failed on a batch of {batch} goals ({error!r}). {_compute_reward_hint(achieved_goal)}"
        ) from error
    if rewards.shape != (batch,):
        hint = _compute_reward_hint(achieved_goal)
        raise ValueError(f"compute_reward returned shape {rewards.shape} for a batch of {batch} goals. {hint}")
    return rewards


def check_vectorised_compute_reward(env: VecEnv, observation_space: spaces.Dict, allow_unready_env: bool = False) -> bool:
    """
    Check that ``env.compute_reward`` accepts batches of goals and returns one reward per row.

    The batch holds random goals of the goal space in the buffer's layout (:func:`sample_stored_goals`).

    :param env: the (vectorised) training environment
    :param observation_space: its goal-conditioned observation space
    :param allow_unready_env: where ``compute_reward`` *raises* on the random goals, return False
        instead of raising: some envs compute rewards only after their first reset (SB3's
        ``BitFlippingEnv``), which SB3 does in ``learn``. The buffer passes True (for in-process
        VecEnvs only: a ``SubprocVecEnv`` worker dies on the exception), and checks the rewards of
        every batch it relabels (:func:`checked_compute_reward`); a wrong shape still raises here
    :return: True if the check ran, False if it was left to the first batch (``allow_unready_env``)
    :raises ValueError: if ``compute_reward`` fails on a batch or does not return shape (batch,)
    """
    goal_space = observation_space.spaces[reward_goal_keys(observation_space)[1]]
    batch = 3
    achieved, desired = sample_stored_goals(goal_space, batch), sample_stored_goals(goal_space, batch)
    if allow_unready_env:
        try:
            env_compute_reward(env, achieved, desired)
        except Exception:
            return False
    checked_compute_reward(env, achieved, desired)
    return True


def flat_goal_features(goals: np.ndarray) -> np.ndarray:
    """
    The default goal features of the task density: each goal flattened to float32.

    That is the goal vector for ``Box`` goals (of any shape, flattened), the bits as 0/1 for
    ``MultiBinary``, one float per component for ``MultiDiscrete`` and the *index* as one float for
    ``Discrete`` goals (stored as ``(n, 1)`` integers; for one-hot features pass a
    ``goal_feature_fn``). Images have none (see :func:`has_flat_goal_features`).

    :param goals: (n, ...) goals as the buffer stores them
    :return: (n, d) float32 features
    """
    goals = np.asarray(goals)
    return goals.reshape(len(goals), int(np.prod(goals.shape[1:]))).astype(np.float32)


def has_flat_goal_features(goal_space: spaces.Space) -> bool:
    """
    Whether :func:`flat_goal_features` gives the density usable features of ``goal_space``.

    :param goal_space: the space of the goals that rewards are computed on
    :return: True for ``Box`` (except images in SB3's sense: uint8, 3-D, bounds 0-255),
        ``MultiBinary``, ``Discrete`` and ``MultiDiscrete``
    """
    if isinstance(goal_space, spaces.Box):
        return not is_image_space(goal_space, check_channels=False)
    return isinstance(goal_space, (spaces.MultiBinary, spaces.Discrete, spaces.MultiDiscrete))


def vec_env_id(env: VecEnv | None) -> str | None:
    """
    The registered id (``env.spec.id``) of the first env of a VecEnv.

    :param env: the VecEnv (or None)
    :return: the id, or None where the env has no spec (an env made without ``gym.make``) or no env is given
    """
    if env is None:
        return None
    try:
        spec = env.get_attr("spec", indices=[0])[0]
    except AttributeError:
        return None
    return getattr(spec, "id", None)


def probe_compute_reward(env: VecEnv, observation_space: spaces.Dict) -> None:
    """
    Check ``compute_reward`` on random goals now where that is harmless: in-process VecEnvs
    (``DummyVecEnv``, possibly wrapped). A ``SubprocVecEnv`` worker dies when ``compute_reward``
    raises (e.g. SB3's ``BitFlippingEnv`` before its first reset), so there the check waits for the
    first relabeled batch, as for an in-process env whose ``compute_reward`` raised here
    (:func:`checked_compute_reward` checks every batch).

    :param env: the (vectorised) training environment
    :param observation_space: its goal-conditioned observation space
    :raises ValueError: if ``compute_reward`` returns a wrong shape
    """
    base = env
    while isinstance(base, VecEnvWrapper):
        base = base.venv
    if isinstance(base, DummyVecEnv):
        check_vectorised_compute_reward(env, observation_space, allow_unready_env=True)
