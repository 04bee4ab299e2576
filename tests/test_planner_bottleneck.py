"""benchmarks/planner_bottleneck.py: its errors are the oracle errors of the subgoals it names; its result file."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_ve import VESAC
from sb3_ve.callbacks import midpoint_subgoal_error, subgoal_error

REPO = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("planner_bottleneck", REPO / "benchmarks" / "planner_bottleneck.py")
assert SPEC is not None and SPEC.loader is not None
bottleneck = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(bottleneck)


@pytest.fixture(scope="module")
def saved_model(tmp_path_factory) -> Path:
    """A VESAC of the U maze after 300 env steps (no update yet), saved."""
    model = VESAC(
        "MultiInputPolicy",
        "sb3_ve/PointMaze-U-v0",
        policy_kwargs=dict(net_arch=[16, 16], subgoal_net_arch=[16, 16]),
        learning_starts=1000,
        seed=0,
    )
    model.learn(300)
    path = tmp_path_factory.mktemp("models") / "vesac.zip"
    model.save(path)
    return path


def test_errors_are_the_oracle_errors_of_the_planned_midpoint_and_best_candidates(saved_model):
    """planned and midpoint equal the callback's subgoal errors on the same states; exact costs find the oracle's cell."""
    model = VESAC.load(saved_model, device="cpu")
    errors = bottleneck.planner_errors(model, "sb3_ve/PointMaze-U-Hardest-v0", n_states=6, n_candidates=200)
    env = gym.make("sb3_ve/PointMaze-U-Hardest-v0")
    obs = bottleneck.first_observations(env, 6)
    oracle = env.unwrapped.oracle
    assert errors["planned"] == pytest.approx(subgoal_error(model, oracle, obs), rel=1e-5)
    assert errors["midpoint"] == pytest.approx(midpoint_subgoal_error(oracle, obs), rel=1e-6)
    # 200 uniform candidates over the U's 7 free cells: the exact cost picks one in the oracle subgoal's cell
    # (at most 0.4 + 0.5 cells from it per axis); the hardest task's straight midpoint lies behind the wall
    assert errors["best_exact_cost"] < 0.5 * errors["midpoint"] and errors["best_exact_cost"] < 2 * 0.9**2
    assert errors["best_learned_cost"] >= 0 and np.isfinite(errors["direct_distance"])


def test_result_file_names_command_commit_and_model_steps(saved_model, tmp_path, monkeypatch):
    """main writes one row per model and task, with the model's env steps, the command and the commit."""
    out = tmp_path / "bottleneck.json"
    argv = ["planner_bottleneck.py", str(saved_model), "--states", "3", "--candidates", "10", "--out", str(out)]
    argv += ["--models-note", "x"]
    monkeypatch.setattr(sys, "argv", argv)
    monkeypatch.setattr(sys, "orig_argv", [sys.executable, *argv], raising=False)
    bottleneck.main()
    result = json.loads(out.read_text())
    assert "planner_bottleneck.py" in result["command"] and result["commit"] and result["models_note"] == "x"
    assert [(row["task"], row["timesteps"]) for row in result["rows"]] == [("hardest", 300), ("random", 300)]
    assert th.get_num_threads() == 1
    monkeypatch.setattr(sys, "argv", ["planner_bottleneck.py", str(tmp_path / "missing.zip")])
    with pytest.raises(SystemExit):
        bottleneck.main()
