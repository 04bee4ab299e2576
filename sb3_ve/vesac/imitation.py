"""
The subgoal-conditioned imitation term of VESAC's actor loss (paper §4.3, Eq. 9):

    (alpha / k) sum_i KL(pi_prior(. | s, sg_i) || pi(. | s, g)),  sg ~ pi^h(s, g),

with the prior pi_prior the soft-updated target actor.

* the subgoals of the term: samples of pi^h, or an oracle's (:meth:`SubgoalImitation.subgoals`);
* the prior's parameters at (s, sg_i) (:meth:`SubgoalImitation.prior_params`);
* the estimators: the paper's exact KL between diagonal Gaussians (:func:`gaussian_kl`), or RIS's one-sample
  estimate of the reverse KL to the mixture of the priors (:func:`reverse_mixture_kl`), :meth:`SubgoalImitation.kl`.

The imitation's switches are the fields of :class:`ImitationConfig` (``VESAC(imitation_kwargs=...)``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from sb3_ve.vesac.extractors import TaskRepresentation
from sb3_ve.vesac.policies import VESACPolicy

#: subgoals of the imitation term: sampled from pi^h, or given by an oracle
SUBGOAL_SOURCES = ("planned", "oracle")
#: estimators of the imitation term of Eq. 9
KL_ESTIMATORS = ("forward_analytic", "reverse_mixture")
#: epsilon inside the log of the mixture prior of ``kl_estimator="reverse_mixture"`` (RIS's code)
MIXTURE_EPSILON = 1e-16

#: a subgoal oracle: ``(observations, desired_goal) -> subgoal states``, (batch, state_dim) or (batch, k, state_dim)
SubgoalOracle = Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray]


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


@dataclass(frozen=True)
class ImitationConfig:
    """
    The imitation term's switches (``VESAC(imitation_kwargs=dict(...))``); the defaults are the paper's.

    :param kl_estimator: ``"forward_analytic"`` (the paper's KL(pi_prior(.|s, sg) || pi(.|s, g)), exact between the
        pre-tanh Gaussians, averaged over the subgoal samples) or ``"reverse_mixture"`` (RIS's:
        log pi(u|s, g) - log(mean_k pi_prior(u|s, sg_k) + eps) at the reparameterised sample u of SAC's actor loss, an
        estimate of the reverse KL to the mixture of the priors)
    :param prior_tau: Polyak coefficient of the prior pi_prior, the target actor of Eq. 9 (§5.1); None: VESAC's
        ``tau``, one coefficient for critics and prior as in the paper. A separate value tells the critic's
        propagation rate apart from the prior's
    :param subgoal_source: subgoals of the imitation term: ``"planned"`` (sampled from pi^h) or ``"oracle"``
        (``subgoal_oracle``)
    :param subgoal_oracle: callable ``(observations: dict[str, np.ndarray], desired_goal: np.ndarray) -> np.ndarray``
        returning one subgoal state ``[observation, achieved_goal]`` per row (batch, state_dim) or k of them
        (batch, k, state_dim), for ``"oracle"``; None takes the training env's ``oracle`` attribute (the sb3_ve maze
        envs have one). Vector envs only (with image goals subgoals are encoder latents)
    """

    kl_estimator: str = "forward_analytic"
    prior_tau: float | None = None
    subgoal_source: str = "planned"
    subgoal_oracle: SubgoalOracle | None = None

    def __post_init__(self) -> None:
        if self.kl_estimator not in KL_ESTIMATORS:
            raise ValueError(f"kl_estimator must be one of {KL_ESTIMATORS}, got {self.kl_estimator!r}.")
        if self.subgoal_source not in SUBGOAL_SOURCES:
            raise ValueError(f"subgoal_source must be one of {SUBGOAL_SOURCES}, got {self.subgoal_source!r}.")
        if self.prior_tau is not None and not 0.0 <= self.prior_tau <= 1.0:
            raise ValueError(
                f"prior_tau (the prior's polyak coefficient) must be in [0, 1] or None (= tau), got {self.prior_tau}."
            )
        if self.subgoal_oracle is not None and not callable(self.subgoal_oracle):
            raise TypeError(
                "subgoal_oracle must be a callable (observations, desired_goal) -> subgoal states, got "
                f"{self.subgoal_oracle!r}."
            )


def env_oracle(env: VecEnv | None) -> SubgoalOracle:
    """
    The training env's oracle (``env.unwrapped.oracle``, as the sb3-ve maze envs have), for ``subgoal_source="oracle"``.

    :param env: the training env (None: no env)
    :raises ValueError: if there is no env or it has no callable ``oracle``
    """
    oracles = []
    if env is not None:
        try:
            oracles = env.get_attr("oracle")
        except AttributeError:
            oracles = []
    if not oracles or not callable(oracles[0]):
        raise ValueError(
            "subgoal_source='oracle' needs imitation_kwargs=dict(subgoal_oracle=callable(observations, desired_goal) -> "
            "subgoal states), or a training env with an `oracle` attribute (the sb3_ve maze envs have one, e.g. "
            "sb3_ve/PointMaze-U-v0)."
        )
    return oracles[0]


class SubgoalImitation:
    """
    The imitation term of Eq. 9 without its coefficient alpha: its subgoals, the prior's parameters, the estimate.

    Owned by :class:`~sb3_ve.vesac.vesac.VESAC` (``model.imitation``), which adds ``imitation_coef`` times
    :meth:`kl` to SAC's actor loss.

    :param policy: the VESAC policy: its ``actor_target`` is the prior, its ``subgoal_net`` pi^h
    :param config: the imitation's switches (an oracle already resolved for ``subgoal_source="oracle"``)
    :param n_subgoal_samples: subgoal sequences drawn from pi^h per row (App. G: 10)
    """

    def __init__(self, policy: VESACPolicy, config: ImitationConfig, n_subgoal_samples: int):
        self.policy = policy
        self.config = config
        self.n_subgoal_samples = n_subgoal_samples

    @th.no_grad()
    def subgoals(self, obs: dict[str, th.Tensor], subgoal_mean: th.Tensor, subgoal_log_std: th.Tensor) -> th.Tensor:
        """
        Subgoals of the term, (B, n, k, state_dim): n = ``n_subgoal_samples`` samples of pi^h with location
        ``subgoal_mean`` and log-scale ``subgoal_log_std`` (B, k, state_dim), or n = 1 sequence of the oracle at ``obs``.
        """
        if self.config.subgoal_source == "planned":
            distribution = self.policy.subgoal_net.make_distribution(subgoal_mean, subgoal_log_std)
            return distribution.sample((self.n_subgoal_samples,)).transpose(0, 1)  # (B, n, k, S)
        oracle_fn = self.config.subgoal_oracle
        assert oracle_fn is not None, "VESAC resolves the env's oracle at set-up"
        batch, n_subgoals = subgoal_mean.shape[0], self.policy.n_subgoals
        numpy_obs = {key: value.cpu().numpy() for key, value in obs.items()}
        oracle = np.asarray(oracle_fn(numpy_obs, numpy_obs["desired_goal"]), dtype=np.float32)
        oracle = oracle.reshape(batch, 1, -1, subgoal_mean.shape[-1])
        if oracle.shape[2] != n_subgoals:
            raise ValueError(f"subgoal_oracle returned {oracle.shape[2]} subgoals per row, expected n_subgoals={n_subgoals}.")
        return th.as_tensor(oracle, device=self.policy.device)

    def prior_params(self, task: TaskRepresentation, subgoals: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        Pre-tanh mean and log-std of pi_prior(. | s, sg) for every subgoal, (B, n * k, action_dim) each, no gradient.

        The prior (the target actor) is evaluated for all B * n * k (state, subgoal) pairs in one pass, on the tasks
        (z_s, goal_of_state(sg_i)).

        :param task: representations (z_s, z_g) of the batch
        :param subgoals: (B, n, k, state_dim) subgoals
        """
        batch, n, k, state_dim = subgoals.shape
        repeat = n * k
        prior_tasks = TaskRepresentation(
            task.state.repeat_interleave(repeat, dim=0), self.policy.goal_of_state(subgoals.reshape(batch * repeat, state_dim))
        )
        with th.no_grad():
            mean_prior, log_std_prior, _ = self.policy.actor_target.get_action_dist_params(prior_tasks)  # type: ignore[arg-type]
        return mean_prior.view(batch, repeat, -1), log_std_prior.view(batch, repeat, -1)

    def kl(
        self,
        task: TaskRepresentation,
        subgoals: th.Tensor,
        mean_pi: th.Tensor,
        log_std_pi: th.Tensor,
        gaussian_actions: th.Tensor,
    ) -> th.Tensor:
        """
        The imitation term of Eq. 9 without alpha, a scalar, by ``kl_estimator``:

        * ``"forward_analytic"``: (1 / k) sum_i KL(pi_prior(.|s, sg_i) || pi(.|s, g)), averaged over the subgoal
          samples and the batch, exact per subgoal (:func:`gaussian_kl`);
        * ``"reverse_mixture"``: RIS's log pi(u | s, g) - log((1/n) sum_j pi_prior(u | s, sg_j) + eps), averaged over
          the batch, at the reparameterised pre-tanh sample u of SAC's actor loss; its expectation over u ~ pi is the
          reverse KL(pi(.|s, g) || mixture of the n * k priors) (up to eps), :func:`reverse_mixture_kl`. Densities
          are pre-tanh, since tanh is the same bijection on both sides.

        :param task: representations (z_s, z_g) of the batch
        :param subgoals: (B, n, k, state_dim) subgoals, without gradient
        :param mean_pi: pre-tanh mean of pi(.|s, g), (B, action_dim), with gradient
        :param log_std_pi: its log-std, with gradient
        :param gaussian_actions: the pre-tanh actions u (B, action_dim) sampled from pi with the reparameterisation
            trick (used by ``"reverse_mixture"``)
        """
        mean_prior, log_std_prior = self.prior_params(task, subgoals)
        if self.config.kl_estimator == "forward_analytic":
            # (B, n * k): the mean over the n samples and the k subgoals is (1/k) sum_i E[KL]
            return gaussian_kl(mean_prior, log_std_prior, mean_pi[:, None], log_std_pi[:, None]).mean()
        return reverse_mixture_kl(mean_pi, log_std_pi, gaussian_actions, mean_prior, log_std_prior).mean()
