"""
RL Zoo integration: ``vesac`` in RL Zoo's algorithm table, sb3-ve's buffer in its YAML namespace,
and an :class:`~rl_zoo3.exp_manager.ExperimentManager` that evaluates goal success and logs into the run dir.

RL Zoo 2.9 has no plugin entry points, so :func:`register_zoo` inserts:

* ``"vesac": VESAC`` into ``rl_zoo3.utils.ALGOS`` (the dict that ``rl_zoo3.train``, ``rl_zoo3.enjoy`` and
  the experiment manager share);
* ``VirtualExperienceReplayBuffer`` (and ``VESAC``, the goal-conditioned extractors) into the namespace of
  ``rl_zoo3.exp_manager``, in which RL Zoo evaluates the ``replay_buffer_class`` and ``policy_kwargs``
  strings of a hyperparameter file, exactly as RL Zoo's own files name ``replay_buffer_class: HerReplayBuffer``.

:class:`VEExperimentManager` (used by ``python -m sb3_ve.train``) adds to RL Zoo's manager:

* a :class:`~sb3_ve.callbacks.GoalEvalCallback` (random / hardest / cross-side success, subgoal error)
  writing ``evaluations.csv`` into the run directory;
* SB3's logger configured on the run directory (``progress.csv`` and tensorboard event files next to
  the model, ``config.yml`` and RL Zoo's ``monitor.csv``);
* :class:`~sb3_ve.VirtualExperienceLoggerCallback` when an algorithm other than VESAC uses the VE buffer.
"""

from __future__ import annotations

import functools
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sb3_ve.utils import extra_install_hint

with extra_install_hint("sb3_ve.zoo (sb3-ve's RL Zoo tools)"):  # rl_zoo3: the zoo extra
    import rl_zoo3.exp_manager
    import rl_zoo3.train
    import rl_zoo3.utils
    from rl_zoo3.exp_manager import ExperimentManager

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_ve.buffers import VirtualExperienceReplayBuffer
from sb3_ve.callbacks import DEFAULT_EVAL_EPISODES, GoalEvalCallback, VirtualExperienceLoggerCallback
from sb3_ve.gcsl import GCSL
from sb3_ve.vesac import VESAC
from sb3_ve.vesac.extractors import ImageGoalExtractor, VectorGoalExtractor
from sb3_ve.zoo_checks import check_hyperparameters, check_replay_buffer_kwargs, removed_on_failure

#: algorithms sb3-ve adds to RL Zoo
ZOO_ALGOS: dict[str, type[BaseAlgorithm]] = {
    "vesac": VESAC,
    # the RIS baseline is VESAC with RIS's estimator and settings (sb3_ve/hyperparams/ris.yml)
    "ris": VESAC,
    "gcsl": GCSL,
}
#: names a hyperparameter file may use in ``replay_buffer_class`` and ``policy_kwargs`` (evaluated in ``rl_zoo3.exp_manager``)
YAML_NAMES: dict[str, Any] = {
    "VirtualExperienceReplayBuffer": VirtualExperienceReplayBuffer,
    "HerReplayBuffer": HerReplayBuffer,
    "VESAC": VESAC,
    "ImageGoalExtractor": ImageGoalExtractor,
    "VectorGoalExtractor": VectorGoalExtractor,
}
#: folder of the shipped RL Zoo hyperparameter files (``vesac.yml``, ``sac.yml``)
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
#: SB3 logger outputs written into the run directory
DEFAULT_LOG_FORMATS = ("stdout", "csv", "tensorboard")


def register_zoo() -> None:
    """Register ``vesac`` and the VE buffer with RL Zoo (idempotent; entries RL Zoo has already are kept)."""
    for name, algo in ZOO_ALGOS.items():
        rl_zoo3.utils.ALGOS.setdefault(name, algo)
    for name, obj in YAML_NAMES.items():
        if not hasattr(rl_zoo3.exp_manager, name):
            setattr(rl_zoo3.exp_manager, name, obj)


