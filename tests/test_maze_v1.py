"""The point mass's -v1 ids: control rate, the big Large and Giant mazes, their stitching split, evaluation ids."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium_robotics.envs.maze.maps import LARGE_MAZE
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_ve.callbacks import goal_eval_env_ids
from sb3_ve.envs import (
    MAZE_MAPS,
    POINT_MAZE_ACTION_REPEAT,
    POINT_MAZE_EPISODE_STEPS,
    POINT_MAZE_V1_EPISODE_STEPS,
    STITCH_CELLS,
    MazeGrid,
    PointMazeVEEnv,
    make_maze_oracle,
    maze_env_id,
    maze_env_ids,
    waypoint_action,
)
from sb3_ve.envs.registration import POINT_MAZES_V1, STITCH_MAZES

# OGBench's giant maze (ogbench/locomaze/maze.py), 1 = wall
GIANT = [
    "1111111111111111",
    "1010000001100001",
    "1010110101001101",
    "1000100100010001",
    "1011101111110101",
    "1000100010000101",
    "1110101001010111",
    "1000100100010001",
    "1010101111110101",
    "1011100010001101",
    "1000001000100001",
    "1111111111111111",
]


def quiet_make(env_id: str, **kwargs) -> gym.Env:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(env_id, **kwargs)


def test_big_maps_are_gymnasium_robotics_large_and_ogbench_giant():
    assert MAZE_MAPS["Large"] == LARGE_MAZE
    assert MAZE_MAPS["Giant"] == [[int(cell) for cell in row] for row in GIANT]
    assert len(MazeGrid("Large").free_cells) == 46 and len(MazeGrid("Giant").free_cells) == 86


@pytest.mark.parametrize("maze", POINT_MAZES_V1)
def test_hardest_task_is_the_farthest_bfs_pair(maze):
    grid = MazeGrid(maze)
    start, goal = grid.hardest_task
    if maze in ("Large", "Giant"):  # no "r" cell: the farthest pair over the whole maze
        assert grid.distance(start, goal) == grid.distances.max()
    else:  # the paper's start cell, and the farthest cell from it
        assert grid.distance(start, goal) == max(grid.distance(start, cell) for cell in grid.free_cells)
    env = quiet_make(maze_env_id("PointMaze", maze, task="hardest", version=1))
    for seed in range(3):
        _, info = env.reset(seed=seed)
        assert info["task_cells"] == (start, goal)
    # the v1 episode is 10 steps per cell of the hardest task (v0: 50 at one simulation step per env step)
    assert env.spec.max_episode_steps == 10 * grid.distance(start, goal) == POINT_MAZE_V1_EPISODE_STEPS[maze]
    env.close()


def test_giant_hardest_task_hand_checked():
    grid = MazeGrid("Giant")
    assert grid.hardest_task == ((1, 1), (9, 14)) and grid.distance((1, 1), (9, 14)) == 31
    # OGBench's first giant task, (1, 1) -> (10, 14), is one cell shorter
    assert grid.distance((1, 1), (10, 14)) == 30


@pytest.mark.parametrize("maze", ["Large", "Giant"])
def test_oracle_subgoal_is_the_midpoint_of_a_shortest_path(maze):
    """For every pair of cells the oracle subgoal lies halfway along a shortest path (a cell, or the edge of two)."""
    grid = MazeGrid(maze)
    oracle = make_maze_oracle(maze, "point", "xy")
    cells = grid.free_cells
    starts = np.array([grid.cell_to_xy(a) for a in cells for b in cells])
    goals = np.array([grid.cell_to_xy(b) for a in cells for b in cells])
    subgoals = oracle({"achieved_goal": starts}, goals)[:, -2:]
    # the cells whose centres are within half a cell of each subgoal: one for even L, two neighbours for odd L
    near_mask = np.abs(subgoals[:, None, :] - grid.centers[None]).sum(axis=-1) <= 0.5 + 1e-9
    for (a, b), row in zip([(a, b) for a in cells for b in cells], near_mask, strict=True):
        length = grid.distance(a, b)
        near = [cells[k] for k in np.flatnonzero(row)]
        if length % 2 == 0:
            assert len(near) == 1 and grid.distance(a, near[0]) == grid.distance(near[0], b) == length // 2
        else:
            assert len(near) == 2 and grid.distance(*near) == 1
            first, second = sorted(near, key=lambda c: grid.distance(a, c))
            assert grid.distance(a, first) == grid.distance(second, b) == length // 2


@pytest.mark.parametrize("maze", POINT_MAZES_V1)
def test_scripted_controller_solves_the_hardest_task_in_half_the_time_limit(maze):
    """The waypoint controller along the BFS path reaches the hardest task's goal in under half a v1 episode."""
    env = quiet_make(maze_env_id("PointMaze", maze, task="hardest", version=1), terminate_on_success=True)
    limit = env.spec.max_episode_steps
    grid = env.unwrapped.grid
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        steps, terminated, truncated = 0, False, False
        while not (terminated or truncated):
            obs, reward, terminated, truncated, _ = env.step(waypoint_action(grid, obs["observation"], obs["desired_goal"]))
            steps += 1
        assert terminated and reward == 0.0 and steps < limit / 2, (maze, seed, steps, limit)
    env.close()


