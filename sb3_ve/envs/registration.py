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
steps a waypoint controller along the shortest path (:func:`~sb3_ve.envs.mazes.waypoint_action`)
needs for the hardest task.

Point mass at a coarser control rate, ``sb3_ve/PointMaze-{M}[-FullState][-{Task}]-v1`` (``{M}`` one of
:data:`POINT_MAZES_V1`: the four above and the big ``Large`` (gymnasium-robotics' ``LARGE_MAZE``) and
``Giant`` (OGBench's giant maze)): each action is applied for :data:`POINT_MAZE_ACTION_REPEAT` = 5
simulation steps (0.05 s, 20 Hz: the control period of gymnasium-robotics' AntMaze), so that the
hardest tasks of U, S, W and Pi take well under the critic's horizon 1 / (1 - gamma) = 100 steps;
the big mazes' hardest tasks are long because the mazes are big. Episodes last 10 steps per cell
of the hardest task's shortest path (v0's rule at 5 simulation steps per env step),
:data:`POINT_MAZE_V1_EPISODE_STEPS`. The tasks are those of v0 (``-Hardest``, and for the U-maze
``-Constrained`` / ``-CrossSide``) and, for the big mazes, the stitching split: ``-Stitch`` trains on
tasks at most :data:`~sb3_ve.envs.maze_grid.STITCH_CELLS` = 4 cells apart by shortest path (the
distance of OGBench's stitch datasets) and ``-Far`` evaluates on tasks farther apart.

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

import warnings

import gymnasium as gym
from gymnasium.envs.registration import WrapperSpec

from sb3_ve.envs.wrappers import GoalMethodsWrapper, MinusOneRewardWrapper

#: the mazes of the ``-v0`` ids (both agents)
MAZES = ("U", "S", "W", "Pi")
#: the mazes of the point mass's ``-v1`` ids
POINT_MAZES_V1 = ("U", "S", "W", "Pi", "Large", "Giant")
#: the mazes of the ``-v1`` stitching split (``-Stitch`` / ``-Far``)
STITCH_MAZES = ("Large", "Giant")
#: Ant episodes last 600 steps on every maze (paper App. F.3)
ANT_MAZE_EPISODE_STEPS = 600
#: point-mass episode lengths: 50 steps per cell of the hardest task's shortest path (6, 16, 14, 14 cells)
POINT_MAZE_EPISODE_STEPS = {"U": 300, "S": 800, "W": 700, "Pi": 700}
#: simulation steps per env step of the point mass's ``-v1`` ids (0.05 s, 20 Hz)
POINT_MAZE_ACTION_REPEAT = 5
#: point-mass ``-v1`` episode lengths: 10 steps per cell of the hardest task's shortest path (6, 16, 14, 14, 19, 31 cells)
POINT_MAZE_V1_EPISODE_STEPS = {"U": 60, "S": 160, "W": 140, "Pi": 140, "Large": 190, "Giant": 310}
#: versions of the maze ids
VERSIONS = (0, 1)
REACHER_EPISODE_STEPS = 100
PIXEL_PUSH_EPISODE_STEPS = 50

_ENTRY_POINTS = {"PointMaze": "sb3_ve.envs.mazes:PointMazeVEEnv", "AntMaze": "sb3_ve.envs.mazes:AntMazeVEEnv"}
_TASK_SUFFIXES = {
    "uniform": "",
    "hardest": "-Hardest",
    "same_side": "-Constrained",
    "cross_side": "-CrossSide",
    "stitch": "-Stitch",
    "far": "-Far",
}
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


def maze_env_id(
    agent: str = "PointMaze", maze: str = "U", goal_type: str = "xy", task: str = "uniform", version: int = 0
) -> str:
    """
    Registered id of a maze task.

    :param agent: ``"PointMaze"`` or ``"AntMaze"`` (version 1: ``"PointMaze"`` only)
    :param maze: version 0: ``"U"``, ``"S"``, ``"W"`` or ``"Pi"``; version 1 also ``"Large"`` and ``"Giant"``
    :param goal_type: ``"xy"`` or ``"full_state"``
    :param task: ``"uniform"``, ``"hardest"``, for the U-maze ``"same_side"`` / ``"cross_side"``, for
        the big mazes of version 1 ``"stitch"`` / ``"far"``
    :param version: 0 (the paper's control rate) or 1 (the point mass at :data:`POINT_MAZE_ACTION_REPEAT`)
    :return: e.g. ``"sb3_ve/AntMaze-U-FullState-Hardest-v0"``, ``"sb3_ve/PointMaze-Giant-Stitch-v1"``
    """
    if version not in VERSIONS:
        raise ValueError(f"Unknown version {version!r}: expected one of {VERSIONS}.")
    if agent not in _ENTRY_POINTS:
        raise ValueError(f"Unknown agent {agent!r}: expected one of {sorted(_ENTRY_POINTS)}.")
    if version == 1 and agent != "PointMaze":
        raise ValueError(f"Version 1 ids exist for the point mass only ('PointMaze'), got agent {agent!r}.")
    mazes = MAZES if version == 0 else POINT_MAZES_V1
    if maze not in mazes:
        raise ValueError(f"Unknown maze {maze!r} for version {version}: expected one of {mazes}.")
    if goal_type not in ("xy", "full_state"):
        raise ValueError(f"Unknown goal_type {goal_type!r}: expected 'xy' or 'full_state'.")
    if task not in _TASK_SUFFIXES:
        raise ValueError(f"Unknown task {task!r}: expected one of {tuple(_TASK_SUFFIXES)}.")
    if task not in _maze_tasks(maze, version):
        if task in ("same_side", "cross_side"):
            raise ValueError(f"Task {task!r} exists for the U-maze only (paper Fig. 8), got maze {maze!r}.")
        raise ValueError(
            f"Task {task!r} exists for the version 1 mazes {STITCH_MAZES} only, got maze {maze!r}, version {version}."
        )
    goal = "-FullState" if goal_type == "full_state" else ""
    return f"sb3_ve/{agent}-{maze}{goal}{_TASK_SUFFIXES[task]}-v{version}"


def _maze_tasks(maze: str, version: int) -> tuple[str, ...]:
    """The tasks with a registered id on a maze."""
    if maze == "U":
        return ("uniform", "hardest", "same_side", "cross_side")
    if version == 1 and maze in STITCH_MAZES:
        return ("uniform", "hardest", "stitch", "far")
    return ("uniform", "hardest")


def _maze_variants(version: int) -> list[tuple[str, str, str, str]]:
    """(agent, maze, goal type, task) of every registered id of a version."""
    agents = tuple(_ENTRY_POINTS) if version == 0 else ("PointMaze",)
    mazes = MAZES if version == 0 else POINT_MAZES_V1
    return [
        (agent, maze, goal_type, task)
        for agent in agents
        for maze in mazes
        for goal_type in ("xy", "full_state")
        for task in _maze_tasks(maze, version)
    ]


def maze_env_ids(version: int | None = None) -> list[str]:
    """
    Registered maze ids.

    :param version: 0 or 1 for the ids of one version; None (default) for all
    """
    versions = VERSIONS if version is None else (version,)
    return [maze_env_id(*variant, version=v) for v in versions for variant in _maze_variants(v)]


def _register(env_id: str, **kwargs) -> None:
    if env_id not in gym.registry:
        gym.register(env_id, **kwargs)


#: gymnasium's note that an id is "out of date" once a later version is registered: the point mazes' ``-v0`` ids are
#: the control rate of the committed ``pointmaze`` v3 results, supported beside ``-v1``, so the note is dropped for them
#: (and only for them)
POINT_MAZE_V0_NOTE = r".*The environment sb3_ve/PointMaze-[A-Za-z-]+-v0 is out of date"


def register_envs() -> None:
    """Register all ids (idempotent: ids already registered are left as they are)."""
    warnings.filterwarnings("ignore", message=POINT_MAZE_V0_NOTE, category=DeprecationWarning)
    for agent, maze, goal_type, task in _maze_variants(0):
        _register(
            maze_env_id(agent, maze, goal_type, task),
            entry_point=_ENTRY_POINTS[agent],
            kwargs={"maze": maze, "task": task, "goal_type": goal_type},
            max_episode_steps=ANT_MAZE_EPISODE_STEPS if agent == "AntMaze" else POINT_MAZE_EPISODE_STEPS[maze],
            additional_wrappers=(_MINUS_ONE,),
        )
    for agent, maze, goal_type, task in _maze_variants(1):
        _register(
            maze_env_id(agent, maze, goal_type, task, version=1),
            entry_point=_ENTRY_POINTS[agent],
            kwargs={"maze": maze, "task": task, "goal_type": goal_type, "action_repeat": POINT_MAZE_ACTION_REPEAT},
            max_episode_steps=POINT_MAZE_V1_EPISODE_STEPS[maze],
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
