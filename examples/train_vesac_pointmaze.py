"""
Train VESAC (virtual goals + curriculum + subgoal imitation) on the point-mass U maze (``sb3_ve/PointMaze-U-v0``).

Usage::

    python examples/train_vesac_pointmaze.py [--timesteps 20000] [--seed 0] [--out runs/vesac_pointmaze_u]

CPU-sized settings: batch 256 instead of the paper's 2048 and 20k steps instead of 1e6
(SAC+HER runs at ~80 env steps/s at batch 256 on a 2-core VM; VESAC at about a third of that).
The model, its replay buffer (with the task-density model) and an evaluation are saved in --out.
"""

from __future__ import annotations

import argparse
import json
import os

import gymnasium as gym
import torch as th

from sb3_ve import VESAC, VirtualExperienceReplayBuffer
from sb3_ve.evaluation import goal_success_rate


def make_env() -> gym.Env:
    # gymnasium-robotics' PointMaze on the U grid, random start and goal cells, rewards -1 per step until the goal
    return gym.make("sb3_ve/PointMaze-U-v0")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=str, default="runs/vesac_pointmaze_u")
    parser.add_argument("--eval-episodes", type=int, default=50, help="random-task episodes of the final evaluation")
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
    result = {
        "timesteps": args.timesteps,
        "seed": args.seed,
        "success_rate_random_tasks": goal_success_rate(model, make_env(), n_episodes=args.eval_episodes),
    }
    with open(os.path.join(args.out, "evaluation.json"), "w") as file:
        json.dump(result, file, indent=2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
