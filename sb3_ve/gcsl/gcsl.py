"""
GCSL: goal-conditioned supervised learning (Ghosh et al., 2021, "Learning to Reach Goals via Iterated
Supervised Learning"), a baseline of the VE paper.

Iterated hindsight behaviour cloning: collect episodes with the current policy, relabel every stored
step with a goal it went on to achieve, and maximise the likelihood of the action it took,

    max_pi  E_{(s_t, a_t), h ~ U{1, ..., T - t}} [ log pi(a_t | s_t, g = achieved_goal(s_{t+h})) ],

on all data collected so far. There is no critic, no reward and no discount. One gradient step of
:meth:`GCSL.train`, readable top to bottom:

1. sample a batch from the goal-relabeling buffer: every row's desired goal is the achieved goal of a
   uniformly drawn later step t + h (h >= 1) of its own episode;
2. log pi(a_t | s_t, g) of the stored actions (tanh-squashed Gaussian or categorical);
3. a gradient step on the negative log-likelihood.
"""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.her.goal_selection_strategy import GoalSelectionStrategy
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer
from stable_baselines3.sac.policies import Actor

from sb3_ve.buffers import VirtualExperienceReplayBuffer, build_replay_buffer_without_env
from sb3_ve.gcsl.policies import CategoricalActor, GCSLPolicy, MultiInputPolicy

SelfGCSL = TypeVar("SelfGCSL", bound="GCSL")

#: how GCSL acts while collecting data after ``learning_starts``
EXPLORATIONS = ("sample", "greedy")
#: goal-selection strategies that relabel a step with a goal achieved *after* it (hindsight-correct for GCSL)
HINDSIGHT_STRATEGIES = (GoalSelectionStrategy.FUTURE, GoalSelectionStrategy.FINAL)
#: replay_buffer_kwargs GCSL uses with the VE buffer unless given: every row relabeled with a future goal
DEFAULT_VE_BUFFER_KWARGS: dict[str, Any] = dict(virtual_fraction=0.0, actual_fraction=1.0, goal_selection_strategy="future")


def _is_integer(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def check_sizes(
    learning_rate: float | Schedule,
    buffer_size: int,
    learning_starts: int,
    batch_size: int,
    train_freq: int | tuple[int, str],
    gradient_steps: int,
    stats_window_size: int,
) -> None:
    """
    Refuse sizes with which GCSL would not train, or would fail later inside SB3, with an error naming the fix.

    :param learning_rate: a number > 0, or a schedule (a callable)
    :param buffer_size: transitions the buffer holds: an integer >= 1
    :param learning_starts: random-action steps before learning: a number >= 0
    :param batch_size: rows of a gradient step: an integer >= 1
    :param train_freq: ``n`` or ``(n, "step" | "episode")``, with an integer ``n >= 1``
    :param gradient_steps: gradient steps per update: an integer >= 1, or -1 (as many as env steps collected)
    :param stats_window_size: episodes of the rollout statistics: an integer >= 1
    """
    if not callable(learning_rate) and not (isinstance(learning_rate, (int, float)) and learning_rate > 0):
        raise ValueError(f"learning_rate must be a number > 0 or a schedule, got {learning_rate!r}.")
    for name, value in (("buffer_size", buffer_size), ("batch_size", batch_size), ("stats_window_size", stats_window_size)):
        if not (_is_integer(value) and value >= 1):
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}.")
    if not (isinstance(learning_starts, (int, float, np.number)) and learning_starts >= 0):
        raise ValueError(f"learning_starts must be >= 0 (random-action steps before learning), got {learning_starts!r}.")
    if not (_is_integer(gradient_steps) and (gradient_steps >= 1 or gradient_steps == -1)):
        raise ValueError(
            f"gradient_steps must be an integer >= 1, or -1 (as many as env steps collected), got {gradient_steps!r} "
            "(0 would never train)."
        )
    frequency: Any = train_freq
    if isinstance(train_freq, (tuple, list)):
        units = ("step", "episode")
        if len(train_freq) != 2 or getattr(train_freq[1], "value", train_freq[1]) not in units:
            raise ValueError(f'train_freq must be n or (n, "step" | "episode"), got {train_freq!r}.')
        frequency = train_freq[0]
    if not (_is_integer(frequency) and frequency >= 1):
        raise ValueError(f"train_freq must update every n >= 1 steps or episodes (an integer), got {train_freq!r}.")


