"""
Sampling cost of VirtualExperienceReplayBuffer beside HerReplayBuffer and one SAC gradient step.

Usage::

    python benchmarks/buffer_speed.py [--steps 3000] [--repeats 50] [--out benchmarks/results/buffer_speed.json]

Everything runs in one process with one torch thread, so the printed ratios compare like with
like. The VE timing of ``sample()`` includes density scoring and (amortized) density training, at the
buffer's defaults for everything but ``n_candidates`` (32 by default; the flow scores half of the virtual
rows and trains every 16 samples). The result file names the command and the commit that produced it.
"""

from __future__ import annotations

import argparse
import functools
import json
import time

import gymnasium as gym
import gymnasium_robotics
import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.her import HerReplayBuffer

from sb3_ve import VirtualExperienceReplayBuffer
from sb3_ve.benchmark.provenance import result_file_header
from sb3_ve.envs import MinusOneRewardWrapper

gym.register_envs(gymnasium_robotics)


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * float(np.median(times))


def make_model(buffer_class, batch_size: int, steps: int, **buffer_kwargs) -> SAC:
    env = MinusOneRewardWrapper(gym.make("PointMaze_UMaze-v3", max_episode_steps=100))
    model = SAC(
        "MultiInputPolicy",
        env,
        batch_size=batch_size,
        learning_starts=steps,  # fill the buffer with random-action episodes, no training
        replay_buffer_class=buffer_class,
        replay_buffer_kwargs=buffer_kwargs,
        seed=0,
    )
    model.learn(steps)
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000, help="env steps stored before timing")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--out", type=str, default=None, help="optional JSON output path")
    args = parser.parse_args()
    th.set_num_threads(1)
    rows = []
    for batch_size in (256, 2048):
        her = make_model(HerReplayBuffer, batch_size, args.steps)
        her_ms = median_ms(functools.partial(her.replay_buffer.sample, batch_size), args.repeats)
        sac_ms = median_ms(functools.partial(her.train, 1, batch_size), max(5, args.repeats // 5))
        for n_candidates in (16, 32, 64, 256):
            ve = make_model(
                VirtualExperienceReplayBuffer, batch_size, args.steps, n_candidates=n_candidates, density_warmup_updates=0
            )
            buffer = ve.replay_buffer
            for _ in range(20):  # warm the flow up so that scoring is active
                buffer.sample(batch_size)
            assert buffer.density_ready
            ve_ms = median_ms(functools.partial(buffer.sample, batch_size), args.repeats)
            # median hides the every-k density training; report the mean as well
            start = time.perf_counter()
            for _ in range(args.repeats):
                buffer.sample(batch_size)
            ve_mean_ms = 1000 * (time.perf_counter() - start) / args.repeats
            row = {
                "batch_size": batch_size,
                "n_candidates": n_candidates,
                "her_sample_ms": her_ms,
                "ve_sample_ms_median": ve_ms,
                "ve_sample_ms_mean": ve_mean_ms,
                "sac_step_ms": sac_ms,
                "ve_overhead_over_her_in_sac_steps": (ve_mean_ms - her_ms) / sac_ms,
            }
            rows.append(row)
            print(
                f"batch {batch_size:5d}  candidates {n_candidates:4d}  HER {her_ms:7.2f} ms  "
                f"VE {ve_mean_ms:7.2f} ms (median {ve_ms:6.2f})  SAC step {sac_ms:7.2f} ms  "
                f"(VE - HER) / SAC step = {row['ve_overhead_over_her_in_sac_steps']:.2f}",
                flush=True,
            )
    if args.out:
        info = result_file_header(  # before the file is opened: the commit's state, not the truncated file's
            timing="median (HER, SAC step) and mean (VE, includes the amortized flow training), one torch thread"
        )
        with open(args.out, "w") as file:
            json.dump({**info, "rows": rows}, file, indent=2)


if __name__ == "__main__":
    main()