def default_hyperparams_file(algo: str) -> str | None:
    """
    The shipped hyperparameter file of an algorithm.

    :param algo: RL Zoo algorithm name (``vesac``, ``sac``, ...)
    :return: path of ``sb3_ve/hyperparams/<algo>.yml``, or None if sb3-ve ships none (RL Zoo's own is used)
    """
    path = HYPERPARAMS_DIR / f"{algo}.yml"
    return str(path) if path.is_file() else None


@dataclass
class GoalEvalConfig:
    """
    Settings of the :class:`~sb3_ve.callbacks.GoalEvalCallback` of a training run.

    :param eval_freq: evaluate every this many environment steps (<= 0: no goal evaluation)
    :param n_eval_episodes: task name (``random``, ``hardest``, ``cross_side``) -> episodes
    :param seed: reset seed of the first evaluation episode
    :param verbose: verbosity of the callback
    :param stop_metric: end training once this success column (e.g. ``success_hardest``) has been
        ``>= stop_threshold`` for ``stop_evaluations`` evaluations in a row; None: never stop early
    :param stop_threshold: the value ``stop_metric`` must reach
    :param stop_evaluations: consecutive evaluations
    """

    eval_freq: int = 5_000
    n_eval_episodes: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_EVAL_EPISODES))
    seed: int = 10_000
    verbose: int = 1
    stop_metric: str | None = None
    stop_threshold: float = 0.8
    stop_evaluations: int = 2


class VEExperimentManager(ExperimentManager):
    """
    RL Zoo's experiment manager with goal evaluation and SB3 logging into the run directory.

    Takes RL Zoo's arguments (see :class:`rl_zoo3.exp_manager.ExperimentManager`) and:

    :param args: RL Zoo's positional arguments
    :param goal_eval: goal-evaluation settings; None disables the goal evaluation
    :param log_formats: SB3 logger formats written into the run directory (``stdout`` only when verbose)
    :param kwargs: RL Zoo's keyword arguments
    """

    def __init__(
        self,
        *args: Any,
        goal_eval: GoalEvalConfig | None = None,
        log_formats: Sequence[str] = DEFAULT_LOG_FORMATS,
        **kwargs: Any,
    ):
        super().__init__(*args, **kwargs)
        self.goal_eval = goal_eval
        self.log_formats = tuple(log_formats)
        self._uses_ve_buffer = False

    def _preprocess_hyperparams(
        self, hyperparams: dict[str, Any]
    ) -> tuple[dict[str, Any], Callable | None, list[BaseCallback], Callable | None]:
        check_hyperparameters(self.algo, rl_zoo3.utils.ALGOS[self.algo], hyperparams, self._hyperparameter_source)
        hyperparams, env_wrapper, callbacks, vec_env_wrapper = super()._preprocess_hyperparams(hyperparams)
        buffer_class = hyperparams.get("replay_buffer_class")
        if isinstance(buffer_class, type) and isinstance(hyperparams.get("replay_buffer_kwargs"), dict):
            origin = self._hyperparameter_source("replay_buffer_kwargs")
            check_replay_buffer_kwargs(buffer_class, hyperparams["replay_buffer_kwargs"], origin)
        self._uses_ve_buffer = isinstance(buffer_class, type) and issubclass(buffer_class, VirtualExperienceReplayBuffer)
        return hyperparams, env_wrapper, callbacks, vec_env_wrapper

    def _hyperparameter_source(self, name: str) -> str:
        """Where a hyperparameter of the entry came from: ``--hyperparams`` or the file (for the error messages)."""
        if self.custom_hyperparams is not None and name in self.custom_hyperparams:
            return "--hyperparams"
        trial = f" or Optuna trial {self.trial_id}" if self.storage and self.study_name and self.trial_id else ""
        return f"{self.config}, its entry for {self.env_name.gym_id}{trial}"

    def create_callbacks(self) -> None:
        """RL Zoo's callbacks, the goal evaluation, and the curriculum logger for non-VESAC algorithms on the VE buffer."""
        super().create_callbacks()
        if self.optimize_hyperparameters:
            return
        if self._uses_ve_buffer and not issubclass(rl_zoo3.utils.ALGOS[self.algo], VESAC):
            self.callbacks.append(VirtualExperienceLoggerCallback())
        if self.goal_eval is not None and self.goal_eval.eval_freq > 0:
            env_kwargs = self._eval_env_kwargs_args if self._eval_env_kwargs_args is not None else self.env_kwargs
            self.callbacks.append(
                GoalEvalCallback.from_env_id(
                    self.env_name.gym_id,
                    env_kwargs=env_kwargs,
                    wrapper=self.env_wrapper,
                    n_eval_episodes=self.goal_eval.n_eval_episodes,
                    eval_freq=self.goal_eval.eval_freq,
                    log_path=self.save_path,
                    seed=self.goal_eval.seed,
                    stop_metric=self.goal_eval.stop_metric,
                    stop_threshold=self.goal_eval.stop_threshold,
                    stop_evaluations=self.goal_eval.stop_evaluations,
                    verbose=min(self.goal_eval.verbose, self.verbose),
                )
            )

    def setup_experiment(self) -> tuple[BaseAlgorithm, dict[str, Any]] | None:
        """
        RL Zoo's set-up, then SB3's logger on the run directory (``progress.csv``, tensorboard).

        The hyperparameter names are checked before anything is created; if the set-up fails, the run
        folder it created is removed (:func:`~sb3_ve.zoo_checks.removed_on_failure`).
        """
        with removed_on_failure(self.save_path, parents=(self.log_folder, self.log_path)):
            results = super().setup_experiment()
            if results is not None and not self.optimize_hyperparameters:
                model = results[0]
                if self.tensorboard_log is not None:
                    warnings.warn(
                        f"sb3_ve.train writes tensorboard logs into the run directory {self.save_path}, not into -tb."
                    )
                formats = [fmt for fmt in self.log_formats if fmt != "stdout" or self.verbose > 0]
                model.set_logger(configure(self.save_path, formats))
        return results


