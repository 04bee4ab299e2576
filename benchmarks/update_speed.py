"""
Milliseconds per gradient step: VESAC (with the VE buffer) against SB3 SAC + HerReplayBuffer, as a ratio.

Usage::

    python benchmarks/update_speed.py [--batch-sizes 256 1024] [--configs defaults v0.1] [--steps 20] [--rounds 5]
                                      [--out FILE.json]

Every model fills its buffer with the same random-action PointMaze U episodes (``--fill`` steps), then the
models are timed in the same process with one torch thread, **interleaved**: each round times ``--steps``
calls of ``train(gradient_steps=1)`` of every model in turn, and a model's time is the minimum over
``--rounds`` rounds (the least disturbed one; the median is reported too). Interleaving and the minimum keep
the ratio fair on a machine where other processes compete for the cores.

VESAC configurations (``--configs``, see :data:`CONFIGS`): ``defaults`` (VESAC's current defaults) and
``v0.1`` (the defaults before the speed work: 4 random subgoal candidates on the whole batch, 10 KL samples,
64 density candidates on every virtual row), plus variants that each set one switch back, and
``n_step5`` (the defaults with 5-step returns for the critic, ``n_steps=5``). Each VESAC step is broken down by
timing its pieces: buffer sampling (relabeling, density scoring and training), the subgoal network's loss
(candidates and their batched value evaluations), the KL term (subgoal samples and the batched prior pass);
the rest is SAC's critic and actor updates, pi^h's forward and backward passes and the polyak updates.
"""

from __future__ import annotations

import argparse
import copy
import functools
import json
import time
from collections import defaultdict
from typing import Any

import gymnasium as gym
import gymnasium_robotics
import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.her import HerReplayBuffer

from sb3_ve import VESAC
from sb3_ve.benchmark.provenance import result_file_header
from sb3_ve.benchmark.suites import METHODS
from sb3_ve.envs import MinusOneRewardWrapper

gym.register_envs(gymnasium_robotics)

#: VESAC configurations: keyword arguments of VESAC, ``replay_buffer_kwargs`` merged into the buffer's
CONFIGS: dict[str, dict[str, Any]] = {
    "defaults": {},
    # sb3-ve 0.1's planner and costs: the benchmark's ve_v01 method
    "v0.1": copy.deepcopy(dict(METHODS["ve_v01"].hyperparams)),
    "full_batch_subgoals": {"planner_kwargs": {"subgoal_batch_size": None}},
    "10_kl_samples": {"n_subgoal_samples": 10},
    "0_random_candidates": {"planner_kwargs": {"n_subgoal_candidates": 0}},
    "64_density_candidates": {"replay_buffer_kwargs": {"n_candidates": 64}},
    "every_virtual_row_scored": {"replay_buffer_kwargs": {"density_scored_fraction": 1.0}},
    "hindsight_objective": {"planner_kwargs": {"subgoal_objective": "hindsight"}},
    "pi_h_every_step": {"planner_kwargs": {"subgoal_train_freq": 1}},
    "2_random_candidates": {"planner_kwargs": {"n_subgoal_candidates": 2}},
    "n_step5": {"n_steps": 5},
}


def make_env() -> gym.Env:
    return MinusOneRewardWrapper(gym.make("PointMaze_UMaze-v3", max_episode_steps=100))


