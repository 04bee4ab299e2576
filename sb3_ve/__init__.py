"""sb3-ve: Goal-Conditioned Reinforcement Learning with Virtual Experiences for Stable-Baselines3.

The paper's three parts, one place each:

* virtual goals and the task-density curriculum: :mod:`sb3_ve.buffers` and :mod:`sb3_ve.density`;
* self-supervised subgoal planning: :class:`sb3_ve.vesac.policies.SubgoalNetwork` and its training,
  :mod:`sb3_ve.vesac.planner`;
* subgoal-conditioned imitation: :mod:`sb3_ve.vesac.imitation`;

both put together, one gradient step at a time, by :meth:`sb3_ve.VESAC.train` (:mod:`sb3_ve.vesac.vesac`).

Baseline of the paper: :class:`sb3_ve.GCSL` (goal-conditioned supervised learning), in :mod:`sb3_ve.gcsl`.
"""

from sb3_ve import envs  # noqa: F401  (registers the sb3_ve/... gymnasium ids)
from sb3_ve.buffers import VirtualExperienceReplayBuffer
from sb3_ve.callbacks import VirtualExperienceLoggerCallback
from sb3_ve.density import TaskDensityModel
from sb3_ve.gcsl import GCSL
from sb3_ve.version import __version__
from sb3_ve.vesac import VESAC

__all__ = [
    "GCSL",
    "VESAC",
    "TaskDensityModel",
    "VirtualExperienceLoggerCallback",
    "VirtualExperienceReplayBuffer",
    "__version__",
]
