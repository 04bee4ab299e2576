"""
RL Zoo's ``-optimize`` with a goal-success objective and a persistent, resumable Optuna study.

:class:`TuningExperimentManager` is :class:`~sb3_ve.zoo.VEExperimentManager` (so plain training is
unchanged) with RL Zoo's hyperparameter search changed in these points:

* **objective**: RL Zoo's ``objective`` (the sampler of ``HYPERPARAMS_SAMPLER[algo]``, an unseeded model,
  a mean-reward ``TrialEvalCallback``) becomes :meth:`~TuningExperimentManager.objective`: the same sampler,
  the sampled values merged into the entry's dicts (:func:`~sb3_ve.tuning.samplers.merge_hyperparams`), the
  model seeded ``seed + trial.number``, and the goal-success score of
  :class:`~sb3_ve.tuning.objective.GoalTrialEvalCallback`;
* **evaluations**: without ``--n-evaluations``, one every ``--goal-eval-freq`` steps (RL Zoo: one per 100k);
* **storage**: without ``--storage``, the SQLite file ``<log-folder>/<algo>/optuna.db``; without
  ``--study-name``, ``<algo>-<env>``. RDB storages (SQLite, PostgreSQL, MySQL) run with Optuna's heartbeat,
  so that a trial left RUNNING by a killed process is marked FAIL and retried; ``*.log`` files are RL Zoo's
  journal storage (no heartbeat). The study keeps its objective settings, and resuming it with others stops
  with an error;
* **pruning**: RL Zoo's ``--pruner``, or with ``--tune-prune-below`` also Optuna's ``ThresholdPruner``;
* **reports**: RL Zoo's ``report_<env>_<n>-trials-<steps>-<sampler>-<pruner>_<time>.csv`` (the trials table)
  and ``.pkl`` (the study), plus ``.yml``: the best trial as a complete RL Zoo hyperparameter entry
  (:func:`best_hyperparams_entry`), and the plots as HTML files when plotly is installed.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import json
import os
import pickle
import sys
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from pprint import pprint
from typing import Any

import optuna
import rl_zoo3.utils
import yaml
from optuna.pruners import BasePruner, ThresholdPruner
from optuna.storages import RDBStorage, RetryFailedTrialCallback
from optuna.study import MaxTrialsCallback
from optuna.trial import TrialState
from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER
from rl_zoo3.utils import get_callback_list
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_ve.callbacks import goal_eval_env_ids
from sb3_ve.tuning.objective import AnyPruner, GoalTrialEvalCallback, TuningConfig, check_metric
from sb3_ve.tuning.samplers import KWARGS_DICTS, merge_hyperparams, register_samplers
from sb3_ve.utils import extra_install_hint
from sb3_ve.zoo import GoalEvalConfig, VEExperimentManager

#: file name of the default SQLite storage, in ``<log-folder>/<algo>/``
DEFAULT_STORAGE_FILE = "optuna.db"
#: study user attribute holding the objective's settings
SETTINGS_ATTR = "sb3_ve_objective"
#: trial states that count toward ``--max-total-trials`` (RL Zoo's)
COUNTED_STATES = (TrialState.COMPLETE, TrialState.RUNNING, TrialState.PRUNED)


def default_storage(log_folder: str, algo: str) -> str:
    """
    The default storage of a study: a SQLite file in the algorithm's log folder.

    :param log_folder: RL Zoo's ``--log-folder``
    :param algo: the algorithm name
    :return: an SQLAlchemy URL, ``sqlite:///<absolute path>``
    """
    path = Path(log_folder, algo, DEFAULT_STORAGE_FILE).resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{path}"


def open_storage(storage: str, heartbeat_interval: int) -> optuna.storages.BaseStorage:
    """
    An Optuna storage from RL Zoo's ``--storage`` value.

    :param storage: a ``*.log`` journal file (RL Zoo's) or an SQLAlchemy URL (``sqlite:///...``,
        ``postgresql://...``)
    :param heartbeat_interval: seconds between heartbeats of an RDB storage's running trials; a trial without a
        heartbeat for twice as long is failed and its parameters are retried once
    :return: the storage
    """
    if storage.endswith(".log"):
        Path(storage).parent.mkdir(parents=True, exist_ok=True)
        return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))  # type: ignore[attr-defined]
    if "://" not in storage:
        raise ValueError(
            f"--storage {storage!r} is neither an SQLAlchemy URL nor a journal file: pass e.g. "
            f"sqlite:///{storage} or {storage}.log."
        )
    # optuna >= 4.9: heartbeat_stale_trial_callback and RetryHeartbeatStaleTrialCallback; before: failed_trial_callback
    retry_class = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", RetryFailedTrialCallback)
    names = inspect.signature(RDBStorage.__init__).parameters
    callback_arg = "heartbeat_stale_trial_callback" if "heartbeat_stale_trial_callback" in names else "failed_trial_callback"
    with warnings.catch_warnings():  # the heartbeat is "experimental" since optuna 2.9
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        callback: dict[str, Any] = {callback_arg: retry_class(max_retry=1)}
        return RDBStorage(
            storage,
            heartbeat_interval=heartbeat_interval,
            grace_period=2 * heartbeat_interval,
            **callback,
        )


def _entry_value(value: Any) -> Any:
    """A hyperparameter value as an RL Zoo file spells it (classes by name, tuples as lists)."""
    if isinstance(value, type):
        return f"nn.{value.__name__}" if value.__module__.startswith("torch.nn") else value.__name__
    if isinstance(value, tuple | list):
        return [_entry_value(item) for item in value]
    if isinstance(value, Mapping):
        return {str(key): _entry_value(item) for key, item in value.items()}
    return value


def best_hyperparams_entry(raw: Mapping[str, Any], best: Mapping[str, Any]) -> dict[str, Any]:
    """
    An RL Zoo hyperparameter entry: the study's base entry with the best trial's values.

    :param raw: the entry as RL Zoo read it (the file's values with ``--hyperparams`` applied; dicts may still be
        strings such as ``"dict(net_arch=[64, 64])"``, which RL Zoo evaluates)
    :param best: the best trial's keyword arguments (the algorithm's converter of its ``params``)
    :return: the entry; a sampled dict is merged key by key into the base's dict, or into its string as
        ``"{**dict(...), 'key': value}"``, which RL Zoo's ``eval`` reads as the merged dict
    """
    entry = {key: _entry_value(value) for key, value in raw.items()}
    for key, value in best.items():
        value = _entry_value(value)
        old = entry.get(key)
        if key in KWARGS_DICTS and isinstance(value, Mapping):
            if isinstance(old, Mapping):
                value = {**old, **value}
            elif isinstance(old, str):
                items = ", ".join(f"{name!r}: {item!r}" for name, item in value.items())
                value = f"{{**{old}, {items}}}"
        entry[key] = value
    return dict(sorted(entry.items()))


class TuningExperimentManager(VEExperimentManager):
    """
    :class:`~sb3_ve.zoo.VEExperimentManager` whose ``-optimize`` maximises goal success (see the module docstring).

    :param args: RL Zoo's positional arguments
    :param tuning: the objective's settings (default :class:`~sb3_ve.tuning.objective.TuningConfig`)
    :param kwargs: the keyword arguments of :class:`~sb3_ve.zoo.VEExperimentManager`
    """

    def __init__(self, *args: Any, tuning: TuningConfig | None = None, **kwargs: Any):
        super().__init__(*args, **kwargs)
        register_samplers()
        self.tuning = tuning if tuning is not None else TuningConfig()

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]) -> Any:
        if self.optimize_hyperparameters and self.n_evaluations is None:
            eval_freq = self.goal_eval.eval_freq if self.goal_eval is not None else GoalEvalConfig().eval_freq
            n_timesteps = self.n_timesteps if self.n_timesteps > 0 else int(hyperparams["n_timesteps"])
            if eval_freq > 0:
                self.n_evaluations = max(1, n_timesteps // eval_freq)
        return super()._preprocess_hyperparams(hyperparams)

    def _create_pruner(self, pruner_method: str) -> BasePruner:
        pruner = super()._create_pruner(pruner_method)
        if self.tuning.prune_below is None:
            return pruner
        threshold = ThresholdPruner(lower=self.tuning.prune_below, n_warmup_steps=self.n_evaluations // 3)
        return AnyPruner([pruner, threshold])

    def objective(self, trial: optuna.Trial) -> float:
        """
        Train one trial and return its goal-success value (the module docstring lists what differs from RL Zoo's).

        :param trial: the Optuna trial
        :return: the mean score of the last evaluations (:func:`~sb3_ve.tuning.objective.objective_value`)
        :raises optuna.TrialPruned: when the pruner stops the trial, when the algorithm refuses the sampled values
            (a ``ValueError``), or when training raises an ``AssertionError`` or ``ValueError`` (RL Zoo's rule for
            sampled values that break training, e.g. NaNs)
        """
        base = self._hyperparams.copy()
        additional_args = {
            "using_her_replay_buffer": base.get("replay_buffer_class") == HerReplayBuffer,
            "her_kwargs": base.get("replay_buffer_kwargs", {}),
        }
        sampled = HYPERPARAMS_SAMPLER[self.algo](trial, self.n_actions, self.n_envs, additional_args)
        kwargs = merge_hyperparams(base, sampled)
        env = self.create_envs(self.n_envs, no_log=True)
        try:
            model = rl_zoo3.utils.ALGOS[self.algo](
                env=env,
                tensorboard_log=None,
                seed=self.seed + trial.number,
                verbose=self.verbose if self.verbose >= 2 else 0,
                device=self.device,
                **kwargs,
            )
        except ValueError as error:  # sampled values the algorithm refuses, e.g. fractions adding up to more than 1
            env.close()
            print(f"Trial {trial.number}: the algorithm refuses the sampled values ({error}); sampled hyperparameters:")
            pprint(sampled)
            raise optuna.TrialPruned() from error
        goal_eval = self.goal_eval if self.goal_eval is not None else GoalEvalConfig()
        path = None
        if self.optimization_log_path is not None:
            path = os.path.join(self.optimization_log_path, f"trial_{trial.number!s}")
        env_kwargs = self._eval_env_kwargs_args if self._eval_env_kwargs_args is not None else self.env_kwargs
        callback = GoalTrialEvalCallback.from_env_id(
            self.env_name.gym_id,
            env_kwargs=env_kwargs,
            wrapper=self.env_wrapper,
            n_eval_episodes=goal_eval.n_eval_episodes,
            trial=trial,
            config=self.tuning,
            eval_freq=max(self.n_timesteps // self.n_evaluations, 1),
            log_path=path,
            seed=goal_eval.seed,
            eval_at_end=False,
            verbose=0,
        )
        assert isinstance(callback, GoalTrialEvalCallback)
        try:
            callbacks = get_callback_list({"callback": self.specified_callbacks})
            model.learn(self.n_timesteps, callback=[*callbacks, callback])
        except (AssertionError, ValueError) as error:
            print(f"Trial {trial.number} failed with {error!r}; sampled hyperparameters:")
            pprint(sampled)
            raise optuna.TrialPruned() from error
        finally:
            model.env.close()  # type: ignore[union-attr]
            for recorder in callback.recorders.values():
                recorder.close()
        if callback.is_pruned:
            raise optuna.TrialPruned()
        return callback.value

    def _study_settings(self) -> dict[str, Any]:
        goal_eval = self.goal_eval if self.goal_eval is not None else GoalEvalConfig()
        return {
            **self.tuning.study_settings(),
            "n_timesteps": int(self.n_timesteps),
            "n_evaluations": int(self.n_evaluations),
            "n_eval_episodes": dict(goal_eval.n_eval_episodes),
            "eval_seed": goal_eval.seed,
        }

    def create_study(self) -> optuna.Study:
        """
        Create or load the study (storage and name defaults as in the module docstring).

        :return: the study, its stale trials failed, its sampler reseeded past the trials it holds
        :raises ValueError: for a metric the env has no task of, or when the stored study was run with other
            objective settings
        """
        check_metric(self.tuning.metric, list(goal_eval_env_ids(self.env_name.gym_id)))
        if self.storage is None:
            self.storage = default_storage(self.log_folder, self.algo)
        if self.study_name is None:
            self.study_name = f"{self.algo}-{self.env_name}"
        storage = open_storage(self.storage, self.tuning.heartbeat_interval)
        if self.verbose > 0:
            print(f"Sampler: {self.sampler} - Pruner: {self.pruner}")
            print(f"Study {self.study_name!r} in {self.storage}")
        study = optuna.create_study(
            sampler=self._create_sampler(self.sampler),
            pruner=self._create_pruner(self.pruner),
            storage=storage,
            study_name=self.study_name,
            load_if_exists=True,
            direction="maximize",
        )
        settings = self._study_settings()
        stored = study.user_attrs.get(SETTINGS_ATTR)
        if stored is None:
            study.set_user_attr(SETTINGS_ATTR, settings)
        elif json.loads(json.dumps(stored)) != json.loads(json.dumps(settings)):
            raise ValueError(
                f"Study {self.study_name!r} in {self.storage} was run with the objective settings {stored}, this command "
                f"has {settings}: their values do not compare. Pass the study's options, or a new --study-name."
            )
        if "command" not in study.user_attrs:  # RL Zoo's user attributes
            study.set_user_attr("command", " ".join(sys.orig_argv))
            for key in sorted(self._hyperparams):
                study.set_user_attr(key, str(self._hyperparams[key]))
        if isinstance(storage, RDBStorage):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                optuna.storages.fail_stale_trials(study)
        if study.trials:  # a resumed study: new random draws, not the first run's again
            seed = self.seed
            self.seed = seed + len(study.trials)
            study.sampler = self._create_sampler(self.sampler)
            self.seed = seed
        return study

    def hyperparameters_optimization(self) -> None:
        """Run the study (``--n-trials`` per process, or up to ``--max-total-trials`` in all), then write the reports."""
        with extra_install_hint("python -m sb3_ve.train -optimize"):  # the trials table, before any trial runs
            import pandas  # noqa: F401
        if self.verbose > 0:
            print("Optimizing hyperparameters")
        if self.tensorboard_log is not None:
            warnings.warn("Tensorboard log is deactivated when running hyperparameter optimization")
            self.tensorboard_log = None
        study = self.create_study()
        try:
            if self.max_total_trials is not None:
                if len(study.get_trials(states=COUNTED_STATES)) < self.max_total_trials:
                    study.optimize(
                        self.objective,
                        n_jobs=self.n_jobs,
                        callbacks=[MaxTrialsCallback(self.max_total_trials, states=COUNTED_STATES)],
                        gc_after_trial=True,
                    )
            else:
                study.optimize(self.objective, n_jobs=self.n_jobs, n_trials=self.n_trials, gc_after_trial=True)
        except KeyboardInterrupt:
            pass
        self.write_report(study)

    def write_report(self, study: optuna.Study) -> str:
        """
        Print the best trial and write RL Zoo's report files, the best entry's YAML and the plots.

        :param study: the study
        :return: the reports' path without extension
        """
        counts = {state.name: len(study.get_trials(states=(state,))) for state in TrialState}
        print("Number of finished trials: ", len(study.trials), {name: n for name, n in counts.items() if n})
        report_name = (
            f"report_{self.env_name}_{self.n_trials}-trials-{self.n_timesteps}-{self.sampler}-{self.pruner}_{int(time.time())}"
        )
        log_path = os.path.join(self.log_folder, self.algo, report_name)
        if self.verbose:
            print(f"Writing report to {log_path}")
        os.makedirs(os.path.dirname(log_path), exist_ok=True)
        study.trials_dataframe().to_csv(f"{log_path}.csv")
        with open(f"{log_path}.pkl", "wb+") as file:
            pickle.dump(study, file)
        if counts["COMPLETE"] == 0:
            print("No trial completed: no best hyperparameters to write.")
            return log_path
        trial = study.best_trial
        print("Best trial:", trial.number, "Value:", trial.value)
        print("Params: ")
        for key, value in trial.params.items():
            print(f"    {key}: {value}")
        self.write_best_hyperparams(study, f"{log_path}.yml")
        if not self.no_optim_plots:
            self._write_plots(study, log_path)
        return log_path

    def write_best_hyperparams(self, study: optuna.Study, path: str) -> dict[str, Any]:
        """
        Write the best trial as an RL Zoo hyperparameter file ``{env id: entry}`` (:func:`best_hyperparams_entry`).

        :param study: the study (with a completed trial)
        :param path: the YAML file
        :return: the entry
        """
        from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER

        trial = study.best_trial
        with contextlib.redirect_stdout(io.StringIO()):  # RL Zoo prints the entry it reads
            raw, _ = self.read_hyperparameters()
        entry = best_hyperparams_entry(raw, HYPERPARAMS_CONVERTER[self.algo](dict(trial.params)))
        header = (
            f"# Best trial {trial.number} of study {study.study_name!r} ({self.storage}): value {trial.value:.4g}\n"
            f"# (goal success, {json.dumps(self.tuning.study_settings())}), from {self.config}\n"
        )
        with open(path, "w") as file:
            file.write(header)
            yaml.safe_dump({self.env_name.gym_id: entry}, file, sort_keys=False)
        print(f"Best hyperparameters (an RL Zoo entry, --conf-file {path}):")
        print(yaml.safe_dump({self.env_name.gym_id: entry}, sort_keys=False))
        return entry

    @staticmethod
    def _write_plots(study: optuna.Study, log_path: str) -> None:
        try:
            from optuna.visualization import plot_optimization_history, plot_param_importances

            plot_optimization_history(study).write_html(f"{log_path}_history.html")
            plot_param_importances(study).write_html(f"{log_path}_importances.html")
        except ImportError:
            print("No plots written: optuna.visualization needs plotly (pip install plotly), or pass --no-optim-plots.")
        except (ValueError, RuntimeError) as error:  # e.g. importances of a single trial
            print(f"No plots written: {error}")