def timed(store: dict[str, float], name: str, fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        store[name] += time.perf_counter() - start
        return out

    return wrapper


def time_block(model, batch_size: int, steps: int) -> float:
    """Milliseconds per gradient step over ``steps`` calls of ``train(gradient_steps=1)``."""
    start = time.perf_counter()
    for _ in range(steps):
        model.train(gradient_steps=1, batch_size=batch_size)
    return 1000 * (time.perf_counter() - start) / steps


def build_vesac(config: dict[str, Any], batch_size: int, fill: int, net_arch: list[int], device: str) -> VESAC:
    kwargs = dict(config)
    buffer_kwargs = {"density_warmup_updates": 0, **kwargs.pop("replay_buffer_kwargs", {})}
    return VESAC(
        "MultiInputPolicy",
        make_env(),
        batch_size=batch_size,
        learning_starts=fill,
        replay_buffer_kwargs=buffer_kwargs,
        policy_kwargs=dict(net_arch=net_arch, subgoal_net_arch=net_arch),
        seed=0,
        device=device,
        **kwargs,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--configs", nargs="+", default=["defaults", "v0.1"], choices=sorted(CONFIGS))
    parser.add_argument("--steps", type=int, default=20, help="gradient steps per model and round")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds; a model's time is its fastest round")
    parser.add_argument("--fill", type=int, default=2000, help="random-action env steps stored first")
    parser.add_argument("--net-arch", type=int, nargs="+", default=[256, 256], help="hidden sizes of every network")
    parser.add_argument("--device", default="cpu", help="torch device of the models (cpu, cuda)")
    parser.add_argument("--out", type=str, default=None)
    args = parser.parse_args()
    th.set_num_threads(1)
    results = []
    for batch_size in args.batch_sizes:
        models: dict[str, Any] = {}
        sac = SAC(
            "MultiInputPolicy",
            make_env(),
            batch_size=batch_size,
            learning_starts=args.fill,
            replay_buffer_class=HerReplayBuffer,
            learning_rate=1e-3,
            policy_kwargs=dict(net_arch=args.net_arch),
            seed=0,
            device=args.device,
        )
        sac.learn(args.fill)
        models["sac_her"] = sac
        parts: dict[str, dict[str, float]] = {}
        for name in args.configs:
            ve = build_vesac(CONFIGS[name], batch_size, args.fill, args.net_arch, args.device)
            ve.learn(args.fill)
            pieces: dict[str, float] = defaultdict(float)
            buffer = ve.replay_buffer
            buffer.sample_with_sources = timed(pieces, "sample", buffer.sample_with_sources)  # type: ignore[method-assign]
            ve.planner.loss = timed(pieces, "subgoal_net", ve.planner.loss)  # type: ignore[method-assign]
            ve.imitation.subgoals = timed(pieces, "kl_term", ve.imitation.subgoals)  # type: ignore[method-assign]
            ve.imitation.kl = timed(pieces, "kl_term", ve.imitation.kl)  # type: ignore[method-assign]
            models[name], parts[name] = ve, pieces
        for model in models.values():
            model.train(gradient_steps=3, batch_size=batch_size)  # warm-up
        for pieces in parts.values():
            pieces.clear()
        times: dict[str, list[float]] = {name: [] for name in models}
        for _ in range(args.rounds):
            for name, model in models.items():
                times[name].append(time_block(model, batch_size, args.steps))
        sac_ms = min(times["sac_her"])
        for name in args.configs:
            ve_ms = min(times[name])
            n_calls = args.steps * args.rounds
            breakdown = {key: 1000 * value / n_calls for key, value in parts[name].items()}
            # the pieces are averaged over all rounds: scale them to the fastest round's total
            scale = ve_ms / float(np.mean(times[name]))
            breakdown = {key: value * scale for key, value in breakdown.items()}
            breakdown["sac_updates_backward_targets"] = ve_ms - sum(breakdown.values())
            row = {
                "batch_size": batch_size,
                "config": name,
                "vesac_kwargs": CONFIGS[name],
                "sac_her_ms": sac_ms,
                "sac_her_ms_median": float(np.median(times["sac_her"])),
                "vesac_ms": ve_ms,
                "vesac_ms_median": float(np.median(times[name])),
                "ratio": ve_ms / sac_ms,
                "ratio_median": float(np.median(times[name]) / np.median(times["sac_her"])),
                "vesac_breakdown_ms": breakdown,
            }
            results.append(row)
            parts_text = ", ".join(f"{k} {v:.1f}" for k, v in breakdown.items())
            print(
                f"batch {batch_size:5d} {name:22s}: SAC+HER {sac_ms:7.1f} ms  VESAC {ve_ms:7.1f} ms  "
                f"ratio {ve_ms / sac_ms:.2f} (median {row['ratio_median']:.2f})  [{parts_text}]",
                flush=True,
            )
    if args.out:
        meta = result_file_header(
            device=args.device,
            net_arch=args.net_arch,
            steps=args.steps,
            rounds=args.rounds,
            timing="minimum over interleaved rounds, one torch thread",
        )
        with open(args.out, "w") as file:
            json.dump({**meta, "rows": results}, file, indent=2)


if __name__ == "__main__":
    main()
