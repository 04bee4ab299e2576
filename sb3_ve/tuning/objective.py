"""
The tuning objective: goal success of the goal evaluation, reported to Optuna for pruning.

A trial's score is computed from the rows of :class:`~sb3_ve.callbacks.GoalEvalCallback`:

1. each evaluation's score combines its success columns (``success_random``, ``success_hardest``,
   ``success_cross_side``, ``success_far``: those of the env's tasks, :func:`~sb3_ve.callbacks.goal_eval_env_ids`)
   by :attr:`TuningConfig.metric`: ``"mean"`` (default) is their mean, ``"min"`` the smallest, a task name
   (``"random"``, ``"hardest"``, ...) that task's rate;
2. :class:`GoalTrialEvalCallback` reports every evaluation's score to the trial (``trial.report(score,
   step)``, the step being the evaluation's index 1, 2, ...) and stops training when the pruner says so;
3. the trial's value is the mean score of the last :attr:`TuningConfig.last_evaluations` evaluations.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import optuna
from optuna.pruners import BasePruner

from sb3_ve.callbacks import GoalEvalCallback

#: values of :attr:`TuningConfig.metric` that combine the tasks (any other value names one task)
METRICS = ("mean", "min")
#: prefix of the success columns of an evaluation row
SUCCESS_PREFIX = "success_"


@dataclass(frozen=True)
class TuningConfig:
    """
    Settings of the goal-success objective of ``-optimize``.

    :param metric: how an evaluation's success rates make its score: ``"mean"`` (mean over the evaluated
        tasks: random, hardest, cross-side, far, those the env has), ``"min"``, or one task (``"random"``,
        ``"hardest"``, ...; :func:`check_metric` checks it against the env's tasks)
    :param last_evaluations: the trial's value is the mean score of this many last evaluations
    :param prune_below: also prune a trial whose score is below this value (Optuna's ``ThresholdPruner``,
        after the same warm-up as RL Zoo's median pruner); None: only RL Zoo's ``--pruner``
    :param heartbeat_interval: seconds between the heartbeats of a running trial in an RDB storage (a trial
        without a heartbeat for twice this long, e.g. of a killed process, is marked failed and its
        parameters are tried again)
    """

    metric: str = "mean"
    last_evaluations: int = 3
    prune_below: float | None = None
    heartbeat_interval: int = 60

    def __post_init__(self) -> None:
        if not self.metric:
            raise ValueError("The tuning metric must be 'mean', 'min' or a task name, got '' (--tune-metric).")
        if self.last_evaluations < 1:
            raise ValueError(
                f"The objective needs at least one evaluation, got last_evaluations={self.last_evaluations} "
                "(--tune-last-evaluations)."
            )
        if self.heartbeat_interval < 1:
            raise ValueError(
                f"heartbeat_interval must be >= 1 second, got {self.heartbeat_interval} (--tune-heartbeat-interval)."
            )

    def study_settings(self) -> dict[str, Any]:
        """The settings that make two studies' values comparable (stored with the study)."""
        settings = asdict(self)
        settings.pop("heartbeat_interval")
        return settings


def evaluation_score(row: Mapping[str, float], metric: str = "mean") -> float:
    """
    One evaluation's score.

    :param row: a row of ``evaluations.csv`` (:meth:`~sb3_ve.callbacks.GoalEvalCallback.evaluate`)
    :param metric: see :attr:`TuningConfig.metric`
    :return: the score in [0, 1]
    :raises ValueError: for a task the row has no success rate of
    """
    rates = {key[len(SUCCESS_PREFIX) :]: value for key, value in row.items() if key.startswith(SUCCESS_PREFIX)}
    if not rates:
        raise ValueError(f"The evaluation row has no success column: {sorted(row)}.")
    if metric == "mean":
        return float(sum(rates.values()) / len(rates))
    if metric == "min":
        return float(min(rates.values()))
    if metric not in rates:
        raise ValueError(
            f"--tune-metric {metric} needs the {metric!r} task, but this env is evaluated on {sorted(rates)} only; "
            "use one of these, 'mean' or 'min'."
        )
    return float(rates[metric])


def check_metric(metric: str, tasks: Sequence[str]) -> None:
    """
    Check that a metric can score an env's evaluations.

    :param metric: see :attr:`TuningConfig.metric`
    :param tasks: the env's evaluation tasks (the keys of :func:`~sb3_ve.callbacks.goal_eval_env_ids`)
    :raises ValueError: for a metric that is neither ``"mean"``, ``"min"`` nor one of ``tasks``
    """
    if metric not in (*METRICS, *tasks):
        raise ValueError(
            f"--tune-metric {metric} is neither 'mean', 'min' nor a task of this env, whose tasks are {list(tasks)}: "
            f"use one of {[*METRICS, *tasks]}."
        )


def objective_value(rows: Sequence[Mapping[str, float]], config: TuningConfig) -> float:
    """
    A trial's value: the mean score of its last ``config.last_evaluations`` evaluations.

    :param rows: the trial's evaluation rows, oldest first
    :param config: the objective's settings
    :return: the value; NaN without any evaluation
    """
    if not rows:
        return math.nan
    scores = [evaluation_score(row, config.metric) for row in rows[-config.last_evaluations :]]
    return float(sum(scores) / len(scores))


class GoalTrialEvalCallback(GoalEvalCallback):
    """
    :class:`~sb3_ve.callbacks.GoalEvalCallback` that reports each evaluation's score to an Optuna trial.

    After every evaluation it calls ``trial.report(score, step)`` with the step the evaluation's index (1, 2,
    ...; RL Zoo's ``TrialEvalCallback`` counts the same way) and ends training when ``trial.should_prune()``;
    :attr:`is_pruned` then says so.

    :param eval_envs: task name -> evaluation env (see :class:`~sb3_ve.callbacks.GoalEvalCallback`)
    :param trial: the trial
    :param config: the objective's settings
    :param kwargs: the other arguments of :class:`~sb3_ve.callbacks.GoalEvalCallback`
    """

    def __init__(self, eval_envs: Mapping[str, gym.Env], *, trial: optuna.Trial, config: TuningConfig, **kwargs: Any):
        super().__init__(eval_envs, **kwargs)
        self.trial = trial
        self.config = config
        #: whether the pruner ended the trial
        self.is_pruned = False

    def _on_step(self) -> bool:
        n_before = len(self.evaluations)
        keep_going = super()._on_step()
        if len(self.evaluations) > n_before:
            score = evaluation_score(self.evaluations[-1], self.config.metric)
            self.trial.report(score, len(self.evaluations))
            if self.trial.should_prune():
                self.is_pruned = True
                return False
        return keep_going

    @property
    def value(self) -> float:
        """The trial's value so far (:func:`objective_value`)."""
        return objective_value(self.evaluations, self.config)


class AnyPruner(BasePruner):
    """
    Prune when any of several Optuna pruners would (e.g. RL Zoo's median pruner and a ``ThresholdPruner``).

    :param pruners: the pruners, asked in order
    """

    def __init__(self, pruners: Sequence[BasePruner]):
        if not pruners:
            raise ValueError("AnyPruner needs at least one pruner.")
        self.pruners = tuple(pruners)

    def prune(self, study: optuna.study.Study, trial: optuna.trial.FrozenTrial) -> bool:
        """Whether one of the pruners prunes the trial."""
        return any(pruner.prune(study, trial) for pruner in self.pruners)


def add_tuning_arguments(parser: argparse.ArgumentParser) -> None:
    """
    Add the objective's options (``--tune-*``) to a command line parser (``python -m sb3_ve.train``).

    :param parser: the parser
    """
    defaults = TuningConfig()
    group = parser.add_argument_group("hyperparameter tuning (-optimize; docs: the tuning guide)")
    group.add_argument(
        "--tune-metric",
        default=defaults.metric,
        help="an evaluation's score: 'mean' (default) or 'min' of its success rates (the env's tasks: random, hardest, "
        "cross_side, far), or one task's rate (a task name)",
    )
    group.add_argument(
        "--tune-last-evaluations",
        type=int,
        default=defaults.last_evaluations,
        help=f"a trial's value is the mean score of its last this many evaluations (default {defaults.last_evaluations})",
    )
    group.add_argument(
        "--tune-prune-below",
        type=float,
        default=None,
        help="also prune trials whose score is below this (Optuna's ThresholdPruner; default: --pruner only)",
    )
    group.add_argument(
        "--tune-heartbeat-interval",
        type=int,
        default=defaults.heartbeat_interval,
        help="seconds between a running trial's heartbeats in an RDB storage; a trial silent for twice as long "
        f"(a killed process's) is failed and retried (default {defaults.heartbeat_interval})",
    )


def tuning_config(args: argparse.Namespace) -> TuningConfig:
    """
    The objective's settings from the options of :func:`add_tuning_arguments`.

    :param args: the parsed options
    :return: the settings
    """
    return TuningConfig(
        metric=args.tune_metric,
        last_evaluations=args.tune_last_evaluations,
        prune_below=args.tune_prune_below,
        heartbeat_interval=args.tune_heartbeat_interval,
    )
