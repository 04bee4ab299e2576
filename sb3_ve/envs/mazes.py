"""
The paper's navigation tasks (§5.1, Fig. 3, App. F.3) on gymnasium-robotics' maze environments.

:class:`PointMazeVEEnv` and :class:`AntMazeVEEnv` subclass gymnasium-robotics'
``PointMazeEnv`` (cell size 1) and ``AntMazeEnv`` (v5, cell size 4) with the maps of
:mod:`sb3_ve.envs.maze_grid` and add, without touching the simulation:

* **task distributions** (``task``): start and goal cells uniform over ordered pairs of distinct free
  cells (``"uniform"``, the training tasks: gymnasium-robotics' own sampling), the hardest task
  (``"hardest"``: start at the map's ``r`` cell, goal at the free cell farthest from it by shortest
  path), for the U-maze same-side / cross-side tasks (``"same_side"``, ``"cross_side"``, paper
  Fig. 8, sides in :data:`~sb3_ve.envs.maze_grid.U_MAZE_SIDES`), and the stitching split: tasks at
  most :data:`~sb3_ve.envs.maze_grid.STITCH_CELLS` cells apart (``"stitch"``, training) and farther
  apart (``"far"``, evaluation). Positions get gymnasium-robotics'
  uniform noise inside the cell (``position_noise_range`` = 0.25 cell widths on each axis).
  ``reset(options={"task": ...})`` overrides the distribution for one episode.
* **goal space** (``goal_type``): ``"xy"`` (gymnasium-robotics': ``achieved_goal`` is the agent's xy) or
  ``"full_state"`` (paper §5.1, the RIS setting): ``achieved_goal = [x, y, observation]``, xy first,
  and ``desired_goal = [gx, gy, nominal observation at (gx, gy)]`` (see :class:`MazeOracle`).
  Success, reward and termination use the xy distance (the first two goal dims) only.
* **oracle subgoals** (paper Fig. 7 right, App. D.1): :meth:`oracle_subgoal`, with the signature of
  ``VESAC(imitation_kwargs=dict(subgoal_oracle=...))``.

:func:`waypoint_action` is a scripted point-mass controller along the shortest grid path (the
measure of the episode lengths and control rate of the registered ids).

These envs keep gymnasium-robotics' sparse reward (1 at the goal, i.e. xy distance <= 0.45, else 0)
and ``continuing_task`` semantics; the registered ids (:mod:`sb3_ve.envs.registration`) add
:class:`~sb3_ve.envs.wrappers.MinusOneRewardWrapper` for the paper's -1/0 convention.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any, SupportsFloat

import numpy as np
from gymnasium import spaces
from gymnasium.utils.ezpickle import EzPickle
from gymnasium_robotics.envs.maze.ant_maze_v5 import AntMazeEnv
from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

from sb3_ve.envs.maze_grid import STITCH_CELLS, TASKS, MazeGrid, MazeMap

GOAL_TYPES = ("xy", "full_state")
#: gymnasium-robotics' success radius (xy distance, world units, the same for both agents)
SUCCESS_DISTANCE = 0.45
#: cell width of each agent's mazes (gymnasium-robotics' ``maze_size_scaling``)
CELL_SIZES = {"point": 1.0, "ant": 4.0}

#: The point mass's observation is ``[x, y, vx, vy]``; its nominal goal observation is ``[gx, gy, 0, 0]``.
POINT_NOMINAL_OBSERVATION = np.zeros(4)
#: Nominal goal observation of the Ant (27-d: ``qpos[2:]`` then ``qvel``): the pose gymnasium-robotics
#: resets the Ant to (``ant.xml``'s ``qpos0``, no reset noise): torso height 0.75, upright orientation
#: quaternion (w, x, y, z) = (1, 0, 0, 0) in MuJoCo's order, all 8 hip and ankle angles 0, and zero
#: velocities. Every episode starts in this pose, so full-state goals are states of the data.
ANT_NOMINAL_OBSERVATION = np.concatenate([[0.75, 1.0, 0.0, 0.0, 0.0], np.zeros(8), np.zeros(14)])
#: indices of the observation that hold the agent's xy (written with the goal xy in a goal observation)
OBSERVATION_XY_INDICES = {"point": (0, 1), "ant": ()}
# gymnasium-robotics' PointMaze camera: distance 12.5 for its large maze (9 x 12 cells); bigger maps scale it
_CAMERA_DISTANCE = 12.5
_CAMERA_MAP_SIZE = (9, 12)


class MazeOracle:
    """
    Oracle subgoals of a maze (paper Fig. 7 right, App. D.1), as states in an env's goal space.

    The oracle subgoal of a state and a goal is at the world xy of the midpoint of the shortest grid
    path between their cells (:meth:`MazeGrid.oracle_xy`). As a state ``[observation, achieved_goal]``
    (the subgoal format of :class:`~sb3_ve.vesac.VESAC`) it is the agent at that xy in its nominal
    pose (:meth:`goal_observation`): ``[goal_observation(xy), goal_state(xy)]``.

    Instances are callables with the signature of ``VESAC(imitation_kwargs=dict(subgoal_oracle=...))``; get one from an env
    (``env.unwrapped.oracle``, or its method ``env.unwrapped.oracle_subgoal``) or from
    :func:`make_maze_oracle`.

    :param grid: the maze grid, with the agent's cell size
    :param nominal_observation: the observation of the agent at rest in its nominal pose (its xy
        entries, if any, are overwritten with the goal xy)
    :param observation_xy_indices: indices of ``nominal_observation`` holding the agent's xy
    :param goal_type: ``"xy"`` (goals are xy positions) or ``"full_state"`` (goals are ``[x, y, observation]``)
    """

    def __init__(
        self,
        grid: MazeGrid,
        nominal_observation: np.ndarray,
        observation_xy_indices: Sequence[int] = (),
        goal_type: str = "xy",
    ):
        if goal_type not in GOAL_TYPES:
            raise ValueError(f"Unknown goal_type {goal_type!r}: expected one of {GOAL_TYPES}.")
        self.grid = grid
        self.nominal_observation = np.asarray(nominal_observation, dtype=np.float64).copy()
        if self.nominal_observation.ndim != 1:
            raise ValueError(f"nominal_observation must be a vector, got shape {self.nominal_observation.shape}.")
        self.observation_xy_indices = tuple(int(i) for i in observation_xy_indices)
        if len(self.observation_xy_indices) not in (0, 2):
            raise ValueError(f"observation_xy_indices must be empty or 2 indices, got {self.observation_xy_indices}.")
        self.goal_type = goal_type
        self.obs_dim = len(self.nominal_observation)
        self.goal_dim = 2 if goal_type == "xy" else 2 + self.obs_dim

    def goal_observation(self, xy: np.ndarray) -> np.ndarray:
        """Observation of the agent at rest in its nominal pose at ``xy`` (shape (..., 2)), shape (..., obs_dim)."""
        xy = np.asarray(xy, dtype=np.float64)
        observation = np.broadcast_to(self.nominal_observation, (*xy.shape[:-1], self.obs_dim)).copy()
        if self.observation_xy_indices:
            observation[..., list(self.observation_xy_indices)] = xy
        return observation

    def goal_state(self, xy: np.ndarray) -> np.ndarray:
        """Goal-space vector of the agent at rest at ``xy`` (..., 2): ``xy`` or ``[xy, goal_observation(xy)]``."""
        xy = np.asarray(xy, dtype=np.float64)
        if self.goal_type == "xy":
            return xy.copy()
        return np.concatenate([xy, self.goal_observation(xy)], axis=-1)

    def subgoal_xy(self, observations: dict[str, np.ndarray], desired_goal: np.ndarray) -> np.ndarray:
        """Oracle subgoal xy per row: midpoint of the shortest path from ``achieved_goal[..., :2]`` to the goal's xy."""
        achieved = np.asarray(observations["achieved_goal"], dtype=np.float64)
        desired = np.asarray(desired_goal, dtype=np.float64)
        if achieved.shape[-1] != self.goal_dim or desired.shape[-1] != self.goal_dim:
            raise ValueError(
                f"Expected goals of dimension {self.goal_dim} ({self.goal_type} goals), got achieved_goal "
                f"{achieved.shape} and desired_goal {desired.shape}."
            )
        return self.grid.oracle_xy(achieved[..., :2], desired[..., :2])

    def __call__(self, observations: dict[str, np.ndarray], desired_goal: np.ndarray) -> np.ndarray:
        """
        Oracle subgoal states, one per row, for ``VESAC(imitation_kwargs=dict(subgoal_source="oracle", subgoal_oracle=...))``.

        :param observations: dict with (at least) ``achieved_goal`` of shape (batch, goal_dim)
        :param desired_goal: goals, shape (batch, goal_dim)
        :return: subgoal states ``[observation, achieved_goal]``, shape (batch, obs_dim + goal_dim)
        """
        return self.state_at(self.subgoal_xy(observations, desired_goal))

    def state_at(self, xy: np.ndarray) -> np.ndarray:
        """The state ``[goal_observation(xy), goal_state(xy)]`` of the agent at rest at ``xy`` (..., 2), (..., state dim)."""
        return np.concatenate([self.goal_observation(xy), self.goal_state(xy)], axis=-1)

    def subgoal_mse(
        self,
        subgoals: np.ndarray,
        observations: dict[str, np.ndarray],
        desired_goal: np.ndarray,
        xy_only: bool = True,
    ) -> float:
        """
        Mean squared error of subgoal states to the oracle subgoals (paper App. D.1, Fig. 10).

        :param subgoals: predicted subgoal states ``[observation, achieved_goal]``, shape (batch, obs_dim + goal_dim)
        :param observations: dict with ``achieved_goal`` (batch, goal_dim) of the states
        :param desired_goal: goals, shape (batch, goal_dim)
        :param xy_only: compare the subgoals' achieved-goal xy only (the part the oracle knows; the
            rest of an oracle state is a nominal pose), else all dims of the state
        :return: the mean over rows (and compared dims) of the squared difference
        """
        subgoals = np.asarray(subgoals, dtype=np.float64)
        if subgoals.shape[-1] != self.obs_dim + self.goal_dim:
            raise ValueError(f"Subgoal states have dimension {self.obs_dim + self.goal_dim}, got {subgoals.shape}.")
        oracle = self(observations, desired_goal)
        if xy_only:
            xy = slice(self.obs_dim, self.obs_dim + 2)
            return float(np.mean((subgoals[..., xy] - oracle[..., xy]) ** 2))
        return float(np.mean((subgoals - oracle) ** 2))


