"""The paper's mazes (U, S, W, Pi) on gymnasium-robotics: tasks, goal spaces, rewards, oracle subgoals, ids."""

from __future__ import annotations

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_ve.envs import (
    ANT_NOMINAL_OBSERVATION,
    MAZE_MAPS,
    AntMazeVEEnv,
    MazeGrid,
    PointMazeVEEnv,
    make_maze_oracle,
    maze_env_id,
    maze_env_ids,
)

# the grids of the issue (Kim et al. 2023), 1 = wall, r = start of the hardest task
GRIDS = {
    "U": ["11111", "1r001", "11101", "10001", "11111"],
    "S": ["1111111", "1r00001", "1111101", "1000001", "1011111", "1000001", "1111111"],
    "W": ["1111111", "1000001", "1r11101", "1110001", "1011101", "1000001", "1111111"],
    "Pi": ["1111111", "10r1001", "1011101", "1001001", "1101011", "1000001", "1111111"],
}
# hardest task: start at r, goal at the free cell farthest by shortest path, and that distance
HARDEST = {
    "U": ((1, 1), (3, 1), 6),
    "S": ((1, 1), (5, 5), 16),
    "W": ((2, 1), (4, 1), 14),
    "Pi": ((1, 2), (1, 4), 14),
}


def quiet_make(env_id: str, **kwargs) -> gym.Env:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(env_id, **kwargs)


@pytest.mark.parametrize("maze", list(GRIDS))
def test_maps_are_the_papers(maze):
    expected = [[cell if cell == "r" else int(cell) for cell in row] for row in GRIDS[maze]]
    assert MAZE_MAPS[maze] == expected


@pytest.mark.parametrize("maze", list(HARDEST))
def test_hardest_task_is_farthest_by_bfs(maze):
    start, goal, distance = HARDEST[maze]
    grid = MazeGrid(maze)
    assert grid.hardest_task == (start, goal)
    assert grid.distance(start, goal) == distance
    # it is the unique farthest free cell from r
    others = [grid.distance(start, cell) for cell in grid.free_cells if cell != goal]
    assert max(others) < distance
    # the registered hardest-task env starts and ends in these cells
    env = quiet_make(maze_env_id("PointMaze", maze, task="hardest"))
    for seed in range(3):
        _, info = env.reset(seed=seed)
        assert info["task_cells"] == (start, goal)
    assert env.unwrapped.hardest_task == (start, goal)


def test_bfs_distances_and_paths_hand_checked():
    grid = MazeGrid("U")
    assert grid.distance((1, 1), (1, 3)) == 2
    assert grid.distance((1, 1), (3, 3)) == 4  # round the bend (2, 3), not through the wall (2, 1)
    assert grid.distance((3, 1), (1, 1)) == 6
    assert grid.shortest_path((1, 2), (3, 2)) == [(1, 2), (1, 3), (2, 3), (3, 3), (3, 2)]
    assert grid.shortest_path((2, 3), (2, 3)) == [(2, 3)]
    # world coordinates are gymnasium-robotics': centred maze, y decreasing with the row
    assert np.allclose(grid.cell_to_xy((1, 1)), [-1.0, 1.0])
    assert np.allclose(MazeGrid("U", cell_size=4).cell_to_xy((3, 3)), [4.0, -4.0])
    assert np.array_equal(grid.xy_to_cell(np.array([[-1.2, 0.8], [1.1, -0.1]])), [[1, 1], [2, 3]])
    with pytest.raises(ValueError, match="not a free cell"):
        grid.distance((2, 1), (1, 1))


def test_uniform_tasks_are_gymnasium_robotics_sampling():
    """Training tasks: gymnasium-robotics' own draws (same seed, same start and goal) over all free cells."""
    grid = MazeGrid("U")
    ours = PointMazeVEEnv(maze="U")
    base = PointMazeEnv(maze_map=grid.gym_maze_map)
    pairs = set()
    for seed in range(300):
        obs, info = ours.reset(seed=seed)
        base_obs, _ = base.reset(seed=seed)
        assert np.array_equal(obs["achieved_goal"], base_obs["achieved_goal"])
        assert np.array_equal(obs["desired_goal"], base_obs["desired_goal"])
        start, goal = info["task_cells"]
        assert start != goal and start in grid.free_cells and goal in grid.free_cells
        # gymnasium-robotics' position noise: within 0.25 cell widths of the cell centre on each axis
        assert np.all(np.abs(obs["achieved_goal"] - grid.cell_to_xy(start)) <= 0.25)
        assert np.all(np.abs(obs["desired_goal"] - grid.cell_to_xy(goal)) <= 0.25)
        pairs.add((start, goal))
    assert pairs == set(grid.task_pairs("uniform"))  # all 7 * 6 ordered pairs of distinct free cells
    ours.close()
    base.close()