def test_v1_is_v0_at_five_simulation_steps_per_env_step():
    """One v1 step is five v0 steps with the same action; v0 ids keep one simulation step per env step."""
    assert POINT_MAZE_ACTION_REPEAT == 5
    v1, v0 = quiet_make("sb3_ve/PointMaze-S-v1"), quiet_make("sb3_ve/PointMaze-S-v0")
    assert v1.unwrapped.action_repeat == 5 and v0.unwrapped.action_repeat == 1
    obs1, _ = v1.reset(seed=4)
    obs0, _ = v0.reset(seed=4)
    np.testing.assert_array_equal(obs1["observation"], obs0["observation"])
    for action in (np.array([1.0, -0.2]), np.array([-0.4, 0.9])):
        obs1, reward1, *_ = v1.step(action)
        for _ in range(5):
            obs0, reward0, *_ = v0.step(action)
        np.testing.assert_allclose(obs1["observation"], obs0["observation"])
        assert reward1 == reward0
    for env_id in maze_env_ids(version=0):
        assert "action_repeat" not in gym.spec(env_id).kwargs
    for maze, steps in POINT_MAZE_EPISODE_STEPS.items():
        assert gym.spec(maze_env_id("PointMaze", maze)).max_episode_steps == steps


@pytest.mark.parametrize("maze", STITCH_MAZES)
def test_stitch_tasks_are_at_most_4_cells_apart_and_far_tasks_farther(maze):
    grid = MazeGrid(maze)
    stitch, far = set(grid.task_pairs("stitch")), set(grid.task_pairs("far"))
    assert STITCH_CELLS == 4
    assert stitch | far == set(grid.task_pairs("uniform")) and not stitch & far
    assert {grid.distance(a, b) for a, b in stitch} == {1, 2, 3, 4}
    assert min(grid.distance(a, b) for a, b in far) == 5 and grid.hardest_task in far
    train = quiet_make(maze_env_id("PointMaze", maze, task="stitch", version=1))
    evaluate = quiet_make(maze_env_id("PointMaze", maze, task="far", version=1))
    seen = set()
    for seed in range(200):
        obs, info = train.reset(seed=seed)
        start, goal = info["task_cells"]
        assert 1 <= grid.distance(start, goal) <= 4
        assert tuple(grid.xy_to_cell(obs["achieved_goal"])) == start and tuple(grid.xy_to_cell(obs["desired_goal"])) == goal
        seen.add((start, goal))
        _, info = evaluate.reset(seed=seed)
        assert grid.distance(*info["task_cells"]) > 4
    # spread over the whole split: near the distinct pairs that 200 uniform draws hit on average
    assert len(seen) > 0.9 * len(stitch) * (1 - np.exp(-200 / len(stitch)))
    # the far tasks as a per-episode option of the training env
    _, info = train.reset(seed=0, options={"task": "far"})
    assert grid.distance(*info["task_cells"]) > 4
    train.close()
    evaluate.close()


def test_far_task_refused_on_a_maze_without_far_cells():
    tiny = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]
    assert not MazeGrid(tiny).has_tasks("far") and MazeGrid(tiny).has_tasks("stitch")
    with pytest.raises(ValueError, match="more than 4 cells apart"):
        PointMazeVEEnv(maze=tiny, task="far")


def test_v1_ids_registered_and_made():
    ids = maze_env_ids(version=1)
    assert len(ids) == len(set(ids)) == 36
    assert len(maze_env_ids(version=0)) == 40 and maze_env_ids() == maze_env_ids(version=0) + ids
    for env_id in ids:
        spec = gym.spec(env_id)
        assert spec.kwargs["action_repeat"] == 5 and spec.max_episode_steps == POINT_MAZE_V1_EPISODE_STEPS[spec.kwargs["maze"]]
        if spec.kwargs["goal_type"] == "xy":  # the full-state ids share the code (two are checked below)
            env = quiet_make(env_id)
            obs, _ = env.reset(seed=0)
            assert obs in env.observation_space and env.unwrapped.action_repeat == 5
            env.close()
    assert maze_env_id("PointMaze", "Giant", "full_state", "stitch", version=1) == "sb3_ve/PointMaze-Giant-FullState-Stitch-v1"
    assert maze_env_id("PointMaze", "U", task="cross_side", version=1) == "sb3_ve/PointMaze-U-CrossSide-v1"
    with pytest.raises(ValueError, match="point mass only"):
        maze_env_id("AntMaze", "U", version=1)
    with pytest.raises(ValueError, match="Unknown maze 'Giant' for version 0"):
        maze_env_id("PointMaze", "Giant")
    with pytest.raises(ValueError, match="version 1 mazes"):
        maze_env_id("PointMaze", "S", task="stitch", version=1)
    with pytest.raises(ValueError, match="U-maze only"):
        maze_env_id("PointMaze", "Large", task="same_side", version=1)
    with pytest.raises(ValueError, match="Unknown version"):
        maze_env_id(version=2)


