from sb3_ve.vesac.policies import MlpPolicy, MultiInputPolicy, SubgoalNetwork, VESACPolicy
from sb3_ve.vesac.vesac import VESAC

__all__ = ["VESAC", "MlpPolicy", "MultiInputPolicy", "SubgoalNetwork", "VESACPolicy"]
