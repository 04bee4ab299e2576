"""
Virtual goals (paper §4.1, Eq. 5, j != i): the goal of a virtual row is achieved in a *different*, finished
episode anywhere in the buffer.

Candidates are the ``next_achieved_goal`` of uniformly drawn valid transitions (transitions of finished, not
overwritten episodes) of *other* episodes: a candidate that falls in the row's own episode is redrawn among the
other episodes. With the task-density curriculum (:class:`~sb3_ve.buffers.curriculum.TaskDensityCurriculum`,
``virtual_goal_selection="density"``) and a warmed-up flow, the first ``ceil(density_scored_fraction * n)`` rows
(a uniform subset: rows come in random order) each draw ``n_candidates`` candidates, score e(s, g) and keep one
uniformly among those inside ``(low * mean, high * mean)`` (App. A); a scored row with none in the band takes a
uniform candidate and is counted as a fallback. The other rows draw one candidate.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_ve.buffers.curriculum import TaskDensityCurriculum

# Rejection rounds for candidates that fell in their row's own episode, before the exact redraw.
_REJECTION_ROUNDS = 2


def sample_virtual_goal_sources(
    buffer: HerReplayBuffer,
    batch_indices: np.ndarray,
    env_indices: np.ndarray,
    valid_indices: np.ndarray,
    achieved_key: str,
    curriculum: TaskDensityCurriculum | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Source transitions of the virtual goals of the rows at ``(batch_indices, env_indices)``.

    :param buffer: the replay buffer
    :param batch_indices: buffer positions of the rows
    :param env_indices: env columns of the rows
    :param valid_indices: flat indices of the valid transitions
    :param achieved_key: observation key of the achieved goals that task features are computed on
    :param curriculum: the curriculum that scores the candidates (``"density"`` selection); None draws one
        uniform candidate per row (``"uniform"`` selection)
    :return: buffer positions and env columns (n,) of the goal transitions, and a boolean mask (n,) of the rows
        whose goal lies in another episode (False only where the buffer holds no other finished episode)
    """
    n = len(batch_indices)
    # the first `m` rows (a uniform subset: rows come in random order) are scored by the flow; the
    # others draw a single candidate, which they keep
    m = 0 if curriculum is None else curriculum.count_scored_rows(n)
    scoring = curriculum is not None and curriculum.ready and m > 0
    n_cand = curriculum.n_candidates if scoring and curriculum is not None else 1
    cand_batch = np.zeros((n, n_cand), dtype=np.int64)
    cand_env = np.zeros((n, n_cand), dtype=np.int64)
    usable = np.zeros((n, n_cand), dtype=bool)
    for rows, width in ((slice(0, m), n_cand), (slice(m, n), 1)) if scoring else ((slice(0, n), 1),):
        cand_batch[rows, :width], cand_env[rows, :width], usable[rows, :width] = other_episode_candidates(
            buffer, batch_indices[rows], env_indices[rows], width, valid_indices
        )

    keys = np.random.random_sample((n, n_cand))
    chooser = usable.copy()
    if scoring and curriculum is not None:
        obs_ag = buffer.observations[achieved_key][batch_indices[:m], env_indices[:m]]
        cand_goals = buffer.next_observations[achieved_key][cand_batch[:m], cand_env[:m]]  # (m, n_cand, *goal_shape)
        chooser[:m] = curriculum.choose(obs_ag, cand_goals, usable[:m])
    elif curriculum is not None:
        curriculum.stats["fallback_rows"] += m  # the flow is still warming up
    choice = np.argmax(np.where(chooser, keys, -1.0), axis=1)
    is_virtual = chooser[np.arange(n), choice]
    return cand_batch[np.arange(n), choice], cand_env[np.arange(n), choice], is_virtual


