"""
VESAC: Soft Actor-Critic with Virtual Experiences (paper §4, Algorithm 1).

One gradient step of :meth:`VESAC.train`, readable top to bottom:

1. sample a batch of real / actual-goal / virtual-goal rows from the
   :class:`~sb3_ve.buffers.VirtualExperienceReplayBuffer` (§4.1, Eq. 5);
2. critic update: SAC's, unchanged (Eq. 2);
3. subgoal network update, self-supervised and AWR-style (§4.2, Eq. 6-8);
4. actor update: SAC's loss + (alpha / k) sum_i KL(pi_prior(.|s, sg_i) || pi(.|s, g)) (Eq. 9);
5. polyak updates of the target critics and of the target actor (the prior policy).
"""

from __future__ import annotations

import io
import math
import pathlib
from collections.abc import Callable, Iterable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.sac import SAC
from torch.nn import functional as F

from sb3_ve.buffers import (
    BatchSources,
    VirtualExperienceReplayBuffer,
    build_replay_buffer_without_env,
    env_compute_reward,
    reward_goal_keys,
)
from sb3_ve.utils import warn_if_slow_torch_threads
from sb3_ve.vesac.extractors import ImageGoalExtractor, TaskRepresentation
from sb3_ve.vesac.policies import MlpPolicy, MultiInputPolicy, SubgoalNetwork, VESACPolicy
from sb3_ve.vesac.subgoal_sampling import hindsight_subgoals, sample_states, trajectory_subgoal_candidates

SelfVESAC = TypeVar("SelfVESAC", bound="VESAC")

PRIORS = ("target", "current")
SUBGOAL_SOURCES = ("planned", "random", "oracle")
#: where pi^h's AWR targets (Eq. 8) come from: the rows' trajectories plus random states, or random states only
SUBGOAL_CANDIDATES = ("trajectory", "random")
SUBGOAL_WEIGHTINGS = ("softmax", "exp", "normalized")
#: what the target's cost is compared with in the advantage of Eq. 8
SUBGOAL_BASELINES = ("mean", "direct")
#: what trains pi^h: the AWR loss of Eq. 8, hindsight regression to travelled paths' midpoints, or both
SUBGOAL_OBJECTIVES = ("awr", "hindsight", "awr+hindsight")
#: default temperature lambda of each weighting (``subgoal_temperature=None``)
DEFAULT_SUBGOAL_TEMPERATURES = {"softmax": 0.1, "exp": 0.1, "normalized": 1.0}
#: estimators of the imitation term of Eq. 9
KL_ESTIMATORS = ("forward_analytic", "reverse_mixture")
#: largest weight of the clipped-exponential AWR weighting (Peng et al., 2019)
AWR_MAX_WEIGHT = 20.0
#: epsilon inside the log of the mixture prior of ``kl_estimator="reverse_mixture"`` (RIS's code)
MIXTURE_EPSILON = 1e-16


def soft_update(params: Iterable[th.Tensor], target_params: Iterable[th.Tensor], tau: float) -> None:
    """
    Polyak (soft) update ``target <- (1 - tau) * target + tau * param``: SB3's ``polyak_update`` as one
    fused ``lerp`` over all tensors (torch's multi-tensor kernel, as in ``torch.optim.swa_utils``' EMA)
    instead of two kernels per tensor (issue 12: fewer passes over the weights), the same update up to
    float rounding.

    :param params: the online parameters
    :param target_params: the target parameters, updated in place (same order and shapes)
    :param tau: the soft update coefficient, in [0, 1]
    """
    params, target_params = list(params), list(target_params)
    if len(params) != len(target_params):
        raise ValueError(f"soft_update got {len(params)} parameters and {len(target_params)} target parameters.")
    with th.no_grad():
        th._foreach_lerp_(target_params, params, tau)


def gaussian_kl(mean_p: th.Tensor, log_std_p: th.Tensor, mean_q: th.Tensor, log_std_q: th.Tensor) -> th.Tensor:
    """
    KL(N(mean_p, std_p) || N(mean_q, std_q)) of diagonal Gaussians, summed over the last dim.

    Applied to SAC's pre-tanh Gaussians, this is exactly the KL between the squashed policies:
    the KL is invariant under the same bijection (tanh) applied to both.
    """
    var_p, var_q = th.exp(2 * log_std_p), th.exp(2 * log_std_q)
    kl = log_std_q - log_std_p + (var_p + (mean_p - mean_q) ** 2) / (2 * var_q) - 0.5
    return kl.sum(dim=-1)


def reverse_mixture_kl(
    mean_p: th.Tensor,
    log_std_p: th.Tensor,
    sample: th.Tensor,
    mean_mixture: th.Tensor,
    log_std_mixture: th.Tensor,
    epsilon: float = MIXTURE_EPSILON,
) -> th.Tensor:
    """
    RIS's one-sample estimate of KL(p || (1/n) sum_j q_j) for diagonal Gaussians p and q_j:
    ``log p(u) - log((1/n) sum_j q_j(u) + epsilon)`` at a sample u ~ p.

    The mixture is computed in log space (logsumexp), which equals RIS's ``log(mean(exp(log q_j(u))) + eps)``
    without its underflow. Averaged over samples u ~ p it is the reverse KL to the mixture (up to epsilon),
    which by convexity is at most the mean of the single-component KLs (1/n) sum_j KL(p || q_j).

    :param mean_p: means of p, (B, d)
    :param log_std_p: log-stds of p, (B, d)
    :param sample: the sample u ~ p, (B, d) (reparameterised to carry the gradient)
    :param mean_mixture: means of the n components, (B, n, d)
    :param log_std_mixture: their log-stds, (B, n, d)
    :param epsilon: added to the mixture density inside the log
    :return: (B,) estimates
    """
    log_p = th.distributions.Normal(mean_p, log_std_p.exp()).log_prob(sample).sum(dim=-1)
    log_q = th.distributions.Normal(mean_mixture, log_std_mixture.exp()).log_prob(sample[:, None]).sum(dim=-1)
    log_mixture = th.logsumexp(log_q, dim=1) - math.log(log_q.shape[1])
    log_mixture = th.logaddexp(log_mixture, th.full_like(log_mixture, math.log(epsilon)))
    return log_p - log_mixture


