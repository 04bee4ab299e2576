"""The authors' own Ant mazes (multiworld / LEAP, VE's and RIS's train_ant.py) as sb3-ve goal envs."""

from __future__ import annotations

import pickle
import time
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_ve  # noqa: F401  (registers the ids)
from sb3_ve.callbacks import GoalEvalCallback, goal_eval_env_ids
from sb3_ve.envs.ant_mazes import (
    ANT_MAZE_LAYOUTS,
    HEADING_QUATERNIONS,
    OBSERVATION_LAYOUT,
    REST_JOINTS,
    MultiworldAntMazeEnv,
    StateGoalMazeOracle,
    ant_maze_grid,
    in_walls,
    rest_qpos,
)
from sb3_ve.envs.mazes import MazeOracle
from sb3_ve.envs.registration import MULTIWORLD_ANT_MAZES, multiworld_ant_maze_id

# The authors' numbers, as written in multiworld/envs/mujoco/classic_mujoco/ant_maze.py (VE's and RIS's copy):
# Wall(x centre, y centre, x half-size, y half-size) per maze_type, the test_mode_case_num=1 boxes and goal_low/high.
AUTHORS_WALLS = {
    "AntULong": [(0, 1.5, 0.75, 7.5), (0, 10.0, 3.75, 1), (0, -10.0, 3.75, 1), (4.75, 0, 1, 11.0), (-4.75, 0, 1, 11.0)],
    "AntFbMed": [
        (-2.25, 1.5, 0.75, 4.5),
        (2.25, -1.5, 0.75, 4.5),
        (0, 7.0, 6.0, 1),
        (0, -7.0, 6.0, 1),
        (7.0, 0, 1, 8.0),
        (-7.0, 0, 1, 8.0),
    ],
    "AntMazeMed": [
        (2.375, 3.25, 1.625, 0.75),
        (-2.375, 3.25, 1.625, 0.75),
        (0, 2, 0.75, 6),
        (6, -2.25, 2, 0.75),
        (-6, -2.25, 2, 0.75),
        (0, 9, 8, 1),
        (0, -9, 8, 1),
        (9, 0, 1, 10),
        (-9, 0, 1, 10),
    ],
    "AntFgMed": [
        (0, -3.25, 3, 0.75),
        (-3.75, 0, 0.75, 4),
        (3.75, 0, 0.75, 4),
        (0, -6, 0.75, 2),
        (0, 9, 8, 1),
        (0, -9, 8, 1),
        (9, 0, 1, 10),
        (-9, 0, 1, 10),
    ],
}
AUTHORS_TEST_TASK = {  # (reset_low, reset_high), (goal_low, goal_high)
    "AntULong": (((-2.5, 7.25), (-2.0, 7.75)), ((2.0, 7.25), (2.5, 7.75))),
    "AntFbMed": (((-4.75, 4.25), (-4.25, 4.75)), ((4.25, -4.75), (4.75, -4.25))),
    "AntMazeMed": (((-2.5, 6.25), (-2.0, 6.75)), ((2.0, 6.25), (2.5, 6.75))),
    "AntFgMed": (((-2.5, -6.75), (-2.0, -6.25)), ((2.0, -6.75), (2.5, -6.25))),
}
AUTHORS_GOAL_RANGE = {
    "AntULong": ((-3.75, -9.0), (3.75, 9.0)),
    "AntFbMed": ((-7.0, -7.0), (7.0, 7.0)),
    "AntMazeMed": ((-8.0, -8.0), (8.0, 8.0)),
    "AntFgMed": ((-8.0, -8.0), (8.0, 8.0)),
}


def quiet_make(env_id: str, **kwargs) -> gym.Env:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(env_id, **kwargs)


