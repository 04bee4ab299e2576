"""
The Ant mazes that the VE authors train on (VE's and RIS's ``train_ant.py``), rebuilt on current MuJoCo.

The authors do not use gymnasium-robotics: their ``train_ant.py`` makes the multiworld (LEAP branch)
envs bundled with their code, ``AntULongTrainEnv-v0`` / ``AntULongTestEnv-v0`` (the paper's U-maze),
``AntFbMedTrainEnv-v1`` / ``-TestEnv-v1`` (S), ``AntMazeMedTrainEnv-v1`` / ``-TestEnv-v1`` (Π) and
``AntFgMedTrainEnv-v1`` / ``-TestEnv-v1`` (W). :class:`MultiworldAntMazeEnv` is our own env with
their facts (read from ``multiworld/envs/mujoco/classic_mujoco/ant_maze.py``, ``ant.py``, the
``__init__.py`` registrations and the XMLs; the docs' Environments page lists them and every
difference that remains):

* **model**: gymnasium's Ant model (``ant.xml``, the same body, joints, limits and actuators as the
  authors' ``ant_small.xml``) edited through :class:`mujoco.MjSpec` to the authors' gear 10 and
  RK4 time step 0.03 s, with the walls of :data:`ANT_MAZE_LAYOUTS` added as boxes; 5 MuJoCo steps
  per env step (dt = 0.15 s); actions are the 8 motor controls in [-1, 1];
* **resets** (``reset_and_goal_mode="uniform_pos_and_rot"``): the goal, then the start, each an xy
  drawn uniformly from a box and redrawn while it lies within 0.75 (the authors' ``ant_radius``) of
  a wall, and a heading drawn from 0°, 180°, 90°, -90°; the Ant starts at rest in the pose
  ``z = 0.565``, joints :data:`REST_JOINTS`. ``task="uniform"`` draws both from the maze's sampling
  box (the train envs), ``task="hardest"`` from the test envs' boxes (``test_mode_case_num=1``, the
  far start and goal of the paper's hardest task);
* **observation** (31-d, float64, :data:`OBSERVATION_LAYOUT`): torso xyz, cos and sin of the
  torso's roll, pitch and yaw, the 8 joint angles, the 14 joint velocities;
* **goals**: ``goal_type="full_state"`` (the authors'): ``achieved_goal`` is the observation and
  ``desired_goal`` the observation of the Ant at rest in the goal pose (zero velocities);
  ``goal_type="xy"``: the torso's xy and the goal xy;
* **reward** (paper §3.1): -1 per step until the goal, 0 at it, where the goal is reached when the
  xy distance is below :data:`SUCCESS_DISTANCE` (0.5); only the first two goal dims count;
* **oracle subgoals** (paper Fig. 7 right, App. D.1): the midpoint of the shortest path on a cell
  grid of the maze (:func:`ant_maze_grid`), as :class:`~sb3_ve.envs.mazes.MazeOracle` states.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, SupportsFloat

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.utils.ezpickle import EzPickle
from gymnasium_robotics.core import GoalEnv

from sb3_ve.envs.maze_grid import RESET, MazeCell, MazeGrid
from sb3_ve.envs.mazes import MazeOracle

#: success radius: the goal is reached when the torso's xy is closer than this to the goal's
SUCCESS_DISTANCE = 0.5
#: MuJoCo time step (s) and integrator of the authors' ``config_dt3.xml``
TIMESTEP = 0.03
#: MuJoCo steps per env step (multiworld ``AntEnv``'s default ``frame_skip``)
FRAME_SKIP = 5
#: motor gear of the authors' ``ant_gear10_*`` models (gymnasium's Ant: 150)
GEAR = 10.0
#: clearance of sampled starts and goals from the walls (multiworld ``AntMazeEnv.ant_radius``)
WALL_CLEARANCE = 0.75
#: torso height of the rest pose (multiworld ``AntEnv``'s ``init_qpos``)
REST_HEIGHT = 0.565
#: joint angles of the rest pose, in qpos order (hip_1, ankle_1, ..., hip_4, ankle_4), radians
REST_JOINTS = np.array([0.0, 1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0])
#: start and goal headings, as MuJoCo (w, x, y, z) quaternions: 0°, 180°, 90°, -90° about z
HEADING_QUATERNIONS = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.7071068, 0.0, 0.0, 0.7071068], [0.7071068, 0.0, 0.0, -0.7071068]]
)
_JOINTS = ("hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3", "hip_4", "ankle_4")
#: names of the 31 observation dims (the authors' ``use_euler=True, vel_in_state=True`` state)
OBSERVATION_LAYOUT: tuple[str, ...] = (
    *("x", "y", "z", "cos_roll", "sin_roll", "cos_pitch", "sin_pitch", "cos_yaw", "sin_yaw"),
    *_JOINTS,
    *("vx", "vy", "vz", "wx", "wy", "wz"),  # free joint: world linear velocity, local angular velocity
    *(f"{joint}_velocity" for joint in _JOINTS),
)
OBSERVATION_DIM = len(OBSERVATION_LAYOUT)
GOAL_TYPES = ("full_state", "xy")
TASKS = ("uniform", "hardest")

Box2 = tuple[tuple[float, float], tuple[float, float]]


@dataclass(frozen=True)
class AntMazeLayout:
    """
    One of the authors' Ant mazes, as multiworld's ``AntMazeEnv`` and its XML define it.

    :param name: multiworld's env name without ``TrainEnv`` / ``TestEnv`` (``"AntULong"``, ...)
    :param paper_name: the paper's name of the maze (``"U"``, ``"S"``, ``"Pi"``, ``"W"``)
    :param source: the authors' model file and ``maze_type``
    :param walls: wall boxes ``(x centre, y centre, x half-size, y half-size)``, inner walls first,
        1 high (half-size) on the floor
    :param interior: half-sizes (x, y) of the space inside the outer walls, centred on the origin
    :param sample_box: ``(low, high)`` xy of the training starts and goals (``goal_low`` / ``goal_high``)
    :param test_start: ``(low, high)`` xy of the hardest task's start (``test_mode_case_num=1``)
    :param test_goal: ``(low, high)`` xy of the hardest task's goal
    :param cell_size: cell width of the oracle's grid (:func:`ant_maze_grid`)
    """

    name: str
    paper_name: str
    source: str
    walls: tuple[tuple[float, float, float, float], ...]
    interior: tuple[float, float]
    sample_box: Box2
    test_start: Box2
    test_goal: Box2
    cell_size: float


def _outer(half_x: float, half_y: float) -> tuple[tuple[float, float, float, float], ...]:
    """Outer walls 2 thick around ``[-half_x, half_x] x [-half_y, half_y]`` (as in every authors' maze XML)."""
    return (
        (0.0, half_y + 1.0, half_x, 1.0),
        (0.0, -half_y - 1.0, half_x, 1.0),
        (half_x + 1.0, 0.0, 1.0, half_y + 2.0),
        (-half_x - 1.0, 0.0, 1.0, half_y + 2.0),
    )


#: the four mazes by multiworld name (the paper's U, S, Π and W)
ANT_MAZE_LAYOUTS: dict[str, AntMazeLayout] = {
    layout.name: layout
    for layout in (
        AntMazeLayout(
            name="AntULong",
            paper_name="U",
            source="ant_gear10_dt3_u_long.xml (u_long.xml), maze_type 'u-long'",
            walls=((0.0, 1.5, 0.75, 7.5), *_outer(3.75, 9.0)),
            interior=(3.75, 9.0),
            sample_box=((-3.75, -9.0), (3.75, 9.0)),
            test_start=((-2.5, 7.25), (-2.0, 7.75)),
            test_goal=((2.0, 7.25), (2.5, 7.75)),
            cell_size=1.5,
        ),
        AntMazeLayout(
            name="AntFbMed",
            paper_name="S",
            source="ant_gear10_dt3_fb_med.xml (fb_med.xml), maze_type 'fb-med'",
            walls=((-2.25, 1.5, 0.75, 4.5), (2.25, -1.5, 0.75, 4.5), *_outer(6.0, 6.0)),
            interior=(6.0, 6.0),
            sample_box=((-7.0, -7.0), (7.0, 7.0)),
            test_start=((-4.75, 4.25), (-4.25, 4.75)),
            test_goal=((4.25, -4.75), (4.75, -4.25)),
            cell_size=1.5,
        ),
        AntMazeLayout(
            name="AntMazeMed",
            paper_name="Pi",
            source="ant_gear10_dt3_maze_med.xml (maze_med.xml), maze_type 'maze-med'",
            walls=(
                (2.375, 3.25, 1.625, 0.75),
                (-2.375, 3.25, 1.625, 0.75),
                (0.0, 2.0, 0.75, 6.0),
                (6.0, -2.25, 2.0, 0.75),
                (-6.0, -2.25, 2.0, 0.75),
                *_outer(8.0, 8.0),
            ),
            interior=(8.0, 8.0),
            sample_box=((-8.0, -8.0), (8.0, 8.0)),
            test_start=((-2.5, 6.25), (-2.0, 6.75)),
            test_goal=((2.0, 6.25), (2.5, 6.75)),
            cell_size=1.0,
        ),
        AntMazeLayout(
            name="AntFgMed",
            paper_name="W",
            source="ant_gear10_dt3_fg_med.xml (fg_med.xml), maze_type 'fg-med'",
            walls=(
                (0.0, -3.25, 3.0, 0.75),
                (-3.75, 0.0, 0.75, 4.0),
                (3.75, 0.0, 0.75, 4.0),
                (0.0, -6.0, 0.75, 2.0),
                *_outer(8.0, 8.0),
            ),
            interior=(8.0, 8.0),
            sample_box=((-8.0, -8.0), (8.0, 8.0)),
            test_start=((-2.5, -6.75), (-2.0, -6.25)),
            test_goal=((2.0, -6.75), (2.5, -6.25)),
            cell_size=1.0,
        ),
    )
}
#: the paper's maze names -> multiworld names
PAPER_MAZE_NAMES = {layout.paper_name: name for name, layout in ANT_MAZE_LAYOUTS.items()}


def resolve_ant_maze(maze: str | AntMazeLayout) -> AntMazeLayout:
    """
    The layout of a maze given by multiworld name (``"AntULong"``), paper name (``"U"``, ``"Pi"``) or as a layout.

    :param maze: the name, or a layout (returned as it is)
    """
    if isinstance(maze, AntMazeLayout):
        return maze
    name = PAPER_MAZE_NAMES.get("Pi" if maze == "Π" else maze, maze)
    if name not in ANT_MAZE_LAYOUTS:
        raise ValueError(
            f"Unknown Ant maze {maze!r}: expected one of {sorted(ANT_MAZE_LAYOUTS)} or the paper's {sorted(PAPER_MAZE_NAMES)}."
        )
    return ANT_MAZE_LAYOUTS[name]


def in_walls(layout: AntMazeLayout, xy: np.ndarray, clearance: float = 0.0) -> np.ndarray:
    """
    Whether positions lie strictly inside a wall box grown by ``clearance`` per side (multiworld's ``Wall.contains_point``).

    :param layout: the maze
    :param xy: positions, shape (..., 2)
    :param clearance: margin added to each wall's half-sizes
    :return: booleans, shape (...)
    """
    xy = np.asarray(xy, dtype=np.float64)
    walls = np.asarray(layout.walls)
    dx = np.abs(xy[..., None, 0] - walls[:, 0]) < walls[:, 2] + clearance
    dy = np.abs(xy[..., None, 1] - walls[:, 1]) < walls[:, 3] + clearance
    return np.any(dx & dy, axis=-1)


@functools.cache
def _grid(name: str) -> MazeGrid:
    layout = ANT_MAZE_LAYOUTS[name]
    size = layout.cell_size
    n_cols = round(2 * layout.interior[0] / size) + 2
    n_rows = round(2 * layout.interior[1] / size) + 2
    walls = np.asarray(layout.walls)
    start_xy = np.mean(layout.test_start, axis=0)
    maze_map: list[list[MazeCell]] = []
    for i in range(n_rows):
        row: list[MazeCell] = []
        for j in range(n_cols):
            x = (j + 0.5) * size - n_cols * size / 2
            y = n_rows * size / 2 - (i + 0.5) * size
            # a cell is a wall if a wall box covers part of it (of positive area)
            overlap = (np.abs(x - walls[:, 0]) < walls[:, 2] + size / 2 - 1e-9) & (
                np.abs(y - walls[:, 1]) < walls[:, 3] + size / 2 - 1e-9
            )
            border = i in (0, n_rows - 1) or j in (0, n_cols - 1)
            row.append(1 if border or overlap.any() else 0)
        maze_map.append(row)
    row_of_start = int(np.floor((n_rows * size / 2 - start_xy[1]) / size))
    col_of_start = int(np.floor((start_xy[0] + n_cols * size / 2) / size))
    maze_map[row_of_start][col_of_start] = RESET
    return MazeGrid(maze_map, size)


def ant_maze_grid(maze: str | AntMazeLayout) -> MazeGrid:
    """
    The cell grid of a maze for BFS distances and oracle subgoals (cached per maze).

    Cells are ``layout.cell_size`` wide (1.5 for U and S, whose walls lie on that grid; 1 for Π and
    W), the grid covers the interior plus a border of wall cells, and a cell is a wall if a wall
    box covers part of it, so walls at ±0.75 (Π, W) widen to ±1 in the grid. The ``"r"`` cell
    holds the hardest task's start.

    :param maze: multiworld name, paper name or layout
    """
    return _grid(resolve_ant_maze(maze).name)


def euler_features(quaternion: np.ndarray) -> np.ndarray:
    """
    cos and sin of the roll, pitch and yaw of MuJoCo (w, x, y, z) quaternions (rotation Rz(yaw) Ry(pitch) Rx(roll)).

    :param quaternion: unit quaternions, shape (..., 4)
    :return: ``[cos roll, sin roll, cos pitch, sin pitch, cos yaw, sin yaw]``, shape (..., 6)
    """
    w, x, y, z = np.moveaxis(np.asarray(quaternion, dtype=np.float64), -1, 0)
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)], axis=-1)


