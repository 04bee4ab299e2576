"""Hyperparameter tuning (python -m sb3_ve.train -optimize): samplers, goal-success objective, resumable studies, reports."""

from __future__ import annotations

import argparse
import inspect
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sqlalchemy.exc
import yaml

pytest.importorskip("rl_zoo3")
pytest.importorskip("optuna")

import optuna
import rl_zoo3.hyperparams_opt
from optuna.trial import TrialState

import sb3_ve  # noqa: F401  (registers the env ids)
from sb3_ve import VESAC
from sb3_ve.gcsl import GCSL
from sb3_ve.train import main
from sb3_ve.tuning import (
    SEARCH_SPACES,
    TuningConfig,
    best_hyperparams_entry,
    check_metric,
    evaluation_score,
    merge_hyperparams,
    objective_value,
    register_samplers,
)
from sb3_ve.tuning.objective import AnyPruner
from sb3_ve.zoo import VEExperimentManager, register_zoo

ENV = "sb3_ve/PointMaze-U-v0"
#: a few hundred steps of 30-step episodes, two evaluations of one random and one hardest task each
TINY = [
    "--env",
    ENV,
    "-optimize",
    "-n",
    "300",
    "--seed",
    "0",
    "--env-kwargs",
    "max_episode_steps:30",
    "--n-evaluations",
    "2",
    "--goal-eval-episodes",
    "1",
    "--goal-eval-hardest-episodes",
    "1",
    "--no-progress-bar",
    "--no-optim-plots",
    "--verbose",
    "0",
]
TINY_HYPERPARAMS = ["batch_size:32", "learning_starts:100", "buffer_size:2000"]
VESAC_HYPERPARAMS = [
    *TINY_HYPERPARAMS,
    "policy_kwargs:dict(net_arch=[32, 32], subgoal_net_arch=[32, 32])",
    "replay_buffer_kwargs:dict(density_batch_size=64, density_warmup_updates=5)",
]
HYPERPARAMS = {"vesac": VESAC_HYPERPARAMS, "ris": VESAC_HYPERPARAMS, "gcsl": TINY_HYPERPARAMS}


@pytest.fixture(autouse=True, scope="module")
def _registered():
    """sb3-ve's algorithms and samplers in RL Zoo's tables (as ``python -m sb3_ve.train`` registers them)."""
    register_zoo()
    register_samplers()


def _study(folder: Path, algo: str) -> optuna.Study:
    return optuna.load_study(study_name=f"{algo}-sb3_ve-PointMaze-U-v0", storage=f"sqlite:///{folder}/{algo}/optuna.db")


def _states(study: optuna.Study) -> dict[str, int]:
    return {state.name: len(study.get_trials(states=(state,))) for state in TrialState if study.get_trials(states=(state,))}


def _command(algo: str, folder: Path, *extra: str) -> list[str]:
    return ["--algo", algo, "-f", str(folder), *TINY, *extra, "--hyperparams", *HYPERPARAMS[algo]]


# ---------------------------------------------------------------- samplers and objective, no training


def test_samplers_registered_and_sac_keeps_rl_zoos():
    register_samplers()
    for algo in ("vesac", "ris", "gcsl"):
        assert algo in rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER
        assert algo in rl_zoo3.hyperparams_opt.HYPERPARAMS_CONVERTER
    # the SAC + HER baseline is tuned with RL Zoo's own sampler
    assert rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER["sac"] is rl_zoo3.hyperparams_opt.sample_sac_params


@pytest.mark.parametrize("algo", ["vesac", "ris", "gcsl"])
def test_sampled_values_are_constructor_arguments(algo):
    """Every sampled top-level key is a parameter of the algorithm; the sampler and the converter agree."""
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask()
    sampled = rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER[algo](trial, 2, 1, {})
    algo_class = GCSL if algo == "gcsl" else VESAC
    parameters = inspect.signature(algo_class.__init__).parameters
    assert set(sampled) <= set(parameters), set(sampled) - set(parameters)
    assert sampled == SEARCH_SPACES[algo].convert(trial.params)
    if algo in ("vesac", "ris"):
        # the subgoal network's learning rate is a policy setting (VESAC's constructor spelling)
        assert 1e-5 <= sampled["policy_kwargs"]["subgoal_learning_rate"] <= 1e-2
        assert 0.1 <= sampled["replay_buffer_kwargs"]["virtual_fraction"] <= 0.7
    if algo == "vesac":
        low, high = sampled["replay_buffer_kwargs"]["density_band"]
        assert 0.5 <= low < 1.0 < high <= 1.5 and math.isclose(1.0 - low, high - 1.0, abs_tol=1e-6)
        assert sampled["planner_kwargs"]["subgoal_candidates"] in ("trajectory", "random")


