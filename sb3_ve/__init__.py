"""sb3-ve: Goal-Conditioned Reinforcement Learning with Virtual Experiences for Stable-Baselines3."""

from sb3_ve.buffers import VirtualExperienceLoggerCallback, VirtualExperienceReplayBuffer
from sb3_ve.density import TaskDensityModel
from sb3_ve.version import __version__

__all__ = ["TaskDensityModel", "VirtualExperienceLoggerCallback", "VirtualExperienceReplayBuffer", "__version__"]