def make_maze_oracle(maze: str | MazeMap = "U", agent: str = "point", goal_type: str = "xy") -> MazeOracle:
    """
    Oracle subgoals for a maze without building the env (same result as ``env.unwrapped.oracle``).

    :param maze: maze name (a key of :data:`~sb3_ve.envs.maze_grid.MAZE_MAPS`) or map
    :param agent: ``"point"`` (PointMaze, cell size 1) or ``"ant"`` (AntMaze, cell size 4, 27-d observation)
    :param goal_type: ``"xy"`` or ``"full_state"``
    :return: a :class:`MazeOracle`, callable as ``oracle(observations, desired_goal)``
    """
    if agent not in CELL_SIZES:
        raise ValueError(f"Unknown agent {agent!r}: expected one of {sorted(CELL_SIZES)}.")
    nominal = POINT_NOMINAL_OBSERVATION if agent == "point" else ANT_NOMINAL_OBSERVATION
    return MazeOracle(MazeGrid(maze, CELL_SIZES[agent]), nominal, OBSERVATION_XY_INDICES[agent], goal_type)


def waypoint_action(grid: MazeGrid, observation: np.ndarray, goal_xy: np.ndarray, gain: float = 10.0) -> np.ndarray:
    """
    Action of a scripted point-mass controller that follows the shortest grid path to the goal.

    It steers towards :meth:`MazeGrid.waypoint` (the next cell centre on the shortest path, the goal
    itself in the goal's cell) with a proportional-derivative force ``gain * (target - xy) - velocity``,
    clipped to the action bounds [-1, 1].

    :param grid: the maze grid (cell size 1, the point mass's)
    :param observation: the point mass's observation ``[x, y, vx, vy]``
    :param goal_xy: the goal's xy (``desired_goal[:2]``)
    :param gain: the proportional gain (force per unit of distance)
    :return: the action, shape (2,)
    """
    observation = np.asarray(observation, dtype=np.float64)
    xy, velocity = observation[:2], observation[2:4]
    target = grid.waypoint(xy, np.asarray(goal_xy, dtype=np.float64)[:2])
    return np.clip(gain * (target - xy) - velocity, -1.0, 1.0)


