"""
n-step returns of the replay buffer's rows (``n_steps > 1``).

SB3's convention (``replay_buffer_kwargs={"n_steps": n, "gamma": gamma}``, as for
:class:`~stable_baselines3.common.buffers.NStepReplayBuffer`, which takes no Dict observations):
every row ``(s_t, a_t, g)`` gets the return

.. math:: R_t = \\sum_{k=0}^{m-1} \\gamma^k r_{t+k}(g), \\qquad m \\le n,

over the next ``m`` steps of its own episode, each reward for the row's goal (the stored rewards for
real rows, ``compute_reward(next_achieved_goal_{t+k}, g)`` for relabeled ones), the
``next_observations`` of step ``t + m - 1`` with the row's goal, and ``discounts = gamma^m`` for the
bootstrap (read by SB3's SAC and TD3 and by VESAC). The window ends early at the episode's end and
after a terminal step (a stored termination; for relabeled rows with ``relabel_dones="success"``, the
step that reaches ``g``). Like SB3's n-step buffer it bootstraps from the behaviour policy's next
``n - 1`` actions without correction (biased toward the data's returns off-policy). ``n_steps=1``
samples exactly the 1-step rows (and ``discounts`` None).
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_ve.buffers.relabeling import RelabeledRewards


def n_step_window(
    buffer: HerReplayBuffer, batch_indices: np.ndarray, env_indices: np.ndarray, n_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """
    The next ``n_steps`` transitions of each row's episode.

    :param buffer: the replay buffer
    :param batch_indices: rows' buffer positions (of finished episodes)
    :param env_indices: rows' env indices
    :param n_steps: n
    :return: ``indices`` (B, n_steps), the buffer positions of steps t, ..., t + n - 1 (modulo the
        capacity), and ``inside`` (B, n_steps), False for the steps past the episode's end
    """
    offsets = np.arange(n_steps)
    step_in_episode = (batch_indices - buffer.ep_start[batch_indices, env_indices]) % buffer.buffer_size
    steps_left = buffer.ep_length[batch_indices, env_indices] - step_in_episode  # >= 1
    indices = (batch_indices[:, None] + offsets[None, :]) % buffer.buffer_size
    return indices, offsets[None, :] < steps_left[:, None]


def n_step_return(
    rewards: np.ndarray, terminal: np.ndarray, inside: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Discounted return of each row over its window, ending at the window's end or after its first terminal step.

    :param rewards: (B, n) per-step rewards (normalized where a VecNormalize is given)
    :param terminal: (B, n) per-step terminal flags (timeouts excluded)
    :param inside: (B, n) steps inside the episode
    :param gamma: discount
    :return: returns (B,), the index of each row's last used step (B,), its terminal flag (B,), and the
        bootstrap discounts gamma^m (B,)
    """
    terminal = terminal.astype(bool) & inside
    after_terminal = (np.cumsum(terminal, axis=1) - terminal) > 0
    used = inside & ~after_terminal
    n_used = used.sum(axis=1)  # >= 1: step t is always inside
    powers = gamma ** np.arange(rewards.shape[1], dtype=np.float64)
    returns = (rewards * powers[None, :] * used).sum(axis=1)
    last = n_used - 1
    done = terminal[np.arange(len(last)), last].astype(np.float32)
    return returns.astype(np.float32), last, done, (gamma**n_used).astype(np.float32)


def n_step_samples(
    buffer: HerReplayBuffer,
    batch_indices: np.ndarray,
    env_indices: np.ndarray,
    obs: dict[str, np.ndarray],
    next_obs: dict[str, np.ndarray],
    returns: np.ndarray,
    done: np.ndarray,
    discounts: np.ndarray,
    env: VecNormalize | None = None,
) -> DictReplayBufferSamples:
    """
    n-step rows as tensors: normalized observations, the rows' actions, returns, terminal flags and discounts.

    :param buffer: the replay buffer
    :param batch_indices: rows' buffer positions
    :param env_indices: rows' env indices
    :param obs: the rows' observations s_t (with their goal)
    :param next_obs: the observations after each row's last used step (with the row's goal)
    :param returns: (B,) n-step returns
    :param done: (B,) terminal flags of the last used steps
    :param discounts: (B,) bootstrap discounts gamma^m
    :param env: associated VecNormalize, if any
    :return: the samples
    """
    obs_n = buffer._normalize_obs(obs, env)
    next_obs_n = buffer._normalize_obs(next_obs, env)
    return DictReplayBufferSamples(
        observations={key: buffer.to_torch(value) for key, value in obs_n.items()},  # type: ignore[union-attr]
        actions=buffer.to_torch(buffer.actions[batch_indices, env_indices]),
        next_observations={key: buffer.to_torch(value) for key, value in next_obs_n.items()},  # type: ignore[union-attr]
        dones=buffer.to_torch(done).reshape(-1, 1),
        rewards=buffer.to_torch(returns).reshape(-1, 1),
        discounts=buffer.to_torch(discounts).reshape(-1, 1),
    )


