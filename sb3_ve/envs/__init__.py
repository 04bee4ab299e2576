"""Goal-conditioned environments and wrappers for sb3-ve."""

from sb3_ve.envs.wrappers import MinusOneRewardWrapper

__all__ = ["MinusOneRewardWrapper"]
