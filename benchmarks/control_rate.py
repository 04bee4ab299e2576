"""
Env steps the scripted point-mass controller needs for each maze's hardest task, per action repeat.

Usage::

    python benchmarks/control_rate.py [--repeats 1 2 3 4 5 6 8] [--seeds 10] [--out benchmarks/results/control_rate.json]

For every maze of the point mass's ``-v1`` ids (U, S, W, Π, Large, Giant) and every action repeat,
:class:`~sb3_ve.envs.mazes.PointMazeVEEnv` runs the hardest task (``task="hardest"``, gymnasium-robotics'
position noise) with :func:`~sb3_ve.envs.mazes.waypoint_action`, the waypoint controller along the
BFS shortest path, from ``--seeds`` reset seeds, and counts the env steps until the goal is reached
(xy distance <= 0.45). It prints a Markdown table of the mean (max) steps and, with ``--out``, writes
them as JSON. The counts are deterministic (MuJoCo and seeded resets). They are the measure behind
the ``-v1`` ids' action repeat and episode lengths (docs' env page).
"""

from __future__ import annotations

import argparse
import json
import platform
import warnings

import numpy as np

from sb3_ve.envs import MazeGrid, PointMazeVEEnv
from sb3_ve.envs.mazes import waypoint_action
from sb3_ve.envs.registration import POINT_MAZE_ACTION_REPEAT, POINT_MAZE_V1_EPISODE_STEPS, POINT_MAZES_V1


def steps_to_goal(env: PointMazeVEEnv, seed: int, limit: int) -> int | None:
    """Env steps of the waypoint controller until the goal is reached, or None within ``limit`` steps."""
    obs, _ = env.reset(seed=seed)
    for step in range(1, limit + 1):
        obs, _, _, _, info = env.step(waypoint_action(env.grid, obs["observation"], obs["desired_goal"]))
        if info["success"]:
            return step
    return None


def measure(mazes: list[str], repeats: list[int], seeds: int, limit_sim_steps: int = 5000) -> dict[str, dict[str, list]]:
    """
    Steps to the hardest task's goal.

    :param mazes: maze names
    :param repeats: action repeats
    :param seeds: reset seeds 0 .. seeds - 1 per maze and repeat
    :param limit_sim_steps: give up after this many simulation steps (an episode counts as unsolved)
    :return: maze -> action repeat (as a string) -> steps per seed (None where unsolved)
    """
    out: dict[str, dict[str, list]] = {}
    for maze in mazes:
        out[maze] = {}
        for repeat in repeats:
            env = PointMazeVEEnv(maze=maze, task="hardest", action_repeat=repeat)
            out[maze][str(repeat)] = [steps_to_goal(env, seed, limit_sim_steps // repeat) for seed in range(seeds)]
            env.close()
    return out


def table(steps: dict[str, dict[str, list]]) -> str:
    """Markdown table: one row per maze, one column per action repeat, mean (max) steps."""
    repeats = list(next(iter(steps.values())))
    lines = [
        "| maze | cells | " + " | ".join(f"repeat {r}" for r in repeats) + f" | v1 episode ({POINT_MAZE_ACTION_REPEAT}) |",
        "|---" * (len(repeats) + 3) + "|",
    ]
    for maze, row in steps.items():
        grid = MazeGrid(maze)
        cells = grid.distance(*grid.hardest_task)
        values = []
        for counts in row.values():
            done = [c for c in counts if c is not None]
            values.append("unsolved" if len(done) < len(counts) else f"{np.mean(done):.0f} ({max(done)})")
        lines.append(f"| {maze} | {cells} | " + " | ".join(values) + f" | {POINT_MAZE_V1_EPISODE_STEPS.get(maze, '')} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mazes", nargs="+", default=list(POINT_MAZES_V1))
    parser.add_argument("--repeats", nargs="+", type=int, default=[1, 2, 3, 4, 5, 6, 8])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--out", default=None, help="JSON file to write")
    args = parser.parse_args()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        steps = measure(args.mazes, args.repeats, args.seeds)
    print(table(steps))
    if args.out:
        result = {
            "what": "env steps of the waypoint controller to the hardest task's goal, per maze and action repeat",
            "seeds": args.seeds,
            "python": platform.python_version(),
            "steps": steps,
        }
        with open(args.out, "w") as file:
            json.dump(result, file, indent=1)
            file.write("\n")


if __name__ == "__main__":
    main()