class GCSL(OffPolicyAlgorithm):
    """
    Goal-conditioned supervised learning (GCSL): iterated hindsight behaviour cloning, without a critic.

    Paper: Ghosh et al., 2021, "Learning to Reach Goals via Iterated Supervised Learning" (ICLR).
    Defaults are the authors' code (``gcsl/algo/variants.py``) unless noted.

    **Relabeling.** The default buffer is :class:`~sb3_ve.buffers.VirtualExperienceReplayBuffer` with
    ``virtual_fraction=0``, ``actual_fraction=1`` and ``goal_selection_strategy="future"``
    (:data:`DEFAULT_VE_BUFFER_KWARGS`): *every* row is relabeled. SB3's "future" strategy (the VE
    buffer draws the same way) picks a step i uniformly in [t, T) of the row's episode and uses the
    ``next_observation["achieved_goal"]`` of step i, i.e. the goal achieved at step t + h with h
    uniform in {1, ..., T - t}: GCSL's relabeling (the authors' buffer draws a pair t < t' of
    stored steps instead; the Method page lists the difference). Any
    :class:`~stable_baselines3.her.HerReplayBuffer` (or subclass) is accepted, with the strategies
    "future" or "final" (h = T - t); "episode" may draw past goals (h <= 0), which are
    not demonstrations of reaching them, and is refused. A buffer with a **real (original-goal)
    share** (HerReplayBuffer keeps ``1 / (n_sampled_goal + 1)`` of the rows, the VE buffer
    ``1 - actual_fraction - virtual_fraction``) makes GCSL also clone the exploration policy's
    actions for the goals it was commanded, which it mostly did *not* reach: these rows are not
    hindsight demonstrations and bias the policy toward its own behaviour. **Virtual goals**
    (``virtual_fraction > 0``, goals of other episodes) are not achieved by the row's episode
    either: GCSL + virtual goals is an experiment, not GCSL.

    **Policy.** Box actions: a diagonal Gaussian squashed by tanh (SB3's SAC ``Actor``): the
    policy's samples stay inside the bounds, so the buffer stores exactly the sampled action and
    the likelihood is that of the policy's own distribution (an unsquashed Gaussian would be clipped
    at the bounds, and its density cannot represent the mass that clipping puts there, where bang-bang
    actions are). The stored actions are clipped to ±(1 - ``action_clip_eps``) before atanh.
    The paper discretises continuous actions (3 bins per dimension, a categorical, in the authors'
    code); this implementation keeps them continuous. Discrete actions: a categorical (the paper's
    policy class).

    **Exploration** (``exploration``): "sample" (default) collects data with samples of the current
    stochastic policy, as in the paper's algorithm; "greedy" acts with its mode, as the authors'
    released code does after its random-action phase (``expl_noise=0``); ``action_noise`` adds to
    either. ``learning_starts`` steps of uniformly random actions come first (authors' code:
    ``explore_timesteps``). :meth:`predict` with ``deterministic=True`` (the goal evaluation) gives the mode.

    **Horizon.** The policy is not conditioned on the remaining horizon: the paper's default GCSL
    and the authors' code (``max_horizon=None``) use a time-invariant policy pi(a | s, g); the
    horizon-conditioned pi(a | s, g, h) is an ablation of the paper, not implemented here.

    Logs ``train/gcsl_loss`` (the negative log-likelihood), ``train/n_updates``, and
    ``train/policy_std`` (mean pre-tanh std, Box actions) or ``train/entropy`` (Discrete actions).

    :param policy: the policy ("MultiInputPolicy": :class:`~sb3_ve.gcsl.policies.GCSLPolicy`)
    :param env: the environment to learn from: goal-conditioned dict observations with
        ``achieved_goal`` and ``desired_goal``, and a vectorised ``compute_reward`` (the buffer calls
        it; GCSL's loss does not use rewards)
    :param learning_rate: Adam learning rate (authors' code: 5e-4)
    :param buffer_size: size of the replay buffer in transitions (authors' code: 20,000 episodes of 50
        steps = 1e6); GCSL trains on all data collected so far
    :param learning_starts: steps of uniformly random actions before the policy acts and learns
        (authors' code: 10,000 random-action steps; their updates start after 1,000)
    :param batch_size: minibatch size (authors' code: 256)
    :param train_freq: update the policy every ``train_freq`` steps, or ``(n, "episode")`` every n
        episodes. The default, one gradient step per env step, keeps the authors' ratio of updates to
        data; their schedule, an update after each episode, is ``train_freq=(1, "episode")`` with
        ``gradient_steps=-1`` (one env only, and ``learn(n)`` then finishes the episode it is in)
    :param gradient_steps: gradient steps per update (-1: as many as env steps collected)
    :param action_noise: action noise added to the exploration actions (None: the policy's own
        stochasticity)
    :param replay_buffer_class: a HerReplayBuffer-type buffer (None: the VE buffer with
        :data:`DEFAULT_VE_BUFFER_KWARGS`), see "Relabeling" above
    :param replay_buffer_kwargs: keyword arguments of the buffer. For a VirtualExperienceReplayBuffer
        without ``virtual_fraction`` and ``actual_fraction`` both are set to GCSL's 0 and 1;
        ``goal_selection_strategy`` defaults to "future"
    :param exploration: "sample" (the paper) or "greedy" (the authors' code), see above
    :param action_clip_eps: Box actions are clipped to ±(1 - eps) before atanh in the
        log-likelihood (our choice: a saturated, bang-bang action gets the finite pre-tanh target
        atanh(1 - 1e-4) = 4.95, so the policy's mean need not grow without bound to fit it, and
        float32 resolves 1 - a to 1e-3 there)
    :param stats_window_size: window size of the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: arguments of the policy (``net_arch``, ``activation_fn``, ...)
    :param verbose: verbosity level
    :param seed: seed of the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MultiInputPolicy": MultiInputPolicy}  # type: ignore[assignment]
    policy: GCSLPolicy
    actor: Actor | CategoricalActor
    replay_buffer: HerReplayBuffer  # type: ignore[assignment]

    def __init__(
        self,
        policy: str | type[GCSLPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 5e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 10_000,
        batch_size: int = 256,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        exploration: str = "sample",
        action_clip_eps: float = 1e-4,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if replay_buffer_class is None:
            replay_buffer_class = VirtualExperienceReplayBuffer
        if not (isinstance(replay_buffer_class, type) and issubclass(replay_buffer_class, HerReplayBuffer)):
            raise TypeError(
                f"GCSL needs a goal-relabeling buffer (HerReplayBuffer or a subclass such as sb3_ve's "
                f"VirtualExperienceReplayBuffer), got {replay_buffer_class}: without hindsight goals it would only clone "
                "its exploration actions. Leave replay_buffer_class unset for GCSL's default."
            )
        replay_buffer_kwargs = dict(replay_buffer_kwargs or {})
        if issubclass(replay_buffer_class, VirtualExperienceReplayBuffer) and not (
            {"virtual_fraction", "actual_fraction"} & set(replay_buffer_kwargs)
        ):
            replay_buffer_kwargs.update(virtual_fraction=0.0, actual_fraction=1.0)
        replay_buffer_kwargs.setdefault("goal_selection_strategy", DEFAULT_VE_BUFFER_KWARGS["goal_selection_strategy"])
        if exploration not in EXPLORATIONS:
            raise ValueError(f"exploration must be one of {EXPLORATIONS}, got {exploration!r}.")
        if not 0.0 < action_clip_eps < 1.0:
            raise ValueError(f"action_clip_eps must be in (0, 1), got {action_clip_eps}.")
        check_sizes(
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            stats_window_size=stats_window_size,
        )
        self.exploration = exploration
        self.action_clip_eps = float(action_clip_eps)

        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            support_multi_env=True,
            sde_support=False,
            supported_action_spaces=(spaces.Box, spaces.Discrete),
        )
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ set-up
    def _setup_model(self) -> None:
        if self.env is None and self.replay_buffer is None:
            build_replay_buffer_without_env(self)  # GCSL.load(path) without an env
        super()._setup_model()
        strategy = self.replay_buffer.goal_selection_strategy
        if strategy not in HINDSIGHT_STRATEGIES:
            raise ValueError(
                f"GCSL imitates a_t for goals achieved after step t; goal_selection_strategy={strategy.name.lower()!r} "
                "also draws goals achieved before it. Use 'future' (GCSL's relabeling) or 'final'."
            )
        self._create_aliases()

    def _create_aliases(self) -> None:
        self.actor = self.policy.actor

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        super().set_env(env, force_reset=force_reset)
        if self.replay_buffer is not None and self.replay_buffer.env is None:
            self.replay_buffer.set_env(self.env)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ the update
    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        eps = self.action_clip_eps
        losses, spreads = [], []
        for _ in range(gradient_steps):
            # --- 1. Hindsight-relabeled batch: goal g = achieved goal of step t + h of the row's own episode, h >= 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            obs = data.observations

            # --- 2. log pi(a_t | s_t, g) of the stored actions
            if self.policy.continuous:
                assert isinstance(self.actor, Actor)
                mean, log_std, _ = self.actor.get_action_dist_params(obs)
                # a = tanh(u), u ~ N(mean, std): log pi(a) = log N(atanh(a); mean, std) - sum_i log(1 - a_i^2),
                # with log(1 - a^2) = log(1 - a) + log(1 + a) (exact in float32 near |a| = 1)
                actions = data.actions.clamp(-1.0 + eps, 1.0 - eps)
                gaussian = th.distributions.Normal(mean, log_std.exp())
                log_jacobian = (th.log1p(-actions) + th.log1p(actions)).sum(dim=1)
                log_prob = gaussian.log_prob(th.atanh(actions)).sum(dim=1) - log_jacobian
                spreads.append(log_std.exp().mean().item())
            else:
                assert isinstance(self.actor, CategoricalActor)
                categorical = th.distributions.Categorical(logits=self.actor.logits(obs))
                log_prob = categorical.log_prob(data.actions.long().flatten())
                spreads.append(categorical.entropy().mean().item())

            # --- 3. Supervised step: minimise the negative log-likelihood
            loss = -log_prob.mean()
            self.policy.optimizer.zero_grad()
            loss.backward()
            self.policy.optimizer.step()
            losses.append(loss.item())

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if losses:
            self.logger.record("train/gcsl_loss", float(np.mean(losses)))
            self.logger.record("train/policy_std" if self.policy.continuous else "train/entropy", float(np.mean(spreads)))

    # ------------------------------------------------------------------ exploration
    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.exploration == "sample" or self.num_timesteps < learning_starts:
            return super()._sample_action(learning_starts, action_noise, n_envs)
        # "greedy": the policy's mode (the authors' code), rescaled and noised as SB3 does for sampled actions
        assert self._last_obs is not None, "self._last_obs was not set"
        unscaled_action, _ = self.predict(self._last_obs, deterministic=True)
        if isinstance(self.action_space, spaces.Box):
            scaled_action = self.policy.scale_action(unscaled_action)
            if action_noise is not None:
                scaled_action = np.clip(scaled_action + action_noise(), -1, 1)
            return self.policy.unscale_action(scaled_action), scaled_action
        return unscaled_action, unscaled_action

    # ------------------------------------------------------------------ SB3 plumbing
    def learn(
        self: SelfGCSL,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "GCSL",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfGCSL:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "actor"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []
