"""
Env steps per second of sb3-ve's registered envs beside their gymnasium-robotics base envs.

Usage::

    python benchmarks/env_speed.py [--steps 3000] [--repeats 5] [--all] [--out benchmarks/results/env_speed.json]

Each sb3-ve env is timed against its base, in the same process and run, on the same maze:
``PointMaze_UMaze-v3`` / ``AntMaze_UMaze-v5`` made with the sb3-ve map as ``maze_map`` (and, for
the Ant, ``include_cfrc_ext_in_observation=False`` as in sb3-ve), and gymnasium's ``Pusher-v5``
for the Reacher. Both are made with ``gym.make`` (so both carry gymnasium's checker, order and
time-limit wrappers) and stepped with the same pre-sampled random actions, resetting when an
episode ends; a step therefore includes its share of resets. Base and sb3-ve envs run in
alternating blocks of 200 steps (``--steps * --repeats`` steps each in all), so that both see the
same machine load; ``steps/s`` are medians over blocks and ``overhead`` is the median over block
pairs of the sb3-ve env's extra time per step (task sampling, full-state goals,
``MinusOneRewardWrapper``) relative to the base. The budget is 20 %.

By default the point mass runs on every maze (xy and full-state goals) and the Ant on the U-maze;
``--all`` times every registered ``-v0`` id (the ``-v1`` ids repeat each action, so their steps are not
the base's; the hardest-task, constrained and cross-side ids step through
the same code and differ only in their resets). Absolute numbers vary from run to run on the shared
2-core CI VMs; compare the ratios.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings

import gymnasium as gym
import gymnasium_robotics
import numpy as np

import sb3_ve.envs  # noqa: F401  (registers the ids)
from sb3_ve.envs import MazeGrid, maze_env_id, maze_env_ids

gym.register_envs(gymnasium_robotics)

REACHER_ID = "sb3_ve/Reacher7DoF-v0"


def base_env(env_id: str) -> gym.Env:
    """The gymnasium(-robotics) env an sb3-ve id is built on, with the same maze and time limit."""
    max_steps = gym.spec(env_id).max_episode_steps
    if env_id == REACHER_ID:
        return gym.make("Pusher-v5", max_episode_steps=max_steps)
    maze = gym.spec(env_id).kwargs["maze"]
    if env_id.startswith("sb3_ve/PointMaze"):
        return gym.make("PointMaze_UMaze-v3", maze_map=MazeGrid(maze).gym_maze_map, max_episode_steps=max_steps)
    return gym.make(
        "AntMaze_UMaze-v5",
        maze_map=MazeGrid(maze, 4.0).gym_maze_map,
        include_cfrc_ext_in_observation=False,
        max_episode_steps=max_steps,
    )


def seconds_per_step(env: gym.Env, actions: np.ndarray) -> float:
    """Mean wall time of ``env.step`` over ``actions``, resetting at episode ends (resets included)."""
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return (time.perf_counter() - start) / len(actions)


def compare(env_id: str, steps: int, repeats: int, block: int = 200) -> dict[str, float | str]:
    """
    Time ``env_id`` and its base env in alternating blocks of ``block`` steps.

    Each of the ``repeats * steps / block`` rounds times one block of each env back to back, so both
    see the same machine load; the overhead is the median over rounds of the paired time ratio.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ours, base = gym.make(env_id), base_env(env_id)
    base.action_space.seed(0)
    actions = np.stack([base.action_space.sample() for _ in range(block)])
    for env in (ours, base):
        env.reset(seed=0)
        seconds_per_step(env, actions)  # warm-up
    ours_times, base_times = [], []
    for _ in range(max(1, repeats * steps // block)):
        base_times.append(seconds_per_step(base, actions))
        ours_times.append(seconds_per_step(ours, actions))
    ours_t, base_t = np.array(ours_times), np.array(base_times)
    ours.close()
    base.close()
    return {
        "env": env_id,
        "base": base.spec.id if base.spec is not None else "?",
        "steps_per_s": 1.0 / float(np.median(ours_t)),
        "base_steps_per_s": 1.0 / float(np.median(base_t)),
        "overhead_pct": 100.0 * (float(np.median(ours_t / base_t)) - 1.0),
    }


def default_ids() -> list[str]:
    ids = [maze_env_id("PointMaze", maze, goal_type) for maze in ("U", "S", "W", "Pi") for goal_type in ("xy", "full_state")]
    ids += [maze_env_id("AntMaze", "U", goal_type) for goal_type in ("xy", "full_state")]
    return [*ids, REACHER_ID]


def main() -> None:
    parser = argparse.ArgumentParser(description="Env steps per second of sb3-ve envs beside their base envs.")
    parser.add_argument("--steps", type=int, default=3000, help="steps per timed run (the Ant runs a third of them)")
    parser.add_argument("--repeats", type=int, default=5, help="alternating base / sb3-ve runs per env")
    parser.add_argument("--all", action="store_true", help="time every registered id")
    parser.add_argument("--out", type=str, default=None, help="write the results as JSON to this file")
    args = parser.parse_args()

    ids = [*maze_env_ids(version=0), REACHER_ID] if args.all else default_ids()
    print(f"{'env':45s} {'steps/s':>9s}   {'base env':20s} {'steps/s':>9s} {'overhead':>9s}")
    results = []
    for env_id in ids:
        steps = max(args.steps // 3, 100) if env_id.startswith("sb3_ve/AntMaze") else args.steps
        row = compare(env_id, steps, args.repeats)
        results.append(row)
        print(
            f"{row['env']:45s} {row['steps_per_s']:9.0f}   {row['base']:20s} {row['base_steps_per_s']:9.0f} "
            f"{row['overhead_pct']:+8.1f}%"
        )
    worst = max(float(row["overhead_pct"]) for row in results)
    print(f"largest overhead: {worst:+.1f}% (budget: +20%)")
    if args.out:
        meta = {"python": platform.python_version(), "machine": platform.machine(), **vars(args)}
        with open(args.out, "w") as file:
            json.dump({"meta": meta, "results": results}, file, indent=2)


if __name__ == "__main__":
    main()