@contextmanager
def patched_zoo(
    goal_eval: GoalEvalConfig | None = None,
    log_formats: Sequence[str] = DEFAULT_LOG_FORMATS,
    manager: Callable[..., VEExperimentManager] = VEExperimentManager,
) -> Iterator[None]:
    """
    Within the block, ``rl_zoo3.train.train()`` runs with sb3-ve registered and :class:`VEExperimentManager`.

    :param goal_eval: goal-evaluation settings of the run (None: none)
    :param log_formats: SB3 logger formats written into the run directory
    :param manager: the experiment manager class (or a partial of one), :class:`VEExperimentManager` or a subclass
        such as :class:`sb3_ve.tuning.TuningExperimentManager`
    """
    register_zoo()
    original = rl_zoo3.train.ExperimentManager
    rl_zoo3.train.ExperimentManager = functools.partial(  # type: ignore[assignment,misc]
        manager, goal_eval=goal_eval, log_formats=log_formats
    )
    try:
        yield
    finally:
        rl_zoo3.train.ExperimentManager = original  # type: ignore[misc]


def has_option(argv: Sequence[str], *names: str) -> bool:
    """
    Whether a command line sets an option (``--name value`` or ``--name=value``; no abbreviations).

    :param argv: the arguments, without the program name
    :param names: the option's spellings, e.g. ``"-conf", "--conf-file"``
    """
    return any(token == name or token.startswith(name + "=") for token in argv for name in names)


def with_defaults(argv: Sequence[str], defaults: Sequence[tuple[Sequence[str], Sequence[str]]]) -> list[str]:
    """
    Append default options that a command line does not set.

    :param argv: the arguments, without the program name
    :param defaults: ``(spellings, tokens)`` pairs: ``tokens`` are appended when none of ``spellings`` is set
    :return: the completed arguments
    """
    completed = list(argv)
    for names, tokens in defaults:
        if not has_option(argv, *names):
            completed += list(tokens)
    return completed


@contextmanager
def swapped_argv(argv: Sequence[str], prog: str) -> Iterator[None]:
    """
    Within the block, ``sys.argv`` is ``[prog, *argv]`` (RL Zoo's entry points parse ``sys.argv``).

    :param argv: the arguments
    :param prog: the program name shown in help and error messages
    """
    original = sys.argv
    sys.argv = [prog, *argv]
    try:
        yield
    finally:
        sys.argv = original
