"""
Optuna samplers of sb3-ve's algorithms for RL Zoo's ``-optimize`` (``vesac``, ``ris``, ``gcsl``).

RL Zoo keeps two tables in :mod:`rl_zoo3.hyperparams_opt`: ``HYPERPARAMS_SAMPLER`` (algorithm ->
``sample(trial, n_actions, n_envs, additional_args)``, which suggests a trial's values and returns them as
keyword arguments of the algorithm) and ``HYPERPARAMS_CONVERTER`` (algorithm -> ``convert(trial.params)``,
the same keyword arguments from a finished trial's values, for ``--trial-id``). :func:`register_samplers`
adds sb3-ve's entries to both, the way :func:`sb3_ve.zoo.register_zoo` adds the algorithms; RL Zoo's own
entries (``sac`` for the SAC + HER baseline) are kept.

Each sampler suggests the values of one :class:`SearchSpace` and converts them with
:meth:`SearchSpace.convert`: a value goes to the keyword argument it names, either a top-level argument of
the algorithm or a key of one of its keyword-argument dicts (``policy_kwargs``, ``planner_kwargs``,
``imitation_kwargs``, ``replay_buffer_kwargs``). The ranges and their reasons are on the tuning guide
(``docs/guide/tuning.md``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import optuna

#: keyword-argument dicts of the algorithms whose keys a sampled value may set (merged key by key)
KWARGS_DICTS = ("policy_kwargs", "planner_kwargs", "imitation_kwargs", "replay_buffer_kwargs")
#: RL Zoo's network sizes of its off-policy samplers (rl_zoo3.hyperparams_opt.convert_offpolicy_params)
NET_ARCHS: dict[str, list[int]] = {"small": [64, 64], "medium": [256, 256], "big": [400, 300]}


@dataclass(frozen=True)
class Dimension:
    """
    One sampled value of a search space.

    :param name: the Optuna parameter name (``trial.params`` key)
    :param kind: ``"float"``, ``"int"`` or ``"categorical"``
    :param low: lower bound (float and int)
    :param high: upper bound (float and int)
    :param log: sample on a log scale (float and int)
    :param choices: the choices (categorical)
    :param target: where the value goes: None for a top-level keyword argument of the algorithm, else one of
        :data:`KWARGS_DICTS`
    :param key: the keyword argument it sets (default: ``name``)
    :param transform: maps the sampled value to the keyword argument's value (default: identity)
    """

    name: str
    kind: str
    low: float = 0.0
    high: float = 1.0
    log: bool = False
    choices: tuple[Any, ...] = ()
    target: str | None = None
    key: str | None = None
    transform: Callable[[Any], Any] | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("float", "int", "categorical"):
            raise ValueError(f"Dimension kind must be 'float', 'int' or 'categorical', got {self.kind!r}.")
        if self.target is not None and self.target not in KWARGS_DICTS:
            raise ValueError(f"Dimension target must be None or one of {KWARGS_DICTS}, got {self.target!r}.")

    def suggest(self, trial: optuna.Trial) -> Any:
        """Suggest this value for a trial."""
        if self.kind == "float":
            return trial.suggest_float(self.name, self.low, self.high, log=self.log)
        if self.kind == "int":
            return trial.suggest_int(self.name, int(self.low), int(self.high), log=self.log)
        return trial.suggest_categorical(self.name, list(self.choices))


@dataclass(frozen=True)
class SearchSpace:
    """
    The sampled hyperparameters of one algorithm.

    :param dimensions: the sampled values
    """

    dimensions: tuple[Dimension, ...] = field(default_factory=tuple)

    def sample(self, trial: optuna.Trial) -> dict[str, Any]:
        """
        Suggest every value for a trial.

        :param trial: the Optuna trial
        :return: keyword arguments of the algorithm (see :meth:`convert`)
        """
        return self.convert({dim.name: dim.suggest(trial) for dim in self.dimensions})

    def convert(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """
        Keyword arguments of the algorithm from a trial's values (``trial.params``).

        :param params: parameter name -> sampled value; names this space does not know are kept top-level
        :return: the keyword arguments, with the dicts of :data:`KWARGS_DICTS` holding only the sampled keys
        """
        by_name = {dim.name: dim for dim in self.dimensions}
        hyperparams: dict[str, Any] = {}
        for name, value in params.items():
            dim = by_name.get(name)
            if dim is None:
                hyperparams[name] = value
                continue
            key = dim.key or dim.name
            value = dim.transform(value) if dim.transform is not None else value
            if dim.target is None:
                hyperparams[key] = value
            else:
                hyperparams.setdefault(dim.target, {})[key] = value
        return hyperparams


def _density_band(width: float) -> list[float]:
    """The symmetric band (1 - width, 1 + width) of §4.1 (paper: width 0.2)."""
    return [round(1.0 - width, 6), round(1.0 + width, 6)]


def _net_arch(name: str) -> list[int]:
    return list(NET_ARCHS[name])


#: VESAC: the learning rates of App. H's grid, alpha, the critics' tau, and the buffer's and planner's knobs
VESAC_SPACE = SearchSpace(
    (
        Dimension("learning_rate", "float", 1e-4, 1e-2, log=True),
        Dimension("subgoal_learning_rate", "float", 1e-5, 1e-2, log=True, target="policy_kwargs"),
        Dimension("imitation_coef", "float", 0.01, 1.0, log=True),
        Dimension("tau", "float", 0.005, 0.05, log=True),
        Dimension("virtual_fraction", "float", 0.1, 0.7, target="replay_buffer_kwargs"),
        Dimension(
            "density_band_width",
            "float",
            0.05,
            0.5,
            target="replay_buffer_kwargs",
            key="density_band",
            transform=_density_band,
        ),
        Dimension("n_candidates", "int", 16, 128, log=True, target="replay_buffer_kwargs"),
        Dimension("subgoal_candidates", "categorical", choices=("trajectory", "random"), target="planner_kwargs"),
        Dimension("n_subgoal_candidates", "int", 1, 32, log=True, target="planner_kwargs"),
    )
)
#: RIS (VESAC with RIS's estimator): the learning rates, alpha, the AWR temperature, tau and the random-goal share
RIS_SPACE = SearchSpace(
    (
        Dimension("learning_rate", "float", 1e-4, 1e-2, log=True),
        Dimension("subgoal_learning_rate", "float", 1e-5, 1e-3, log=True, target="policy_kwargs"),
        Dimension("imitation_coef", "float", 0.01, 1.0, log=True),
        Dimension("subgoal_temperature", "float", 0.01, 1.0, log=True),
        Dimension("tau", "float", 0.005, 0.05, log=True),
        Dimension("virtual_fraction", "float", 0.1, 0.7, target="replay_buffer_kwargs"),
    )
)
#: GCSL: the learning rate, RL Zoo's network sizes, and gradient steps per env step
GCSL_SPACE = SearchSpace(
    (
        Dimension("learning_rate", "float", 1e-4, 5e-3, log=True),
        Dimension("net_arch", "categorical", choices=tuple(NET_ARCHS), target="policy_kwargs", transform=_net_arch),
        Dimension("gradient_steps", "categorical", choices=(1, 2, 4)),
    )
)
#: algorithm -> search space of sb3-ve's samplers
SEARCH_SPACES: dict[str, SearchSpace] = {"vesac": VESAC_SPACE, "ris": RIS_SPACE, "gcsl": GCSL_SPACE}


def sample_vesac_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    RL Zoo sampler of VESAC (:data:`VESAC_SPACE`).

    :param trial: the Optuna trial
    :param n_actions: action dimensions (RL Zoo's argument; unused)
    :param n_envs: training envs (RL Zoo's argument; unused)
    :param additional_args: RL Zoo's extra arguments (unused)
    :return: keyword arguments of :class:`~sb3_ve.VESAC`
    """
    return VESAC_SPACE.sample(trial)