def test_merge_keeps_the_entrys_dict_keys():
    base = {"policy_kwargs": {"net_arch": [256, 256]}, "learning_rate": 1e-3, "replay_buffer_kwargs": {"n_candidates": 8}}
    sampled = {"policy_kwargs": {"subgoal_learning_rate": 3e-4}, "learning_rate": 2e-3}
    merged = merge_hyperparams(base, sampled)
    assert merged["policy_kwargs"] == {"net_arch": [256, 256], "subgoal_learning_rate": 3e-4}
    assert merged["learning_rate"] == 2e-3 and merged["replay_buffer_kwargs"] == {"n_candidates": 8}
    assert base["policy_kwargs"] == {"net_arch": [256, 256]}  # not modified


def test_best_entry_merges_into_dicts_and_strings():
    raw = {"policy_kwargs": "dict(net_arch=[128, 128])", "replay_buffer_kwargs": {"virtual_fraction": 0.4}, "tau": 0.02}
    best = {"policy_kwargs": {"subgoal_learning_rate": 1e-3}, "replay_buffer_kwargs": {"virtual_fraction": 0.2}}
    entry = best_hyperparams_entry(raw, best)
    assert eval(entry["policy_kwargs"]) == {"net_arch": [128, 128], "subgoal_learning_rate": 1e-3}
    assert entry["replay_buffer_kwargs"] == {"virtual_fraction": 0.2} and entry["tau"] == 0.02


def test_scores_combine_success_rates():
    rows = [
        {"success_random": 0.0, "success_hardest": 0.0},
        {"success_random": 0.6, "success_hardest": 0.0},
        {"success_random": 1.0, "success_hardest": 0.5},
    ]
    assert evaluation_score(rows[2]) == 0.75
    assert evaluation_score(rows[2], "min") == 0.5
    assert evaluation_score(rows[2], "hardest") == 0.5
    assert objective_value(rows, TuningConfig(last_evaluations=2)) == pytest.approx((0.3 + 0.75) / 2)
    assert objective_value(rows, TuningConfig(metric="random", last_evaluations=5)) == pytest.approx(1.6 / 3)
    assert math.isnan(objective_value([], TuningConfig()))
    assert evaluation_score({"success_random": 1.0, "success_far": 0.0}) == 0.5  # every success column counts
    with pytest.raises(ValueError, match="cross_side"):
        evaluation_score(rows[0], "cross_side")
    check_metric("hardest", ["random", "hardest"])
    for metric in ("reward", "cross_side"):
        with pytest.raises(ValueError, match="--tune-metric"):
            check_metric(metric, ["random", "hardest"])


def test_any_pruner_prunes_when_one_does():
    study = optuna.create_study(direction="maximize")
    trial = study.ask()
    trial.report(0.1, 1)
    frozen = study._storage.get_trial(trial._trial_id)
    never, below = optuna.pruners.NopPruner(), optuna.pruners.ThresholdPruner(lower=0.5)
    assert AnyPruner([never, below]).prune(study, frozen)
    assert not AnyPruner([never, optuna.pruners.ThresholdPruner(lower=0.05)]).prune(study, frozen)


# ---------------------------------------------------------------- tiny studies