class _MazeVEMixin:
    """Task distributions, full-state goals and oracle subgoals on top of a gymnasium-robotics MazeEnv."""

    # set by gymnasium-robotics' MazeEnv / the concrete classes
    goal: np.ndarray
    reset_pos: np.ndarray
    np_random: np.random.Generator
    observation_space: spaces.Dict
    tmp_xml_file_path: str
    position_noise_range: float
    continuing_task: bool

    def _check_kwargs(self, kwargs: dict[str, Any]) -> None:
        fixed = {
            "maze_map": "pass a maze name ('U', 'S', 'W', 'Pi', 'Large', 'Giant') or a map as `maze`",
            "reward_type": "the reward is sparse (paper §3.1)",
            "continuing_task": "use terminate_on_success",
            "reset_target": "a VE episode has one goal (the goal never moves)",
        }
        for key, why in fixed.items():
            if key in kwargs:
                raise ValueError(f"{type(self).__name__} sets {key!r} itself: {why}.")

    def _setup(
        self,
        grid: MazeGrid,
        task: str,
        goal_type: str,
        nominal_observation: np.ndarray,
        observation_xy_indices: Sequence[int],
        position_noise_range: float,
    ) -> None:
        if not 0.0 <= position_noise_range < 0.5:
            raise ValueError(f"position_noise_range must be in [0, 0.5) cell widths, got {position_noise_range}.")
        self.position_noise_range = float(position_noise_range)
        self.grid = grid
        self.oracle = MazeOracle(grid, nominal_observation, observation_xy_indices, goal_type)
        self.goal_type = goal_type
        self._task_pairs = {name: grid.task_pairs(name) for name in TASKS if grid.has_tasks(name)}
        self._check_task(task)
        self.task = task
        self._episode_task = task
        self._pending_start: tuple[int, int] | None = None
        self._desired_goal = np.zeros(self.oracle.goal_dim)
        #: (start cell, goal cell) of the current episode, ``(row, col)`` each
        self.task_cells: tuple[tuple[int, int], tuple[int, int]] | None = None
        if goal_type == "full_state":
            obs_space = self.observation_space["observation"]
            goal_space = spaces.Box(-np.inf, np.inf, shape=(self.oracle.goal_dim,), dtype=np.float64)
            self.observation_space = spaces.Dict(
                {"observation": obs_space, "achieved_goal": goal_space, "desired_goal": goal_space}
            )
        # gymnasium-robotics leaves the generated MJCF file in the temp folder; the model is compiled already
        try:
            os.remove(self.tmp_xml_file_path)
        except OSError:
            pass

    def _check_task(self, task: Any) -> None:
        if task not in TASKS:
            raise ValueError(f"Unknown task {task!r}: expected one of {TASKS}.")
        if task not in self._task_pairs:
            if task == "far":
                raise ValueError(f"Task 'far' needs two cells more than {STITCH_CELLS} cells apart: this maze has none.")
            raise ValueError(f"Task {task!r} needs the maze's sides: only the U-maze has them (paper Fig. 8).")

    # ------------------------------------------------------------------ task sampling
    def generate_target_goal(self) -> np.ndarray:
        """Goal cell centre of a task drawn from the episode's task distribution (gymnasium-robotics adds the noise)."""
        if self._episode_task == "uniform":
            return super().generate_target_goal()  # type: ignore[misc]
        pairs = self._task_pairs[self._episode_task]
        start, goal = pairs[int(self.np_random.integers(len(pairs)))]
        self._pending_start = start
        return self.grid.cell_to_xy(goal)

    def generate_reset_pos(self) -> np.ndarray:
        """Start cell centre of the task drawn with the goal (gymnasium-robotics' own for uniform tasks)."""
        if self._pending_start is None:
            return super().generate_reset_pos()  # type: ignore[misc]
        start, self._pending_start = self._pending_start, None
        return self.grid.cell_to_xy(start)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """
        Reset to a new task.

        :param seed: seed of the env's random generator
        :param options: ``{"task": name}`` draws this episode's task from another distribution
            (one of :data:`~sb3_ve.envs.maze_grid.TASKS`); gymnasium-robotics' ``{"goal_cell": (i, j),
            "reset_cell": (i, j)}`` set the cells directly (a cell left out is drawn uniformly)
        :return: observation and info; ``info["task_cells"]`` is ``(start cell, goal cell)``;
            ``info["success"]`` (gymnasium-robotics) and ``info["is_success"]`` (SB3) tell whether the goal is reached
        """
        options = dict(options or {})
        task = options.pop("task", None)
        cells = {key: options.pop(key) for key in ("goal_cell", "reset_cell") if key in options}
        if options:
            raise ValueError(f"Unknown reset options {sorted(options)}: expected 'task', 'goal_cell' or 'reset_cell'.")
        if task is not None and cells:
            raise ValueError("Pass either options['task'] or gymnasium-robotics' 'goal_cell' / 'reset_cell', not both.")
        if task is not None:
            self._check_task(task)
        self._episode_task = "uniform" if cells else (task or self.task)
        self._pending_start = None
        obs, info = super().reset(seed=seed, options=cells or None)  # type: ignore[misc]
        self.task_cells = (
            tuple(int(c) for c in self.grid.xy_to_cell(self.reset_pos)),
            tuple(int(c) for c in self.grid.xy_to_cell(self.goal)),
        )  # type: ignore[assignment]
        info["task_cells"] = self.task_cells
        info["is_success"] = info["success"]  # SB3's Monitor / EvalCallback read "is_success"
        self._desired_goal = self.oracle.goal_state(self.goal)
        return self._convert(obs), info

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], SupportsFloat, bool, bool, dict[str, Any]]:
        """
        gymnasium-robotics' step, with full-state goals if ``goal_type="full_state"``.

        :param action: the agent's action (force for the point mass, 8 torques for the Ant)
        :return: observation, sparse 1/0 reward, terminated, truncated (always False: the time limit
            wrapper truncates) and info (``success`` and ``is_success``)
        """
        obs, reward, terminated, truncated, info = super().step(action)  # type: ignore[misc]
        info["is_success"] = info["success"]
        if self.goal_type == "full_state":
            obs = self._convert(obs)
        return obs, reward, terminated, truncated, info

    def _convert(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.goal_type == "full_state":
            obs["achieved_goal"] = np.concatenate((obs["achieved_goal"], obs["observation"]))
            obs["desired_goal"] = self._desired_goal.copy()
        return obs

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """
        Sparse reward, vectorised over leading dims: 1 where the xy distance is <= 0.45, else 0.

        Only the first two goal dims (xy) count, for xy and full-state goals alike.

        :param achieved_goal: achieved goals, shape (..., goal_dim)
        :param desired_goal: desired goals, shape (..., goal_dim)
        :param info: ignored (gymnasium-robotics' signature)
        """
        if self.goal_type == "full_state":  # xy goals need no slicing (the step's hot path)
            achieved_goal, desired_goal = np.asarray(achieved_goal)[..., :2], np.asarray(desired_goal)[..., :2]
        return super().compute_reward(achieved_goal, desired_goal, info)  # type: ignore[misc]

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        """Whether the episode ends: on success (xy distance <= 0.45) if ``terminate_on_success``, else never."""
        if self.continuing_task:
            return False
        achieved_goal, desired_goal = np.asarray(achieved_goal), np.asarray(desired_goal)
        return super().compute_terminated(achieved_goal[..., :2], desired_goal[..., :2], info)  # type: ignore[misc]

    # ------------------------------------------------------------------ oracle
    def oracle_subgoal(self, observations: dict[str, np.ndarray], desired_goal: np.ndarray) -> np.ndarray:
        """
        Oracle subgoal states for
        ``VESAC(imitation_kwargs=dict(subgoal_source="oracle", subgoal_oracle=env.unwrapped.oracle_subgoal))``.

        :param observations: dict with ``achieved_goal`` of shape (batch, goal_dim)
        :param desired_goal: goals, shape (batch, goal_dim)
        :return: subgoal states ``[observation, achieved_goal]``, shape (batch, obs_dim + goal_dim)
        """
        return self.oracle(observations, desired_goal)

    @property
    def hardest_task(self) -> tuple[tuple[int, int], tuple[int, int]]:
        """(start cell, goal cell) of the hardest task."""
        return self.grid.hardest_task


_DOC_PARAMS = """
    :param maze: maze name (``"U"``, ``"S"``, ``"W"``, ``"Pi"``, ``"Large"``, ``"Giant"``;
        :data:`~sb3_ve.envs.maze_grid.MAZE_MAPS`) or a map of ``1`` wall / ``0`` free / ``"r"`` hardest-task start cells
    :param task: task distribution of the resets: ``"uniform"`` (training: start and goal cells
        uniform over ordered pairs of distinct free cells, as gymnasium-robotics draws them),
        ``"hardest"`` (start at ``r``, goal at the free cell farthest from it by shortest path; maps
        without ``r``: the farthest pair), ``"same_side"`` / ``"cross_side"`` (U-maze only: constrained
        training / evaluation tasks of paper Fig. 8, sides in :data:`~sb3_ve.envs.maze_grid.U_MAZE_SIDES`),
        ``"stitch"`` / ``"far"`` (cells at most / more than :data:`~sb3_ve.envs.maze_grid.STITCH_CELLS`
        apart by shortest path: stitching training / evaluation tasks)
    :param goal_type: ``"xy"`` (goal = agent xy) or ``"full_state"`` (goal = ``[x, y, observation]``)
    :param terminate_on_success: end the episode (``terminated=True``) when the goal is reached
        (gymnasium-robotics' ``continuing_task=False``); by default episodes only end by time limit
    :param position_noise_range: half-width, in cell widths, of the uniform noise gymnasium-robotics
        adds to each coordinate of the start and goal cell centres
    :param render_mode: gymnasium render mode
"""


class PointMazeVEEnv(_MazeVEMixin, PointMazeEnv):
    __doc__ = (
        """
    gymnasium-robotics' PointMaze (a force-actuated ball, cell size 1) on the paper's mazes.

    Observation ``[x, y, vx, vy]`` (float64); full-state goals are ``[x, y, x, y, vx, vy]`` and
    ``desired_goal = [gx, gy, gx, gy, 0, 0]``. Sparse 1/0 reward (the registered ids add
    :class:`~sb3_ve.envs.wrappers.MinusOneRewardWrapper`). See :mod:`sb3_ve.envs.mazes`.

    One simulation step is MuJoCo's 0.01 s. At ``action_repeat=1`` (gymnasium-robotics' and the ``-v0``
    ids' control rate, 100 Hz) the hardest tasks of S, W and Pi take several times the critic's horizon
    1 / (1 - gamma) = 100 steps at gamma = 0.99, so ``|V|`` sits near its clamp at 100 on them;
    ``action_repeat`` shortens every horizon by its factor. The ``-v1`` ids use
    :data:`~sb3_ve.envs.registration.POINT_MAZE_ACTION_REPEAT` (20 Hz, the Ant's control rate).
"""
        + _DOC_PARAMS
        + """    :param action_repeat: apply each action this many times (a frame skip); one env step then covers
        ``action_repeat`` simulation steps, and the observation, reward and success are those after the last
        of them. 1 (default) keeps gymnasium-robotics' (and the paper's) dynamics. Scale
        ``max_episode_steps`` down with it, e.g. ``gym.make("sb3_ve/PointMaze-U-v0", action_repeat=4,
        max_episode_steps=75)``; the ``-v1`` ids set both
    :param kwargs: passed to ``PointMazeEnv`` (e.g. ``camera_id``, ``width``, ``height``)
    """
    )

    def __init__(
        self,
        maze: str | MazeMap = "U",
        task: str = "uniform",
        goal_type: str = "xy",
        terminate_on_success: bool = False,
        position_noise_range: float = 0.25,
        render_mode: str | None = None,
        action_repeat: int = 1,
        **kwargs: Any,
    ):
        self._check_kwargs(kwargs)
        if goal_type not in GOAL_TYPES:
            raise ValueError(f"Unknown goal_type {goal_type!r}: expected one of {GOAL_TYPES}.")
        if int(action_repeat) != action_repeat or action_repeat < 1:
            raise ValueError(f"action_repeat must be an integer >= 1 (simulation steps per env step), got {action_repeat}.")
        self.action_repeat = int(action_repeat)
        grid = MazeGrid(maze, CELL_SIZES["point"])
        PointMazeEnv.__init__(
            self,
            maze_map=grid.gym_maze_map,
            render_mode=render_mode,
            reward_type="sparse",
            continuing_task=not terminate_on_success,
            reset_target=False,
            **kwargs,
        )
        self._setup(grid, task, goal_type, POINT_NOMINAL_OBSERVATION, OBSERVATION_XY_INDICES["point"], position_noise_range)
        scale = max(grid.n_rows / _CAMERA_MAP_SIZE[0], grid.n_cols / _CAMERA_MAP_SIZE[1])
        if scale > 1:  # a map bigger than gymnasium-robotics' large maze: move the camera back to show all of it
            self.point_env.mujoco_renderer.default_cam_config = {"distance": 1.2 * _CAMERA_DISTANCE * scale}
        EzPickle.__init__(
            self,
            maze=maze,
            task=task,
            goal_type=goal_type,
            terminate_on_success=terminate_on_success,
            position_noise_range=position_noise_range,
            render_mode=render_mode,
            action_repeat=action_repeat,
            **kwargs,
        )

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], SupportsFloat, bool, bool, dict[str, Any]]:
        """
        ``action_repeat`` simulation steps with the same action (one, by default).

        :param action: the force on the ball
        :return: observation, sparse 1/0 reward, terminated, truncated and info after the last simulation step
            (earlier if the episode terminated on success)
        """
        for _ in range(self.action_repeat):
            obs, reward, terminated, truncated, info = super().step(action)
            if terminated or truncated:
                break
        return obs, reward, terminated, truncated, info


class AntMazeVEEnv(_MazeVEMixin, AntMazeEnv):
    __doc__ = (
        """
    gymnasium-robotics' AntMaze (v5, gymnasium's Ant-v5 model, cell size 4) on the paper's mazes.

    Observation: the Ant's 27-d ``[qpos[2:], qvel]`` (torso height, orientation quaternion (w, x, y, z),
    8 joint angles, 14 velocities), without xy and without contact forces. Full-state goals are the
    29-d ``[x, y, observation]`` and ``desired_goal = [gx, gy, ANT_NOMINAL_OBSERVATION]`` (the reset
    pose, see :data:`ANT_NOMINAL_OBSERVATION`). Episodes of the registered ids last 600 steps (paper
    App. F.3). Sparse 1/0 reward (the registered ids add
    :class:`~sb3_ve.envs.wrappers.MinusOneRewardWrapper`). See :mod:`sb3_ve.envs.mazes`.
"""
        + _DOC_PARAMS
        + """    :param include_cfrc_ext_in_observation: append the 78 contact forces to the observation
        (gymnasium's Ant-v5 default; off here: the paper's state is positions and velocities). Their
        nominal goal value is 0.
    :param kwargs: passed to ``AntMazeEnv`` and gymnasium's ``AntEnv`` (e.g. ``xml_file``, ``ctrl_cost_weight``)
    """
    )

    def __init__(
        self,
        maze: str | MazeMap = "U",
        task: str = "uniform",
        goal_type: str = "xy",
        terminate_on_success: bool = False,
        position_noise_range: float = 0.25,
        render_mode: str | None = None,
        include_cfrc_ext_in_observation: bool = False,
        **kwargs: Any,
    ):
        self._check_kwargs(kwargs)
        if goal_type not in GOAL_TYPES:
            raise ValueError(f"Unknown goal_type {goal_type!r}: expected one of {GOAL_TYPES}.")
        grid = MazeGrid(maze, CELL_SIZES["ant"])
        AntMazeEnv.__init__(
            self,
            render_mode=render_mode,
            maze_map=grid.gym_maze_map,
            reward_type="sparse",
            continuing_task=not terminate_on_success,
            reset_target=False,
            include_cfrc_ext_in_observation=include_cfrc_ext_in_observation,
            **kwargs,
        )
        obs_dim = self.ant_env.observation_space.shape[0] - 2  # type: ignore[index]
        rest = np.concatenate([self.ant_env.init_qpos[2:], self.ant_env.init_qvel])
        nominal = np.zeros(obs_dim)  # contact forces (if observed) are 0 in the nominal pose
        nominal[: len(rest)] = rest
        self._setup(grid, task, goal_type, nominal, OBSERVATION_XY_INDICES["ant"], position_noise_range)
        EzPickle.__init__(
            self,
            maze=maze,
            task=task,
            goal_type=goal_type,
            terminate_on_success=terminate_on_success,
            position_noise_range=position_noise_range,
            render_mode=render_mode,
            include_cfrc_ext_in_observation=include_cfrc_ext_in_observation,
            **kwargs,
        )