def sample_ris_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    RL Zoo sampler of the RIS baseline (:data:`RIS_SPACE`).

    :param trial: the Optuna trial
    :param n_actions: action dimensions (RL Zoo's argument; unused)
    :param n_envs: training envs (RL Zoo's argument; unused)
    :param additional_args: RL Zoo's extra arguments (unused)
    :return: keyword arguments of :class:`~sb3_ve.VESAC` with RIS's settings
    """
    return RIS_SPACE.sample(trial)


def sample_gcsl_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    RL Zoo sampler of GCSL (:data:`GCSL_SPACE`).

    :param trial: the Optuna trial
    :param n_actions: action dimensions (RL Zoo's argument; unused)
    :param n_envs: training envs (RL Zoo's argument; unused)
    :param additional_args: RL Zoo's extra arguments (unused)
    :return: keyword arguments of :class:`~sb3_ve.gcsl.GCSL`
    """
    return GCSL_SPACE.sample(trial)


#: algorithm -> RL Zoo sampler
SAMPLERS: dict[str, Callable[[optuna.Trial, int, int, dict], dict[str, Any]]] = {
    "vesac": sample_vesac_params,
    "ris": sample_ris_params,
    "gcsl": sample_gcsl_params,
}
#: algorithm -> RL Zoo converter (``trial.params`` -> keyword arguments)
CONVERTERS: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {
    name: space.convert for name, space in SEARCH_SPACES.items()
}


def register_samplers() -> None:
    """Add sb3-ve's samplers and converters to RL Zoo's tables (idempotent; RL Zoo's own entries are kept)."""
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER

    for name, sampler in SAMPLERS.items():
        HYPERPARAMS_SAMPLER.setdefault(name, sampler)  # type: ignore[arg-type]
    for name, converter in CONVERTERS.items():
        HYPERPARAMS_CONVERTER.setdefault(name, converter)  # type: ignore[arg-type]


def merge_hyperparams(base: Mapping[str, Any], sampled: Mapping[str, Any]) -> dict[str, Any]:
    """
    A trial's keyword arguments: the base hyperparameters with the sampled values.

    A sampled keyword-argument dict (:data:`KWARGS_DICTS`) updates the base's dict key by key, so that a sampled
    ``policy_kwargs.subgoal_learning_rate`` keeps the file's ``net_arch``; every other sampled value replaces the
    base's.

    :param base: the entry's processed hyperparameters (dicts, not the YAML file's strings)
    :param sampled: a sampler's output
    :return: the merged keyword arguments (``base`` and ``sampled`` are not modified)
    """
    merged = dict(base)
    for key, value in sampled.items():
        old = merged.get(key)
        if key in KWARGS_DICTS and isinstance(value, Mapping) and isinstance(old, Mapping):
            merged[key] = {**old, **value}
        else:
            merged[key] = value
    return merged
