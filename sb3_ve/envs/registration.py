"""
Gymnasium ids of the paper's tasks, registered when :mod:`sb3_ve.envs` is imported.

Mazes (``{Agent}`` is ``PointMaze`` or ``AntMaze``, ``{M}`` one of ``U``, ``S``, ``W``, ``Pi``):

* ``sb3_ve/{Agent}-{M}-v0``: training tasks, uniform random start and goal cells, xy goals
  (``task="uniform"``, ``goal_type="xy"``);
* ``sb3_ve/{Agent}-{M}-FullState-v0``: the same with full-state goals (paper §5.1, ``goal_type="full_state"``);
* ``sb3_ve/{Agent}-{M}[-FullState]-Hardest-v0``: evaluation on the hardest task (``task="hardest"``);
* ``sb3_ve/{Agent}-U[-FullState]-Constrained-v0``: constrained training, same-side tasks only
  (paper Fig. 8, ``task="same_side"``);
* ``sb3_ve/{Agent}-U[-FullState]-CrossSide-v0``: constrained evaluation, cross-side tasks (``task="cross_side"``).

All follow the paper's reward convention, -1 per step until the goal and 0 at it (paper §3.1): the
maze ids wrap gymnasium-robotics' 1/0 envs in :class:`~sb3_ve.envs.wrappers.MinusOneRewardWrapper`
(an ``additional_wrappers`` entry, outermost, so ``env.compute_reward`` works on the made env).
Any constructor argument can be passed to ``gym.make``, e.g. ``gym.make("sb3_ve/AntMaze-U-v0",
task="hardest", terminate_on_success=True)``.

Episode lengths (``max_episode_steps``): 600 for the Ant on every maze (paper App. F.3); for the
point mass 50 steps per cell of the hardest task's shortest path, :data:`POINT_MAZE_EPISODE_STEPS`
(U 300 = gymnasium-robotics' ``PointMaze_UMaze-v3``, S 800, W 700, Pi 700): about 2.5 times the
steps a waypoint controller along the shortest path needs for the hardest task.

``sb3_ve/Reacher7DoF-v0``: :class:`~sb3_ve.envs.reacher.Reacher7DoFEnv`, 100 steps (paper App. F.1),
-1/0 rewards natively; :class:`~sb3_ve.envs.wrappers.GoalMethodsWrapper` outermost exposes its
``compute_reward``.

The authors' own Ant mazes (:class:`~sb3_ve.envs.ant_mazes.MultiworldAntMazeEnv`, the multiworld / LEAP
mazes of VE's and RIS's ``train_ant.py``; ``{M}`` is ``AntULong`` (U), ``AntFbMed`` (S), ``AntMazeMed`` (Π)
or ``AntFgMed`` (W)), 600 steps, -1/0 rewards natively, :class:`~sb3_ve.envs.wrappers.GoalMethodsWrapper` outermost:

* ``sb3_ve/{M}-v0``: training tasks (the authors' ``{M}TrainEnv``), full-state goals (31-d, the authors');
* ``sb3_ve/{M}-Hardest-v0``: the authors' test task (``{M}TestEnv``, ``test_mode_case_num=1``);
* ``sb3_ve/{M}-XY-v0``, ``sb3_ve/{M}-XY-Hardest-v0``: the same with xy goals.

``sb3_ve/PixelPush-v0``: :class:`~sb3_ve.envs.pixel_push.FetchPixelPushEnv`, image-based pushing (the
paper's Sawyer push task, §5.1) on gymnasium-robotics' Fetch arm, 50 steps, -1/0 rewards natively
(``compute_reward`` on the paired goal states), :class:`~sb3_ve.envs.wrappers.GoalMethodsWrapper`
outermost; e.g. ``gym.make("sb3_ve/PixelPush-v0", image_size=48)``.
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium.envs.registration import WrapperSpec

from sb3_ve.envs.wrappers import GoalMethodsWrapper, MinusOneRewardWrapper

MAZES = ("U", "S", "W", "Pi")
#: Ant episodes last 600 steps on every maze (paper App. F.3)
ANT_MAZE_EPISODE_STEPS = 600
#: point-mass episode lengths: 50 steps per cell of the hardest task's shortest path (6, 16, 14, 14 cells)
POINT_MAZE_EPISODE_STEPS = {"U": 300, "S": 800, "W": 700, "Pi": 700}
REACHER_EPISODE_STEPS = 100
PIXEL_PUSH_EPISODE_STEPS = 50

_ENTRY_POINTS = {"PointMaze": "sb3_ve.envs.mazes:PointMazeVEEnv", "AntMaze": "sb3_ve.envs.mazes:AntMazeVEEnv"}
_TASK_SUFFIXES = {"uniform": "", "hardest": "-Hardest", "same_side": "-Constrained", "cross_side": "-CrossSide"}
_MINUS_ONE = WrapperSpec(
    name=MinusOneRewardWrapper.class_name(),
    entry_point=f"{MinusOneRewardWrapper.__module__}:{MinusOneRewardWrapper.__name__}",
    kwargs={"success_reward": 1.0, "terminate_on_success": False},
)
_GOAL_METHODS = WrapperSpec(
    name=GoalMethodsWrapper.class_name(),
    entry_point=f"{GoalMethodsWrapper.__module__}:{GoalMethodsWrapper.__name__}",
    kwargs={},
)


def maze_env_id(agent: str = "PointMaze", maze: str = "U", goal_type: str = "xy", task: str = "uniform") -> str:
    """
    Registered id of a maze task.

    :param agent: ``"PointMaze"`` or ``"AntMaze"``
    :param maze: ``"U"``, ``"S"``, ``"W"`` or ``"Pi"``
    :param goal_type: ``"xy"`` or ``"full_state"``
    :param task: ``"uniform"``, ``"hardest"``, or for the U-maze ``"same_side"`` / ``"cross_side"``
    :return: e.g. ``"sb3_ve/AntMaze-U-FullState-Hardest-v0"``
    """
    if agent not in _ENTRY_POINTS:
        raise ValueError(f"Unknown agent {agent!r}: expected one of {sorted(_ENTRY_POINTS)}.")
    if maze not in MAZES:
        raise ValueError(f"Unknown maze {maze!r}: expected one of {MAZES}.")
    if goal_type not in ("xy", "full_state"):
        raise ValueError(f"Unknown goal_type {goal_type!r}: expected 'xy' or 'full_state'.")
    if task not in _TASK_SUFFIXES:
        raise ValueError(f"Unknown task {task!r}: expected one of {tuple(_TASK_SUFFIXES)}.")
    if task in ("same_side", "cross_side") and maze != "U":
        raise ValueError(f"Task {task!r} exists for the U-maze only (paper Fig. 8), got maze {maze!r}.")
    goal = "-FullState" if goal_type == "full_state" else ""
    return f"sb3_ve/{agent}-{maze}{goal}{_TASK_SUFFIXES[task]}-v0"


def maze_env_ids() -> list[str]:
    """All registered maze ids."""
    ids = []
    for agent in _ENTRY_POINTS:
        for maze in MAZES:
            for goal_type in ("xy", "full_state"):
                tasks = ("uniform", "hardest", "same_side", "cross_side") if maze == "U" else ("uniform", "hardest")
                ids += [maze_env_id(agent, maze, goal_type, task) for task in tasks]
    return ids


def _register(env_id: str, **kwargs) -> None:
    if env_id not in gym.registry:
        gym.register(env_id, **kwargs)


def register_envs() -> None:
    """Register all ids (idempotent: ids already registered are left as they are)."""
    for agent, entry_point in _ENTRY_POINTS.items():
        for maze in MAZES:
            steps = ANT_MAZE_EPISODE_STEPS if agent == "AntMaze" else POINT_MAZE_EPISODE_STEPS[maze]
            for goal_type in ("xy", "full_state"):
                tasks = ("uniform", "hardest", "same_side", "cross_side") if maze == "U" else ("uniform", "hardest")
                for task in tasks:
                    _register(
                        maze_env_id(agent, maze, goal_type, task),
                        entry_point=entry_point,
                        kwargs={"maze": maze, "task": task, "goal_type": goal_type},
                        max_episode_steps=steps,
                        additional_wrappers=(_MINUS_ONE,),
                    )
    _register(
        "sb3_ve/Reacher7DoF-v0",
        entry_point="sb3_ve.envs.reacher:Reacher7DoFEnv",
        max_episode_steps=REACHER_EPISODE_STEPS,
        additional_wrappers=(_GOAL_METHODS,),
    )
    _register(
        "sb3_ve/PixelPush-v0",
        entry_point="sb3_ve.envs.pixel_push:FetchPixelPushEnv",
        max_episode_steps=PIXEL_PUSH_EPISODE_STEPS,
        additional_wrappers=(_GOAL_METHODS,),
    )
    register_multiworld_ant_mazes()


# ---------------------------------------------------------------- the authors' Ant mazes (multiworld / LEAP)
#: multiworld names of the authors' Ant mazes: the paper's U, S, Π and W
MULTIWORLD_ANT_MAZES = ("AntULong", "AntFbMed", "AntMazeMed", "AntFgMed")


def multiworld_ant_maze_id(maze: str = "AntULong", goal_type: str = "full_state", task: str = "uniform") -> str:
    """
    Registered id of one of the authors' Ant maze tasks.

    :param maze: one of :data:`MULTIWORLD_ANT_MAZES`
    :param goal_type: ``"full_state"`` (the authors') or ``"xy"``
    :param task: ``"uniform"`` (training tasks) or ``"hardest"`` (the authors' test task)
    :return: e.g. ``"sb3_ve/AntFgMed-XY-Hardest-v0"``
    """
    if maze not in MULTIWORLD_ANT_MAZES:
        raise ValueError(f"Unknown Ant maze {maze!r}: expected one of {MULTIWORLD_ANT_MAZES}.")
    if goal_type not in ("full_state", "xy"):
        raise ValueError(f"Unknown goal_type {goal_type!r}: expected 'full_state' or 'xy'.")
    if task not in ("uniform", "hardest"):
        raise ValueError(f"Unknown task {task!r}: expected 'uniform' or 'hardest'.")
    return f"sb3_ve/{maze}{'-XY' if goal_type == 'xy' else ''}{'-Hardest' if task == 'hardest' else ''}-v0"


#: id of each of the authors' Ant maze tasks -> its evaluation ids: ``random`` (the training tasks) and
#: ``hardest`` (the authors' test task)
MULTIWORLD_ANT_EVAL_IDS: dict[str, dict[str, str]] = {
    multiworld_ant_maze_id(maze, goal_type, task): {
        "random": multiworld_ant_maze_id(maze, goal_type, "uniform"),
        "hardest": multiworld_ant_maze_id(maze, goal_type, "hardest"),
    }
    for maze in MULTIWORLD_ANT_MAZES
    for goal_type in ("full_state", "xy")
    for task in ("uniform", "hardest")
}


def register_multiworld_ant_mazes() -> None:
    """Register the ids of the authors' Ant mazes (idempotent)."""
    for env_id in MULTIWORLD_ANT_EVAL_IDS:
        maze = env_id.removeprefix("sb3_ve/").split("-")[0]
        _register(
            env_id,
            entry_point="sb3_ve.envs.ant_mazes:MultiworldAntMazeEnv",
            kwargs={
                "maze": maze,
                "goal_type": "xy" if "-XY" in env_id else "full_state",
                "task": "hardest" if "-Hardest" in env_id else "uniform",
            },
            max_episode_steps=ANT_MAZE_EPISODE_STEPS,
            additional_wrappers=(_GOAL_METHODS,),
        )