def test_u_maze_sides_partition_the_tasks():
    grid = MazeGrid("U")
    same, cross = set(grid.task_pairs("same_side")), set(grid.task_pairs("cross_side"))
    assert same | cross == set(grid.task_pairs("uniform")) and not same & cross
    assert len(cross) == 18  # 3 upper-arm cells x 3 lower-arm cells, both directions
    assert all({a[0], b[0]} == {1, 3} for a, b in cross)  # one in row 1, the other in row 3
    assert ((1, 3), (2, 3)) in same and ((2, 3), (3, 3)) in same  # the bend is on both sides
    assert grid.crosses(*grid.hardest_task)


def test_constrained_training_tasks_never_cross_and_evaluation_tasks_do():
    train = quiet_make("sb3_ve/PointMaze-U-Constrained-v0")
    grid = train.unwrapped.grid
    seen = set()
    for seed in range(300):
        obs, info = train.reset(seed=seed)
        start, goal = info["task_cells"]
        assert grid.same_side(start, goal) and not grid.crosses(start, goal)
        assert tuple(grid.xy_to_cell(obs["achieved_goal"])) == start
        assert tuple(grid.xy_to_cell(obs["desired_goal"])) == goal
        seen.add((start, goal))
    assert seen == set(grid.task_pairs("same_side"))

    cross = quiet_make("sb3_ve/PointMaze-U-CrossSide-v0")
    for seed in range(100):
        _, info = cross.reset(seed=seed)
        assert grid.crosses(*info["task_cells"])
    # the hardest task crosses, also as a per-episode reset option of the training env
    _, info = train.reset(seed=0, options={"task": "hardest"})
    assert info["task_cells"] == HARDEST["U"][:2] and grid.crosses(*info["task_cells"])
    _, info = train.reset(seed=0, options={"task": "cross_side"})
    assert grid.crosses(*info["task_cells"])
    _, info = train.reset(seed=1)  # back to the env's own distribution
    assert not grid.crosses(*info["task_cells"])


def test_ant_maze_constrained_and_full_state():
    env = quiet_make("sb3_ve/AntMaze-U-FullState-Constrained-v0")
    grid = env.unwrapped.grid
    assert grid.cell_size == 4.0
    obs, info = env.reset(seed=0)
    assert not grid.crosses(*info["task_cells"])
    assert obs["observation"].shape == (27,) and obs["achieved_goal"].shape == (29,) and obs["desired_goal"].shape == (29,)
    # every episode starts in the nominal pose, which is also the goal pose
    assert np.array_equal(obs["observation"], ANT_NOMINAL_OBSERVATION)
    assert np.array_equal(obs["desired_goal"][2:], ANT_NOMINAL_OBSERVATION)
    assert np.array_equal(obs["desired_goal"][:2], env.unwrapped.goal)
    # position noise scales with the cell: within 0.25 * 4 of the cell centres
    assert np.all(np.abs(obs["achieved_goal"][:2] - grid.cell_to_xy(info["task_cells"][0])) <= 1.0)
    obs, reward, *_ = env.step(env.action_space.sample())
    assert np.array_equal(obs["achieved_goal"][2:], obs["observation"]) and reward == -1.0
    assert env.spec.max_episode_steps == 600
    _, info = env.reset(seed=1, options={"task": "hardest"})
    assert info["task_cells"] == HARDEST["U"][:2]


def test_point_full_state_goals():
    env = quiet_make("sb3_ve/PointMaze-W-FullState-v0")
    obs, _ = env.reset(seed=0)
    space = env.observation_space
    assert space["achieved_goal"].shape == space["desired_goal"].shape == (6,)
    assert obs["observation"].shape == (4,)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
        assert obs in space
        # achieved goal = [xy, observation] with xy first; desired goal = [g, g, 0, 0] (at rest at the target)
        assert np.array_equal(obs["achieved_goal"], np.concatenate([obs["observation"][:2], obs["observation"]]))
        goal = env.unwrapped.goal
        assert np.array_equal(obs["desired_goal"], np.concatenate([goal, goal, [0.0, 0.0]]))
    xy_env = quiet_make("sb3_ve/PointMaze-W-v0")
    assert xy_env.observation_space["achieved_goal"].shape == (2,)


