"""
Relabeling a row with a new goal (HER's actual goals, Eq. 4, and virtual goals, Eq. 5): its new desired goal,
its reward and its terminal flag.

**Rewards** of every relabeled row are recomputed with the env's vectorised
``compute_reward(next_achieved_goal, new_goal, infos)``, on the goals as stored: the new state depends on
s_t and a_t, so r_t = reward(next_achieved_goal, new goal).

**Image goals** (paired goal representations): when the observation space also has
``achieved_goal_state`` and ``desired_goal_state`` (:data:`~sb3_ve.buffers.goal_spaces.GOAL_STATE_KEYS`), a
relabeled row takes both the goal image and the goal state from the same source transition, rewards are
``compute_reward(next_achieved_goal_state, new_goal_state, infos)``, and the task density is fitted on the
goal states. The policy must not read the state keys (VESAC's image extractor ignores them).

**Terminal flags of relabeled rows** (``relabel_dones``): a stored termination belongs to the goal the
episode was collected with.

* ``"keep"`` (default, HerReplayBuffer's behaviour): relabeled rows keep the stored flags (timeouts
  removed when ``handle_timeout_termination``). This is exact for envs that never terminate on success,
  such as gymnasium-robotics mazes with ``continuing_task=True`` and Fetch. If a relabeled row carries a
  real termination, the buffer warns once, since the flag then describes the old goal.
* ``"success"`` (the authors' code): a relabeled row is terminal iff its new goal is reached at
  ``s_{t+1}``, i.e. iff ``compute_reward(next_ag, g) == compute_reward(g, g)``. Use it with envs that end
  episodes on success.

Real rows always keep their stored flags.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.her.goal_selection_strategy import GoalSelectionStrategy
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_ve.buffers.goal_spaces import GOAL_KEYS, GOAL_STATE_KEYS, checked_compute_reward

RELABEL_DONES = ("keep", "success")
#: ``(next_achieved, goals, batch_indices, env_indices, stored_terminal) -> (rewards, terminal)`` of relabeled
#: transitions (the buffer's, with its ``relabel_dones``)
RelabeledRewards = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def actual_goal_sources(
    buffer: HerReplayBuffer, batch_indices: np.ndarray, env_indices: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """
    Where HER's actual goals (Eq. 4) of the rows come from: HerReplayBuffer._sample_goals's draw
    (same strategies, same random stream), returning the source transitions instead of the goals,
    so that paired goal images and states are taken from the same step.

    :param buffer: the replay buffer
    :param batch_indices: buffer positions of the rows
    :param env_indices: their env columns
    :return: buffer positions and env columns of the goal transitions
    """
    batch_ep_start = buffer.ep_start[batch_indices, env_indices]
    batch_ep_length = buffer.ep_length[batch_indices, env_indices]
    if buffer.goal_selection_strategy == GoalSelectionStrategy.FINAL:
        in_episode = batch_ep_length - 1
    elif buffer.goal_selection_strategy == GoalSelectionStrategy.FUTURE:
        current = (batch_indices - batch_ep_start) % buffer.buffer_size
        in_episode = np.random.randint(current, batch_ep_length)
    elif buffer.goal_selection_strategy == GoalSelectionStrategy.EPISODE:
        in_episode = np.random.randint(0, batch_ep_length)
    else:
        raise ValueError(f"Strategy {buffer.goal_selection_strategy} for sampling goals not supported!")
    return (in_episode + batch_ep_start) % buffer.buffer_size, env_indices


def infos_at(buffer: HerReplayBuffer, batch_indices: np.ndarray, env_indices: np.ndarray) -> list[dict[str, Any]]:
    """
    The stored info dicts of transitions (copies) with ``copy_info_dict``, else empty ones.

    :param buffer: the replay buffer
    :param batch_indices: buffer positions of the transitions
    :param env_indices: their env columns
    :return: one info dict per transition
    """
    if buffer.copy_info_dict:
        return list(copy.deepcopy(buffer.infos[batch_indices, env_indices]))
    return [{} for _ in range(len(batch_indices))]


def new_goals(
    buffer: HerReplayBuffer, goal_batch: np.ndarray, goal_env: np.ndarray, paired_goals: bool
) -> dict[str, np.ndarray]:
    """
    The new goals of relabeled rows: the next achieved goals of their source transitions.

    :param buffer: the replay buffer
    :param goal_batch: buffer positions of the source transitions
    :param goal_env: their env columns
    :param paired_goals: also take the goal states (image goals with paired goal states)
    :return: desired-goal key -> new goals
    """
    pairs = [GOAL_KEYS] + ([GOAL_STATE_KEYS] if paired_goals else [])
    return {desired_key: buffer.next_observations[achieved_key][goal_batch, goal_env] for achieved_key, desired_key in pairs}


def relabeled_rewards(
    env: VecEnv,
    next_achieved: np.ndarray,
    goals: np.ndarray,
    infos: list[dict[str, Any]],
    stored_terminal: np.ndarray,
    relabel_dones: str,
) -> tuple[np.ndarray, np.ndarray]:
    """
    Rewards ``compute_reward(next_achieved, goals, infos)`` of relabeled transitions and their terminal flags.

    :param env: the VecEnv whose ``compute_reward`` is used
    :param next_achieved: (n, ...) achieved goals after the transitions
    :param goals: (n, ...) new goals
    :param infos: one info dict per transition
    :param stored_terminal: (n,) stored dones without timeouts
    :param relabel_dones: ``"keep"`` (the flags are ``stored_terminal``) or ``"success"`` (reaching the goal)
    :return: rewards and terminal flags (float32), one per transition
    """
    if relabel_dones == "success":
        # One call: rewards of (s', g) and the reward of a reached goal (g, g).
        achieved_and_goals, goals_twice = np.concatenate([next_achieved, goals]), np.concatenate([goals, goals])
        both = checked_compute_reward(env, achieved_and_goals, goals_twice, infos + infos)
        rewards, success_rewards = np.split(both, [len(goals)])
        return rewards, (rewards == success_rewards).astype(np.float32)
    return checked_compute_reward(env, next_achieved, goals, infos), stored_terminal


def relabeled_samples(
    buffer: HerReplayBuffer,
    batch_indices: np.ndarray,
    env_indices: np.ndarray,
    goals_by_key: dict[str, np.ndarray],
    reward_goal_keys: tuple[str, str],
    rewards_of: RelabeledRewards,
    env: VecNormalize | None = None,
) -> tuple[DictReplayBufferSamples, tuple[np.ndarray, np.ndarray]]:
    """
    Rows at ``(batch_indices, env_indices)`` with their desired goal(s) replaced by new ones (1-step rows).

    :param buffer: the replay buffer
    :param batch_indices: buffer positions of the rows
    :param env_indices: their env columns
    :param goals_by_key: desired-goal key -> the rows' new goals (:func:`new_goals`)
    :param reward_goal_keys: the (achieved, desired) keys that rewards are computed on
    :param rewards_of: the buffer's rewards and terminal flags of relabeled transitions
    :param env: associated VecNormalize, if any
    :return: the samples, and the (unnormalized) tasks (achieved goal of s, new goal) that rewards and task
        features are computed on
    """
    obs = {key: obs[batch_indices, env_indices, :] for key, obs in buffer.observations.items()}
    next_obs = {key: obs[batch_indices, env_indices, :] for key, obs in buffer.next_observations.items()}
    obs.update(goals_by_key)
    next_obs.update(goals_by_key)
    achieved_key, desired_key = reward_goal_keys
    obs_ag, goals = obs[achieved_key], obs[desired_key]
    stored = buffer.dones[batch_indices, env_indices] * (1 - buffer.timeouts[batch_indices, env_indices])
    rewards, dones = rewards_of(next_obs[achieved_key], goals, batch_indices, env_indices, stored)
    obs = buffer._normalize_obs(obs, env)  # type: ignore[assignment]
    next_obs = buffer._normalize_obs(next_obs, env)  # type: ignore[assignment]
    samples = DictReplayBufferSamples(
        observations={key: buffer.to_torch(value) for key, value in obs.items()},
        actions=buffer.to_torch(buffer.actions[batch_indices, env_indices]),
        next_observations={key: buffer.to_torch(value) for key, value in next_obs.items()},
        dones=buffer.to_torch(dones).reshape(-1, 1),
        rewards=buffer.to_torch(buffer._normalize_reward(rewards.reshape(-1, 1), env)),  # type: ignore[arg-type]
    )
    return samples, (obs_ag, goals)