def real_n_step(
    buffer: HerReplayBuffer,
    batch_indices: np.ndarray,
    env_indices: np.ndarray,
    n_steps: int,
    gamma: float,
    env: VecNormalize | None = None,
) -> DictReplayBufferSamples:
    """
    Real rows with n-step returns of the stored rewards (their own goal) and stored terminal flags.

    :param buffer: the replay buffer
    :param batch_indices: rows' buffer positions
    :param env_indices: rows' env indices
    :param n_steps: n
    :param gamma: discount
    :param env: associated VecNormalize, if any
    :return: the samples
    """
    indices, inside = n_step_window(buffer, batch_indices, env_indices, n_steps)
    envs = env_indices[:, None]
    rewards = buffer._normalize_reward(buffer.rewards[indices, envs], env)
    terminal = buffer.dones[indices, envs] * (1 - buffer.timeouts[indices, envs])
    returns, last, done, discounts = n_step_return(rewards, terminal, inside, gamma)
    last_indices = indices[np.arange(len(last)), last]
    obs = {key: array[batch_indices, env_indices] for key, array in buffer.observations.items()}
    next_obs = {key: array[last_indices, env_indices] for key, array in buffer.next_observations.items()}
    return n_step_samples(buffer, batch_indices, env_indices, obs, next_obs, returns, done, discounts, env)


def relabeled_n_step(
    buffer: HerReplayBuffer,
    batch_indices: np.ndarray,
    env_indices: np.ndarray,
    new_goals: dict[str, np.ndarray],
    reward_goal_keys: tuple[str, str],
    relabeled_rewards: RelabeledRewards,
    n_steps: int,
    gamma: float,
    env: VecNormalize | None = None,
) -> tuple[DictReplayBufferSamples, tuple[np.ndarray, np.ndarray]]:
    """
    Relabeled rows with n-step returns: rewards of the new goal along the row's own episode.

    :param buffer: the replay buffer
    :param batch_indices: rows' buffer positions
    :param env_indices: rows' env indices
    :param new_goals: desired-goal key -> the rows' new goals (also the goal states for image goals)
    :param reward_goal_keys: the (achieved, desired) keys that rewards are computed on
    :param relabeled_rewards: the buffer's rewards and terminal flags of relabeled steps
        (:data:`~sb3_ve.buffers.relabeling.RelabeledRewards`)
    :param n_steps: n
    :param gamma: discount
    :param env: associated VecNormalize, if any
    :return: the samples, and the (unnormalized) tasks (achieved goal of s, new goal)
    """
    indices, inside = n_step_window(buffer, batch_indices, env_indices, n_steps)
    n = len(indices)
    flat, envs = indices.reshape(-1), np.repeat(env_indices, n_steps)
    obs = {key: array[batch_indices, env_indices] for key, array in buffer.observations.items()}
    obs.update(new_goals)
    achieved_key, desired_key = reward_goal_keys
    goals = new_goals[desired_key]
    # the steps past the episode's end belong to another episode: their flags do not count
    stored = buffer.dones[flat, envs] * (1 - buffer.timeouts[flat, envs]) * inside.reshape(-1)
    step_rewards, terminal = relabeled_rewards(
        buffer.next_observations[achieved_key][flat, envs], np.repeat(goals, n_steps, axis=0), flat, envs, stored
    )
    terminal = terminal.reshape(n, n_steps)
    rewards = buffer._normalize_reward(step_rewards.reshape(n, n_steps).astype(np.float32), env)
    returns, last, done, discounts = n_step_return(rewards, terminal, inside, gamma)
    last_indices = indices[np.arange(n), last]
    next_obs = {key: array[last_indices, env_indices] for key, array in buffer.next_observations.items()}
    next_obs.update(new_goals)
    samples = n_step_samples(buffer, batch_indices, env_indices, obs, next_obs, returns, done, discounts, env)
    return samples, (obs[achieved_key], goals)
