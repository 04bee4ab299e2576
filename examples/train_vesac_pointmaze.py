"""
Train VESAC (virtual goals + curriculum + subgoal imitation) on the point-mass U maze (``sb3_ve/PointMaze-U-v0``).

Usage::

    python examples/train_vesac_pointmaze.py [--timesteps 20000] [--seed 0] [--out runs/vesac_pointmaze_u]

CPU-sized settings: batch 256 instead of the paper's 2048 and 20k steps instead of 1e6
(a VESAC gradient step at batch 256 costs about 1.6x SB3 SAC + HER's with today's defaults, 3.2x with
sb3-ve 0.1's: ``benchmarks/results/update_speed.json``).
The model, its replay buffer (with the task-density model) and an evaluation are saved in --out.

The evaluation (printed, and written to ``evaluation.json``) runs the final deterministic policy on
``--eval-episodes`` random tasks and ``--eval-hardest-episodes`` episodes of the hardest task
(``sb3_ve/PointMaze-U-Hardest-v0``), with the success rate of a random policy on the same tasks as a
reference. A task counts as solved at the first step that reaches the goal.
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from sb3_ve import VESAC, VirtualExperienceReplayBuffer
from sb3_ve.callbacks import goal_eval_env_ids
from sb3_ve.evaluation import goal_success_report

ENV_ID = "sb3_ve/PointMaze-U-v0"
#: reset seed of the first evaluation episode (as GoalEvalCallback's default)
EVAL_SEED = 10_000
TASK_LABELS = {"random": "random tasks", "hardest": "hardest task"}
ROLLOUT_NOTE = (
    "SB3's rollout/success_rate is another number: the mean over the last 100 training episodes, collected with "
    "the stochastic policy while it was still learning (from the random warm-up on), counting an episode only when "
    'info["is_success"] is true at its last step (the maze episodes do not end on success); this evaluation runs '
    "the final deterministic policy and counts a task as solved at the first step that reaches the goal."
)


def make_env() -> gym.Env:
    # gymnasium-robotics' PointMaze on the U grid, random start and goal cells, rewards -1 per step until the goal
    return gym.make(ENV_ID)


def evaluate(model: VESAC, n_random: int, n_hardest: int) -> dict[str, Any]:
    """Success on random and hardest tasks, a random-policy reference, and SB3's rollout success rate at the end."""
    envs = {task: gym.make(env_id) for task, env_id in goal_eval_env_ids(ENV_ID).items()}  # random, hardest
    tasks = goal_success_report(model, envs, {"random": n_random, "hardest": n_hardest}, seed=EVAL_SEED)
    training = list(model.ep_success_buffer or [])
    return {
        "evaluation": (
            "final deterministic policy; a task is solved at the first step that reaches the goal; "
            f"reset seeds {EVAL_SEED}, {EVAL_SEED + 1}, ... (the random policy runs on the same tasks)"
        ),
        "tasks": tasks,
        "rollout_success_rate": {
            "value": float(np.mean(training)) if training else None,
            "training_episodes": len(training),
            "note": ROLLOUT_NOTE,
        },
    }


def summary(result: dict[str, Any]) -> str:
    """The evaluation as a few readable lines."""
    lines = [f"Evaluation after {result['timesteps']:,} env steps (seed {result['seed']}): {result['evaluation']}"]
    for task, row in result["tasks"].items():
        lines.append(
            f"  {TASK_LABELS.get(task, task):<13} {row['env']:<31} success {row['success_rate']:.2f} "
            f"in {row['episodes']} episodes (random policy: {row['random_policy_success_rate']:.2f})"
        )
    rollout = result["rollout_success_rate"]
    if rollout["value"] is not None:
        lines.append(
            f"SB3's rollout/success_rate at the end of training: {rollout['value']:.2f} "
            f"over the last {rollout['training_episodes']} training episodes."
        )
    lines.append(ROLLOUT_NOTE)
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=str, default="runs/vesac_pointmaze_u")
    parser.add_argument("--eval-episodes", type=int, default=50, help="random-task episodes of the final evaluation")
    parser.add_argument(
        "--eval-hardest-episodes", type=int, default=10, help="hardest-task episodes of the final evaluation (paper: 10)"
    )
    parser.add_argument("--no-progress-bar", action="store_true")
    args = parser.parse_args()
    th.set_num_threads(1)  # torch with 2 threads is slow and erratic on small VMs
    os.makedirs(args.out, exist_ok=True)
    model = VESAC(
        "MultiInputPolicy",
        make_env(),
        replay_buffer_class=VirtualExperienceReplayBuffer,
        batch_size=256,  # paper: 2048 (scaled down for CPU)
        learning_starts=1_000,  # authors' code: 10k random steps (scaled with the budget)
        buffer_size=200_000,
        seed=args.seed,
        verbose=1,
        tensorboard_log=os.path.join(args.out, "tb"),
    )
    model.learn(args.timesteps, progress_bar=not args.no_progress_bar)
    model.save(os.path.join(args.out, "model"))
    model.save_replay_buffer(os.path.join(args.out, "replay_buffer"))
    result = {"env": ENV_ID, "timesteps": args.timesteps, "seed": args.seed}
    result.update(evaluate(model, args.eval_episodes, args.eval_hardest_episodes))
    path = os.path.join(args.out, "evaluation.json")
    with open(path, "w") as file:
        json.dump(result, file, indent=2)
    print(summary(result))
    print(f"Wrote {path}")


if __name__ == "__main__":
    main()
