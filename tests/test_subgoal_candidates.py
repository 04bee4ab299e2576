"""
The buffer's side of subgoal planning (§4.2, Eq. 8): each sampled row's goal source, and the trajectory
subgoal candidates drawn from the stated episodes and steps.

IdGoalEnv's achieved goal ``[episode_id, t]`` names the episode and step of every state.
"""

from __future__ import annotations

import numpy as np
import pytest

from sb3_ve.buffers import ACTUAL, REAL, VIRTUAL
from sb3_ve.vesac.subgoal_sampling import N_TRAJECTORY_CANDIDATES, hindsight_subgoals, trajectory_subgoal_candidates

MAX_STEPS = 10


def _candidate_ids(buffer, sources, n_subgoals=1):
    states, valid = trajectory_subgoal_candidates(buffer, sources, n_subgoals)
    ag = states["achieved_goal"].numpy()  # (n, C, k, 2): [episode, step]
    np.testing.assert_array_equal(states["observation"].numpy(), ag)  # IdGoalEnv: observation == achieved goal
    return ag[..., 0].astype(int), ag[..., 1].astype(int), valid


def test_sources_name_the_rows_and_goals_of_the_batch(filled_id_buffer):
    """sample_with_sources returns, row by row, the transition of each row and of its goal, and the row's kind."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.3, actual_fraction=0.5, virtual_goal_selection="uniform")
    np.random.seed(0)
    samples, sources = buffer.sample_with_sources(100)
    obs_ag = samples.observations["achieved_goal"].numpy()
    goals = samples.observations["desired_goal"].numpy()
    np.testing.assert_array_equal(obs_ag, buffer.observations["achieved_goal"][sources.batch_indices, sources.env_indices])
    relabeled = sources.kind != REAL
    np.testing.assert_array_equal(
        goals[relabeled], buffer.next_observations["achieved_goal"][sources.goal_batch[relabeled], sources.goal_env[relabeled]]
    )
    assert np.all(sources.goal_batch[~relabeled] == -1)
    # batch order: 20 real, 50 actual, 30 virtual rows
    np.testing.assert_array_equal(sources.kind, [REAL] * 20 + [ACTUAL] * 50 + [VIRTUAL] * 30)
    assert np.all(goals[sources.kind == ACTUAL][:, 0] == obs_ag[sources.kind == ACTUAL][:, 0])
    assert np.all(goals[sources.kind == VIRTUAL][:, 0] != obs_ag[sources.kind == VIRTUAL][:, 0])


def test_sample_is_sample_with_sources(filled_id_buffer):
    """sample() returns exactly the samples of sample_with_sources() (same random stream)."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.4, virtual_goal_selection="uniform")
    np.random.seed(3)
    a = buffer.sample(64)
    np.random.seed(3)
    b, _ = buffer.sample_with_sources(64)
    for key in a.observations:
        np.testing.assert_array_equal(a.observations[key].numpy(), b.observations[key].numpy())
    np.testing.assert_array_equal(a.rewards.numpy(), b.rewards.numpy())


@pytest.mark.parametrize("n_subgoals", [1, 2])
def test_trajectory_candidates_come_from_the_stated_episodes_and_steps(filled_id_buffer, n_subgoals):
    """
    Actual rows: states between the row's step and its goal's step, in the row's episode. Real rows: between
    the row's step and the end of its episode. Virtual rows: one sequence of the row's episode, one of the
    goal's. Sequences are ordered along their trajectory.
    """
    buffer, _ = filled_id_buffer(virtual_fraction=0.3, actual_fraction=0.5, virtual_goal_selection="uniform")
    np.random.seed(1)
    seen_inside = False
    for _ in range(5):
        samples, sources = buffer.sample_with_sources(100)
        episode, step, valid = _candidate_ids(buffer, sources, n_subgoals)
        assert episode.shape == (100, N_TRAJECTORY_CANDIDATES, n_subgoals)
        row_ep, row_t = samples.observations["achieved_goal"].numpy().astype(int).T
        goal_ep, goal_t = samples.observations["desired_goal"].numpy().astype(int).T
        kind = sources.kind
        np.testing.assert_array_equal(valid[:, 0], True)
        np.testing.assert_array_equal(valid[:, 1], kind == VIRTUAL)
        assert np.all(np.diff(step, axis=-1) >= 0), "a sequence is ordered along its trajectory"
        # states are next observations: step t + 1 .. goal step (actual), t + 1 .. MAX_STEPS (real), 1 .. MAX_STEPS
        for mask, low, high in (
            (kind == ACTUAL, row_t + 1, goal_t),
            (kind == REAL, row_t + 1, np.full_like(row_t, MAX_STEPS)),
            (kind == VIRTUAL, np.ones_like(row_t), np.full_like(row_t, MAX_STEPS)),
        ):
            assert np.all(episode[mask, 0] == row_ep[mask, None])
            assert np.all(step[mask, 0] >= low[mask, None]) and np.all(step[mask, 0] <= high[mask, None])
        virtual = kind == VIRTUAL
        assert np.all(episode[virtual, 1] == goal_ep[virtual, None]), "second candidate of a virtual row: the goal's episode"
        assert np.all((step[virtual, 1] >= 1) & (step[virtual, 1] <= MAX_STEPS))
        actual = kind == ACTUAL
        seen_inside |= bool(np.any((step[actual, 0] > row_t[actual, None] + 1) & (step[actual, 0] < goal_t[actual, None])))
    assert seen_inside, "candidates should spread over the path, not sit at its ends"