@pytest.mark.parametrize("algo", ["vesac", "ris", "gcsl"])
def test_tiny_study(algo, tmp_path):
    """2 trials x 300 steps (GCSL's at once): the study persists, values are goal success, the best entry loads in RL Zoo."""
    jobs = ["--n-jobs", "2"] if algo == "gcsl" else []  # two trials in threads, one torch thread each
    main(_command(algo, tmp_path, "--n-trials", "2", *jobs))
    study = _study(tmp_path, algo)
    assert _states(study) == {"COMPLETE": 2}
    for trial in study.trials:
        assert 0.0 <= trial.value <= 1.0
        assert sorted(trial.intermediate_values) == [1, 2]  # one report per evaluation
    reports = sorted((tmp_path / algo).glob("report_*"))
    assert {path.suffix for path in reports} == {".csv", ".pkl", ".yml"}
    best_file = next(path for path in reports if path.suffix == ".yml")
    entry = yaml.safe_load(best_file.read_text())[ENV]
    best = rl_zoo3.hyperparams_opt.HYPERPARAMS_CONVERTER[algo](study.best_trial.params)
    assert entry["learning_rate"] == best["learning_rate"]
    assert entry["batch_size"] == 32  # the study's base entry (file and --hyperparams)
    if algo != "gcsl":
        assert entry["policy_kwargs"]["net_arch"] == [32, 32]
        assert entry["policy_kwargs"]["subgoal_learning_rate"] == best["policy_kwargs"]["subgoal_learning_rate"]
    # the file is an RL Zoo hyperparameter file: RL Zoo reads it and builds the tuned model
    register_zoo()
    manager = VEExperimentManager(
        argparse.Namespace(), algo, ENV, str(tmp_path / "retrain"), n_timesteps=100, config=str(best_file), verbose=0
    )
    model, saved = manager.setup_experiment()
    assert saved["learning_rate"] == best["learning_rate"]
    assert model.lr_schedule(1.0) == pytest.approx(best["learning_rate"])
    model.env.close()


def test_pruned_trial_is_recorded(tmp_path):
    """A threshold no tiny run reaches prunes the trial at its first evaluation."""
    main(_command("gcsl", tmp_path, "--n-trials", "1", "--tune-prune-below", "1.0"))
    study = _study(tmp_path, "gcsl")
    assert _states(study) == {"PRUNED": 1}
    assert sorted(study.trials[0].intermediate_values) == [1]  # stopped after the first report
    assert not list((tmp_path / "gcsl").glob("report_*.yml"))  # no completed trial, no best entry


def test_study_resumes_after_kill(tmp_path):
    """SIGKILL mid-trial, rerun the same command: the killed trial is FAIL (retried), the study completes."""
    command = [
        sys.executable,
        "-m",
        "sb3_ve.train",
        *_command("gcsl", tmp_path, "--max-total-trials", "2", "--tune-heartbeat-interval", "1"),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    killed = None
    try:
        deadline = time.time() + 240
        while time.time() < deadline and process.poll() is None:
            time.sleep(0.5)
            if not (tmp_path / "gcsl" / "optuna.db").exists():
                continue
            try:  # read only: the subprocess creates the tables and the study
                storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path}/gcsl/optuna.db", skip_table_creation=True)
                trials = optuna.load_study(study_name="gcsl-sb3_ve-PointMaze-U-v0", storage=storage).trials
            except (KeyError, sqlalchemy.exc.SQLAlchemyError):  # not created yet
                continue
            states = [trial.state for trial in trials]
            if TrialState.COMPLETE in states and TrialState.RUNNING in states:
                killed = next(trial for trial in trials if trial.state == TrialState.RUNNING)
                process.send_signal(signal.SIGKILL)
                break
    finally:
        process.wait(timeout=60)
    assert killed is not None, "the study ended before the second trial could be killed"
    assert _states(_study(tmp_path, "gcsl")) == {"COMPLETE": 1, "RUNNING": 1}
    rerun = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300, check=False)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    study = _study(tmp_path, "gcsl")
    assert _states(study) == {"COMPLETE": 2, "FAIL": 1}
    assert study.trials[killed.number].state == TrialState.FAIL
    retried = [trial for trial in study.trials if trial.number > killed.number]
    assert len(retried) == 1 and retried[0].params == killed.params  # the killed trial's values, tried again


def test_changed_objective_does_not_resume(tmp_path):
    """A stored study keeps its objective settings: other settings under its name are refused."""
    (tmp_path / "gcsl").mkdir()
    study = optuna.create_study(study_name="gcsl-sb3_ve-PointMaze-U-v0", storage=f"sqlite:///{tmp_path}/gcsl/optuna.db")
    study.set_user_attr("sb3_ve_objective", {"metric": "random"})
    with pytest.raises(ValueError, match="new --study-name"):
        main(_command("gcsl", tmp_path, "--n-trials", "1"))
