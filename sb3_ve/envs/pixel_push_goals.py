"""
The paired goal states of the pixel pushing task: ``[hand_x, hand_y, puck_x, puck_y]``.

The images of :class:`~sb3_ve.envs.pixel_push.FetchPixelPushEnv` are its goals, but positions
cannot be read from pixels, so rewards and success are computed on low-dimensional goal states
paired with the images (world xy of the hand and of the puck's centre, metres):

* :func:`sample_hand_puck`: a hand and a puck position, uniform in the workspace and apart;
* :func:`check_goal_state`: a given start or goal state, validated;
* :func:`as_goal_states`: ``compute_reward``'s inputs, refused when they are images;
* :func:`success_info`: the hand's and the puck's distances to their goals, and success;
* :func:`goal_state_space`: the observation space of the goal states.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces


def sample_hand_puck(
    rng: np.random.Generator, low: np.ndarray, high: np.ndarray, min_distance: float, max_tries: int
) -> np.ndarray:
    """
    Hand xy and puck xy uniform in the workspace, at least ``min_distance`` apart (rejection sampling).

    Each try draws ``rng.uniform(low, high, size=(2, 2))``: the hand, then the puck.

    :param rng: the env's ``np_random``
    :param low: lower corner of the workspace (world x, y)
    :param high: upper corner of the workspace (world x, y)
    :param min_distance: least xy distance between the hand and the puck (metres)
    :param max_tries: number of draws before giving up
    :return: ``[hand_x, hand_y, puck_x, puck_y]``, float64
    :raises RuntimeError: when no draw in ``max_tries`` is far enough apart
    """
    for _ in range(max_tries):
        hand, puck = rng.uniform(low, high, size=(2, 2))
        if np.linalg.norm(hand - puck) >= min_distance:
            return np.concatenate([hand, puck])
    raise RuntimeError(f"No non-overlapping hand and puck positions in {max_tries} tries.")


def check_goal_state(state: Any, name: str, low: np.ndarray, high: np.ndarray, min_distance: float) -> np.ndarray:
    """
    A start or goal state given to ``reset``, checked to be one :func:`sample_hand_puck` could draw.

    :param state: ``[hand_x, hand_y, puck_x, puck_y]``
    :param name: the option's name, for the error messages
    :param low: lower corner of the workspace (world x, y)
    :param high: upper corner of the workspace (world x, y)
    :param min_distance: least xy distance between the hand and the puck (metres)
    :return: the state, float64
    :raises ValueError: for a wrong shape, a position outside the workspace, or a hand and puck too close
    """
    state = np.asarray(state, dtype=np.float64)
    if state.shape != (4,):
        raise ValueError(f"{name} must be [hand_x, hand_y, puck_x, puck_y], got shape {state.shape}.")
    xy = state.reshape(2, 2)
    if np.any(xy < low - 1e-9) or np.any(xy > high + 1e-9):
        raise ValueError(f"{name} {state} is outside the workspace {low} - {high}.")
    if np.linalg.norm(xy[0] - xy[1]) < min_distance:
        raise ValueError(f"{name} {state}: hand and puck closer than min_hand_puck_distance={min_distance}.")
    return state


def as_goal_states(achieved_goal: Any, desired_goal: Any) -> tuple[np.ndarray, np.ndarray]:
    """
    ``compute_reward``'s goals as float64 goal states, refusing anything that is not one.

    :param achieved_goal: achieved goal states, shape (4,) or (n, 4)
    :param desired_goal: desired goal states, same shape
    :return: both, float64
    :raises TypeError: for goal images (or anything whose last dimension is not 4), naming the
        observation keys to relabel with
    """
    achieved_goal, desired_goal = np.asarray(achieved_goal), np.asarray(desired_goal)
    for goal in (achieved_goal, desired_goal):
        if goal.ndim > 2 or goal.ndim == 0 or goal.shape[-1] != 4:
            raise TypeError(
                f"compute_reward needs the paired goal states ('achieved_goal_state', 'desired_goal_state': "
                f"[hand_x, hand_y, puck_x, puck_y], shape (4,) or (n, 4)), got an array of shape {goal.shape}: "
                "positions cannot be read from pixels, so goal images cannot be scored. Relabel with the "
                "observation keys in env.unwrapped.goal_state_keys."
            )
    return achieved_goal.astype(np.float64), desired_goal.astype(np.float64)


def goal_state_space(
    workspace_low: np.ndarray, workspace_high: np.ndarray, table_xy_range: tuple[np.ndarray, np.ndarray]
) -> spaces.Box:
    """
    The float32 box of the goal states: the hand within 1 cm of the workspace (its target is clipped
    to it), the puck on the table top, which it cannot leave.

    :param workspace_low: lower corner of the workspace (world x, y)
    :param workspace_high: upper corner of the workspace (world x, y)
    :param table_xy_range: lower and upper corners (world x, y) of the table top
    :return: the box of ``[hand_x, hand_y, puck_x, puck_y]``
    """
    table_low, table_high = table_xy_range
    state_low = np.concatenate([workspace_low - 0.01, table_low]).astype(np.float32)
    state_high = np.concatenate([workspace_high + 0.01, table_high]).astype(np.float32)
    return spaces.Box(state_low, state_high, dtype=np.float32)


def success_info(achieved_state: np.ndarray, desired_state: np.ndarray, distance_threshold: float) -> dict[str, Any]:
    """
    The ``info`` of one step: the hand's and the puck's xy distances to their goals, and success.

    :param achieved_state: the achieved goal state, shape (4,)
    :param desired_state: the desired goal state, shape (4,)
    :param distance_threshold: success radius (metres, xy) for the hand and for the puck
    :return: ``is_success`` (hand **and** puck within the radius), ``hand_distance``,
        ``puck_distance``, ``hand_success`` and ``puck_success``
    """
    achieved, desired = achieved_state.astype(np.float64), desired_state.astype(np.float64)
    hand_distance = float(np.linalg.norm(achieved[:2] - desired[:2]))
    puck_distance = float(np.linalg.norm(achieved[2:] - desired[2:]))
    hand_success = hand_distance <= distance_threshold
    puck_success = puck_distance <= distance_threshold
    return {
        "is_success": hand_success and puck_success,
        "hand_distance": hand_distance,
        "puck_distance": puck_distance,
        "hand_success": hand_success,
        "puck_success": puck_success,
    }