@pytest.mark.parametrize(
    "env_id", ["sb3_ve/PointMaze-U-v0", "sb3_ve/PointMaze-U-FullState-v0", "sb3_ve/AntMaze-U-FullState-v0"]
)
def test_reward_is_minus_one_zero_vectorised_and_xy_only(env_id):
    env = quiet_make(env_id)
    env.reset(seed=0)
    dim = env.observation_space["desired_goal"].shape[0]
    rng = np.random.default_rng(0)
    goals = rng.normal(size=(4, 5, dim)) * 3
    achieved = goals.copy()
    achieved[..., 2:] += rng.normal(size=(4, 5, dim - 2)) * 100  # non-xy dims far off: still success
    offsets = np.zeros_like(goals)
    offsets[..., 0] = np.linspace(0.0, 0.9, 20).reshape(4, 5)  # xy distance 0 .. 0.9
    reward = env.compute_reward(achieved + offsets, goals, [{}] * 20)
    assert reward.shape == (4, 5) and reward.dtype == np.float64
    assert set(np.unique(reward)) <= {-1.0, 0.0}
    assert np.array_equal(reward, np.where(offsets[..., 0] <= 0.45, 0.0, -1.0))
    assert env.compute_reward(goals[0, 0], goals[0, 0], {}) == 0.0  # what VESAC checks at construction
    # through a VecEnv, as replay buffers call it
    vec_env = DummyVecEnv([lambda: env])
    relabeled = vec_env.env_method("compute_reward", achieved[0], goals[0], [{}] * 5, indices=[0])[0]
    assert np.array_equal(relabeled, np.zeros(5))


def test_step_reward_success_and_termination():
    """Drive the point mass along the BFS path: -1 per step, 0 on reaching the goal, optional termination."""
    for terminate in (False, True):
        env = quiet_make("sb3_ve/PointMaze-U-FullState-Hardest-v0", terminate_on_success=terminate)
        grid = env.unwrapped.grid
        obs, _ = env.reset(seed=0)
        rewards, terminated = [], False
        for _ in range(300):
            xy, velocity = obs["observation"][:2], obs["observation"][2:]
            path = grid.shortest_path(grid.xy_to_cell(xy), grid.xy_to_cell(obs["desired_goal"][:2]))
            target = obs["desired_goal"][:2] if len(path) == 1 else grid.cell_to_xy(path[1])
            obs, reward, terminated, _, info = env.step(np.clip(10 * (target - xy) - velocity, -1, 1))
            rewards.append(reward)
            assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            assert info["is_success"] == info["success"] == (reward == 0.0)
            if reward == 0.0:
                break
        assert rewards[-1] == 0.0 and set(rewards[:-1]) == {-1.0}
        assert terminated == terminate


def test_time_limits():
    for maze, steps in {"U": 300, "S": 800, "W": 700, "Pi": 700}.items():
        assert gym.spec(maze_env_id("PointMaze", maze)).max_episode_steps == steps
        assert gym.spec(maze_env_id("AntMaze", maze, "full_state")).max_episode_steps == 600
    env = quiet_make("sb3_ve/PointMaze-U-v0")
    env.reset(seed=0)
    zero = np.zeros(2)
    for step in range(1, 301):
        *_, terminated, truncated, _ = env.step(zero)
        assert not terminated and truncated == (step == 300)


def test_all_ids_registered_and_made():
    ids = maze_env_ids(version=0)
    assert len(ids) == 40 and len(set(ids)) == 40
    assert "sb3_ve/Reacher7DoF-v0" in gym.registry
    for env_id in ids:
        assert env_id in gym.registry
        if env_id.startswith("sb3_ve/PointMaze"):  # the Ant ids share the code; one is made above
            env = quiet_make(env_id)
            obs, _ = env.reset(seed=0)
            assert obs in env.observation_space
            env.close()
    assert maze_env_id("AntMaze", "Pi", "full_state", "hardest") == "sb3_ve/AntMaze-Pi-FullState-Hardest-v0"
    with pytest.raises(ValueError, match="U-maze only"):
        maze_env_id("PointMaze", "S", task="same_side")


