"""
VESAC's subgoal candidates from the replay buffer (paper §4.2, Eq. 8): states of finished episodes, drawn uniformly
or along the trajectories of a sampled batch's rows, and the hindsight subgoals of travelled paths.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecNormalize

from sb3_ve.buffers import ACTUAL, REAL, VIRTUAL, BatchSources, VirtualExperienceReplayBuffer

#: Trajectory subgoal candidates per row (:func:`trajectory_subgoal_candidates`)
N_TRAJECTORY_CANDIDATES = 2


def sample_states(buffer: VirtualExperienceReplayBuffer, n: int, env: VecNormalize | None = None) -> dict[str, th.Tensor]:
    """
    Uniformly sample ``n`` states from finished episodes (candidate subgoals of VESAC, Eq. 8).

    A state is the ``observation`` and ``achieved_goal`` of a stored ``next_observation``
    (normalized like sampled observations when ``env`` is a VecNormalize).

    :param buffer: the replay buffer
    :param n: number of states
    :param env: Associated VecNormalize, if any
    :return: dict with ``observation`` and ``achieved_goal`` tensors of shape (n, ...)
    """
    flat = np.random.choice(buffer.valid_indices(), size=n, replace=True)
    batch_indices, env_indices = np.unravel_index(flat, buffer.ep_length.shape)
    return states_at(buffer, batch_indices, env_indices, env)


def states_at(
    buffer: VirtualExperienceReplayBuffer, batch_indices: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
) -> dict[str, th.Tensor]:
    """
    States (``observation``, ``achieved_goal`` of the next observation) of transitions, as tensors.

    :param buffer: the replay buffer
    :param batch_indices: buffer positions of the transitions
    :param env_indices: their env columns
    :param env: Associated VecNormalize, if any
    :return: dict with ``observation`` and ``achieved_goal`` tensors of shape (n, ...)
    """
    # every key is normalized (VecNormalize expects all of them), two are returned
    states = {key: buffer.next_observations[key][batch_indices, env_indices] for key in buffer.next_observations}
    states = buffer._normalize_obs(states, env)  # type: ignore[assignment]
    return {key: buffer.to_torch(states[key]) for key in ("observation", "achieved_goal")}


def trajectory_subgoal_candidates(
    buffer: VirtualExperienceReplayBuffer, sources: BatchSources, n_subgoals: int = 1, env: VecNormalize | None = None
) -> tuple[dict[str, th.Tensor], np.ndarray]:
    """
    Subgoal candidates from the trajectories of a batch's rows (the authors' candidates, §4.2, Eq. 8).

    Each row gets :data:`N_TRAJECTORY_CANDIDATES` candidate *sequences* of ``n_subgoals`` states,
    each sequence ordered along its trajectory (k sorted uniform steps of an interval):

    * **actual rows** (a goal achieved later in the row's own episode): one sequence of steps
      between the row's step ``t`` and its goal's step, i.e. states on the path actually travelled
      from s toward g. The authors draw two uniform steps in [t, end], the later one the goal and the
      earlier one the candidate; given the goal this is the same uniform draw in [t, goal's step];
    * **real rows** (the episode's own goal): one sequence of steps between ``t`` and the end of the
      episode (the hindsight path toward the episode's goal);
    * **virtual rows** (a goal from another episode): one sequence of uniform steps of the row's own
      episode and one of the goal's episode (the authors' two trajectory candidates).

    A state is the ``next_observation`` (``observation`` and ``achieved_goal``) of the drawn step,
    as in :func:`sample_states`. Slots a row does not use are marked invalid.

    :param buffer: the replay buffer
    :param sources: the batch's :class:`~sb3_ve.buffers.BatchSources` (from
        :meth:`~sb3_ve.buffers.VirtualExperienceReplayBuffer.sample_with_sources`), or a subset of its rows
    :param n_subgoals: k, the length of each sequence
    :param env: Associated VecNormalize, if any
    :return: states ``{"observation": (n, C, k, ...), "achieved_goal": (n, C, k, ...)}`` with C =
        :data:`N_TRAJECTORY_CANDIDATES`, and a boolean mask (n, C) of the valid candidates
    """
    n = len(sources.batch_indices)
    row_start = buffer.ep_start[sources.batch_indices, sources.env_indices]
    row_length = buffer.ep_length[sources.batch_indices, sources.env_indices]
    row_step = (sources.batch_indices - row_start) % buffer.buffer_size
    is_goal_row = sources.kind != REAL
    goal_batch = np.where(is_goal_row, sources.goal_batch, sources.batch_indices)
    goal_env = np.where(is_goal_row, sources.goal_env, sources.env_indices)
    goal_start = buffer.ep_start[goal_batch, goal_env]
    goal_length = buffer.ep_length[goal_batch, goal_env]
    goal_step = (goal_batch - goal_start) % buffer.buffer_size

    # per row and slot: episode (start, env column) and the in-episode interval [low, high]
    start = np.stack([row_start, np.where(sources.kind == VIRTUAL, goal_start, row_start)], axis=1)
    env_col = np.stack([sources.env_indices, np.where(sources.kind == VIRTUAL, goal_env, sources.env_indices)], axis=1)
    low = np.zeros((n, N_TRAJECTORY_CANDIDATES), dtype=np.int64)
    high = np.stack([row_length - 1, goal_length - 1], axis=1).astype(np.int64)
    actual = sources.kind == ACTUAL
    low[actual, 0] = np.minimum(row_step, goal_step)[actual]
    high[actual, 0] = np.maximum(row_step, goal_step)[actual]
    real = sources.kind == REAL
    low[real, 0] = row_step[real]
    valid = np.zeros((n, N_TRAJECTORY_CANDIDATES), dtype=bool)
    valid[:, 0] = True
    valid[:, 1] = sources.kind == VIRTUAL

    steps = low[..., None] + np.floor(
        np.random.random_sample((n, N_TRAJECTORY_CANDIDATES, n_subgoals)) * (high - low + 1)[..., None]
    )
    steps = np.sort(steps.astype(np.int64), axis=-1)
    positions = (start[..., None] + steps) % buffer.buffer_size
    columns = np.broadcast_to(env_col[..., None], positions.shape)
    states = states_at(buffer, positions.reshape(-1), columns.reshape(-1), env)
    shape = (n, N_TRAJECTORY_CANDIDATES, n_subgoals)
    return {key: value.reshape(*shape, *value.shape[1:]) for key, value in states.items()}, valid


def hindsight_subgoals(
    buffer: VirtualExperienceReplayBuffer, sources: BatchSources, n_subgoals: int = 1, env: VecNormalize | None = None
) -> tuple[dict[str, th.Tensor], np.ndarray]:
    """
    The states that split the travelled path from each actual row's state to its goal into ``n_subgoals + 1``
    equal stretches of time (the temporal midpoint for k = 1), for hindsight subgoal regression.

    An actual (HER) row at step t whose goal is the achieved goal after step j (j >= t, same episode)
    gets the next observations of steps ``t + round(i * (j - t) / (k + 1))``, i = 1..k: states that the
    episode actually went through on its way from s to g, whatever the walls. Other rows (real and
    virtual: no travelled path leads from s to their goal) are masked out.

    :param buffer: the replay buffer
    :param sources: the batch's :class:`~sb3_ve.buffers.BatchSources` (from
        :meth:`~sb3_ve.buffers.VirtualExperienceReplayBuffer.sample_with_sources`), or a subset of its rows
    :param n_subgoals: k
    :param env: Associated VecNormalize, if any
    :return: states ``{"observation": (n, k, ...), "achieved_goal": (n, k, ...)}`` and a boolean mask (n,) of
        the rows that have them (the actual rows)
    """
    n = len(sources.batch_indices)
    actual = sources.kind == ACTUAL
    row_start = buffer.ep_start[sources.batch_indices, sources.env_indices]
    row_step = (sources.batch_indices - row_start) % buffer.buffer_size
    goal_batch = np.where(actual, sources.goal_batch, sources.batch_indices)
    goal_step = (goal_batch - row_start) % buffer.buffer_size
    fractions = np.arange(1, n_subgoals + 1) / (n_subgoals + 1)
    steps = row_step[:, None] + np.rint(fractions[None] * (goal_step - row_step)[:, None]).astype(np.int64)
    positions = (row_start[:, None] + steps) % buffer.buffer_size
    columns = np.broadcast_to(sources.env_indices[:, None], positions.shape)
    states = states_at(buffer, positions.reshape(-1), columns.reshape(-1), env)
    return {key: value.reshape(n, n_subgoals, *value.shape[1:]) for key, value in states.items()}, actual
