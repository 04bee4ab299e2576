"""
VESAC: Soft Actor-Critic with Virtual Experiences (paper §4, Algorithm 1).

SB3's SAC plus the paper's three parts: virtual goals with a task-density curriculum (the
:class:`~sb3_ve.buffers.VirtualExperienceReplayBuffer`), the subgoal planner pi^h
(:mod:`sb3_ve.vesac.planner`) and the subgoal-conditioned imitation term (:mod:`sb3_ve.vesac.imitation`).
One gradient step of :meth:`VESAC.train`, readable top to bottom:

1. sample a batch of real / actual-goal / virtual-goal rows from the buffer (§4.1, Eq. 5);
2. critic update: SAC's, unchanged (Eq. 2);
3. subgoal network update, self-supervised and AWR-style (§4.2, Eq. 6-8);
4. actor update: SAC's loss + (alpha / k) sum_i KL(pi_prior(.|s, sg_i) || pi(.|s, g)) (Eq. 9);
5. polyak updates of the target critics and of the target actor (the prior policy).
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import io
import math
import pathlib
from collections.abc import Iterable, Mapping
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
    VirtualExperienceReplayBuffer,
    build_replay_buffer_without_env,
    env_compute_reward,
    reward_goal_keys,
)
from sb3_ve.utils import warn_if_slow_torch_threads
from sb3_ve.vesac.extractors import ImageGoalExtractor
from sb3_ve.vesac.imitation import ImitationConfig, SubgoalImitation, env_oracle
from sb3_ve.vesac.planner import PlannerConfig, SubgoalPlanner, config_from_kwargs
from sb3_ve.vesac.policies import MlpPolicy, MultiInputPolicy, SubgoalNetwork, VESACPolicy

SelfVESAC = TypeVar("SelfVESAC", bound="VESAC")

#: VESAC arguments of sb3-ve 0.1 that moved into a keyword dict, with the dict that takes them now
MOVED_PARAMETERS: dict[str, str] = {
    **dict.fromkeys(("n_subgoals", "subgoal_learning_rate", "subgoal_distribution", "subgoal_net_arch"), "policy_kwargs"),
    **dict.fromkeys((field.name for field in dataclasses.fields(PlannerConfig)), "planner_kwargs"),
    **dict.fromkeys((field.name for field in dataclasses.fields(ImitationConfig)), "imitation_kwargs"),
}
#: VESAC arguments of sb3-ve 0.1 that are gone, with what replaces them
REMOVED_PARAMETERS: dict[str, str] = {
    "prior": "the prior of Eq. 9 is always the soft-updated target actor (prior='target'); its rate is "
    "imitation_kwargs=dict(prior_tau=...)",
}


def nest_moved_parameters(hyperparams: Mapping[str, Any]) -> dict[str, Any]:
    """
    Hyperparameters in sb3-ve 0.1's spelling (e.g. a committed run's record) in today's: each of
    :data:`MOVED_PARAMETERS` moved into its keyword dict, whose other keys are kept.

    :param hyperparams: VESAC's keyword arguments (or an RL Zoo entry), old or new spelling
    :return: a new dict in today's spelling
    """
    nested = dict(hyperparams)
    for name, target in MOVED_PARAMETERS.items():
        if name in nested:
            nested[target] = {**(nested.get(target) or {}), name: nested.pop(name)}
    return nested


def removed_argument_message(name: str, value: Any) -> str | None:
    """
    Why VESAC refuses ``name=value``, naming its new spelling, if it is one of sb3-ve 0.1's moved or removed
    arguments (:data:`MOVED_PARAMETERS`, :data:`REMOVED_PARAMETERS`); None for any other name.
    """
    if name in MOVED_PARAMETERS:
        return f"VESAC({name}=...) was removed in sb3-ve 0.2: pass {MOVED_PARAMETERS[name]}=dict({name}={value!r})."
    if name in REMOVED_PARAMETERS:
        return f"VESAC({name}=...) was removed in sb3-ve 0.2: {REMOVED_PARAMETERS[name]}."
    return None


def _check_removed_parameters(removed: Mapping[str, Any], valid: Iterable[str]) -> None:
    """Refuse keyword arguments VESAC does not take, naming the new spelling of a moved one, else the nearest name."""
    for name, value in removed.items():
        message = removed_argument_message(name, value)
        if message is not None:
            raise TypeError(message)
        close = difflib.get_close_matches(name, [key for key in valid if key not in ("self", "removed")], n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise TypeError(f"VESAC got an unexpected keyword argument {name!r}.{hint}")


def soft_update(params: Iterable[th.Tensor], target_params: Iterable[th.Tensor], tau: float) -> None:
    """
    Polyak (soft) update ``target <- (1 - tau) * target + tau * param``: SB3's ``polyak_update`` as one
    fused ``lerp`` over all tensors (torch's multi-tensor kernel, as in ``torch.optim.swa_utils``' EMA)
    instead of two kernels per tensor, the same update up to float rounding.

    :param params: the online parameters
    :param target_params: the target parameters, updated in place (same order and shapes)
    :param tau: the soft update coefficient, in [0, 1]
    """
    params, target_params = list(params), list(target_params)
    if len(params) != len(target_params):
        raise ValueError(f"soft_update got {len(params)} parameters and {len(target_params)} target parameters.")
    with th.no_grad():
        th._foreach_lerp_(target_params, params, tau)


#: the ``train/`` logger keys of :meth:`VESAC.train` (a key is recorded when its value was computed)
LOG_KEYS = (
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


def _check_sizes(**sizes: Any) -> None:
    """Refuse sizes and counts that SB3 would only trip over later (``batch_size=0`` fails inside numpy or torch)."""
    minimum = {"learning_starts": 0}
    for name, value in sizes.items():
        if name == "train_freq":
            frequency = value[0] if isinstance(value, tuple | list) else value
            if not isinstance(frequency, int | np.integer) or frequency < 1:
                raise ValueError(f"train_freq must be an int >= 1 or a tuple (n >= 1, 'step' or 'episode'), got {value!r}.")
        elif name == "gradient_steps":
            if value != -1 and value < 1:
                raise ValueError(f"gradient_steps must be >= 1, or -1 (as many as env steps), got {value}.")
        elif value < minimum.get(name, 1):
            raise ValueError(f"{name} must be >= {minimum.get(name, 1)}, got {value}.")


class VESAC(SAC):
    """
    Soft Actor-Critic with Virtual Experiences: virtual goals with a task-density curriculum
    (in the replay buffer), self-supervised subgoal planning and subgoal-conditioned imitation.

    Paper: "Goal-Conditioned Reinforcement Learning with Virtual Experiences" (VE).
    Defaults are the paper's (Table 1, AntMaze column) unless noted. The subgoal network's settings
    (k = ``n_subgoals``, ``subgoal_net_arch``, ``subgoal_learning_rate``, ``subgoal_distribution``) are
    ``policy_kwargs`` of :class:`~sb3_ve.vesac.policies.VESACPolicy`; the planner's design switches are
    ``planner_kwargs`` (:class:`~sb3_ve.vesac.planner.PlannerConfig`), the imitation's ``imitation_kwargs``
    (:class:`~sb3_ve.vesac.imitation.ImitationConfig`).

    :param policy: The policy model to use ("MultiInputPolicy" or "MlpPolicy": both are
        :class:`~sb3_ve.vesac.policies.VESACPolicy`)
    :param env: The environment to learn from: a goal-conditioned env whose rewards are -1 per
        step until the goal and 0 at the goal (paper §3.1), see ``value_bounds``
    :param learning_rate: Actor and critic learning rate (paper: 1e-3)
    :param buffer_size: Size of the replay buffer (paper: 1e6)
    :param learning_starts: Random-action steps before learning (authors' code: 10k)
    :param batch_size: Minibatch size (paper: 2048 for AntMaze; scale it down on a CPU)
    :param tau: Polyak coefficient of the target critics, and of the target actor (the prior) unless
        ``imitation_kwargs`` gives ``prior_tau`` (paper: 5e-3 for both)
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
    :param subgoal_p_norm: p of the distance d = ||v(s, {sg}_k, g)||_p (Eq. 7; paper: inf; 1, 2, inf)
    :param subgoal_temperature: lambda of the AWR weights (Eq. 8); None takes the default of
        ``planner_kwargs``' ``subgoal_weighting`` (:data:`~sb3_ve.vesac.planner.DEFAULT_SUBGOAL_TEMPERATURES`:
        1 for "normalized", 0.1 for "softmax")
    :param n_subgoal_samples: subgoal sequences drawn from pi^h per row for the KL term (App. G: 10).
        The analytic KL is exact per subgoal, so fewer samples only raise the variance of the average
        over pi^h while saving the prior's pass over n x B rows, see the docs' Method page
    :param value_bounds: (v_min, v_max) clamp of V(s, g) = min_i Q_i(s, tanh(mu(s, g)), g) when
        used as a distance ``v_max - V``. None checks that the env follows the -1/0 reward
        convention and uses (-1 / (1 - gamma), 0), so that the distance is ``|V|``. For another sparse
        convention give the bounds of V, e.g. (0, 1 / (1 - gamma)) for rewards 1 at the goal, 0 elsewhere
    :param planner_kwargs: the subgoal planner's switches, the fields of
        :class:`~sb3_ve.vesac.planner.PlannerConfig` (``subgoal_candidates``, ``n_subgoal_candidates``,
        ``subgoal_batch_size``, ``subgoal_train_freq``, ``subgoal_weighting``, ``subgoal_baseline``,
        ``subgoal_objective``); None: the defaults
    :param imitation_kwargs: the imitation term's switches, the fields of
        :class:`~sb3_ve.vesac.imitation.ImitationConfig` (``kl_estimator``, ``prior_tau``, ``subgoal_source``,
        ``subgoal_oracle``); None: the paper's
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation, among them those of
        the subgoal network pi^h: ``n_subgoals`` (k of Eq. 6; paper: 1, k in {1, 2} studied),
        ``subgoal_net_arch`` (paper: [256, 256]), ``subgoal_learning_rate`` (paper: 1e-4) and
        ``subgoal_distribution`` ("gaussian" or "laplace", the authors' and RIS's), see
        :class:`~sb3_ve.vesac.policies.VESACPolicy`
    :param verbose: Verbosity level
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    :param removed: VESAC's arguments of sb3-ve 0.1 that moved (:data:`MOVED_PARAMETERS`) or went
        (:data:`REMOVED_PARAMETERS`): each raises a TypeError naming its new spelling
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {  # type: ignore[assignment]
        "MlpPolicy": MlpPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    #: the constructor's ``**removed`` only refuses names: this explains each (RL Zoo's checks read it)
    removed_argument_message = staticmethod(removed_argument_message)
    policy: VESACPolicy
    replay_buffer: VirtualExperienceReplayBuffer  # type: ignore[assignment]
    subgoal_net: SubgoalNetwork
    #: the training of pi^h (Eq. 6-8), built with the policy
    planner: SubgoalPlanner
    #: the imitation term of Eq. 9, built with the policy
    imitation: SubgoalImitation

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
        subgoal_p_norm: float = math.inf,
        subgoal_temperature: float | None = None,
        n_subgoal_samples: int = 2,
        value_bounds: tuple[float, float] | None = None,
        planner_kwargs: dict[str, Any] | None = None,
        imitation_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        **removed: Any,
    ):
        _check_removed_parameters(removed, inspect.signature(VESAC.__init__).parameters)
        if replay_buffer_class is None:
            replay_buffer_class = VirtualExperienceReplayBuffer
        if not (isinstance(replay_buffer_class, type) and issubclass(replay_buffer_class, VirtualExperienceReplayBuffer)):
            raise TypeError(
                f"VESAC needs replay_buffer_class=VirtualExperienceReplayBuffer (it samples candidate subgoal states from "
                f"the buffer), got {replay_buffer_class}. For HER-only relabeling pass replay_buffer_kwargs="
                "dict(virtual_fraction=0.0)."
            )
        _check_sizes(
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            gradient_steps=gradient_steps,
            train_freq=train_freq,
            n_steps=n_steps,
            target_update_interval=target_update_interval,
            stats_window_size=stats_window_size,
            n_subgoal_samples=n_subgoal_samples,
        )
        if not 0.0 <= tau <= 1.0 or not 0.0 <= gamma <= 1.0:
            raise ValueError(f"tau and gamma must be in [0, 1], got tau={tau}, gamma={gamma}.")
        if value_bounds is None and gamma == 1.0:
            raise ValueError("gamma=1 leaves |V| unbounded: give value_bounds=(v_min, v_max), or gamma < 1.")
        self.planner_config = config_from_kwargs(PlannerConfig, planner_kwargs, "planner_kwargs")
        self.imitation_config = config_from_kwargs(ImitationConfig, imitation_kwargs, "imitation_kwargs")
        if subgoal_temperature is None:
            subgoal_temperature = self.planner_config.default_temperature()
        if subgoal_p_norm < 1:
            raise ValueError(f"subgoal_p_norm must be >= 1 (paper: 1, 2 or inf), got {subgoal_p_norm}.")
        if imitation_coef < 0 or subgoal_temperature <= 0:
            raise ValueError("imitation_coef must be >= 0 and subgoal_temperature > 0.")
        if value_bounds is not None and not value_bounds[0] < value_bounds[1]:
            raise ValueError(f"value_bounds must be (v_min, v_max) with v_min < v_max, got {value_bounds}.")
        if use_sde:
            raise ValueError("VESAC's KL term (Eq. 9) needs diagonal Gaussian actors: gSDE (use_sde=True) is not supported.")

        self.imitation_coef = imitation_coef
        self.subgoal_p_norm = float(subgoal_p_norm)
        self.subgoal_temperature = float(subgoal_temperature)
        self.n_subgoal_samples = n_subgoal_samples
        self.value_bounds = value_bounds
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

    @property
    def n_subgoals(self) -> int:
        """k, the number of subgoals of a sequence (Eq. 6): the policy's ``n_subgoals`` (``policy_kwargs``)."""
        return self.policy.n_subgoals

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
        if self.imitation_config.subgoal_source == "oracle":
            if isinstance(self.policy.task_extractor, ImageGoalExtractor):
                raise ValueError(
                    "subgoal_source='oracle' gives subgoal state vectors, but with image goals subgoals are latents of "
                    "the encoder: use imitation_kwargs=dict(subgoal_source='planned') for image-goal envs."
                )
            if self.imitation_config.subgoal_oracle is None:
                self.imitation_config = dataclasses.replace(self.imitation_config, subgoal_oracle=env_oracle(self.env))
        if self.env is not None and self.value_bounds is None:
            self._check_reward_convention(self.env)
        self._v_min, self._v_max = self.value_bounds if self.value_bounds is not None else (-1.0 / (1.0 - self.gamma), 0.0)
        self.planner = SubgoalPlanner(
            self.policy, self.planner_config, self.subgoal_p_norm, self.subgoal_temperature, (self._v_min, self._v_max)
        )
        self.imitation = SubgoalImitation(self.policy, self.imitation_config, self.n_subgoal_samples)

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        super().set_env(env, force_reset=force_reset)
        if self.value_bounds is None:
            self._check_reward_convention(self.env)  # type: ignore[arg-type]
        if self.replay_buffer is not None and self.replay_buffer.env is None:
            self.replay_buffer.set_env(self.env)  # type: ignore[arg-type]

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

        logs: dict[str, list[float]] = {key: [] for key in LOG_KEYS}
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

            # --- 3. Subgoal network pi^h (self-supervised subgoal planning, Eq. 6-8), on `subgoal_batch_size` rows of
            # the batch, every `subgoal_train_freq`-th gradient step (planner.py). The KL term below uses pi^h's
            # subgoals for every row, from the network before this update.
            if self.planner.trains_on(self._n_updates + gradient_step):
                subgoal_mean, subgoal_log_std = self.subgoal_net(task)
                plan_mean, plan_log_std = subgoal_mean.detach(), subgoal_log_std.detach()
                subgoal_loss, subgoal_stats = self.planner.loss(
                    task, subgoal_mean, subgoal_log_std, sources, self.replay_buffer, self._vec_normalize_env
                )
                if subgoal_loss.requires_grad:  # a hindsight loss without any actual row has nothing to train on
                    self.subgoal_net.optimizer.zero_grad()
                    subgoal_loss.backward()
                    self.subgoal_net.optimizer.step()
                logs["subgoal_loss"].append(subgoal_loss.item())
                for key, value in subgoal_stats.items():
                    logs[f"subgoal_{key}"].append(value)
            else:
                with th.no_grad():
                    plan_mean, plan_log_std = self.subgoal_net(task)

            # --- 4. Actor (policy improvement with subgoal-conditioned imitation, Eq. 9; imitation.py)
            min_q_pi = th.min(th.cat(self.critic(task, actions_pi), dim=1), dim=1, keepdim=True)[0]
            actor_loss = (ent_coef * log_prob - min_q_pi).mean()
            if self.imitation_coef > 0:
                subgoals = self.imitation.subgoals(obs, plan_mean, plan_log_std)
                kl = self.imitation.kl(task, subgoals, mean_pi, log_std_pi, gaussian_actions_pi)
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
                prior_tau = self.tau if self.imitation_config.prior_tau is None else self.imitation_config.prior_tau
                soft_update(self.actor.parameters(), self.actor_target.parameters(), prior_tau)

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key, values in logs.items():
            if values:
                self.logger.record(f"train/{key}", float(np.mean(values)))
        self.replay_buffer.log_stats(self.logger)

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
        # the planner and the imitation term hold the policy: rebuilt from their configs by _setup_model
        return [*super()._excluded_save_params(), "actor_target", "subgoal_net", "planner", "imitation"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "subgoal_net.optimizer"], variables
