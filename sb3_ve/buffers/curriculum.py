"""
The task-density curriculum of virtual goals (paper §4.1 and App. A; Alg. 1, lines 5-6).

The replay buffer pushes the tasks of every sampled batch into ``B_l``, the FIFO of recently trained
tasks, and trains the task density e(s, g) on it (:class:`~sb3_ve.density.TaskDensityModel`, a
RealNVP flow) every ``train_freq`` batches. A scored virtual row then takes its goal uniformly
among the candidates g inside the band ``low * mean(e) < e(s, g) < high * mean(e)`` of its
candidates (paper: 0.8 and 1.2): tasks neither much rarer nor much more common than the average
candidate.

**Task features** (the density's input): ``[proj(f(achieved_goal(s))), proj(f(g))]`` with
``f = goal_feature_fn``, by default :func:`~sb3_ve.buffers.goal_spaces.flat_goal_features` (the
goals flattened to floats; a ``Discrete`` goal gives its index), and ``proj`` the
``task_feature_indices``. Image goals have no default features: pass a ``goal_feature_fn``, paired
goal states, or ``virtual_goal_selection="uniform"``; the buffer refuses ``"density"`` without
features at construction. Virtual goals themselves need no features.
"""

from __future__ import annotations

import math
import pickle
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.preprocessing import get_obs_shape

from sb3_ve.buffers.goal_spaces import GOAL_STATE_KEYS, flat_goal_features, has_flat_goal_features, sample_stored_goals
from sb3_ve.density import TaskDensityModel, task_features


def check_density_band(density_band: Sequence[float]) -> tuple[float, float]:
    """
    Validate the curriculum band.

    :param density_band: a pair ``(low, high)`` with ``0 <= low < high``
    :return: ``(low, high)`` as floats
    :raises ValueError: for anything else
    """
    try:
        low, high = (float(v) for v in density_band)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"density_band must be a pair of numbers (low, high), e.g. the paper's (0.8, 1.2), got {density_band!r}: "
            "candidates with low * mean(e) < e < high * mean(e) are kept."
        ) from error
    if not 0.0 <= low < high:
        raise ValueError(
            f"density_band=(low, high) must satisfy 0 <= low < high (e.g. the paper's (0.8, 1.2)), "
            f"got {tuple(density_band)}: an empty or inverted band keeps no candidate."
        )
    return low, high


def density_filter(log_density: np.ndarray, band: tuple[float, float], usable: np.ndarray | None = None) -> np.ndarray:
    """
    The curriculum band of §4.1: ``low * mean(e) < e < high * mean(e)`` per row.

    ``e`` is the density (not its log); the row mean is over the row's usable, finite
    candidates. Densities are computed as ``exp(log e - max log e)`` per row, which leaves the
    band unchanged (it is scale-invariant) and avoids overflow.

    :param log_density: (n, n_cand) log e(s, g)
    :param band: ``(low, high)``
    :param usable: (n, n_cand) mask of candidates allowed (default: all)
    :return: (n, n_cand) boolean mask of in-band candidates
    """
    usable = np.ones_like(log_density, dtype=bool) if usable is None else usable
    ok = usable & np.isfinite(log_density)
    masked = np.where(ok, log_density, -np.inf)
    row_max = masked.max(axis=1, keepdims=True)
    row_max = np.where(np.isfinite(row_max), row_max, 0.0)
    e = np.where(ok, np.exp(masked - row_max), 0.0)
    count = ok.sum(axis=1, keepdims=True)
    mean = e.sum(axis=1, keepdims=True) / np.maximum(count, 1)
    low, high = band
    return ok & (e > low * mean) & (e < high * mean)