@pytest.mark.parametrize("env_id", ["sb3_ve/PointMaze-Giant-Stitch-v1", "sb3_ve/PointMaze-Large-FullState-v1"])
def test_reward_is_minus_one_zero_and_vectorised(env_id):
    env = quiet_make(env_id)
    env.reset(seed=0)
    dim = env.observation_space["desired_goal"].shape[0]
    rng = np.random.default_rng(1)
    goals = rng.normal(size=(3, 4, dim)) * 4
    offsets = np.zeros_like(goals)
    offsets[..., 1] = np.linspace(0.0, 0.9, 12).reshape(3, 4)
    reward = env.compute_reward(goals + offsets, goals, [{}] * 12)
    assert reward.shape == (3, 4) and np.array_equal(reward, np.where(offsets[..., 1] <= 0.45, 0.0, -1.0))
    relabeled = DummyVecEnv([lambda: env]).env_method("compute_reward", goals[0], goals[0], [{}] * 4, indices=[0])[0]
    assert np.array_equal(relabeled, np.zeros(4))


@pytest.mark.parametrize("maze", ["Large", "Giant"])
def test_cell_size_and_world_coordinates_are_gymnasium_robotics(maze):
    """Cell size 1 (gymnasium-robotics' PointMaze scaling) and our cell centres are gymnasium-robotics' own."""
    env = quiet_make(maze_env_id("PointMaze", maze, version=1))
    grid, gym_maze = env.unwrapped.grid, env.unwrapped.maze
    assert grid.cell_size == gym_maze.maze_size_scaling == 1.0
    assert (gym_maze.map_length, gym_maze.map_width) == (grid.n_rows, grid.n_cols)
    for cell in grid.free_cells:
        np.testing.assert_allclose(grid.cell_to_xy(cell), gym_maze.cell_rowcol_to_xy(np.array(cell)))
    env.close()


def test_goal_eval_ids_of_v1_and_the_stitching_split():
    assert goal_eval_env_ids("sb3_ve/PointMaze-S-v1") == {
        "random": "sb3_ve/PointMaze-S-v1",
        "hardest": "sb3_ve/PointMaze-S-Hardest-v1",
    }
    assert goal_eval_env_ids("sb3_ve/PointMaze-U-FullState-Constrained-v1") == {
        "random": "sb3_ve/PointMaze-U-FullState-v1",
        "hardest": "sb3_ve/PointMaze-U-FullState-Hardest-v1",
        "cross_side": "sb3_ve/PointMaze-U-FullState-CrossSide-v1",
    }
    assert goal_eval_env_ids("sb3_ve/PointMaze-Giant-Stitch-v1") == {
        "random": "sb3_ve/PointMaze-Giant-v1",
        "hardest": "sb3_ve/PointMaze-Giant-Hardest-v1",
        "far": "sb3_ve/PointMaze-Giant-Far-v1",
    }
    assert goal_eval_env_ids("sb3_ve/PointMaze-Large-FullState-v1")["hardest"] == "sb3_ve/PointMaze-Large-FullState-Hardest-v1"
    # v0 ids keep their v0 evaluation ids
    assert goal_eval_env_ids("sb3_ve/PointMaze-U-Constrained-v0")["cross_side"] == "sb3_ve/PointMaze-U-CrossSide-v0"
    for env_id in maze_env_ids():
        assert all(task_id in gym.registry for task_id in goal_eval_env_ids(env_id).values()), env_id
    with pytest.raises(ValueError, match="point mass only"):
        goal_eval_env_ids("sb3_ve/AntMaze-Giant-v1")


def test_v0_point_mazes_are_not_reported_out_of_date():
    """gymnasium's "out of date" note is dropped for the point mazes' -v0 ids only (other ids keep it)."""
    import warnings

    from sb3_ve.envs.registration import register_envs

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        register_envs()  # puts its filter in front again
        gym.make("sb3_ve/PointMaze-U-v0").close()
        gym.make("CartPole-v0").close()
    out_of_date = [str(w.message) for w in caught if "out of date" in str(w.message)]
    assert len(out_of_date) == 1 and "CartPole-v0" in out_of_date[0], out_of_date