def test_ids_are_registered_with_600_step_episodes():
    ids = [
        multiworld_ant_maze_id(m, g, t)
        for m in MULTIWORLD_ANT_MAZES
        for g in ("full_state", "xy")
        for t in ("uniform", "hardest")
    ]
    assert len(set(ids)) == 16 and "sb3_ve/AntULong-v0" in ids and "sb3_ve/AntFgMed-XY-Hardest-v0" in ids
    for env_id in ids:
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == 600
        assert spec.kwargs["goal_type"] == ("xy" if "-XY" in env_id else "full_state")
        assert spec.kwargs["task"] == ("hardest" if "Hardest" in env_id else "uniform")
    env = quiet_make("sb3_ve/AntULong-v0")
    env.reset(seed=0)
    for step in range(1, 601):
        *_, terminated, truncated, _ = env.step(np.zeros(8, dtype=np.float32))
        assert not terminated and truncated == (step == 600)
    with pytest.raises(ValueError, match="Unknown Ant maze"):
        multiworld_ant_maze_id("AntUMed")


@pytest.mark.parametrize("env_id", ["sb3_ve/AntULong-v0", "sb3_ve/AntFgMed-XY-Hardest-v0"])
def test_env_checkers(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = quiet_make(env_id)
        gym_check_env(env.unwrapped, skip_render_check=True)
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env)


@pytest.mark.parametrize("maze", MULTIWORLD_ANT_MAZES)
def test_layouts_and_test_tasks_are_the_authors(maze):
    layout = ANT_MAZE_LAYOUTS[maze]
    assert [tuple(map(float, wall)) for wall in layout.walls] == [tuple(map(float, w)) for w in AUTHORS_WALLS[maze]]
    assert (layout.test_start, layout.test_goal) == AUTHORS_TEST_TASK[maze]
    assert layout.sample_box == AUTHORS_GOAL_RANGE[maze]
    env = MultiworldAntMazeEnv(maze, task="hardest")
    (start_low, start_high), (goal_low, goal_high) = AUTHORS_TEST_TASK[maze]
    starts, goals = [], []
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        starts.append(obs["observation"][:2])
        goals.append(obs["desired_goal"][:2])
    starts, goals = np.array(starts), np.array(goals)
    assert np.all((starts >= start_low) & (starts <= start_high)) and np.all((goals >= goal_low) & (goals <= goal_high))
    assert np.ptp(starts, axis=0).min() > 0.2 and np.ptp(goals, axis=0).min() > 0.2  # uniform in the boxes, not fixed
    # the hardest task is far: its start and goal lie on opposite sides of an inner wall, many grid cells apart
    grid = env.grid
    start_cell = grid.xy_to_cell(np.mean(layout.test_start, axis=0))
    goal_cell = grid.xy_to_cell(np.mean(layout.test_goal, axis=0))
    path_length = grid.distance(start_cell, goal_cell) * grid.cell_size
    straight = np.linalg.norm(np.mean(layout.test_goal, axis=0) - np.mean(layout.test_start, axis=0))
    assert path_length > 2.5 * straight


@pytest.mark.parametrize("maze", MULTIWORLD_ANT_MAZES)
def test_training_tasks_cover_the_free_space_clear_of_walls(maze):
    env = MultiworldAntMazeEnv(maze)
    layout = env.layout
    points, headings = [], set()
    env.reset(seed=0)
    for _ in range(300):
        obs, info = env.reset()
        points += [obs["observation"][:2], obs["desired_goal"][:2]]
        headings.add(tuple(np.round(obs["desired_goal"][7:9], 6)))
        assert np.isclose(info["xy_distance"], np.linalg.norm(obs["observation"][:2] - obs["desired_goal"][:2]))
    points = np.array(points)
    low, high = layout.sample_box
    assert np.all((points >= low) & (points <= high))
    assert not in_walls(layout, points, clearance=0.75).any()  # the authors' ant_radius
    assert headings == {(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)}  # cos, sin of yaw 0, 180, 90, -90
    # spread over the whole free space: every free grid cell whose centre is clear of the walls gets some points
    grid = env.grid
    cells = {tuple(cell) for cell in grid.xy_to_cell(points)}
    reachable = [cell for cell in grid.free_cells if not in_walls(layout, grid.cell_to_xy(cell), clearance=0.75)]
    assert len(reachable) > 10 and sum(cell in cells for cell in reachable) >= 0.9 * len(reachable)