@pytest.mark.parametrize(
    "env_id",
    [
        "sb3_ve/PointMaze-U-v0",
        "sb3_ve/PointMaze-S-FullState-v0",
        "sb3_ve/PointMaze-W-FullState-Hardest-v0",
        "sb3_ve/PointMaze-Pi-FullState-v0",
        "sb3_ve/PointMaze-U-FullState-Constrained-v0",
        "sb3_ve/AntMaze-U-FullState-v0",
        # the -v1 ids (20 Hz): a big maze, the stitching split, the constrained U, a full-state hardest task
        "sb3_ve/PointMaze-Giant-v1",
        "sb3_ve/PointMaze-Large-FullState-Stitch-v1",
        "sb3_ve/PointMaze-U-Constrained-v1",
        "sb3_ve/PointMaze-Pi-FullState-Hardest-v1",
    ],
)
def test_env_checkers(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(env_id)
        gym_check_env(env.unwrapped, skip_render_check=True)
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env)
        # the made env re-creates from its spec (MinusOneRewardWrapper included)
        assert type(gym.make(env.spec)) is type(env)


def test_oracle_midpoints_hand_checked():
    oracle = make_maze_oracle("U", "point", "xy")

    def subgoal(state_xy, goal_xy):
        obs = {"achieved_goal": np.array([state_xy], dtype=float)}
        return oracle(obs, np.array([goal_xy], dtype=float))[0]

    # subgoal state = [observation (x, y, 0, 0), achieved goal (x, y)]
    # (1,1) -> (3,1): 6 cells round the bend, midpoint = centre of the bend (2,3) = (1, 0)
    assert np.allclose(subgoal([-1.1, 0.9], [-0.8, -1.2]), [1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    # (1,1) -> (3,3): 4 cells, midpoint = centre of (1,3) = (1, 1)
    assert np.allclose(subgoal([-1.0, 1.0], [1.0, -1.0])[-2:], [1.0, 1.0])
    # (1,1) -> (1,2): 1 cell, midpoint = the edge between the cells
    assert np.allclose(subgoal([-1.0, 1.0], [0.2, 1.1])[-2:], [-0.5, 1.0])
    # same cell: its centre
    assert np.allclose(subgoal([-1.2, 1.2], [-0.8, 0.9])[-2:], [-1.0, 1.0])
    # S-maze hardest task: 16 cells, the 8th is (3,3), the maze centre; the Ant's cells are 4 wide
    ant = make_maze_oracle("S", "ant", "full_state")
    start, goal = (ant.grid.cell_to_xy(cell) for cell in HARDEST["S"][:2])
    state = np.concatenate([start, ANT_NOMINAL_OBSERVATION])
    target = np.concatenate([goal, ANT_NOMINAL_OBSERVATION])
    out = ant({"achieved_goal": state[None]}, target[None])
    assert out.shape == (1, 27 + 29)
    assert np.allclose(out[0, 27:29], [0.0, 0.0]) and np.allclose(out[0, 29:], ANT_NOMINAL_OBSERVATION)
    assert np.allclose(out[0, :27], ANT_NOMINAL_OBSERVATION)
    # W: (2,1) -> (4,1), 14 cells: up, along the top row to (1,5), down; the 7th is (3,5)
    w = make_maze_oracle("W", "point", "xy")
    start, goal = (w.grid.cell_to_xy(cell) for cell in HARDEST["W"][:2])
    assert np.allclose(w({"achieved_goal": start[None]}, goal[None])[0, -2:], w.grid.cell_to_xy((3, 5)))


def test_oracle_on_env_batches_for_vesac():
    """env.unwrapped.oracle_subgoal has VESAC's subgoal_oracle signature and works on batches."""
    env = quiet_make("sb3_ve/PointMaze-Pi-FullState-v0")
    oracle = env.unwrapped.oracle_subgoal
    batch = [env.reset(seed=seed)[0] for seed in range(16)]
    observations = {key: np.stack([obs[key] for obs in batch]) for key in batch[0]}
    subgoals = oracle(observations, observations["desired_goal"])
    assert subgoals.shape == (16, 4 + 6)
    grid = env.unwrapped.grid
    for row, obs in zip(subgoals, batch, strict=True):
        start, goal = (tuple(grid.xy_to_cell(xy)) for xy in (obs["achieved_goal"][:2], obs["desired_goal"][:2]))
        path = grid.shortest_path(start, goal)
        mid = 0.5 * (grid.cell_to_xy(path[(len(path) - 1) // 2]) + grid.cell_to_xy(path[len(path) // 2]))
        # observation part at rest at mid, achieved-goal part the full state at mid
        assert np.allclose(row, np.concatenate([mid, [0, 0], mid, mid, [0, 0]]))
    standalone = make_maze_oracle("Pi", "point", "full_state")
    assert np.array_equal(subgoals, standalone(observations, observations["desired_goal"]))
    # subgoal error (App. D.1): 0 for the oracle itself, squared xy offset otherwise
    oracle_obj = env.unwrapped.oracle
    assert oracle_obj.subgoal_mse(subgoals, observations, observations["desired_goal"]) == 0.0
    shifted = subgoals.copy()
    shifted[:, 4] += 1.0  # x of the achieved-goal part
    assert np.isclose(oracle_obj.subgoal_mse(shifted, observations, observations["desired_goal"]), 0.5)
    with pytest.raises(ValueError, match="dimension 6"):
        oracle({"achieved_goal": np.zeros((2, 2))}, np.zeros((2, 2)))


def test_pickle_and_deepcopy_recreate_the_env():
    env = PointMazeVEEnv(maze="S", task="hardest", goal_type="full_state", terminate_on_success=True)
    for clone in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        assert isinstance(clone, PointMazeVEEnv)
        assert (clone.task, clone.goal_type, clone.grid.name, clone.continuing_task) == ("hardest", "full_state", "S", False)


def test_custom_map_and_bad_input():
    env = PointMazeVEEnv(maze=[[1, 1, 1, 1], [1, "r", 0, 1], [1, 1, 0, 1], [1, 1, 1, 1]])
    assert env.hardest_task == ((1, 1), (2, 2))
    with pytest.raises(ValueError, match="Unknown maze"):
        PointMazeVEEnv(maze="X")
    with pytest.raises(ValueError, match="rectangular"):
        MazeGrid([[1, 1, 1], [1, 0], [1, 1, 1]])
    with pytest.raises(ValueError, match="'g'"):
        MazeGrid([[1, 1, 1, 1], [1, 0, "g", 1], [1, 1, 1, 1]])
    with pytest.raises(ValueError, match="border"):
        MazeGrid([[1, 1, 1], [0, 0, 1], [1, 1, 1]])
    with pytest.raises(ValueError, match="connected"):
        MazeGrid([[1, 1, 1, 1, 1], [1, 0, 1, 0, 1], [1, 1, 1, 1, 1]])
    with pytest.raises(ValueError, match="at most one 'r'"):
        MazeGrid([[1, 1, 1, 1], [1, "r", "r", 1], [1, 1, 1, 1]])
    with pytest.raises(ValueError, match="goal_type"):
        PointMazeVEEnv(goal_type="image")
    with pytest.raises(ValueError, match="Unknown task"):
        PointMazeVEEnv(task="easy")
    with pytest.raises(ValueError, match="sides"):
        PointMazeVEEnv(maze="S", task="same_side")
    with pytest.raises(ValueError, match="continuing_task"):
        PointMazeVEEnv(continuing_task=False)
    with pytest.raises(ValueError, match="maze_map"):
        AntMazeVEEnv(maze_map=MAZE_MAPS["U"])
    with pytest.raises(ValueError, match="position_noise_range"):
        PointMazeVEEnv(position_noise_range=0.5)
    env = PointMazeVEEnv()
    with pytest.raises(ValueError, match="Unknown task"):
        env.reset(options={"task": "hard"})
    with pytest.raises(ValueError, match="not both"):
        env.reset(options={"task": "hardest", "goal_cell": (1, 1)})
    with pytest.raises(ValueError, match="Unknown reset options"):
        env.reset(options={"goal": (1, 1)})
    # gymnasium-robotics' own cell options still work
    _, info = env.reset(seed=0, options={"goal_cell": np.array([3, 3]), "reset_cell": np.array([1, 2])})
    assert info["task_cells"] == ((1, 2), (3, 3))


def test_action_repeat_is_a_frame_skip():
    """One step with action_repeat=4 is four steps with action_repeat=1 (same start, same action); bad values are refused."""
    actions = [np.array([1.0, 0.3]), np.array([-0.5, 1.0])]
    skip = gym.make("sb3_ve/PointMaze-U-v0", action_repeat=4, max_episode_steps=75)
    plain = gym.make("sb3_ve/PointMaze-U-v0")
    obs_skip, _ = skip.reset(seed=3)
    obs_plain, _ = plain.reset(seed=3)
    np.testing.assert_array_equal(obs_skip["observation"], obs_plain["observation"])
    for action in actions:
        obs_skip, reward_skip, *_ = skip.step(action)
        for _ in range(4):
            obs_plain, reward_plain, *_ = plain.step(action)
        np.testing.assert_allclose(obs_skip["observation"], obs_plain["observation"])
        assert reward_skip == reward_plain
    assert skip.unwrapped.action_repeat == 4 and plain.unwrapped.action_repeat == 1
    with pytest.raises(ValueError, match="action_repeat"):
        gym.make("sb3_ve/PointMaze-U-v0", action_repeat=0)