def state_observation(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """
    The 31-d observation (:data:`OBSERVATION_LAYOUT`) of the Ant's joint positions and velocities.

    :param qpos: positions, shape (..., 15): torso xyz, torso quaternion (w, x, y, z), 8 joint angles
    :param qvel: velocities, shape (..., 14)
    :return: observations, shape (..., 31)
    """
    qpos, qvel = np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64)
    return np.concatenate([qpos[..., :3], euler_features(qpos[..., 3:7]), qpos[..., 7:15], qvel[..., :14]], axis=-1)


def rest_qpos(xy: np.ndarray, quaternion: np.ndarray = HEADING_QUATERNIONS[0]) -> np.ndarray:
    """
    ``qpos`` of the Ant at rest (height :data:`REST_HEIGHT`, joints :data:`REST_JOINTS`) at ``xy``.

    :param xy: torso positions, shape (..., 2)
    :param quaternion: torso orientation (w, x, y, z), shape (4,) or (..., 4); default heading 0°
    :return: positions, shape (..., 15)
    """
    xy = np.asarray(xy, dtype=np.float64)
    shape = xy.shape[:-1]
    height = np.full((*shape, 1), REST_HEIGHT)
    quaternion = np.broadcast_to(np.asarray(quaternion, dtype=np.float64), (*shape, 4))
    return np.concatenate([xy, height, quaternion, np.broadcast_to(REST_JOINTS, (*shape, 8))], axis=-1)


#: observation of the Ant at rest, heading 0°, at xy (0, 0): the oracle's nominal pose
NOMINAL_OBSERVATION = state_observation(rest_qpos(np.zeros(2)), np.zeros(14))


class StateGoalMazeOracle(MazeOracle):
    """
    :class:`~sb3_ve.envs.mazes.MazeOracle` for goals that are the observation itself (the authors'
    full-state goals, xy first): ``goal_state(xy)`` is ``goal_observation(xy)`` and goals are
    ``obs_dim``-dimensional.

    :param grid: the maze grid
    :param nominal_observation: the observation of the Ant at rest (xy entries overwritten)
    :param observation_xy_indices: indices of the observation's xy
    """

    def __init__(self, grid: MazeGrid, nominal_observation: np.ndarray, observation_xy_indices: tuple[int, int] = (0, 1)):
        super().__init__(grid, nominal_observation, observation_xy_indices, goal_type="full_state")
        self.goal_dim = self.obs_dim

    def goal_state(self, xy: np.ndarray) -> np.ndarray:
        """
        Goal of the agent at rest at ``xy``: its observation.

        :param xy: positions, shape (..., 2)
        :return: goals, shape (..., obs_dim)
        """
        return self.goal_observation(xy)


class MultiworldAntMazeEnv(MujocoEnv, GoalEnv, EzPickle):
    """
    The authors' Ant mazes (multiworld's LEAP ``AntMazeEnv``) as a goal env on current MuJoCo.

    See :mod:`sb3_ve.envs.ant_mazes` for the model, the resets, the 31-d observation, the goals,
    the reward and the oracle. Registered ids (:mod:`sb3_ve.envs.registration`, 600-step episodes):
    ``sb3_ve/AntULong-v0`` (training tasks, full-state goals), ``sb3_ve/AntULong-Hardest-v0`` (the
    authors' test task), ``sb3_ve/AntULong-XY-v0`` and ``-XY-Hardest-v0`` (xy goals), and likewise
    for ``AntFbMed`` (S), ``AntMazeMed`` (Π) and ``AntFgMed`` (W).

    :param maze: multiworld name (``"AntULong"``, ``"AntFbMed"``, ``"AntMazeMed"``, ``"AntFgMed"``),
        paper name (``"U"``, ``"S"``, ``"Pi"``, ``"W"``) or an :class:`AntMazeLayout`
    :param task: ``"uniform"`` (the train envs' starts and goals) or ``"hardest"`` (the test envs');
        ``reset(options={"task": ...})`` overrides it for one episode
    :param goal_type: ``"full_state"`` (goals are 31-d states, the authors') or ``"xy"``
    :param terminate_on_success: end the episode (``terminated=True``) when the goal is reached; by
        default episodes end by time limit only
    :param random_headings: draw the start and goal headings from 0°, 180°, 90°, -90° (the authors'
        ``uniform_pos_and_rot``); False keeps both at 0°
    :param render_mode: gymnasium render mode
    :param kwargs: passed to :class:`gymnasium.envs.mujoco.mujoco_env.MujocoEnv` (``width``, ``height``, ``camera_id``, ...)
    """

    metadata: dict[str, Any] = {  # noqa: RUF012  (gymnasium's Env.metadata is an instance-overridable attribute)
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
        "render_fps": round(1.0 / (TIMESTEP * FRAME_SKIP)),
    }

    #: number of tries to draw a start or goal clear of the walls
    max_sampling_tries = 10_000

    def __init__(
        self,
        maze: str | AntMazeLayout = "AntULong",
        task: str = "uniform",
        goal_type: str = "full_state",
        terminate_on_success: bool = False,
        random_headings: bool = True,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        if goal_type not in GOAL_TYPES:
            raise ValueError(f"Unknown goal_type {goal_type!r}: expected one of {GOAL_TYPES}.")
        self.layout = resolve_ant_maze(maze)
        self._check_task(task)
        self.task, self._episode_task = task, task
        self.goal_type = goal_type
        self.terminate_on_success = bool(terminate_on_success)
        self.random_headings = bool(random_headings)
        extent = max(self.layout.interior) + 2.0
        camera = {"trackbodyid": -1, "distance": 2.6 * extent, "elevation": -90.0, "lookat": np.zeros(3)}
        MujocoEnv.__init__(
            self,
            "ant.xml",  # gymnasium's Ant model, edited in _initialize_simulation
            FRAME_SKIP,
            observation_space=None,
            default_camera_config=kwargs.pop("default_camera_config", camera),
            render_mode=render_mode,
            **kwargs,
        )
        self._torso = self.model.body("torso").id
        self._goal_site = self.model.site("goal").id
        goal_dim = OBSERVATION_DIM if goal_type == "full_state" else 2
        goal_space = spaces.Box(-np.inf, np.inf, shape=(goal_dim,), dtype=np.float64)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-np.inf, np.inf, shape=(OBSERVATION_DIM,), dtype=np.float64),
                "achieved_goal": goal_space,
                "desired_goal": goal_space,
            }
        )
        self.grid = ant_maze_grid(self.layout)
        if goal_type == "full_state":
            self.oracle: MazeOracle = StateGoalMazeOracle(self.grid, NOMINAL_OBSERVATION)
        else:
            self.oracle = MazeOracle(self.grid, NOMINAL_OBSERVATION, (0, 1), goal_type="xy")
        #: goal xy of the episode and the desired goal (31-d goal state or xy)
        self.goal_xy = np.zeros(2)
        self.goal = np.zeros(goal_dim)
        EzPickle.__init__(
            self,
            maze=maze,
            task=task,
            goal_type=goal_type,
            terminate_on_success=terminate_on_success,
            random_headings=random_headings,
            render_mode=render_mode,
            **kwargs,
        )

    # ------------------------------------------------------------------ model
    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """gymnasium's ``ant.xml`` with the authors' gear and time step, the maze's walls and a goal marker."""
        spec = mujoco.MjSpec.from_file(self.fullpath)
        spec.option.timestep = TIMESTEP
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
        for actuator in spec.actuators:
            actuator.gear[0] = GEAR
        spec.geom("floor").size = [50.0, 50.0, 50.0]
        for k, (x, y, half_x, half_y) in enumerate(self.layout.walls):
            spec.worldbody.add_geom(
                name=f"wall_{k}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[x, y, 0.0],
                size=[half_x, half_y, 1.0],
                contype=3,
                conaffinity=3,  # the authors' values: the Ant's geoms (contype 1) collide with them
                rgba=[0.12, 0.4, 0.9, 1.0],
            )
        spec.worldbody.add_site(name="goal", pos=[0.0, 0.0, -1.0], size=[SUCCESS_DISTANCE, 0.0, 0.0], rgba=[0, 1, 1, 0.5])
        model = spec.compile()
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    # ------------------------------------------------------------------ tasks
    def _check_task(self, task: Any) -> None:
        if task not in TASKS:
            raise ValueError(f"Unknown task {task!r}: expected one of {TASKS}.")

    @property
    def test_task(self) -> tuple[Box2, Box2]:
        """``(start box, goal box)`` of the hardest task, each ``(low xy, high xy)`` (the authors' test env)."""
        return self.layout.test_start, self.layout.test_goal

    def _sample_xy(self, box: Box2) -> np.ndarray:
        """Uniform in ``box``, redrawn while within :data:`WALL_CLEARANCE` of a wall (multiworld's ``_sample_uniform_xy``)."""
        low, high = np.asarray(box[0], dtype=np.float64), np.asarray(box[1], dtype=np.float64)
        for _ in range(self.max_sampling_tries):
            xy = self.np_random.uniform(low, high)
            if not in_walls(self.layout, xy, WALL_CLEARANCE):
                return xy
        raise RuntimeError(f"No position clear of the walls in {box} after {self.max_sampling_tries} tries.")

    def _sample_heading(self) -> np.ndarray:
        if not self.random_headings:
            return HEADING_QUATERNIONS[0]
        return HEADING_QUATERNIONS[int(self.np_random.integers(len(HEADING_QUATERNIONS)))]

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """
        Reset to a new task: the goal, then the start (see :mod:`sb3_ve.envs.ant_mazes`).

        :param seed: seed of the env's random generator
        :param options: ``{"task": "uniform" | "hardest"}`` draws this episode's task from that distribution
        :return: observation and info (``is_success``, ``xy_distance``)
        """
        options = dict(options or {})
        task = options.pop("task", self.task)
        if options:
            raise ValueError(f"Unknown reset options {sorted(options)}: expected 'task'.")
        self._check_task(task)
        self._episode_task = task
        return super().reset(seed=seed)

    def reset_model(self) -> dict[str, np.ndarray]:  # type: ignore[override]
        """Draw the goal and the start and put the Ant at rest at the start (MujocoEnv's reset hook)."""
        hardest = self._episode_task == "hardest"
        goal_box = self.layout.test_goal if hardest else self.layout.sample_box
        start_box = self.layout.test_start if hardest else self.layout.sample_box
        self.goal_xy = self._sample_xy(goal_box)
        goal_qpos = rest_qpos(self.goal_xy, self._sample_heading())
        full_goal = state_observation(goal_qpos, np.zeros(14))
        self.goal = full_goal if self.goal_type == "full_state" else self.goal_xy.copy()
        start_qpos = rest_qpos(self._sample_xy(start_box), self._sample_heading())
        self.model.site_pos[self._goal_site] = [*self.goal_xy, 0.75]
        self.set_state(start_qpos, np.zeros(self.model.nv))
        return self._get_obs()

    def _get_obs(self) -> dict[str, np.ndarray]:
        observation = state_observation(self.data.qpos, self.data.qvel)
        achieved = observation.copy() if self.goal_type == "full_state" else observation[:2].copy()
        return {"observation": observation, "achieved_goal": achieved, "desired_goal": self.goal.copy()}

    def _info(self) -> dict[str, Any]:
        distance = float(np.linalg.norm(self.data.qpos[:2] - self.goal_xy))
        return {"is_success": distance < SUCCESS_DISTANCE, "xy_distance": distance}

    def _get_reset_info(self) -> dict[str, Any]:
        return self._info()

    def step(  # type: ignore[override]
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], SupportsFloat, bool, bool, dict[str, Any]]:
        """
        Apply the 8 motor controls for 5 MuJoCo steps (0.15 s).

        :param action: controls in [-1, 1] (hip_4, ankle_4, hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3)
        :return: observation, reward (-1, or 0 at the goal), terminated (on success with
            ``terminate_on_success``), truncated (False: the time limit truncates) and info
            (``is_success``, ``xy_distance``)
        """
        self.do_simulation(action, self.frame_skip)
        obs = self._get_obs()
        info = self._info()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        if self.render_mode == "human":
            self.render()
        return obs, reward, self.terminate_on_success and info["is_success"], False, info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """
        -1 where the xy distance (the first two goal dims) is at least 0.5, 0 below it; vectorised.

        :param achieved_goal: achieved goals, shape (..., goal_dim)
        :param desired_goal: desired goals, shape (..., goal_dim)
        :param info: ignored
        :return: rewards, shape (...), float64
        """
        delta = np.asarray(achieved_goal, dtype=np.float64)[..., :2] - np.asarray(desired_goal, dtype=np.float64)[..., :2]
        return (np.linalg.norm(delta, axis=-1) < SUCCESS_DISTANCE).astype(np.float64) - 1.0

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        """Success ends the episode only with ``terminate_on_success``."""
        return bool(self.terminate_on_success and np.all(self.compute_reward(achieved_goal, desired_goal, info) == 0.0))

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        """Never: the time limit (600 steps for the registered ids) truncates."""
        return False

    # ------------------------------------------------------------------ oracle
    def oracle_subgoal(self, observations: dict[str, np.ndarray], desired_goal: np.ndarray) -> np.ndarray:
        """
        Oracle subgoal states for
        ``VESAC(imitation_kwargs=dict(subgoal_source="oracle", subgoal_oracle=env.unwrapped.oracle_subgoal))``.

        :param observations: dict with ``achieved_goal`` of shape (batch, goal_dim)
        :param desired_goal: goals, shape (batch, goal_dim)
        :return: subgoal states ``[observation, achieved_goal]``, shape (batch, 31 + goal_dim)
        """
        return self.oracle(observations, desired_goal)
