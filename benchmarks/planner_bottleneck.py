"""
Where the subgoal planner's error comes from: the critic's distances, or pi^h's fit to its targets.

Usage::

    python benchmarks/planner_bottleneck.py MODEL.zip [MODEL.zip ...] [--candidates 100] [--states 30]
                                            [--out FILE.json] [--models-note TEXT]

For each saved VESAC model (e.g. RL Zoo checkpoints of one run; a row records the model's env steps) and for the
hardest and the random tasks of its point-mass maze, the script takes the first observation of ``--states``
evaluation episodes (seeds 0, 1, ...) and measures the squared xy error to the oracle subgoal (the midpoint
of the shortest path, App. D.1) of

* ``planned``: pi^h's mean, what VESAC imitates toward (the error ``eval/subgoal_mse`` logs);
* ``midpoint``: the straight line's midpoint (s + g) / 2, a planner-free baseline;
* ``best_learned_cost``: the cheapest of ``--candidates`` states drawn uniformly in the maze's free cells
  (at rest) under the model's own cost d = max(|V(s, sg)|, |V(sg, g)|) (Eq. 7, what pi^h's AWR targets are
  chosen by): the best target *any* set of candidates could give with this critic;
* ``best_exact_cost``: the cheapest of the same candidates under the maze's exact shortest-path distances
  (in cells): what the candidates would give with a perfect critic.

``best_learned_cost`` close to ``planned`` and far above ``best_exact_cost`` says that the critic's distances,
not pi^h's fit nor the number of candidates, limit the planner. It also prints the mean |V(s, g)| of the tasks.
One torch thread; the result file names the command and the commit.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

import sb3_ve  # noqa: F401  (registers the envs)
from sb3_ve import VESAC
from sb3_ve.benchmark.provenance import result_file_header
from sb3_ve.callbacks import midpoint_subgoal_error


def first_observations(env: gym.Env, n: int) -> dict[str, np.ndarray]:
    """The first observation of n episodes seeded 0, ..., n - 1."""
    rows = [env.reset(seed=seed)[0] for seed in range(n)]
    return {key: np.stack([row[key] for row in rows]).astype(np.float32) for key in rows[0]}


def planner_errors(model: VESAC, env_id: str, n_states: int, n_candidates: int, seed: int = 0) -> dict[str, float]:
    """
    The four subgoal errors (see the module docstring) of ``model`` on the first states of ``env_id``'s episodes.

    :param model: a VESAC model trained on the maze of ``env_id`` (xy goals, no observation normalisation)
    :param env_id: a point-mass maze id (``sb3_ve/PointMaze-U-Hardest-v0``, ...) whose env has an ``oracle``
    :param n_states: evaluation episodes whose first observation is scored
    :param n_candidates: candidate subgoals per state, uniform in the free cells
    :param seed: seed of the candidates
    :return: the mean squared xy errors, and the mean |V(s, g)| (``direct_distance``)
    """
    env = gym.make(env_id)
    oracle = env.unwrapped.oracle  # type: ignore[attr-defined]
    grid = oracle.grid
    obs = first_observations(env, n_states)
    env.close()
    start_xy, goal_xy = obs["achieved_goal"][:, :2].astype(np.float64), obs["desired_goal"][:, :2].astype(np.float64)
    oracle_xy = oracle.subgoal_xy(obs, obs["desired_goal"])
    rng = np.random.default_rng(seed)
    cells = np.asarray(grid.centers)[rng.integers(0, len(grid.free_cells), size=(n_states, n_candidates))]
    candidate_xy = cells + rng.uniform(-0.4, 0.4, size=cells.shape) * grid.cell_size  # inside the free cell
    obs_tensor, _ = model.policy.obs_to_tensor(obs)
    with th.no_grad():
        task = model.policy.represent(obs_tensor)
        planned = model.subgoal_net(task)[0][:, 0].cpu().numpy()  # pi^h's mean (policy.plan, on this task)
        candidates = th.as_tensor(oracle.state_at(candidate_xy), dtype=th.float32, device=model.device)[:, :, None]
        learned = model.planner.subgoal_cost(task, candidates).cpu().numpy()  # (n, R)
        direct = model.planner.distance(task).cpu().numpy()
    start_cells, goal_cells = grid.free_cell_index(start_xy), grid.free_cell_index(goal_xy)
    candidate_cells = grid.free_cell_index(candidate_xy)
    to_candidate = grid.distances[start_cells[:, None], candidate_cells]
    exact = np.maximum(to_candidate, grid.distances[candidate_cells, goal_cells[:, None]])
    # ties of the exact (integer) cost: the candidate nearest the oracle subgoal, its best case
    exact = exact + 1e-3 * np.linalg.norm(candidate_xy - oracle_xy[:, None], axis=-1)
    rows = np.arange(n_states)

    def error(xy: np.ndarray) -> float:
        return float(np.mean((xy - oracle_xy) ** 2))

    return {
        "planned": oracle.subgoal_mse(planned, obs, obs["desired_goal"]),
        "midpoint": midpoint_subgoal_error(oracle, obs),
        "best_learned_cost": error(candidate_xy[rows, learned.argmin(axis=1)]),
        "best_exact_cost": error(candidate_xy[rows, exact.argmin(axis=1)]),
        "direct_distance": float(direct.mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+", type=Path, help="saved VESAC models (.zip)")
    parser.add_argument("--maze", default="U", help="point-mass maze of the models (U, S, W, Pi)")
    parser.add_argument("--candidates", type=int, default=100, help="uniform candidate subgoals per state")
    parser.add_argument("--states", type=int, default=30, help="evaluation episodes (first states) per task")
    parser.add_argument("--out", type=Path, default=None, help="JSON file of the rows")
    parser.add_argument("--models-note", default="", help="how the models were made (kept in the result file)")
    args = parser.parse_args()
    th.set_num_threads(1)
    missing = [str(path) for path in args.models if not path.is_file()]
    if missing:
        parser.error(f"no such model file: {', '.join(missing)}")
    rows: list[dict[str, Any]] = []
    for path in args.models:
        model = VESAC.load(path, device="cpu")
        tasks = {"hardest": f"sb3_ve/PointMaze-{args.maze}-Hardest-v0", "random": f"sb3_ve/PointMaze-{args.maze}-v0"}
        for task, env_id in tasks.items():
            errors = planner_errors(model, env_id, args.states, args.candidates)
            rows.append({"model": str(path), "timesteps": int(model.num_timesteps), "task": task, **errors})
            print(
                f"{path}  {task:7s}  planned {errors['planned']:.3f}  midpoint {errors['midpoint']:.3f}  "
                f"best of {args.candidates} (learned cost) {errors['best_learned_cost']:.3f}  "
                f"(exact cost) {errors['best_exact_cost']:.3f}  |V(s, g)| {errors['direct_distance']:.1f}",
                flush=True,
            )
    if args.out:
        meta = result_file_header(candidates=args.candidates, states=args.states, models_note=args.models_note)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({**meta, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
