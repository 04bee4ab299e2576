"""
The replay buffer of virtual experiences (paper §4.1), one module per job:

* :mod:`sb3_ve.buffers.virtual_experience`: :class:`VirtualExperienceReplayBuffer`, its sampling and
  relabeling with actual (Eq. 4) and virtual (Eq. 5) goals, and its pickling;
* :mod:`sb3_ve.buffers.virtual_goals`: the sources of virtual goals (Eq. 5, j != i);
* :mod:`sb3_ve.buffers.curriculum`: the task-density curriculum the buffer owns (e(s, g), ``B_l``, the band
  filter of App. A, the task features);
* :mod:`sb3_ve.buffers.relabeling`: a relabeled row's goal, reward and terminal flag;
* :mod:`sb3_ve.buffers.n_step`: n-step returns of the sampled rows;
* :mod:`sb3_ve.buffers.goal_spaces`: goal spaces, their features and the ``compute_reward`` convention;
* :mod:`sb3_ve.buffers.files`: reading, checking and loading saved buffers;
* :mod:`sb3_ve.buffers.arguments`: the checks of the buffer's arguments.
"""

from sb3_ve.buffers.arguments import VIRTUAL_GOAL_SELECTIONS
from sb3_ve.buffers.curriculum import TaskDensityCurriculum, density_filter
from sb3_ve.buffers.files import build_replay_buffer_without_env, load_replay_buffer, read_replay_buffer
from sb3_ve.buffers.goal_spaces import (
    GOAL_KEYS,
    GOAL_STATE_KEYS,
    check_goal_observation_space,
    check_vectorised_compute_reward,
    checked_compute_reward,
    env_compute_reward,
    flat_goal_features,
    has_flat_goal_features,
    reward_goal_keys,
    sample_stored_goals,
    vec_env_id,
)
from sb3_ve.buffers.relabeling import RELABEL_DONES
from sb3_ve.buffers.virtual_experience import ACTUAL, REAL, VIRTUAL, BatchSources, VirtualExperienceReplayBuffer

__all__ = [
    "ACTUAL",
    "GOAL_KEYS",
    "GOAL_STATE_KEYS",
    "REAL",
    "RELABEL_DONES",
    "VIRTUAL",
    "VIRTUAL_GOAL_SELECTIONS",
    "BatchSources",
    "TaskDensityCurriculum",
    "VirtualExperienceReplayBuffer",
    "build_replay_buffer_without_env",
    "check_goal_observation_space",
    "check_vectorised_compute_reward",
    "checked_compute_reward",
    "density_filter",
    "env_compute_reward",
    "flat_goal_features",
    "has_flat_goal_features",
    "load_replay_buffer",
    "read_replay_buffer",
    "reward_goal_keys",
    "sample_stored_goals",
    "vec_env_id",
]
