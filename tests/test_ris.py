"""
The RIS baseline (Chane-Sane et al., 2021) as a VESAC preset: ``sb3_ve/hyperparams/ris.yml`` holds RIS's
settings, ``--algo ris`` runs them through RL Zoo, and the batch composition is RIS's 20 / 40 / 40 split.
"""

from __future__ import annotations

import inspect
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import yaml

import sb3_ve  # noqa: F401  (registers the env ids)
from sb3_ve import VESAC, VirtualExperienceReplayBuffer
from sb3_ve.buffers import ACTUAL, REAL, VIRTUAL

pytest.importorskip("rl_zoo3")

from sb3_ve.zoo import HYPERPARAMS_DIR, ZOO_ALGOS

#: keys RL Zoo takes out of an entry before building the model
ZOO_KEYS = {"n_timesteps", "policy", "env_kwargs", "monitor_kwargs", "normalize", "n_envs", "env_wrapper", "callback"}
#: RIS's published settings (README of elliotchanesane31/RIS and its RIS.py), as VESAC arguments
RIS_SETTINGS = {
    "ent_coef": 0.0,
    "imitation_coef": 0.1,
    "n_subgoal_samples": 10,
    "subgoal_temperature": 0.1,
    "gamma": 0.99,
    "imitation_kwargs": {"kl_estimator": "reverse_mixture"},
    "planner_kwargs": {
        "subgoal_candidates": "random",
        "n_subgoal_candidates": 1,
        "subgoal_weighting": "softmax",
        "subgoal_baseline": "mean",  # set in ris.yml, not inherited from VESAC's defaults (which may change)
        "subgoal_batch_size": None,
        "subgoal_train_freq": 1,
    },
}
#: RIS's pi^h, as VESACPolicy arguments (policy_kwargs)
RIS_POLICY = {"subgoal_distribution": "laplace", "subgoal_learning_rate": 1e-4}


def _entries() -> dict:
    return yaml.safe_load((HYPERPARAMS_DIR / "ris.yml").read_text())


def test_ris_file_holds_ris_settings_for_valid_vesac_arguments():
    """Every entry is a registered env with VESAC constructor keys and RIS's settings; no curriculum."""
    assert ZOO_ALGOS["ris"] is VESAC
    constructor = set(inspect.signature(VESAC.__init__).parameters)
    buffer_args = set(inspect.signature(VirtualExperienceReplayBuffer.__init__).parameters)
    entries = _entries()
    assert "sb3_ve/PointMaze-U-v0" in entries and "sb3_ve/PointMaze-U-Constrained-v0" in entries
    vesac_ids = set(yaml.safe_load((HYPERPARAMS_DIR / "vesac.yml").read_text()))
    for env_id, entry in entries.items():
        assert env_id in gym.registry and env_id in vesac_ids, env_id
        assert set(entry) - ZOO_KEYS <= constructor, (env_id, set(entry) - ZOO_KEYS - constructor)
        assert {key: entry[key] for key in RIS_SETTINGS} == RIS_SETTINGS, env_id
        assert {key: entry["policy_kwargs"][key] for key in RIS_POLICY} == RIS_POLICY, env_id
        # RIS's tau, but on the point mazes the 0.02 of vesac.yml and sac.yml there (one rate for every critic)
        assert entry["tau"] == (0.02 if "PointMaze" in env_id else 0.005), env_id
        assert entry["replay_buffer_class"] == "VirtualExperienceReplayBuffer"
        assert set(entry["replay_buffer_kwargs"]) <= buffer_args
        assert entry["replay_buffer_kwargs"] == {"virtual_fraction": 0.4, "virtual_goal_selection": "uniform"}


def test_ris_batch_is_20_percent_real_40_future_40_random(filled_id_buffer):
    """RIS's relabeling: 20 % original goals, 40 % future goals of the own episode, 40 % random buffer goals."""
    kwargs = _entries()["sb3_ve/PointMaze-U-v0"]["replay_buffer_kwargs"]
    buffer, _ = filled_id_buffer(**kwargs)
    _, sources = buffer.sample_with_sources(1000)
    shares = {kind: float(np.mean(sources.kind == kind)) for kind in (REAL, ACTUAL, VIRTUAL)}
    assert shares == {REAL: 0.2, ACTUAL: 0.4, VIRTUAL: 0.4}


def test_algo_ris_trains_through_rl_zoo(tmp_path):
    """python -m sb3_ve.train --algo ris reads ris.yml and trains VESAC with RIS's estimator (tiny budget)."""
    command = [
        sys.executable,
        "-m",
        "sb3_ve.train",
        "--algo",
        "ris",
        "--env",
        "sb3_ve/PointMaze-U-v0",
        "-f",
        str(tmp_path),
        "-n",
        "400",
        "--seed",
        "0",
        "--env-kwargs",
        "max_episode_steps:50",
        "--goal-eval-freq",
        "400",
        "--goal-eval-episodes",
        "2",
        "--goal-eval-hardest-episodes",
        "1",
        "--no-progress-bar",
        "--hyperparams",
        "batch_size:32",
        "learning_starts:150",
        "buffer_size:5000",
    ]  # ris.yml's networks: a --hyperparams policy_kwargs would replace its whole dict, Laplace pi^h included
    process = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
    assert process.returncode == 0, process.stdout[-3000:] + process.stderr[-3000:]
    run = tmp_path / "ris" / "sb3_ve-PointMaze-U-v0_1"
    model = VESAC.load(run / "sb3_ve-PointMaze-U-v0.zip")
    assert model.imitation_config.kl_estimator == "reverse_mixture" and model.planner_config.subgoal_candidates == "random"
    assert model.subgoal_net.distribution_name == "laplace" and float(model.ent_coef_tensor) == 0.0
    assert (run / "evaluations.csv").is_file()