def test_trajectory_candidates_of_a_subset_of_rows(filled_id_buffer):
    """Candidates can be drawn for some rows of a batch (VESAC's subgoal_batch_size)."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.4, virtual_goal_selection="uniform")
    samples, sources = buffer.sample_with_sources(50)
    rows = np.array([0, 7, 20, 49])
    subset = type(sources)(*(field[rows] for field in sources))
    episode, _, valid = _candidate_ids(buffer, subset)
    assert episode.shape[0] == 4 and valid.shape == (4, N_TRAJECTORY_CANDIDATES)
    row_ep = samples.observations["achieved_goal"].numpy()[rows, 0].astype(int)
    np.testing.assert_array_equal(episode[:, 0, 0], row_ep)


def test_valid_transitions_are_cached_until_an_episode_ends(filled_id_buffer, id_vec_env):
    """The valid-transition index is recomputed only when an episode ends or is overwritten."""
    buffer, vec_env = filled_id_buffer()
    first = buffer.valid_indices()
    assert buffer.valid_indices() is first
    obs = vec_env.reset()
    action = np.zeros((1, 1), dtype=np.float32)
    new_obs, reward, _, info = vec_env.step(action)
    buffer.add(obs, new_obs, action, reward, np.array([False]), info)
    assert buffer.valid_indices() is first, "a step inside an episode changes nothing"
    buffer.add(new_obs, new_obs, action, reward, np.array([True]), info)
    assert buffer.valid_indices() is not first
    assert len(buffer.valid_indices()) > len(first)
    np.testing.assert_array_equal(buffer.valid_indices(), np.flatnonzero(buffer.ep_length > 0))


@pytest.mark.parametrize("n_subgoals", [1, 2])
def test_hindsight_subgoals_split_the_travelled_path_in_time(filled_id_buffer, n_subgoals):
    """
    Actual rows get the states that split their episode's path from s (step t) to the goal (the state after
    step j) into k + 1 equal stretches of time: the next observations of steps t + round(i (j - t) / (k + 1)).
    """
    buffer, _ = filled_id_buffer(virtual_fraction=0.3, actual_fraction=0.5, virtual_goal_selection="uniform")
    np.random.seed(4)
    samples, sources = buffer.sample_with_sources(200)
    states, has_path = hindsight_subgoals(buffer, sources, n_subgoals)
    np.testing.assert_array_equal(has_path, sources.kind == ACTUAL)
    ag = states["achieved_goal"].numpy()[has_path]  # (n, k, 2): [episode, step of the next observation]
    row_ep, row_t = samples.observations["achieved_goal"].numpy()[has_path].astype(int).T
    goal_after = samples.observations["desired_goal"].numpy()[has_path][:, 1].astype(int)
    j = goal_after - 1  # the goal is the next achieved goal of transition j
    np.testing.assert_array_equal(ag[..., 0], np.broadcast_to(row_ep[:, None], ag[..., 0].shape))
    for i in range(n_subgoals):
        expected = row_t + np.rint((i + 1) * (j - row_t) / (n_subgoals + 1)).astype(int) + 1
        np.testing.assert_array_equal(ag[:, i, 1], expected)
    assert np.any(ag[:, 0, 1] > row_t + 1), "midpoints of longer paths lie strictly inside them"