def other_episode_candidates(
    buffer: HerReplayBuffer, batch_indices: np.ndarray, env_indices: np.ndarray, n_cand: int, valid_indices: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    ``n_cand`` uniformly drawn valid transitions per row, none in the row's own episode where another exists
    (the candidate sources of virtual goals, Eq. 5, j != i).

    :param buffer: the replay buffer
    :param batch_indices: buffer positions of the rows
    :param env_indices: env columns of the rows
    :param n_cand: candidates per row
    :param valid_indices: flat indices of the valid transitions
    :return: buffer positions, env columns (n, n_cand) of the candidates, and whether each lies in another
        episode (False only where the buffer holds no other finished episode)
    """
    n = len(batch_indices)
    row_ep_start = buffer.ep_start[batch_indices, env_indices][:, None]
    cand = np.random.choice(valid_indices, size=(n, n_cand), replace=True)
    cand_batch, cand_env = np.unravel_index(cand, buffer.ep_length.shape)
    same_episode = (cand_env == env_indices[:, None]) & (buffer.ep_start[cand_batch, cand_env] == row_ep_start)
    # Cheap rejection rounds first (they resolve nearly every collision when the buffer holds many
    # episodes), then an exact draw among the other episodes for what is left.
    for _ in range(_REJECTION_ROUNDS):
        if not same_episode.any():
            break
        redraw = np.random.choice(valid_indices, size=int(same_episode.sum()), replace=True)
        redraw_batch, redraw_env = np.unravel_index(redraw, buffer.ep_length.shape)
        cand_batch[same_episode], cand_env[same_episode] = redraw_batch, redraw_env
        rows = np.nonzero(same_episode)[0]
        same_episode[same_episode] = np.logical_and(
            redraw_env == env_indices[rows], buffer.ep_start[redraw_batch, redraw_env] == row_ep_start[rows, 0]
        )
    if same_episode.any():
        redraw_from_other_episodes(buffer, cand_batch, cand_env, same_episode, env_indices, row_ep_start[:, 0], valid_indices)
    return cand_batch, cand_env, ~same_episode


def redraw_from_other_episodes(
    buffer: HerReplayBuffer,
    cand_batch: np.ndarray,
    cand_env: np.ndarray,
    same_episode: np.ndarray,
    row_env: np.ndarray,
    row_ep_start: np.ndarray,
    valid_indices: np.ndarray,
) -> None:
    """
    Redraw, in place, the candidates that fell in their row's own episode, uniformly among the
    valid transitions of the other episodes. An episode is identified by its env column and
    start position. Entries of ``same_episode`` stay True only where no other episode exists.

    :param buffer: the replay buffer
    :param cand_batch: (n, n_cand) buffer positions of the candidates (changed in place)
    :param cand_env: (n, n_cand) env columns of the candidates (changed in place)
    :param same_episode: (n, n_cand) candidates in their row's own episode (changed in place)
    :param row_env: (n,) env columns of the rows
    :param row_ep_start: (n,) episode starts of the rows
    :param valid_indices: flat indices of the valid transitions
    """
    valid_batch, valid_env = np.unravel_index(valid_indices, buffer.ep_length.shape)
    valid_ep_start = buffer.ep_start[valid_batch, valid_env]
    rows, cols = np.nonzero(same_episode)
    episodes = np.stack([row_env[rows], row_ep_start[rows]], axis=1)
    for env_idx, ep_start in np.unique(episodes, axis=0):
        others = valid_indices[(valid_env != env_idx) | (valid_ep_start != ep_start)]
        if len(others) == 0:
            continue
        of_episode = (episodes[:, 0] == env_idx) & (episodes[:, 1] == ep_start)
        picked = np.random.choice(others, size=int(of_episode.sum()), replace=True)
        picked_batch, picked_env = np.unravel_index(picked, buffer.ep_length.shape)
        cand_batch[rows[of_episode], cols[of_episode]] = picked_batch
        cand_env[rows[of_episode], cols[of_episode]] = picked_env
        same_episode[rows[of_episode], cols[of_episode]] = False