class TaskDensityCurriculum:
    """
    The task density e(s, g) of a replay buffer, its training on ``B_l`` and the band filter of virtual-goal candidates.

    :param goal_space: space of the goals that rewards and task features are computed on
    :param goal_key: observation key of those goals (named in errors)
    :param band: ``(low, high)``: keep candidates with ``low * mean < e < high * mean`` (paper: (0.8, 1.2))
    :param n_candidates: candidate goals scored per scored virtual row
    :param scored_fraction: share of a batch's virtual rows whose candidates are scored
    :param task_feature_indices: goal feature dimensions (columns of ``goal_feature_fn``'s output) that form the
        task feature, e.g. ``[0, 1]`` for the xy of a full-state goal; None keeps every dimension
    :param goal_feature_fn: ``f(goals) -> features``, from ``(n, *goal_shape)`` stored goals to ``(n, d)`` floats
        (None: :func:`~sb3_ve.buffers.goal_spaces.flat_goal_features`); it must pickle
    :param fifo_size: capacity of ``B_l``
    :param train_freq: one flow gradient step every this many recorded batches
    :param batch_size: flow training batch size (paper: 1024)
    :param learning_rate: flow learning rate (paper: 1e-3)
    :param warmup_updates: flow updates before its scores are used
    :param density_kwargs: extra arguments of :class:`~sb3_ve.density.TaskDensityModel`
    :param device: torch device of the flow
    :param require_features: raise where the goals have no features (set by the buffer for ``"density"``
        selection with virtual rows); else the curriculum has no density (:attr:`density` None)
    """

    def __init__(
        self,
        goal_space: spaces.Space,
        goal_key: str,
        band: Sequence[float] = (0.8, 1.2),
        n_candidates: int = 32,
        scored_fraction: float = 0.5,
        task_feature_indices: Sequence[int] | None = None,
        goal_feature_fn: Callable[[np.ndarray], np.ndarray] | None = None,
        fifo_size: int = 100_000,
        train_freq: int = 16,
        batch_size: int = 1024,
        learning_rate: float = 1e-3,
        warmup_updates: int = 100,
        density_kwargs: dict[str, Any] | None = None,
        device: th.device | str = "cpu",
        require_features: bool = False,
    ):
        self.band = check_density_band(band)
        self.n_candidates = int(n_candidates)
        self.scored_fraction = float(scored_fraction)
        self.goal_space = goal_space
        self.goal_key = goal_key
        self.goal_shape = get_obs_shape(goal_space)
        self.task_feature_indices = None if task_feature_indices is None else [int(i) for i in task_feature_indices]
        self.goal_feature_fn = goal_feature_fn
        self.train_freq = int(train_freq)
        self.warmup_updates = int(warmup_updates)
        feature_dim = self._task_feature_dim()
        #: the task density e(s, g); None where the goals have no features (then only "uniform" selection runs)
        self.density: TaskDensityModel | None = None
        if feature_dim is not None:
            self.density = TaskDensityModel(
                feature_dim,
                fifo_size=fifo_size,
                batch_size=batch_size,
                learning_rate=learning_rate,
                **{"device": device, **(density_kwargs or {})},
            )
        elif require_features:
            raise ValueError(self._no_features_message())
        #: batches recorded in ``B_l`` (the flow trains on every ``train_freq``-th)
        self.n_batches = 0
        self.reset_stats()

    @classmethod
    def from_buffer_state(cls, state: dict[str, Any], goal_space: spaces.Space, goal_key: str) -> TaskDensityCurriculum:
        """
        The curriculum of a buffer pickled by sb3-ve 0.1, whose attributes held it; they are removed from ``state``.

        :param state: the pickled buffer state
        :param goal_space: space of the reward goals
        :param goal_key: their observation key
        :return: the curriculum, its flow and ``B_l`` as saved
        :raises ValueError: for a buffer saved with more than one flow gradient step per training round
        """
        gradient_steps = state.pop("density_gradient_steps", 1)
        if gradient_steps != 1:
            raise ValueError(
                f"This replay buffer was saved with density_gradient_steps={gradient_steps}, which sb3-ve 0.2 removed: "
                "the flow takes one gradient step per training round. Load it with sb3-ve 0.1, or start a fresh buffer."
            )
        curriculum = cls.__new__(cls)
        curriculum.band = tuple(state.pop("density_band"))  # type: ignore[assignment]
        curriculum.n_candidates = int(state.pop("n_candidates"))
        curriculum.scored_fraction = float(state.pop("density_scored_fraction", 1.0))
        curriculum.goal_space, curriculum.goal_key = goal_space, goal_key
        curriculum.goal_shape = state.pop("_goal_shape", get_obs_shape(goal_space))
        curriculum.task_feature_indices = state.pop("task_feature_indices", None)
        curriculum.goal_feature_fn = state.pop("goal_feature_fn", None)
        curriculum.train_freq = int(state.pop("density_train_freq"))
        curriculum.warmup_updates = int(state.pop("density_warmup_updates"))
        curriculum.density = state.pop("density", None)
        curriculum.n_batches = int(state.pop("n_samples", 0))
        curriculum.reset_stats()
        return curriculum

    # ------------------------------------------------------------------ task features
    def _task_feature_dim(self) -> int | None:
        """
        Dimension of a task feature, from ``goal_feature_fn`` (checked on two random goals) or
        :func:`~sb3_ve.buffers.goal_spaces.flat_goal_features`; None where the goals have no features
        (images without a function).
        """
        fn = self.goal_feature_fn
        if fn is None and not has_flat_goal_features(self.goal_space):
            return None
        if fn is not None:
            try:
                pickle.dumps(fn)
            except Exception as error:
                raise ValueError(
                    f"goal_feature_fn={fn!r} cannot be pickled ({error!r}), so save_replay_buffer could not save the buffer. "
                    "Pass a module-level function, or a functools.partial of one, instead of a lambda or a local function."
                ) from error
        goals = sample_stored_goals(self.goal_space, 2)
        try:
            features = np.asarray((fn or flat_goal_features)(goals), dtype=np.float32)
        except Exception as error:
            raise ValueError(
                f"goal_feature_fn failed on a batch of 2 goals of shape {goals.shape} and dtype {goals.dtype} ({error!r}); "
                "it must map (n, *goal_shape) goals, as the buffer stores them, to (n, d) float features."
            ) from error
        if features.ndim != 2 or len(features) != 2 or features.shape[1] < 1:
            raise ValueError(
                f"goal_feature_fn must map (n, *goal_shape) goals to (n, d) float features with d >= 1; for goals of shape "
                f"{goals.shape} it returned shape {features.shape}."
            )
        goal_dim = features.shape[1]
        if self.task_feature_indices is None:
            return 2 * goal_dim
        if any(not 0 <= i < goal_dim for i in self.task_feature_indices):
            raise ValueError(
                f"task_feature_indices {self.task_feature_indices} out of range for goal features of dimension {goal_dim}."
            )
        return 2 * len(self.task_feature_indices)

    def _no_features_message(self) -> str:
        return (
            f"virtual_goal_selection='density' needs float task features for the task density, but {self.goal_key!r} is "
            f"{self.goal_space}, an image, which has no default features. "
            "Either pass virtual_goal_selection='uniform' (virtual goals without the curriculum, the paper's ablation), "
            "or pass goal_feature_fn, a picklable function that maps a batch of goal images (n, C, H, W) to float "
            f"features (n, d), or have the env return paired low-dimensional goal states under the keys {GOAL_STATE_KEYS} "
            "(see sb3_ve/PixelPush-v0)."
        )

    def goal_features(self, goals: np.ndarray) -> np.ndarray:
        """
        Features of goals for the task density: ``goal_feature_fn`` or
        :func:`~sb3_ve.buffers.goal_spaces.flat_goal_features`.

        :param goals: ``(..., *goal_shape)`` goals as the buffer stores them, any leading dimensions
        :return: (..., d) float32 features
        :raises ValueError: if the goals have no features (image goals without ``goal_feature_fn``)
        """
        goals = np.asarray(goals)
        lead = goals.shape[: goals.ndim - len(self.goal_shape)]
        fn = self.goal_feature_fn
        if fn is None:
            if not has_flat_goal_features(self.goal_space):
                raise ValueError(self._no_features_message())
            fn = flat_goal_features
        flat = goals.reshape((-1, *self.goal_shape))
        features = np.asarray(fn(flat), dtype=np.float32)
        if features.ndim != 2 or len(features) != len(flat):
            raise ValueError(
                f"goal_feature_fn must map (n, *goal_shape) goals to (n, d) float features; for goals of shape {flat.shape} "
                f"it returned shape {features.shape}."
            )
        return features.reshape((*lead, features.shape[-1]))

    def task_features(self, achieved_goal: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """
        Task features ``[proj(f(achieved_goal(s))), proj(f(g))]`` of the density model, with ``f`` =
        :meth:`goal_features` and ``proj`` = ``task_feature_indices``.

        :param achieved_goal: ``(..., *goal_shape)`` achieved goals of the states s
        :param goal: ``(..., *goal_shape)`` goals g
        :return: (..., feature_dim) float32 features
        """
        return task_features(self.goal_features(achieved_goal), self.goal_features(goal), self.task_feature_indices)

    def candidate_task_features(self, achieved_goal: np.ndarray, candidate_goals: np.ndarray) -> np.ndarray:
        """
        Task features of ``n_cand`` candidate goals per row, the features of each row's achieved goal
        computed once.

        :param achieved_goal: ``(n, *goal_shape)`` achieved goals of the rows' states
        :param candidate_goals: ``(n, n_cand, *goal_shape)`` candidate goals
        :return: (n, n_cand, feature_dim) float32 features
        """
        goal_features = self.goal_features(candidate_goals)
        state_features = np.broadcast_to(self.goal_features(achieved_goal)[:, None], goal_features.shape)
        return task_features(state_features, goal_features, self.task_feature_indices)

    # ------------------------------------------------------------------ the curriculum
    @property
    def ready(self) -> bool:
        """Whether the flow has had ``warmup_updates`` updates and its scores are used."""
        return self.density is not None and self.density.n_updates >= self.warmup_updates

    def density_filter(self, log_density: np.ndarray, usable: np.ndarray | None = None) -> np.ndarray:
        """
        :func:`density_filter` with this curriculum's band.

        :param log_density: (n, n_cand) log e(s, g)
        :param usable: (n, n_cand) mask of candidates allowed (default: all)
        :return: (n, n_cand) boolean mask of in-band candidates
        """
        return density_filter(log_density, self.band, usable)

    def in_band(self, achieved_goal: np.ndarray, candidate_goals: np.ndarray, usable: np.ndarray) -> np.ndarray:
        """
        Score the candidate goals of each row by e(s, g) and keep those in the band (App. A).

        :param achieved_goal: ``(m, *goal_shape)`` achieved goals of the rows' states s
        :param candidate_goals: ``(m, n_cand, *goal_shape)`` candidate goals
        :param usable: (m, n_cand) mask of the candidates allowed
        :return: (m, n_cand) boolean mask of the usable in-band candidates
        """
        assert self.density is not None
        m, n_cand = usable.shape
        features = self.candidate_task_features(achieved_goal, candidate_goals)
        log_e = self.density.log_density(features.reshape(m * n_cand, -1)).reshape(m, n_cand)
        return self.density_filter(log_e, usable)

    def count_scored_rows(self, n_virtual: int) -> int:
        """
        The number m of a batch's virtual rows whose candidates are scored (its first m rows), counted in the statistics.

        :param n_virtual: virtual rows of the batch
        :return: ``ceil(scored_fraction * n_virtual)``
        """
        m = n_virtual if self.scored_fraction >= 1.0 else math.ceil(self.scored_fraction * n_virtual - 1e-9)
        self.stats["scored_rows"] += m
        return m

    def choose(self, achieved_goal: np.ndarray, candidate_goals: np.ndarray, usable: np.ndarray) -> np.ndarray:
        """
        The candidates each scored row chooses among (uniformly): its in-band candidates (:meth:`in_band`), or its
        usable ones where none is in the band (a fallback, counted in the statistics).

        :param achieved_goal: ``(m, *goal_shape)`` achieved goals of the rows' states s
        :param candidate_goals: ``(m, n_cand, *goal_shape)`` candidate goals
        :param usable: (m, n_cand) mask of the candidates allowed
        :return: (m, n_cand) boolean mask
        """
        in_band = self.in_band(achieved_goal, candidate_goals, usable)
        has_band = np.asarray(in_band.any(axis=1))
        self.stats["fallback_rows"] += int((~has_band & usable.any(axis=1)).sum())
        return np.where(has_band[:, None], in_band, usable)

    def record(self, *tasks: tuple[np.ndarray, np.ndarray]) -> None:
        """
        Push a batch's tasks into ``B_l`` and take one flow gradient step every ``train_freq`` batches.

        :param tasks: ``(achieved_goal(s), g)`` pairs of goal arrays, one per group of rows of the batch
        """
        assert self.density is not None
        self.density.push(np.concatenate([self.task_features(achieved_goal, goal) for achieved_goal, goal in tasks]))
        self.n_batches += 1
        if self.n_batches % self.train_freq == 0:
            loss = self.density.train_step()
            if loss is not None:
                self.losses.append(loss)

    def reset_stats(self) -> None:
        """Start new statistics: scored and fallback rows, flow losses."""
        self.stats = {"scored_rows": 0, "fallback_rows": 0}
        self.losses: list[float] = []

    def log(self, logger: Logger) -> None:
        """
        Record the statistics since the last call in an SB3 logger and reset them: ``train/density_fallback_rate``
        (share of scored virtual rows with no in-band candidate, including all rows before the flow is warmed up),
        ``train/density_loss`` (mean flow NLL), ``train/density_updates``, ``train/density_nonfinite_steps`` (skipped
        flow steps) and ``train/density_nonfinite_rows`` (dropped task rows).

        :param logger: the SB3 logger
        """
        if self.stats["scored_rows"] > 0:
            logger.record("train/density_fallback_rate", self.stats["fallback_rows"] / self.stats["scored_rows"])
        if self.losses:
            logger.record("train/density_loss", float(np.mean(self.losses)))
        if self.density is not None:
            logger.record("train/density_updates", self.density.n_updates)
            logger.record("train/density_nonfinite_steps", self.density.n_nonfinite_steps)
            logger.record("train/density_nonfinite_rows", self.density.n_nonfinite_rows)
        self.reset_stats()
