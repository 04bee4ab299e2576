"""
Goal-conditioned environments and wrappers for sb3-ve: the paper's tasks (§5.1, Fig. 3, App. F).

Importing this module registers the gymnasium ids listed in :mod:`sb3_ve.envs.registration`
(``sb3_ve/PointMaze-U-v0``, ``sb3_ve/AntMaze-W-FullState-Hardest-v0``, ``sb3_ve/Reacher7DoF-v0``, ...)::

    import gymnasium as gym
    import sb3_ve.envs  # noqa: F401  (registers the ids)

    env = gym.make("sb3_ve/AntMaze-U-FullState-v0")
    oracle = env.unwrapped.oracle_subgoal  # VESAC(imitation_kwargs=dict(subgoal_source="oracle", subgoal_oracle=oracle))

* :mod:`sb3_ve.envs.maze_grid`: the U, S, W, Π, Large and Giant maps, BFS distances, hardest tasks,
  U-maze sides, the stitching split, oracle-subgoal midpoints;
* :mod:`sb3_ve.envs.mazes`: :class:`PointMazeVEEnv`, :class:`AntMazeVEEnv` (gymnasium-robotics
  subclasses), :class:`MazeOracle` / :func:`make_maze_oracle` and the scripted point-mass
  controller :func:`waypoint_action`;
* :mod:`sb3_ve.envs.ant_mazes`: :class:`MultiworldAntMazeEnv`, the authors' own Ant mazes (multiworld /
  LEAP: ``sb3_ve/AntULong-v0``, ``sb3_ve/AntFgMed-Hardest-v0``, ...) on current MuJoCo;
* :mod:`sb3_ve.envs.reacher`: :class:`Reacher7DoFEnv` on gymnasium's Pusher arm;
* :mod:`sb3_ve.envs.pixel_push`: :class:`FetchPixelPushEnv`, image-based pushing (the paper's Sawyer
  push task) on gymnasium-robotics' Fetch arm; its MuJoCo scene in :mod:`sb3_ve.envs.pixel_push_scene`
  and its paired goal states in :mod:`sb3_ve.envs.pixel_push_goals`;
* :mod:`sb3_ve.envs.offscreen`: :class:`~sb3_ve.envs.offscreen.OffscreenCamera`, offscreen images with
  ``mujoco.Renderer``. Imported first: on a headless Linux machine it sets ``MUJOCO_GL=egl`` unless
  already set, which only works before mujoco is imported;
* :mod:`sb3_ve.envs.wrappers`: :class:`MinusOneRewardWrapper` (1/0 sparse rewards to -1/0) and
  :class:`GoalMethodsWrapper` (``compute_reward`` on the outermost wrapper).
"""

# before gymnasium-robotics is imported: drops its notice about the Adroit hand envs, which sb3-ve does not use
from sb3_ve.envs import _notices  # noqa: F401

# isort: split
# first: it sets MUJOCO_GL=egl on headless Linux (unless set) before anything imports mujoco, which reads it once
from sb3_ve.envs import offscreen  # noqa: F401

# isort: split
from sb3_ve.envs.pixel_push import FetchPixelPushEnv

# isort: split
from sb3_ve.envs.ant_mazes import MultiworldAntMazeEnv
from sb3_ve.envs.maze_grid import MAZE_MAPS, STITCH_CELLS, TASKS, U_MAZE_SIDES, MazeGrid
from sb3_ve.envs.mazes import (
    ANT_NOMINAL_OBSERVATION,
    GOAL_TYPES,
    AntMazeVEEnv,
    MazeOracle,
    PointMazeVEEnv,
    make_maze_oracle,
    waypoint_action,
)
from sb3_ve.envs.reacher import Reacher7DoFEnv
from sb3_ve.envs.registration import (
    ANT_MAZE_EPISODE_STEPS,
    POINT_MAZE_ACTION_REPEAT,
    POINT_MAZE_EPISODE_STEPS,
    POINT_MAZE_V1_EPISODE_STEPS,
    maze_env_id,
    maze_env_ids,
    register_envs,
)
from sb3_ve.envs.wrappers import GoalMethodsWrapper, MinusOneRewardWrapper

register_envs()

__all__ = [
    "ANT_MAZE_EPISODE_STEPS",
    "ANT_NOMINAL_OBSERVATION",
    "GOAL_TYPES",
    "MAZE_MAPS",
    "POINT_MAZE_ACTION_REPEAT",
    "POINT_MAZE_EPISODE_STEPS",
    "POINT_MAZE_V1_EPISODE_STEPS",
    "STITCH_CELLS",
    "TASKS",
    "U_MAZE_SIDES",
    "AntMazeVEEnv",
    "FetchPixelPushEnv",
    "GoalMethodsWrapper",
    "MazeGrid",
    "MazeOracle",
    "MinusOneRewardWrapper",
    "MultiworldAntMazeEnv",
    "PointMazeVEEnv",
    "Reacher7DoFEnv",
    "make_maze_oracle",
    "maze_env_id",
    "maze_env_ids",
    "register_envs",
    "waypoint_action",
]