def test_reward_convention_and_vectorised_compute_reward():
    rng = np.random.default_rng(0)
    for env_id, dim in (("sb3_ve/AntULong-v0", 31), ("sb3_ve/AntULong-XY-v0", 2)):
        env = quiet_make(env_id)
        obs, _ = env.reset(seed=0)
        assert obs["desired_goal"].shape == (dim,)
        achieved = rng.normal(size=(7, 5, dim)) * 3.0
        desired = achieved.copy()
        offset = rng.uniform(0.0, 1.0, size=(7, 5))
        angle = rng.uniform(0.0, 2 * np.pi, size=(7, 5))
        desired[..., 0] += offset * np.cos(angle)
        desired[..., 1] += offset * np.sin(angle)
        if dim > 2:
            desired[..., 2:] += rng.normal(size=(7, 5, dim - 2)) * 10.0  # only xy counts
        rewards = env.compute_reward(achieved, desired, {})
        assert rewards.shape == (7, 5) and set(np.unique(rewards)) <= {-1.0, 0.0}
        per_row = np.array(
            [
                [env.compute_reward(a, d, {}) for a, d in zip(ra, rd, strict=True)]
                for ra, rd in zip(achieved, desired, strict=True)
            ]
        )
        assert np.array_equal(rewards, per_row)
        assert np.array_equal(rewards == 0.0, offset < 0.5)  # success radius 0.5 in xy, strict as the authors'
        for _ in range(5):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info) == -1.0 + info["is_success"]
            assert not terminated and not truncated


def test_success_and_termination_at_the_goal():
    env = MultiworldAntMazeEnv("AntULong", terminate_on_success=True)
    env.reset(seed=1)
    for distance, success in ((0.3, True), (0.7, False)):
        qpos = rest_qpos(env.goal_xy + np.array([distance, 0.0]))
        env.set_state(qpos, np.zeros(14))
        obs, reward, terminated, _, info = env.step(np.zeros(8, dtype=np.float32))
        assert info["is_success"] is success and terminated is success and reward == (0.0 if success else -1.0)
        assert abs(info["xy_distance"] - distance) < 0.05
        assert env.compute_terminated(obs["achieved_goal"], obs["desired_goal"], info) is success


def test_observation_layout_and_euler_angles_match_the_torso_orientation():
    env = MultiworldAntMazeEnv("AntFbMed", goal_type="full_state")
    obs, _ = env.reset(seed=0)
    assert len(OBSERVATION_LAYOUT) == 31 and env.observation_space["observation"].shape == (31,)
    # the goal: the Ant at rest in the goal pose, upright, heading one of four
    goal = obs["desired_goal"]
    assert goal[2] == 0.565 and np.array_equal(goal[9:17], REST_JOINTS) and np.array_equal(goal[17:], np.zeros(14))
    assert np.allclose(goal[3:7], [1.0, 0.0, 1.0, 0.0])  # roll = pitch = 0
    rng = np.random.default_rng(0)
    torso = env.model.body("torso").id
    for _ in range(20):
        quaternion = rng.normal(size=4)
        quaternion /= np.linalg.norm(quaternion)
        qpos = np.concatenate([[1.0, -2.0, 0.8], quaternion, rng.uniform(-0.5, 0.5, 8)])
        qvel = rng.normal(size=14)
        env.set_state(qpos, qvel)
        observation = env._get_obs()["observation"]
        assert np.array_equal(observation[:3], qpos[:3]) and np.array_equal(observation[9:17], qpos[7:])
        assert np.array_equal(observation[17:], qvel)
        assert np.allclose(observation[3:9:2] ** 2 + observation[4:9:2] ** 2, 1.0)
        (cr, sr, cp, sp, cy, sy) = observation[3:9]
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        assert np.allclose(rz @ ry @ rx, env.data.xmat[torso].reshape(3, 3), atol=1e-9)
    # the four start headings are yaw turns, in MuJoCo's (w, x, y, z) order
    for quaternion, yaw in zip(HEADING_QUATERNIONS, (0.0, np.pi, np.pi / 2, -np.pi / 2), strict=True):
        env.set_state(rest_qpos(np.zeros(2), quaternion), np.zeros(14))
        assert np.allclose(env._get_obs()["observation"][3:9], [1, 0, 1, 0, np.cos(yaw), np.sin(yaw)], atol=1e-6)