class VESAC(SAC):
    """
    Soft Actor-Critic with Virtual Experiences: virtual goals with a task-density curriculum
    (in the replay buffer), self-supervised subgoal planning and subgoal-conditioned imitation.

    Paper: "Goal-Conditioned Reinforcement Learning with Virtual Experiences" (VE).
    Defaults are the paper's (Table 1, AntMaze column) unless noted.

    Besides SAC's own arguments (see :class:`stable_baselines3.SAC`, documented there and
    listed below), VESAC takes:

    :param policy: The policy model to use ("MultiInputPolicy" or "MlpPolicy": both are
        :class:`~sb3_ve.vesac.policies.VESACPolicy`)
    :param env: The environment to learn from: a goal-conditioned env whose rewards are -1 per
        step until the goal and 0 at the goal (paper §3.1), see ``value_bounds``
    :param learning_rate: Actor and critic learning rate (paper: 1e-3)
    :param buffer_size: Size of the replay buffer (paper: 1e6)
    :param learning_starts: Random-action steps before learning (authors' code: 10k)
    :param batch_size: Minibatch size (paper: 2048 for AntMaze; scale it down on a CPU)
    :param tau: Polyak coefficient of the target critics, and of the target actor (the prior) unless
        ``prior_tau`` is given (paper: 5e-3 for both)
    :param gamma: Discount factor (paper: 0.99)
    :param train_freq: Update the model every ``train_freq`` steps
    :param gradient_steps: Gradient steps per rollout (-1: as many as env steps)
    :param action_noise: Action noise for exploration
    :param replay_buffer_class: Must be :class:`~sb3_ve.buffers.VirtualExperienceReplayBuffer`
        (or a subclass); None selects it
    :param replay_buffer_kwargs: Keyword arguments of the replay buffer
    :param optimize_memory_usage: Not supported by the goal-relabeling buffers
    :param n_steps: Steps of the critic's n-step returns (SB3's parameter; 1: the paper's 1-step target). VESAC
        hands it to the buffer with its ``gamma`` (``replay_buffer_kwargs`` ``n_steps`` / ``gamma`` of
        :class:`~sb3_ve.buffers.VirtualExperienceReplayBuffer`; either place works, conflicting values raise)
    :param ent_coef: SAC's entropy coefficient ("auto" learns it)
    :param target_update_interval: Update targets every this many gradient steps
    :param target_entropy: SAC's target entropy for ``ent_coef="auto"``
    :param use_sde: Not supported (the KL term needs diagonal Gaussian actors)
    :param sde_sample_freq: Unused (gSDE not supported)
    :param use_sde_at_warmup: Unused (gSDE not supported)
    :param stats_window_size: Window size of the rollout logging
    :param imitation_coef: alpha of Eq. 9, the weight of the KL imitation term (paper: 0.1;
        0 disables imitation)
    :param prior_tau: Polyak coefficient of the prior pi_prior, the target actor of Eq. 9 (§5.1); None
        (default): ``tau``, one coefficient for critics and prior as in the paper. A separate value
        tells the critic's propagation rate apart from the prior's (the ``planner-u`` suite's ``ve_critic_tau02``)
    :param n_subgoals: k, the number of subgoals (Eq. 6; paper: 1, k in {1, 2} studied)
    :param subgoal_p_norm: p of the distance d = ||v(s, {sg}_k, g)||_p (Eq. 7; paper: inf; 1, 2, inf)
    :param n_subgoal_samples: subgoals drawn from pi^h per row for the KL term (App. G: 10). The
        default 2 is chosen by the step cost (the prior's pass over 10 x B rows cost 4.5 ms of a 40 ms step
        at batch 256): the analytic KL is exact per subgoal, so fewer samples only raise the variance of the
        average over pi^h, see the docs' Method page
    :param subgoal_candidates: the AWR targets of pi^h (Eq. 8), scored by the cost d; the cheapest is
        the target. ``"trajectory"`` (the authors'): states of the rows' own trajectories, from
        :meth:`~sb3_ve.buffers.VirtualExperienceReplayBuffer.trajectory_subgoal_candidates` (a state
        between s and g for HER rows, a state between s and the episode's end for real rows, one of
        the row's and one of the goal's episode for virtual rows), plus ``n_subgoal_candidates`` random
        buffer states (the default); ``"random"``: only ``n_subgoal_candidates`` random buffer states
        (the ablation)
    :param n_subgoal_candidates: random buffer states scored per row as AWR targets (the authors'
        code adds 100 to the trajectory candidates of virtual rows); >= 1 with ``"random"``. Default 4
    :param subgoal_batch_size: rows of each batch that train pi^h (a uniform subset, drawn anew each
        step); None trains it on the whole batch as the paper does. The default 32 keeps the cost of the
        candidates' value evaluations independent of the batch size; with "normalized" weights about a
        fifth of these rows carry the update (median effective sample size 7 of 32 on the point-mass U maze),
        against 1-2 rows of the authors' softmax over a whole batch
    :param subgoal_train_freq: pi^h is trained on every ``subgoal_train_freq``-th gradient step (1: every step,
        as the paper); on the other steps it only proposes the KL term's subgoals. The default 2 halves the cost
        of the candidates' value evaluations, the largest extra cost of a VESAC step: a step 13-19 % cheaper
        at batch 256, and on the point-mass U maze no later in env steps to solve the hardest task (3 seeds,
        the ``ve_subgoal_freq2`` cell of ``benchmarks/results/archive/pointmaze-v2``), see the docs' Method page
    :param subgoal_temperature: lambda of the AWR weights; None takes the weighting's default
        (:data:`DEFAULT_SUBGOAL_TEMPERATURES`: 0.1 for "softmax" and "exp", 1 for "normalized")
    :param subgoal_weighting: "softmax" (softmax(adv / lambda) over the rows, summing to 1, as the
        authors' code; effective sample size often 1-2 rows), "exp" (exp(adv / lambda) clipped at 20,
        normalised by the number of rows, as AWR) or "normalized" (rows with adv > 0 only, weights
        exp(adv / (lambda * std(adv))) normalised to sum 1: the temperature follows the batch's
        advantage spread, so a sizeable share of the rows trains pi^h). The effective sample size
        (sum w)^2 / sum w^2 is logged as ``train/subgoal_weight_ess``
    :param subgoal_baseline: the advantage of Eq. 8 is A = baseline - d(target). "mean" (the paper's and
        the authors'): d of pi^h's own mean, so pi^h moves only toward targets better than its prediction;
        pi^h's mean is not a buffer state, and where the critic extrapolates to small distances for it the
        baseline drops below every candidate. "direct": ``|V(s, g)|``, the cost of the task without a
        subgoal, so A says how much the target shortens the longest leg and is computed on buffer states
        only
    :param subgoal_objective: what trains pi^h. "awr" (the paper's Eq. 8, with the candidates, baseline
        and weighting above); "hindsight": the log-likelihood of the states that split the path an episode
        actually travelled from s to its HER goal into k + 1 equal stretches of time (the temporal midpoint
        for k = 1, :meth:`~sb3_ve.buffers.VirtualExperienceReplayBuffer.hindsight_subgoals`), on the
        actual rows, with no value evaluation at all: these subgoals go around walls even while the
        critic's distances still follow straight lines; "awr+hindsight": the sum of both losses
    :param subgoal_learning_rate: learning rate of pi^h (paper: 1e-4)
    :param subgoal_net_arch: hidden sizes of pi^h (paper: [256, 256])
    :param subgoal_distribution: distribution of pi^h: "gaussian" or "laplace" (the authors' and RIS's)
    :param kl_estimator: the imitation term of Eq. 9: "forward_analytic" (the paper's
        KL(pi_prior(.|s, sg) || pi(.|s, g)), exact between the pre-tanh Gaussians, averaged over the
        subgoal samples) or "reverse_mixture" (RIS's: log pi(u|s, g) - log(mean_k pi_prior(u|s, sg_k) +
        eps) at the reparameterised sample u of SAC's actor loss, an estimate of the reverse KL to the
        mixture of the priors)
    :param prior: prior policy of Eq. 9: "target" (the soft-updated target actor, paper) or
        "current" (the detached online actor)
    :param subgoal_source: subgoals of the KL term: "planned" (sampled from pi^h), "random"
        (random buffer states) or "oracle" (``subgoal_oracle``)
    :param subgoal_oracle: callable ``(observations: dict[str, np.ndarray], desired_goal:
        np.ndarray) -> np.ndarray`` returning one subgoal state ``[observation, achieved_goal]``
        per row (batch, state_dim) or k of them (batch, k, state_dim); needed for "oracle", which
        vector envs only support (with image goals subgoals are encoder latents)
    :param value_bounds: (v_min, v_max) clamp of V(s, g) = min_i Q_i(s, tanh(mu(s, g)), g) when
        used as a distance ``v_max - V``. None checks that the env follows the -1/0 reward
        convention and uses (-1 / (1 - gamma), 0), so that the distance is ``|V|``. For another sparse
        convention give the bounds of V, e.g. (0, 1 / (1 - gamma)) for rewards 1 at the goal, 0 elsewhere
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {  # type: ignore[assignment]
        "MlpPolicy": MlpPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: VESACPolicy
    replay_buffer: VirtualExperienceReplayBuffer  # type: ignore[assignment]
    subgoal_net: SubgoalNetwork

    def __init__(
        self,
        policy: str | type[VESACPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 10_000,
        batch_size: int = 2048,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto",
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        imitation_coef: float = 0.1,
        prior_tau: float | None = None,
        n_subgoals: int = 1,
        subgoal_p_norm: float = math.inf,
        n_subgoal_samples: int = 2,
        subgoal_candidates: str = "trajectory",
        n_subgoal_candidates: int = 4,
        subgoal_batch_size: int | None = 32,
        subgoal_train_freq: int = 2,
        subgoal_temperature: float | None = None,
        subgoal_weighting: str = "normalized",
        subgoal_baseline: str = "direct",
        subgoal_objective: str = "awr",
        subgoal_learning_rate: float = 1e-4,
        subgoal_net_arch: list[int] | None = None,
        subgoal_distribution: str = "gaussian",
        kl_estimator: str = "forward_analytic",
        prior: str = "target",
        subgoal_source: str = "planned",
        subgoal_oracle: Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray] | None = None,
        value_bounds: tuple[float, float] | None = None,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if replay_buffer_class is None:
            replay_buffer_class = VirtualExperienceReplayBuffer
        if not (isinstance(replay_buffer_class, type) and issubclass(replay_buffer_class, VirtualExperienceReplayBuffer)):
            raise TypeError(
                f"VESAC needs replay_buffer_class=VirtualExperienceReplayBuffer (it samples candidate subgoal states from "
                f"the buffer), got {replay_buffer_class}. For HER-only relabeling pass replay_buffer_kwargs="
                "dict(virtual_fraction=0.0)."
            )
        if prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}.")
        if subgoal_source not in SUBGOAL_SOURCES:
            raise ValueError(f"subgoal_source must be one of {SUBGOAL_SOURCES}, got {subgoal_source!r}.")
        if subgoal_candidates not in SUBGOAL_CANDIDATES:
            raise ValueError(f"subgoal_candidates must be one of {SUBGOAL_CANDIDATES}, got {subgoal_candidates!r}.")
        if subgoal_weighting not in SUBGOAL_WEIGHTINGS:
            raise ValueError(f"subgoal_weighting must be one of {SUBGOAL_WEIGHTINGS}, got {subgoal_weighting!r}.")
        if subgoal_baseline not in SUBGOAL_BASELINES:
            raise ValueError(f"subgoal_baseline must be one of {SUBGOAL_BASELINES}, got {subgoal_baseline!r}.")
        if subgoal_objective not in SUBGOAL_OBJECTIVES:
            raise ValueError(f"subgoal_objective must be one of {SUBGOAL_OBJECTIVES}, got {subgoal_objective!r}.")
        if kl_estimator not in KL_ESTIMATORS:
            raise ValueError(f"kl_estimator must be one of {KL_ESTIMATORS}, got {kl_estimator!r}.")
        if subgoal_p_norm < 1:
            raise ValueError(f"subgoal_p_norm must be >= 1 (paper: 1, 2 or inf), got {subgoal_p_norm}.")
        for name, value in (("n_subgoals", n_subgoals), ("n_subgoal_samples", n_subgoal_samples)):
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}.")
        min_candidates = 1 if subgoal_candidates == "random" else 0
        if n_subgoal_candidates < min_candidates:
            raise ValueError(
                f"n_subgoal_candidates (random buffer states per row) must be >= {min_candidates} with "
                f"subgoal_candidates={subgoal_candidates!r}, got {n_subgoal_candidates}."
            )
        if subgoal_batch_size is not None and subgoal_batch_size < 1:
            raise ValueError(f"subgoal_batch_size must be >= 1 row (or None: the whole batch), got {subgoal_batch_size}.")
        if subgoal_train_freq < 1:
            raise ValueError(f"subgoal_train_freq must be >= 1 (pi^h trains every n-th step), got {subgoal_train_freq}.")
        if subgoal_temperature is None:
            subgoal_temperature = DEFAULT_SUBGOAL_TEMPERATURES[subgoal_weighting]
        if prior_tau is not None and not 0.0 <= prior_tau <= 1.0:
            raise ValueError(f"prior_tau (the prior's polyak coefficient) must be in [0, 1] or None (= tau), got {prior_tau}.")
        if imitation_coef < 0 or subgoal_temperature <= 0:
            raise ValueError("imitation_coef must be >= 0 and subgoal_temperature > 0.")
        if value_bounds is not None and not value_bounds[0] < value_bounds[1]:
            raise ValueError(f"value_bounds must be (v_min, v_max) with v_min < v_max, got {value_bounds}.")
        if use_sde:
            raise ValueError("VESAC's KL term (Eq. 9) needs diagonal Gaussian actors: gSDE (use_sde=True) is not supported.")

        self.imitation_coef = imitation_coef
        self.prior_tau = prior_tau
        self.n_subgoals = n_subgoals
        self.subgoal_p_norm = float(subgoal_p_norm)
        self.n_subgoal_samples = n_subgoal_samples
        self.subgoal_candidates = subgoal_candidates
        self.n_subgoal_candidates = n_subgoal_candidates
        self.subgoal_batch_size = subgoal_batch_size
        self.subgoal_train_freq = int(subgoal_train_freq)
        self.subgoal_temperature = float(subgoal_temperature)
        self.subgoal_weighting = subgoal_weighting
        self.subgoal_baseline = subgoal_baseline
        self.subgoal_objective = subgoal_objective
        self.kl_estimator = kl_estimator
        self.prior = prior
        self.subgoal_source = subgoal_source
        self.subgoal_oracle = subgoal_oracle
        self.value_bounds = value_bounds
        policy_kwargs = dict(policy_kwargs or {})
        policy_kwargs.setdefault("n_subgoals", n_subgoals)
        policy_kwargs.setdefault("subgoal_learning_rate", subgoal_learning_rate)
        policy_kwargs.setdefault("subgoal_distribution", subgoal_distribution)
        if subgoal_net_arch is not None:
            policy_kwargs.setdefault("subgoal_net_arch", subgoal_net_arch)

        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy=target_entropy,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ set-up
    def _setup_model(self) -> None:
        # n-step returns: computed by the buffer (SB3's own n-step buffer takes no Dict observations), with
        # VESAC's gamma; n_steps may come as SB3's parameter or in replay_buffer_kwargs
        buffer_n_steps = self.replay_buffer_kwargs.get("n_steps", self.n_steps)
        if self.n_steps > 1 and buffer_n_steps != self.n_steps:
            raise ValueError(
                f"n_steps={self.n_steps} and replay_buffer_kwargs n_steps={buffer_n_steps} disagree: give it in one place."
            )
        self.n_steps = int(buffer_n_steps)
        if buffer_n_steps > 1:
            self.replay_buffer_kwargs["n_steps"] = buffer_n_steps
            self.replay_buffer_kwargs.setdefault("gamma", self.gamma)
        if self.env is None and self.replay_buffer is None:
            build_replay_buffer_without_env(self)  # VESAC.load(path) without an env
        n_steps, self.n_steps = self.n_steps, 1  # SB3 would warn that n_steps is ignored with a custom buffer class
        try:
            super()._setup_model()
        finally:
            self.n_steps = n_steps
        warn_if_slow_torch_threads(self.device)
        buffer_gamma = getattr(self.replay_buffer, "gamma", self.gamma)
        if getattr(self.replay_buffer, "n_steps", 1) > 1 and not math.isclose(buffer_gamma, self.gamma):
            raise ValueError(
                f"The replay buffer's n-step returns discount with gamma={buffer_gamma}, VESAC with gamma={self.gamma}: "
                f"drop 'gamma' from replay_buffer_kwargs (VESAC fills in its own) or set it to {self.gamma}."
            )
        if self.subgoal_source == "oracle" and isinstance(self.policy.task_extractor, ImageGoalExtractor):
            raise ValueError(
                "subgoal_source='oracle' gives subgoal state vectors, but with image goals subgoals are latents of the "
                "encoder: use subgoal_source='planned' or 'random' for image-goal envs."
            )
        if self.subgoal_source == "oracle" and self.subgoal_oracle is None:
            self.subgoal_oracle = self._env_oracle()
        if self.env is not None and self.value_bounds is None:
            self._check_reward_convention(self.env)
        self._v_min, self._v_max = self.value_bounds if self.value_bounds is not None else (-1.0 / (1.0 - self.gamma), 0.0)

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        super().set_env(env, force_reset=force_reset)
        if self.value_bounds is None:
            self._check_reward_convention(self.env)  # type: ignore[arg-type]
        if self.replay_buffer is not None and self.replay_buffer.env is None:
            self.replay_buffer.set_env(self.env)  # type: ignore[arg-type]

    def _env_oracle(self) -> Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray]:
        """The training env's oracle (``env.unwrapped.oracle``, as the sb3-ve maze envs have), for subgoal_source='oracle'."""
        oracles = []
        if self.env is not None:
            try:
                oracles = self.env.get_attr("oracle")
            except AttributeError:
                oracles = []
        if not oracles or not callable(oracles[0]):
            raise ValueError(
                "subgoal_source='oracle' needs subgoal_oracle=callable(observations, desired_goal) -> subgoal states, or "
                "a training env with an `oracle` attribute (the sb3_ve maze envs have one, e.g. sb3_ve/PointMaze-U-v0)."
            )
        return oracles[0]

    def _create_aliases(self) -> None:
        super()._create_aliases()
        self.actor_target = self.policy.actor_target
        self.subgoal_net = self.policy.subgoal_net

    def _check_reward_convention(self, env: VecEnv) -> None:
        """Check r = -1 per step until the goal, 0 at the goal (§3.1), on which ``|V|`` as a distance rests."""
        assert isinstance(self.observation_space, spaces.Dict)
        goal_space = self.observation_space.spaces[reward_goal_keys(self.observation_space)[1]]
        assert isinstance(goal_space, spaces.Box)
        goals = np.stack([goal_space.sample() for _ in range(8)])
        others = np.stack([goal_space.sample() for _ in range(8)])
        at_goal, elsewhere = env_compute_reward(env, goals, goals), env_compute_reward(env, others, goals)
        if not (np.all(at_goal == 0.0) and np.all(np.isin(elsewhere, (-1.0, 0.0)))):
            raise ValueError(
                "VESAC uses |V(s, g)| as a distance and assumes the paper's reward convention: -1 per step until the goal, "
                f"0 at the goal (§3.1). This env's compute_reward gives {np.unique(at_goal)} at the goal and values in "
                f"{np.unique(elsewhere)[:5]} elsewhere. Wrap the env with sb3_ve.envs.MinusOneRewardWrapper (for 1/0 sparse "
                "rewards such as gymnasium-robotics mazes), or pass value_bounds=(v_min, v_max) for another convention."
            )

    # ------------------------------------------------------------------ the update
    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)

        logs: dict[str, list[float]] = {
            key: []
            for key in (
                "ent_coef",
                "ent_coef_loss",
                "critic_loss",
                "actor_loss",
                "subgoal_loss",
                "subgoal_advantage",
                "subgoal_distance",
                "subgoal_weight_ess",
                "subgoal_hindsight_loss",
                "kl_imitation",
            )
        }
        for gradient_step in range(gradient_steps):
            # --- 1. Batch of real, actual-goal and virtual-goal rows (§4.1, Eq. 5), with each row's goal source
            data, sources = self.replay_buffer.sample_with_sources(batch_size, env=self._vec_normalize_env)
            obs = data.observations
            discounts = data.discounts if data.discounts is not None else self.gamma
            # The tasks (s, g) as representations (z_s, z_g): [observation, achieved_goal] and desired_goal
            # for vector envs, latents of the shared encoder for images. Only the critic loss below trains
            # the encoder (App. G), so everything else works on these detached representations.
            with th.no_grad():
                task = self.policy.represent(obs)

            # pi(.|s, g): one actor pass gives the action for SAC's loss and the Gaussian for the KL
            mean_pi, log_std_pi, _ = self.actor.get_action_dist_params(task)  # type: ignore[arg-type]
            actions_pi, log_prob = self.actor.action_dist.log_prob_from_params(mean_pi, log_std_pi)  # type: ignore[call-arg]
            log_prob = log_prob.reshape(-1, 1)
            assert isinstance(self.actor.action_dist, SquashedDiagGaussianDistribution)
            gaussian_actions_pi = self.actor.action_dist.gaussian_actions  # the pre-tanh sample u of actions_pi

            # SAC's entropy temperature, unchanged
            if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                ent_coef = th.exp(self.log_ent_coef.detach())
                assert isinstance(self.target_entropy, float)
                ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
                self.ent_coef_optimizer.zero_grad()
                ent_coef_loss.backward()
                self.ent_coef_optimizer.step()
                logs["ent_coef_loss"].append(ent_coef_loss.item())
            else:
                ent_coef = self.ent_coef_tensor
            logs["ent_coef"].append(ent_coef.item())

            # --- 2. Critic (policy evaluation, Eq. 2): SAC's soft Bellman target
            with th.no_grad():
                next_actions, next_log_prob = self.actor.action_log_prob(data.next_observations)
                next_q = th.cat(self.critic_target(data.next_observations, next_actions), dim=1)
                next_q = th.min(next_q, dim=1, keepdim=True)[0] - ent_coef * next_log_prob.reshape(-1, 1)
                target_q = data.rewards + (1 - data.dones) * discounts * next_q
            current_q = self.critic(obs, data.actions)
            critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)
            assert isinstance(critic_loss, th.Tensor)
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()
            logs["critic_loss"].append(critic_loss.item())

            # --- 3. Subgoal network pi^h (self-supervised subgoal planning, Eq. 6-8), on `rows` of the batch, every
            # `subgoal_train_freq`-th gradient step. The KL term below uses pi^h's subgoals for every row, from the
            # network before this update.
            if (self._n_updates + gradient_step) % self.subgoal_train_freq != 0:
                with th.no_grad():
                    plan_mean, plan_log_std = self.subgoal_net(task)
            else:
                # one pass on the batch; only the rows' outputs reach the loss (the gradient of a pass on the rows)
                subgoal_mean, subgoal_log_std = self.subgoal_net(task)
                plan_mean, plan_log_std = subgoal_mean.detach(), subgoal_log_std.detach()
                rows_task, rows_sources = task, sources
                rows = self._subgoal_rows(batch_size)
                if rows is not None:
                    rows_t = th.as_tensor(rows, device=self.device)
                    rows_task = TaskRepresentation(task.state[rows_t], task.goal[rows_t])
                    rows_sources = BatchSources(*(field[rows] for field in sources))
                    subgoal_mean, subgoal_log_std = subgoal_mean[rows_t], subgoal_log_std[rows_t]
                subgoal_loss, subgoal_stats = self._subgoal_loss(rows_task, subgoal_mean, subgoal_log_std, rows_sources)
                self.subgoal_net.optimizer.zero_grad()
                subgoal_loss.backward()
                self.subgoal_net.optimizer.step()
                logs["subgoal_loss"].append(subgoal_loss.item())
                for key, value in subgoal_stats.items():
                    logs[f"subgoal_{key}"].append(value)

            # --- 4. Actor (policy improvement with subgoal-conditioned imitation, Eq. 9)
            min_q_pi = th.min(th.cat(self.critic(task, actions_pi), dim=1), dim=1, keepdim=True)[0]
            actor_loss = (ent_coef * log_prob - min_q_pi).mean()
            if self.imitation_coef > 0:
                subgoals = self._kl_subgoals(obs, plan_mean, plan_log_std)
                if self.kl_estimator == "forward_analytic":
                    kl = self._imitation_kl(task, subgoals, mean_pi, log_std_pi)
                else:
                    kl = self._reverse_mixture_kl(task, subgoals, mean_pi, log_std_pi, gaussian_actions_pi)
                actor_loss = actor_loss + self.imitation_coef * kl
                logs["kl_imitation"].append(kl.item())
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()
            logs["actor_loss"].append(actor_loss.item())

            # --- 5. Target critics and target actor (the prior policy): polyak updates
            if gradient_step % self.target_update_interval == 0:
                soft_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
                prior_tau = self.tau if self.prior_tau is None else self.prior_tau
                soft_update(self.actor.parameters(), self.actor_target.parameters(), prior_tau)

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key, values in logs.items():
            if values:
                self.logger.record(f"train/{key}", float(np.mean(values)))
        self.replay_buffer.log_stats(self.logger)

    # ------------------------------------------------------------------ pieces of the update
    @th.no_grad()
    def distance(self, task: TaskRepresentation) -> th.Tensor:
        """
        Discounted distance ``|V(s, g)|`` with V(s, g) = min_i Q_i(s, tanh(mu(s, g)), g), clamped to ``value_bounds``.

        Computed as ``v_max - clamp(V, v_min, v_max)``: with the paper's convention (v_max = 0) this is
        exactly ``|V|``, and with ``value_bounds`` for another convention it stays >= 0, zero at the goal.

        :param task: representations (z_s, z_g) of n tasks, see :meth:`VESACPolicy.represent`
        :return: (n,) distances
        """
        actions = self.actor(task, deterministic=True)
        value = th.min(th.cat(self.critic(task, actions), dim=1), dim=1)[0]
        return self._v_max - value.clamp(self._v_min, self._v_max)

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
        return th.linalg.vector_norm(legs.view(n, k + 1), ord=self.subgoal_p_norm, dim=-1)

    def _subgoal_rows(self, batch_size: int) -> np.ndarray | None:
        """Rows of the batch that train pi^h this step (a uniform subset of ``subgoal_batch_size``), None for all."""
        if self.subgoal_batch_size is None or self.subgoal_batch_size >= batch_size:
            return None
        return np.sort(np.random.choice(batch_size, size=self.subgoal_batch_size, replace=False))

    @th.no_grad()
    def _subgoal_candidates(self, sources: BatchSources) -> tuple[th.Tensor, th.Tensor]:
        """
        The AWR target candidates of pi^h for the rows of ``sources`` (Eq. 8, Alg. 1 line 7).

        :return: candidate subgoal sequences (n, C, k, state_dim) and a mask (n, C) of the valid ones
        """
        n, k = len(sources.batch_indices), self.n_subgoals
        parts, masks = [], []
        if self.subgoal_candidates == "trajectory":
            states, valid = trajectory_subgoal_candidates(self.replay_buffer, sources, k, env=self._vec_normalize_env)
            n_slots = valid.shape[1]
            flat = {key: value.reshape(n * n_slots * k, *value.shape[3:]) for key, value in states.items()}
            parts.append(self.policy.represent_states(flat).view(n, n_slots, k, -1))
            masks.append(th.as_tensor(valid, device=self.device))
        if self.n_subgoal_candidates > 0:
            r = self.n_subgoal_candidates
            parts.append(self._buffer_states(n * r * k).view(n, r, k, -1))
            masks.append(th.ones((n, r), dtype=th.bool, device=self.device))
        return th.cat(parts, dim=1), th.cat(masks, dim=1)

    def _subgoal_weights(self, advantage: th.Tensor) -> th.Tensor:
        """AWR weights of the rows (Eq. 8) from their advantages, by ``subgoal_weighting``."""
        temperature = self.subgoal_temperature
        if self.subgoal_weighting == "softmax":
            return th.softmax(advantage / temperature, dim=0)
        if self.subgoal_weighting == "exp":
            return th.clamp(th.exp(advantage / temperature), max=AWR_MAX_WEIGHT) / len(advantage)
        # "normalized": only rows with a positive advantage (their target beats the baseline), temperature scaled by the
        # advantages' spread (a single positive row gets weight 1 whatever the scale)
        positive = advantage > 0
        if not positive.any():
            return th.zeros_like(advantage)
        scale = temperature * advantage.std().clamp(min=1e-6) if len(advantage) > 1 else th.ones_like(advantage[0])
        logits = th.where(positive, advantage / scale, th.full_like(advantage, -math.inf))
        return th.softmax(logits, dim=0)

    def _subgoal_loss(
        self, task: TaskRepresentation, subgoal_mean: th.Tensor, subgoal_log_std: th.Tensor, sources: BatchSources
    ) -> tuple[th.Tensor, dict[str, float]]:
        """
        The loss of pi^h on the rows of ``sources``, by ``subgoal_objective``: the AWR loss of Eq. 8
        (:meth:`_awr_subgoal_loss`), the hindsight regression (:meth:`_hindsight_subgoal_loss`), or their sum.

        :param task: representations (z_s, z_g) of the rows
        :param subgoal_mean: pi^h's location at the rows, (n, k, state_dim), with gradient
        :param subgoal_log_std: its log-scale, with gradient
        :param sources: where the rows and their goals come from
        :return: the loss and the statistics of its parts (logged as ``train/subgoal_<name>``)
        """
        loss = th.zeros((), device=subgoal_mean.device)
        stats: dict[str, float] = {}
        if self.subgoal_objective in ("awr", "awr+hindsight"):
            awr_loss, stats = self._awr_subgoal_loss(task, subgoal_mean, subgoal_log_std, sources)
            loss = loss + awr_loss
        if self.subgoal_objective in ("hindsight", "awr+hindsight"):
            hindsight_loss = self._hindsight_subgoal_loss(subgoal_mean, subgoal_log_std, sources)
            stats["hindsight_loss"] = hindsight_loss.item()
            loss = loss + hindsight_loss
        return loss, stats

    def _hindsight_subgoal_loss(self, subgoal_mean: th.Tensor, subgoal_log_std: th.Tensor, sources: BatchSources) -> th.Tensor:
        """
        Hindsight subgoal regression: -mean log pi^h(sg* | s, g) over the actual rows, sg* the states that split the
        travelled path from s to g into k + 1 equal stretches of time
        (:meth:`~sb3_ve.buffers.VirtualExperienceReplayBuffer.hindsight_subgoals`). Zero without actual rows.
        """
        states, has_path = hindsight_subgoals(self.replay_buffer, sources, self.n_subgoals, env=self._vec_normalize_env)
        if not has_path.any():
            return th.zeros((), device=subgoal_mean.device)
        n, k = subgoal_mean.shape[:2]
        with th.no_grad():
            flat = {key: value.reshape(n * k, *value.shape[2:]) for key, value in states.items()}
            targets = self.policy.represent_states(flat).view(n, k, -1)
        rows = th.as_tensor(has_path, device=subgoal_mean.device)
        distribution = self.subgoal_net.make_distribution(subgoal_mean[rows], subgoal_log_std[rows])
        return -distribution.log_prob(targets[rows]).sum(dim=(1, 2)).mean()

    def _awr_subgoal_loss(
        self, task: TaskRepresentation, subgoal_mean: th.Tensor, subgoal_log_std: th.Tensor, sources: BatchSources
    ) -> tuple[th.Tensor, dict[str, float]]:
        """
        The AWR loss of pi^h (Eq. 8): pull pi^h toward the lowest-cost candidate of each row, weighted
        by the advantage A = baseline - d(target), the baseline d(pi^h's mean) or ``|V(s, g)|`` (``subgoal_baseline``).

        :param task: representations (z_s, z_g) of the rows
        :param subgoal_mean: pi^h's location at the rows, (n, k, state_dim), with gradient
        :param subgoal_log_std: its log-scale, with gradient
        :param sources: where the rows and their goals come from (for the trajectory candidates)
        :return: the loss, and statistics: mean ``advantage``, mean cost of pi^h's mean (``distance``),
            effective sample size of the weights (``weight_ess``, in rows)
        """
        n = subgoal_mean.shape[0]
        candidates, valid = self._subgoal_candidates(sources)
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
            baseline = mean_cost if self.subgoal_baseline == "mean" else self.distance(task)
            advantage = baseline - candidate_costs[rows, best]
            weights = self._subgoal_weights(advantage)
            ess = (weights.sum() ** 2 / (weights**2).sum()).item() if weights.sum() > 0 else 0.0
        log_prob = self.subgoal_net.make_distribution(subgoal_mean, subgoal_log_std).log_prob(target).sum(dim=(1, 2))
        loss = -(weights * log_prob).sum()  # weights sum to 1 (or 0): a weighted mean
        stats = {"advantage": advantage.mean().item(), "distance": mean_cost.mean().item(), "weight_ess": ess}
        return loss, stats

    @th.no_grad()
    def _buffer_states(self, n: int) -> th.Tensor:
        """n random buffer states as subgoals: their state representations (n, state_dim)."""
        return self.policy.represent_states(sample_states(self.replay_buffer, n, env=self._vec_normalize_env))

    @th.no_grad()
    def _kl_subgoals(self, obs: dict[str, th.Tensor], subgoal_mean: th.Tensor, subgoal_log_std: th.Tensor) -> th.Tensor:
        """Subgoals of the KL term, (B, n, k, state_dim) with n = n_subgoal_samples (1 for the deterministic oracle)."""
        batch = subgoal_mean.shape[0]
        if self.subgoal_source == "planned":
            samples = self.subgoal_net.make_distribution(subgoal_mean, subgoal_log_std).sample((self.n_subgoal_samples,))
            return samples.transpose(0, 1)  # (B, n, k, S)
        if self.subgoal_source == "random":
            return self._buffer_states(batch * self.n_subgoal_samples * self.n_subgoals).view(
                batch, self.n_subgoal_samples, self.n_subgoals, -1
            )
        if self.subgoal_oracle is None:
            self.subgoal_oracle = self._env_oracle()
        numpy_obs = {key: value.cpu().numpy() for key, value in obs.items()}
        oracle = np.asarray(self.subgoal_oracle(numpy_obs, numpy_obs["desired_goal"]), dtype=np.float32)
        oracle = oracle.reshape(batch, 1, -1, subgoal_mean.shape[-1])
        if oracle.shape[2] != self.n_subgoals:
            raise ValueError(
                f"subgoal_oracle returned {oracle.shape[2]} subgoals per row, expected n_subgoals={self.n_subgoals}."
            )
        return th.as_tensor(oracle, device=self.device)

    def _imitation_kl(
        self, task: TaskRepresentation, subgoals: th.Tensor, mean_pi: th.Tensor, log_std_pi: th.Tensor
    ) -> th.Tensor:
        """
        (1 / k) sum_i KL(pi_prior(.|s, sg_i) || pi(.|s, g)), averaged over subgoal samples and the batch (Eq. 9).

        The prior is evaluated for all B * n * k (state, subgoal) pairs in one pass, without gradient,
        on the tasks (z_s, goal_of_state(sg_i)).

        :param task: representations (z_s, z_g) of the batch
        :param subgoals: (B, n, k, state_dim) subgoals
        :param mean_pi: pre-tanh mean of pi(.|s, g), (B, action_dim), with gradient
        :param log_std_pi: its log-std, (B, action_dim), with gradient
        :return: scalar KL
        """
        mean_prior, log_std_prior = self._prior_params(task, subgoals)
        # (B, n * k): the mean over the n samples and the k subgoals is (1/k) sum_i E[KL]
        return gaussian_kl(mean_prior, log_std_prior, mean_pi[:, None], log_std_pi[:, None]).mean()

    def _prior_params(self, task: TaskRepresentation, subgoals: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Pre-tanh mean and log-std of pi_prior(. | s, sg) for every subgoal, (B, n * k, action_dim) each, no gradient."""
        batch, n, k, state_dim = subgoals.shape
        repeat = n * k
        prior_tasks = TaskRepresentation(
            task.state.repeat_interleave(repeat, dim=0), self.policy.goal_of_state(subgoals.reshape(batch * repeat, state_dim))
        )
        prior_actor = self.actor_target if self.prior == "target" else self.actor
        with th.no_grad():
            mean_prior, log_std_prior, _ = prior_actor.get_action_dist_params(prior_tasks)  # type: ignore[arg-type]
        return mean_prior.view(batch, repeat, -1), log_std_prior.view(batch, repeat, -1)

    def _reverse_mixture_kl(
        self,
        task: TaskRepresentation,
        subgoals: th.Tensor,
        mean_pi: th.Tensor,
        log_std_pi: th.Tensor,
        gaussian_actions: th.Tensor,
    ) -> th.Tensor:
        """
        RIS's imitation term: D = log pi(u | s, g) - log((1/n) sum_j pi_prior(u | s, sg_j) + eps), averaged over the
        batch, at the reparameterised pre-tanh sample u of SAC's actor loss (one sample per row, with gradient).

        Its expectation over u ~ pi is the reverse KL(pi(.|s, g) || mixture of the n * k priors) (up to eps), see
        :func:`reverse_mixture_kl`; densities are pre-tanh, since tanh is the same bijection on both sides.

        :param task: representations (z_s, z_g) of the batch
        :param subgoals: (B, n, k, state_dim) subgoals, without gradient
        :param mean_pi: pre-tanh mean of pi(.|s, g), (B, action_dim), with gradient
        :param log_std_pi: its log-std, with gradient
        :param gaussian_actions: the pre-tanh actions u (B, action_dim) sampled from pi with the reparameterisation trick
        :return: scalar estimate of the reverse KL
        """
        mean_prior, log_std_prior = self._prior_params(task, subgoals)
        return reverse_mixture_kl(mean_pi, log_std_pi, gaussian_actions, mean_prior, log_std_prior).mean()

    # ------------------------------------------------------------------ SB3 plumbing
    def learn(
        self: SelfVESAC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "VESAC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfVESAC:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """
        SB3's ``load_replay_buffer`` (:func:`sb3_ve.buffers.load_replay_buffer`): a truncated or corrupt
        file, or a buffer of another env (spaces, env id), gives an error that names the file, and the
        model keeps its buffer.

        :param path: the file written by ``save_replay_buffer`` (or an open binary file)
        :param truncate_last_traj: treat the last, unfinished trajectory as finished (True) or continue it
        """
        from sb3_ve.buffers import load_replay_buffer  # local: the module-level import line stays as it is

        load_replay_buffer(self, path, truncate_last_traj)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "actor_target", "subgoal_net"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "subgoal_net.optimizer"], variables
