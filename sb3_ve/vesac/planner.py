"""
The subgoal planner of VESAC (paper §4.2, Eq. 6-8, App. C): pi^h(s, g) trained AWR-style toward low-cost candidates.

* the cost of a subgoal sequence: ``d(s, {sg}_k, g) = || [|V(s, sg_1)|, ..., |V(sg_k, g)|] ||_p`` (Eq. 6-7),
  :meth:`SubgoalPlanner.distance`, :meth:`SubgoalPlanner.sequence_cost`, :meth:`SubgoalPlanner.subgoal_cost`;
* the AWR targets: candidate subgoal sequences from the buffer (Alg. 1 line 7), :meth:`SubgoalPlanner.candidates`;
* the loss of pi^h: the advantage-weighted log-likelihood of the cheapest candidate (Eq. 8),
  :meth:`SubgoalPlanner.awr_loss`, or the hindsight regression to travelled paths, :meth:`SubgoalPlanner.hindsight_loss`.

The planner's design switches are the fields of :class:`PlannerConfig` (``VESAC(planner_kwargs=...)``).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecNormalize

from sb3_ve.buffers import BatchSources, VirtualExperienceReplayBuffer
from sb3_ve.vesac.extractors import TaskRepresentation
from sb3_ve.vesac.policies import VESACPolicy
from sb3_ve.vesac.subgoal_sampling import hindsight_subgoals, sample_states, trajectory_subgoal_candidates

#: where pi^h's AWR targets (Eq. 8) come from: the rows' trajectories plus random states, or random states only
SUBGOAL_CANDIDATES = ("trajectory", "random")
#: how the advantages of the rows become AWR weights
SUBGOAL_WEIGHTINGS = ("normalized", "softmax")
#: what the target's cost is compared with in the advantage of Eq. 8
SUBGOAL_BASELINES = ("direct", "mean")
#: what trains pi^h: the AWR loss of Eq. 8, or hindsight regression to travelled paths' temporal midpoints
SUBGOAL_OBJECTIVES = ("awr", "hindsight")
#: default temperature lambda of each weighting (``subgoal_temperature=None``)
DEFAULT_SUBGOAL_TEMPERATURES = {"softmax": 0.1, "normalized": 1.0}

ConfigT = TypeVar("ConfigT")


def config_from_kwargs(config_class: type[ConfigT], kwargs: Mapping[str, Any] | None, argument: str) -> ConfigT:
    """
    A frozen dataclass of settings from a keyword dict, refusing unknown keys with the nearest valid name.

    :param config_class: the dataclass (:class:`PlannerConfig`, :class:`~sb3_ve.vesac.imitation.ImitationConfig`)
    :param kwargs: its fields by name (None: all defaults)
    :param argument: the argument that carried ``kwargs``, named in the error (``"planner_kwargs"``)
    :raises TypeError: for a key that is no field of ``config_class``
    """
    kwargs = dict(kwargs or {})
    names = [field.name for field in dataclasses.fields(config_class)]  # type: ignore[arg-type]
    for key in kwargs:
        if key not in names:
            close = difflib.get_close_matches(key, names, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise TypeError(f"{argument} got an unknown key {key!r}; its keys are {names}.{hint}")
    return config_class(**kwargs)


def _check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}.")


@dataclass(frozen=True)
class PlannerConfig:
    """
    The subgoal planner's design switches (``VESAC(planner_kwargs=dict(...))``); the defaults are VESAC's.

    :param subgoal_candidates: the AWR targets of pi^h (Eq. 8), scored by the cost d; the cheapest is the target.
        ``"trajectory"`` (the authors'): states of the rows' own trajectories, from
        :func:`~sb3_ve.vesac.subgoal_sampling.trajectory_subgoal_candidates` (a state between s and g
        for HER rows, a state between s and the episode's end for real rows, one of the row's and one of the goal's
        episode for virtual rows), plus ``n_subgoal_candidates`` random buffer states; ``"random"``: only
        ``n_subgoal_candidates`` random buffer states
    :param n_subgoal_candidates: random buffer states scored per row as AWR targets (the authors' code adds 100 to
        the trajectory candidates of virtual rows); >= 1 with ``"random"``
    :param subgoal_batch_size: rows of each batch that train pi^h (a uniform subset, drawn anew each step); None
        trains it on the whole batch as the paper does. A fixed number of rows keeps the cost of the candidates' value
        evaluations independent of the batch size
    :param subgoal_train_freq: pi^h is trained on every ``subgoal_train_freq``-th gradient step (1: every step, as
        the paper); on the other steps it only proposes the imitation term's subgoals. Training it less often saves
        the candidates' value evaluations, the largest extra cost of a VESAC step
    :param subgoal_weighting: ``"normalized"``: rows with adv > 0 only, weights exp(adv / (lambda * std(adv)))
        normalised to sum 1, so the temperature follows the batch's advantage spread and a sizeable share of the rows
        trains pi^h; ``"softmax"``: softmax(adv / lambda) over the rows, summing to 1, as the authors' code (often
        1-2 rows carry the update). The effective sample size (sum w)^2 / sum w^2 is logged as
        ``train/subgoal_weight_ess``
    :param subgoal_baseline: the advantage of Eq. 8 is A = baseline - d(target). ``"direct"``: ``|V(s, g)|``, the
        cost of the task without a subgoal, so A says how much the target shortens the longest leg, computed on
        buffer states only; ``"mean"`` (the paper's and the authors'): d of pi^h's own mean, so pi^h moves only
        toward targets better than its prediction (pi^h's mean is not a buffer state, and where the critic
        extrapolates to small distances for it the baseline drops below every candidate)
    :param subgoal_objective: what trains pi^h. ``"awr"``: the paper's Eq. 8, with the candidates, baseline and
        weighting above; ``"hindsight"``: the log-likelihood of the states that split the path an episode actually
        travelled from s to its HER goal into k + 1 equal stretches of time (the temporal midpoint for k = 1,
        :func:`~sb3_ve.vesac.subgoal_sampling.hindsight_subgoals`), on the actual rows, with no value
        evaluation: these subgoals go around walls even while the critic's distances still follow straight lines
    """

    subgoal_candidates: str = "trajectory"
    n_subgoal_candidates: int = 4
    subgoal_batch_size: int | None = 32
    subgoal_train_freq: int = 2
    subgoal_weighting: str = "normalized"
    subgoal_baseline: str = "direct"
    subgoal_objective: str = "awr"

    def __post_init__(self) -> None:
        _check_choice("subgoal_candidates", self.subgoal_candidates, SUBGOAL_CANDIDATES)
        _check_choice("subgoal_weighting", self.subgoal_weighting, SUBGOAL_WEIGHTINGS)
        _check_choice("subgoal_baseline", self.subgoal_baseline, SUBGOAL_BASELINES)
        _check_choice("subgoal_objective", self.subgoal_objective, SUBGOAL_OBJECTIVES)
        min_candidates = 1 if self.subgoal_candidates == "random" else 0
        if self.n_subgoal_candidates < min_candidates:
            raise ValueError(
                f"n_subgoal_candidates (random buffer states per row) must be >= {min_candidates} with "
                f"subgoal_candidates={self.subgoal_candidates!r}, got {self.n_subgoal_candidates}."
            )
        if self.subgoal_batch_size is not None and self.subgoal_batch_size < 1:
            raise ValueError(f"subgoal_batch_size must be >= 1 row (or None: the whole batch), got {self.subgoal_batch_size}.")
        if self.subgoal_train_freq < 1:
            raise ValueError(f"subgoal_train_freq must be >= 1 (pi^h trains every n-th step), got {self.subgoal_train_freq}.")

    def default_temperature(self) -> float:
        """The temperature lambda of ``subgoal_weighting`` when none is given (:data:`DEFAULT_SUBGOAL_TEMPERATURES`)."""
        return DEFAULT_SUBGOAL_TEMPERATURES[self.subgoal_weighting]


class SubgoalPlanner:
    """
    The training of pi^h (§4.2): costs of subgoal sequences (Eq. 6-7), AWR targets and weights, and the loss (Eq. 8).

    Owned by :class:`~sb3_ve.vesac.vesac.VESAC` (``model.planner``), which steps pi^h's optimizer. It evaluates the
    policy's online actor and critics, and takes the replay buffer (and its ``VecNormalize``) per call, as VESAC's
    buffer can be replaced (``load_replay_buffer``).

    :param policy: the VESAC policy: its actor and critics give V, its ``subgoal_net`` is pi^h
    :param config: the planner's switches
    :param p_norm: p of the distance d = ||v(s, {sg}_k, g)||_p (Eq. 7; paper: inf)
    :param temperature: lambda of the AWR weights (Eq. 8)
    :param value_bounds: (v_min, v_max), the clamp of V(s, g) when used as a distance ``v_max - V``
    """

    def __init__(
        self,
        policy: VESACPolicy,
        config: PlannerConfig,
        p_norm: float,
        temperature: float,
        value_bounds: tuple[float, float],
    ):
        self.policy = policy
        self.config = config
        self.p_norm = float(p_norm)
        self.temperature = float(temperature)
        self.v_min, self.v_max = value_bounds

    @property
    def n_subgoals(self) -> int:
        """k, the length of a subgoal sequence (the policy's ``n_subgoals``)."""
        return self.policy.n_subgoals

    def trains_on(self, step: int) -> bool:
        """Whether pi^h is trained on gradient step ``step`` (every ``subgoal_train_freq``-th, from step 0)."""
        return step % self.config.subgoal_train_freq == 0

    # ------------------------------------------------------------------ costs (Eq. 6-7)
    @th.no_grad()
    def distance(self, task: TaskRepresentation) -> th.Tensor:
        """
        Discounted distance ``|V(s, g)|`` with V(s, g) = min_i Q_i(s, tanh(mu(s, g)), g), clamped to the value bounds.

        Computed as ``v_max - clamp(V, v_min, v_max)``: with the paper's convention (v_max = 0) this is exactly
        ``|V|``, and with ``value_bounds`` for another convention it stays >= 0, zero at the goal.

        :param task: representations (z_s, z_g) of n tasks, see :meth:`VESACPolicy.represent`
        :return: (n,) distances
        """
        actions = self.policy.actor(task, deterministic=True)  # type: ignore[arg-type]
        value = th.min(th.cat(self.policy.critic(task, actions), dim=1), dim=1)[0]
        return self.v_max - value.clamp(self.v_min, self.v_max)

    def subgoal_cost(self, task: TaskRepresentation, subgoals: th.Tensor) -> th.Tensor:
        """
        ``d(s, {sg}_k, g) = || [|V(s, sg_1)|, |V(sg_1, sg_2)|, ..., |V(sg_k, g)|] ||_p`` (Eq. 6-7).

        :param task: representations (z_s, z_g) of the batch (B rows)
        :param subgoals: subgoal sequences (B, m, k, state_dim): m sequences per row
        :return: (B, m) costs
        """
        batch, m, k, state_dim = subgoals.shape
        task_rows = TaskRepresentation(task.state.repeat_interleave(m, dim=0), task.goal.repeat_interleave(m, dim=0))
        return self.sequence_cost(task_rows, subgoals.reshape(batch * m, k, state_dim)).view(batch, m)

    def sequence_cost(self, task: TaskRepresentation, subgoals: th.Tensor) -> th.Tensor:
        """
        The cost d of Eq. 7 of one subgoal sequence per task: all k + 1 legs of all tasks are evaluated
        in one batched actor and critic pass. A leg starts at a state representation and ends at a goal
        representation: that of ``g``, or the goal a subgoal achieves (:meth:`VESACPolicy.goal_of_state`).

        :param task: representations (z_s, z_g) of n tasks
        :param subgoals: one subgoal sequence per task, (n, k, state_dim)
        :return: (n,) costs
        """
        n, k, state_dim = subgoals.shape
        # legs: from [s, sg_1, ..., sg_k] to [sg_1, ..., sg_k, g]
        froms = th.cat([task.state[:, None], subgoals], dim=1)  # (n, k+1, S)
        to_goals = th.cat([self.policy.goal_of_state(subgoals), task.goal[:, None]], dim=1)  # (n, k+1, G)
        legs = self.distance(TaskRepresentation(froms.reshape(n * (k + 1), state_dim), to_goals.reshape(n * (k + 1), -1)))
        return th.linalg.vector_norm(legs.view(n, k + 1), ord=self.p_norm, dim=-1)

    # ------------------------------------------------------------------ AWR targets and weights (Eq. 8)
    def rows(self, batch_size: int) -> np.ndarray | None:
        """Rows of the batch that train pi^h this step (a uniform subset of ``subgoal_batch_size``), None for all."""
        subgoal_batch_size = self.config.subgoal_batch_size
        if subgoal_batch_size is None or subgoal_batch_size >= batch_size:
            return None
        return np.sort(np.random.choice(batch_size, size=subgoal_batch_size, replace=False))

    @th.no_grad()
    def buffer_states(self, buffer: VirtualExperienceReplayBuffer, n: int, env: VecNormalize | None) -> th.Tensor:
        """n random buffer states as subgoals: their state representations (n, state_dim)."""
        return self.policy.represent_states(sample_states(buffer, n, env=env))

    @th.no_grad()
    def candidates(
        self, buffer: VirtualExperienceReplayBuffer, sources: BatchSources, env: VecNormalize | None
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        The AWR target candidates of pi^h for the rows of ``sources`` (Eq. 8, Alg. 1 line 7).

        :param buffer: the replay buffer the rows come from
        :param sources: where the rows and their goals come from
        :param env: the ``VecNormalize`` wrapper of the buffer's observations, if any
        :return: candidate subgoal sequences (n, C, k, state_dim) and a mask (n, C) of the valid ones
        """
        n, k = len(sources.batch_indices), self.n_subgoals
        device = self.policy.device
        parts, masks = [], []
        if self.config.subgoal_candidates == "trajectory":
            states, valid = trajectory_subgoal_candidates(buffer, sources, k, env=env)
            n_slots = valid.shape[1]
            flat = {key: value.reshape(n * n_slots * k, *value.shape[3:]) for key, value in states.items()}
            parts.append(self.policy.represent_states(flat).view(n, n_slots, k, -1))
            masks.append(th.as_tensor(valid, device=device))
        if self.config.n_subgoal_candidates > 0:
            r = self.config.n_subgoal_candidates
            parts.append(self.buffer_states(buffer, n * r * k, env).view(n, r, k, -1))
            masks.append(th.ones((n, r), dtype=th.bool, device=device))
        return th.cat(parts, dim=1), th.cat(masks, dim=1)

    def weights(self, advantage: th.Tensor) -> th.Tensor:
        """AWR weights of the rows (Eq. 8) from their advantages, by ``subgoal_weighting``."""
        temperature = self.temperature
        if self.config.subgoal_weighting == "softmax":
            return th.softmax(advantage / temperature, dim=0)
        # "normalized": only rows with a positive advantage (their target beats the baseline), temperature scaled by the
        # advantages' spread (a single positive row gets weight 1 whatever the scale)
        positive = advantage > 0
        if not positive.any():
            return th.zeros_like(advantage)
        scale = temperature * advantage.std().clamp(min=1e-6) if len(advantage) > 1 else th.ones_like(advantage[0])
        logits = th.where(positive, advantage / scale, th.full_like(advantage, -math.inf))
        return th.softmax(logits, dim=0)

    # ------------------------------------------------------------------ the loss of pi^h
    def loss(
        self,
        task: TaskRepresentation,
        subgoal_mean: th.Tensor,
        subgoal_log_std: th.Tensor,
        sources: BatchSources,
        buffer: VirtualExperienceReplayBuffer,
        env: VecNormalize | None,
    ) -> tuple[th.Tensor, dict[str, float]]:
        """
        The loss of pi^h on ``subgoal_batch_size`` rows of the batch (:meth:`rows`), by ``subgoal_objective``: the
        AWR loss of Eq. 8 (:meth:`awr_loss`) or the hindsight regression (:meth:`hindsight_loss`).

        :param task: representations (z_s, z_g) of the batch
        :param subgoal_mean: pi^h's location on the batch, (B, k, state_dim), with gradient
        :param subgoal_log_std: its log-scale, with gradient
        :param sources: where the rows and their goals come from
        :param buffer: the replay buffer the batch comes from
        :param env: the ``VecNormalize`` wrapper of the buffer's observations, if any
        :return: the loss and the statistics of its parts (logged as ``train/subgoal_<name>``)
        """
        rows = self.rows(len(sources.batch_indices))
        if rows is not None:
            # one pass on the batch; only the rows' outputs reach the loss (the gradient of a pass on the rows)
            rows_t = th.as_tensor(rows, device=subgoal_mean.device)
            task = TaskRepresentation(task.state[rows_t], task.goal[rows_t])
            sources = BatchSources(*(field[rows] for field in sources))
            subgoal_mean, subgoal_log_std = subgoal_mean[rows_t], subgoal_log_std[rows_t]
        if self.config.subgoal_objective == "awr":
            return self.awr_loss(task, subgoal_mean, subgoal_log_std, sources, buffer, env)
        hindsight_loss = self.hindsight_loss(subgoal_mean, subgoal_log_std, sources, buffer, env)
        return hindsight_loss, {"hindsight_loss": hindsight_loss.item()}

    def hindsight_loss(
        self,
        subgoal_mean: th.Tensor,
        subgoal_log_std: th.Tensor,
        sources: BatchSources,
        buffer: VirtualExperienceReplayBuffer,
        env: VecNormalize | None,
    ) -> th.Tensor:
        """
        Hindsight subgoal regression: -mean log pi^h(sg* | s, g) over the actual rows, sg* the states that split the
        travelled path from s to g into k + 1 equal stretches of time
        (:func:`~sb3_ve.vesac.subgoal_sampling.hindsight_subgoals`). Zero without actual rows.
        """
        states, has_path = hindsight_subgoals(buffer, sources, self.n_subgoals, env=env)
        if not has_path.any():
            return th.zeros((), device=subgoal_mean.device)
        n, k = subgoal_mean.shape[:2]
        with th.no_grad():
            flat = {key: value.reshape(n * k, *value.shape[2:]) for key, value in states.items()}
            targets = self.policy.represent_states(flat).view(n, k, -1)
        rows = th.as_tensor(has_path, device=subgoal_mean.device)
        distribution = self.policy.subgoal_net.make_distribution(subgoal_mean[rows], subgoal_log_std[rows])
        return -distribution.log_prob(targets[rows]).sum(dim=(1, 2)).mean()

    def awr_loss(
        self,
        task: TaskRepresentation,
        subgoal_mean: th.Tensor,
        subgoal_log_std: th.Tensor,
        sources: BatchSources,
        buffer: VirtualExperienceReplayBuffer,
        env: VecNormalize | None,
    ) -> tuple[th.Tensor, dict[str, float]]:
        """
        The AWR loss of pi^h (Eq. 8): pull pi^h toward the lowest-cost candidate of each row, weighted
        by the advantage A = baseline - d(target), the baseline ``|V(s, g)|`` or d(pi^h's mean) (``subgoal_baseline``).

        :param task: representations (z_s, z_g) of the rows
        :param subgoal_mean: pi^h's location at the rows, (n, k, state_dim), with gradient
        :param subgoal_log_std: its log-scale, with gradient
        :param sources: where the rows and their goals come from (for the trajectory candidates)
        :param buffer: the replay buffer the rows come from
        :param env: the ``VecNormalize`` wrapper of the buffer's observations, if any
        :return: the loss, and statistics: mean ``advantage``, mean cost of pi^h's mean (``distance``),
            effective sample size of the weights (``weight_ess``, in rows)
        """
        n = subgoal_mean.shape[0]
        candidates, valid = self.candidates(buffer, sources, env)
        with th.no_grad():
            sequences = th.cat([subgoal_mean.detach()[:, None], candidates], dim=1)  # (n, 1 + C, k, S)
            scored = th.cat([th.ones((n, 1), dtype=th.bool, device=valid.device), valid], dim=1)
            row, col = scored.nonzero(as_tuple=True)
            costs = th.full(scored.shape, math.inf, device=sequences.device)
            costs[row, col] = self.sequence_cost(TaskRepresentation(task.state[row], task.goal[row]), sequences[row, col])
            mean_cost, candidate_costs = costs[:, 0], costs[:, 1:]
            best = candidate_costs.argmin(dim=1)
            rows = th.arange(n, device=best.device)
            target = candidates[rows, best]  # (n, k, S)
            baseline = mean_cost if self.config.subgoal_baseline == "mean" else self.distance(task)
            advantage = baseline - candidate_costs[rows, best]
            weights = self.weights(advantage)
            ess = (weights.sum() ** 2 / (weights**2).sum()).item() if weights.sum() > 0 else 0.0
        distribution = self.policy.subgoal_net.make_distribution(subgoal_mean, subgoal_log_std)
        log_prob = distribution.log_prob(target).sum(dim=(1, 2))
        loss = -(weights * log_prob).sum()  # weights sum to 1 (or 0): a weighted mean
        stats = {"advantage": advantage.mean().item(), "distance": mean_cost.mean().item(), "weight_ess": ess}
        return loss, stats