@pytest.mark.parametrize("maze", MULTIWORLD_ANT_MAZES)
def test_walls_are_in_the_model_where_the_layout_says(maze):
    env = MultiworldAntMazeEnv(maze)
    env.reset(seed=0)
    model, data = env.model, env.data
    env.set_state(rest_qpos(np.array([100.0, 100.0])), np.zeros(14))  # the Ant out of the way of the rays
    floor = model.geom("floor").id
    walls = {model.geom(f"wall_{k}").id: wall for k, wall in enumerate(env.layout.walls)}
    geomid = np.zeros(1, dtype=np.int32)

    def ray_down(x: float, y: float) -> tuple[int, float]:
        distance = mujoco.mj_ray(model, data, np.array([x, y, 5.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
        return int(geomid[0]), distance

    for geom, (x, y, half_x, half_y) in walls.items():
        assert np.allclose(model.geom_size[geom], [half_x, half_y, 1.0]) and np.allclose(model.geom_pos[geom], [x, y, 0.0])
        hit, distance = ray_down(x, y)
        assert hit in walls and np.isclose(distance, 4.0)  # wall tops at z = 1
    for cell in env.grid.free_cells:  # the oracle's free cells are free in the model
        hit, distance = ray_down(*env.grid.cell_to_xy(cell))
        assert hit == floor and np.isclose(distance, 5.0), cell


def test_the_ant_cannot_pass_through_a_wall():
    env = MultiworldAntMazeEnv("AntULong", random_headings=False)
    env.reset(seed=0)
    model, data = env.model, env.data
    torso = model.body("torso").id
    walls = {model.geom(f"wall_{k}").id for k in range(len(env.layout.walls))}
    # pushed into the inner wall (x in [-0.75, 0.75]) from the left corridor, with a force that slides it on the floor
    env.set_state(rest_qpos(np.array([-2.25, 0.0])), np.zeros(14))
    data.xfrc_applied[torso, :3] = [12.0, 0.0, 0.0]
    xs, wall_contacts = [], 0
    for _ in range(80):
        env.step(np.zeros(8, dtype=np.float32))
        xs.append(data.qpos[0])
        wall_contacts += sum(c.geom1 in walls or c.geom2 in walls for c in data.contact[: data.ncon])
    assert max(xs) > -1.5 and max(xs) < -0.75 - 0.2 and wall_contacts > 0  # reached the wall, stopped at its face
    # the same push along the free corridor moves it far
    env.set_state(rest_qpos(np.array([-2.25, -5.0])), np.zeros(14))
    data.xfrc_applied[torso, :3] = [0.0, 12.0, 0.0]
    for _ in range(20):
        env.step(np.zeros(8, dtype=np.float32))
    assert data.qpos[1] > -2.0


@pytest.mark.parametrize("maze", MULTIWORLD_ANT_MAZES)
def test_oracle_subgoal_is_on_the_bfs_shortest_path(maze):
    env = MultiworldAntMazeEnv(maze, goal_type="full_state")
    xy_env = MultiworldAntMazeEnv(maze, goal_type="xy")
    grid = ant_maze_grid(maze)
    assert env.grid is grid and isinstance(env.oracle, StateGoalMazeOracle) and isinstance(xy_env.oracle, MazeOracle)
    rng = np.random.default_rng(0)
    cells = [grid.free_cells[k] for k in rng.integers(len(grid.free_cells), size=(64, 2)).reshape(-1)]
    xy = np.array([grid.cell_to_xy(cell) for cell in cells]).reshape(64, 2, 2)
    starts, goals = xy[:, 0], xy[:, 1]
    states = np.array([env.oracle.goal_state(s) for s in starts])
    goal_states = np.array([env.oracle.goal_state(g) for g in goals])
    subgoals = env.oracle_subgoal({"achieved_goal": states}, goal_states)
    assert subgoals.shape == (64, 62)
    assert np.array_equal(subgoals[:, :2], subgoals[:, 31:33])  # [observation, achieved goal = observation]
    xy_subgoals = xy_env.oracle_subgoal({"achieved_goal": starts}, goals)
    assert xy_subgoals.shape == (64, 33) and np.allclose(xy_subgoals[:, 31:], subgoals[:, 31:33])
    for start, goal, subgoal in zip(starts, goals, subgoals[:, 31:33], strict=True):
        a, b = grid.xy_to_cell(start), grid.xy_to_cell(goal)
        length = grid.distance(a, b)
        path = [grid.cell_to_xy(cell) for cell in grid.shortest_path(a, b)]
        # the subgoal is the centre of the path's middle cell (even length) or of its middle edge (odd)
        expected = 0.5 * (path[length // 2] + path[(length + 1) // 2])
        assert np.allclose(subgoal, expected)
        m = grid.xy_to_cell(path[length // 2])
        assert grid.distance(a, m) + grid.distance(m, b) == length
    # U: the midpoint of the hardest task (top of one arm to the top of the other) is at the bend, far below
    if maze == "AntULong":
        start, goal = (np.mean(box, axis=0) for box in env.test_task)
        subgoal = xy_env.oracle_subgoal({"achieved_goal": start[None]}, goal[None])[0, 31:]
        assert subgoal[1] < -6.0


def test_goal_evaluation_finds_the_ids_and_the_oracle():
    assert goal_eval_env_ids("sb3_ve/AntMazeMed-v0") == {
        "random": "sb3_ve/AntMazeMed-v0",
        "hardest": "sb3_ve/AntMazeMed-Hardest-v0",
    }
    assert goal_eval_env_ids("sb3_ve/AntFbMed-XY-Hardest-v0") == {
        "random": "sb3_ve/AntFbMed-XY-v0",
        "hardest": "sb3_ve/AntFbMed-XY-Hardest-v0",
    }
    callback = GoalEvalCallback.from_env_id("sb3_ve/AntULong-v0", verbose=0)
    assert isinstance(callback.oracle, StateGoalMazeOracle)
    assert callback.n_eval_episodes == {"random": 100, "hardest": 10}  # the authors' evaluation


def test_seeding_and_pickling():
    env = quiet_make("sb3_ve/AntFgMed-v0")
    first = env.reset(seed=3)[0]
    again = env.reset(seed=3)[0]
    assert all(np.array_equal(first[key], again[key]) for key in first)
    clone = pickle.loads(pickle.dumps(env.unwrapped))
    assert clone.layout.name == "AntFgMed" and clone.goal_type == "full_state"
    with pytest.raises(ValueError, match="Unknown task"):
        env.reset(options={"task": "cross_side"})
    with pytest.raises(ValueError, match="Unknown Ant maze"):
        MultiworldAntMazeEnv("Spiral")


def test_step_cost(record_property):
    """Milliseconds per env step (5 RK4 steps of 0.03 s), reported; the bound only catches a gross slowdown."""
    env = MultiworldAntMazeEnv("AntMazeMed")
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(300, 8)).astype(np.float32)
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    ms_per_step = (time.perf_counter() - start) / len(actions) * 1e3
    record_property("ms_per_step", ms_per_step)
    print(f"MultiworldAntMazeEnv: {ms_per_step:.2f} ms per step")
    assert ms_per_step < 50.0
