"""
Hyperparameter tuning the RL Zoo way (``python -m sb3_ve.train ... -optimize``), with goal success as the objective.

* :mod:`sb3_ve.tuning.samplers`: Optuna samplers of ``vesac``, ``ris`` and ``gcsl``, registered into RL Zoo's
  sampler table (the SAC + HER baseline keeps RL Zoo's own ``sac`` sampler);
* :mod:`sb3_ve.tuning.objective`: the goal-success score of an evaluation and of a trial, and the callback that
  reports it to Optuna for pruning;
* :mod:`sb3_ve.tuning.study`: the experiment manager that runs a persistent, resumable study and writes RL Zoo's
  reports and the best trial as an RL Zoo hyperparameter entry.
"""

from sb3_ve.tuning.objective import (
    METRICS,
    GoalTrialEvalCallback,
    TuningConfig,
    add_tuning_arguments,
    check_metric,
    evaluation_score,
    objective_value,
    tuning_config,
)
from sb3_ve.tuning.samplers import SEARCH_SPACES, merge_hyperparams, register_samplers
from sb3_ve.tuning.study import TuningExperimentManager, best_hyperparams_entry

__all__ = [
    "METRICS",
    "SEARCH_SPACES",
    "GoalTrialEvalCallback",
    "TuningConfig",
    "TuningExperimentManager",
    "add_tuning_arguments",
    "best_hyperparams_entry",
    "check_metric",
    "evaluation_score",
    "merge_hyperparams",
    "objective_value",
    "register_samplers",
    "tuning_config",
]
