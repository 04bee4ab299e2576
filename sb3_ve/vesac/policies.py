"""
Policies for VESAC: SAC's actor and critics, a soft-updated target actor (the prior policy of
Eq. 9) and the subgoal network pi^h(s, g) of §4.2.

A *subgoal* is a state representation z_s of the features extractor
(:mod:`sb3_ve.vesac.extractors`): the state vector ``[observation, achieved_goal]`` for vector
envs, the encoder's latent for image-goal envs. Actors and critics take a
:class:`~sb3_ve.vesac.extractors.TaskRepresentation` (z_s, z_g) in place of an observation dict,
which is how VESAC evaluates V(s, sg), V(sg, g) and pi_prior(. | s, sg) with one code path.
"""

from __future__ import annotations

import warnings
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import nn

from sb3_ve.buffers import check_goal_observation_space
from sb3_ve.vesac.extractors import GoalConditionedExtractor, TaskRepresentation, VectorGoalExtractor, default_extractor_class

# log-scale bounds of the subgoal distribution (those of the authors' Laplace scale)
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
#: distributions of pi^h over subgoals: diagonal Gaussian, or the authors' (and RIS's) diagonal Laplace
SUBGOAL_DISTRIBUTIONS = ("gaussian", "laplace")


def check_vector_goal_space(observation_space: spaces.Space) -> spaces.Dict:
    """
    Check that an observation space is goal-conditioned: ``observation``, ``achieved_goal`` and
    ``desired_goal``, either all 1-D vectors or images with paired goal states.

    :param observation_space: the space to check
    :return: the space, typed as a Dict
    :raises TypeError: if it is not such a Dict space
    """
    keys = ("observation", "achieved_goal", "desired_goal")
    if not isinstance(observation_space, spaces.Dict) or any(key not in observation_space.spaces for key in keys):
        raise TypeError(
            f"VESAC needs a goal-conditioned Dict observation space with keys {keys}, got {observation_space}. "
            "Use a gymnasium-robotics GoalEnv (or wrap your env to return such a dict)."
        )
    for key in keys:
        space = observation_space.spaces[key]
        if not isinstance(space, spaces.Box) or len(space.shape) not in (1, 3):
            raise TypeError(f"VESAC needs a 1-D Box (a vector) or a 3-D Box (an image) for '{key}', got {space}.")
    try:
        check_goal_observation_space(observation_space)
    except ValueError as error:
        raise TypeError(str(error)) from error
    return observation_space


def _task_features(
    model: Actor | ContinuousCritic, obs: PyTorchObs | TaskRepresentation, features_extractor: BaseFeaturesExtractor
) -> th.Tensor:
    """Features of an observation dict (SB3's path) or of a task representation (z_s, z_g)."""
    if isinstance(obs, TaskRepresentation):
        assert isinstance(features_extractor, GoalConditionedExtractor)
        return features_extractor.combine(obs.state, obs.goal)
    return features_extractor(preprocess_obs(obs, model.observation_space, model.normalize_images))


class VEActor(Actor):
    """
    SAC's actor that also takes a :class:`~sb3_ve.vesac.extractors.TaskRepresentation`.

    :param detach_features: stop the gradient of the actor's losses into the features extractor
        (App. G: the shared image encoder is trained through the critic loss only)
    :param kwargs: :class:`stable_baselines3.sac.policies.Actor`'s arguments
    """

    def __init__(self, *args: Any, detach_features: bool = False, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.detach_features = detach_features

    def extract_features(self, obs: PyTorchObs | TaskRepresentation, features_extractor: BaseFeaturesExtractor) -> th.Tensor:  # type: ignore[override]
        features = _task_features(self, obs, features_extractor)
        return features.detach() if self.detach_features else features


class VECritic(ContinuousCritic):
    """
    SAC's twin critics that also take a :class:`~sb3_ve.vesac.extractors.TaskRepresentation`.

    Unlike SB3's critic, a shared features extractor is trained *by the critic* (App. G), not by
    the actor.

    :param kwargs: :class:`stable_baselines3.common.policies.ContinuousCritic`'s arguments
    """

    def extract_features(self, obs: PyTorchObs | TaskRepresentation, features_extractor: BaseFeaturesExtractor) -> th.Tensor:  # type: ignore[override]
        return _task_features(self, obs, features_extractor)

    def forward(self, obs: PyTorchObs | TaskRepresentation, actions: th.Tensor) -> tuple[th.Tensor, ...]:  # type: ignore[override]
        features = self.extract_features(obs, self.features_extractor)
        qvalue_input = th.cat([features, actions], dim=1)
        return tuple(q_net(qvalue_input) for q_net in self.q_networks)


class SubgoalNetwork(nn.Module):
    """
    High-level policy pi^h(s, g) of §4.2: a diagonal Gaussian (or Laplace) over k subgoals, each a
    state representation z_s, given the task representation (z_s, z_g).

    The network outputs a location (the mean) and a log-scale per dimension, clamped to
    [LOG_STD_MIN, LOG_STD_MAX] = [-20, 2] as in the authors' code.

    :param state_dim: size of a state representation (a subgoal)
    :param goal_dim: size of a goal representation
    :param n_subgoals: number of subgoals k of the sequence {sg}_k (Eq. 6)
    :param net_arch: hidden layer sizes (paper: [256, 256])
    :param activation_fn: activation (paper: ReLU)
    :param distribution: ``"gaussian"`` (scale = standard deviation) or ``"laplace"`` (the authors' and
        RIS's; scale = the Laplace scale b)
    """

    optimizer: th.optim.Optimizer

    def __init__(
        self,
        state_dim: int,
        goal_dim: int,
        n_subgoals: int = 1,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        distribution: str = "gaussian",
    ):
        super().__init__()
        if distribution not in SUBGOAL_DISTRIBUTIONS:
            raise ValueError(f"subgoal distribution must be one of {SUBGOAL_DISTRIBUTIONS}, got {distribution!r}.")
        self.distribution_name = distribution
        net_arch = [256, 256] if net_arch is None else net_arch
        self.n_subgoals = n_subgoals
        #: dimension of a subgoal (a state representation)
        self.state_dim = state_dim
        self.goal_dim = goal_dim
        self.latent = nn.Sequential(*create_mlp(state_dim + goal_dim, -1, net_arch, activation_fn))
        last = net_arch[-1] if net_arch else state_dim + goal_dim
        self.mu = nn.Linear(last, n_subgoals * state_dim)
        self.log_std = nn.Linear(last, n_subgoals * state_dim)

    def forward(self, task: TaskRepresentation) -> tuple[th.Tensor, th.Tensor]:
        """
        :param task: representations (z_s, z_g) of the tasks
        :return: mean and log-std, each (batch, k, state_dim)
        """
        x = th.cat([task.state, task.goal], dim=-1).float()
        latent = self.latent(x)
        shape = (x.shape[0], self.n_subgoals, self.state_dim)
        log_std = th.clamp(self.log_std(latent), LOG_STD_MIN, LOG_STD_MAX)
        return self.mu(latent).view(shape), log_std.view(shape)

    def make_distribution(self, mean: th.Tensor, log_std: th.Tensor) -> th.distributions.Distribution:
        """The distribution of pi^h with location ``mean`` and log-scale ``log_std`` (same shapes)."""
        if self.distribution_name == "laplace":
            return th.distributions.Laplace(mean, log_std.exp())
        return th.distributions.Normal(mean, log_std.exp())

    def distribution(self, task: TaskRepresentation) -> th.distributions.Distribution:
        """pi^h(. | s, g) of batch shape (batch, k, state_dim)."""
        return self.make_distribution(*self(task))


class VESACPolicy(SACPolicy):
    """
    SAC policy plus the prior policy (target actor) and the subgoal network of VE.

    The features extractor must be a
    :class:`~sb3_ve.vesac.extractors.GoalConditionedExtractor` (its goal part is swapped for
    subgoals). The default is chosen from the observation space:
    :class:`~sb3_ve.vesac.extractors.VectorGoalExtractor` for vector goals,
    :class:`~sb3_ve.vesac.extractors.ImageGoalExtractor` for image goals. An extractor with
    parameters (the image encoder) is shared by actor and critics, trained by the critic loss and
    detached in the actor (App. G); ``share_features_extractor`` defaults to True for it.

    Arguments are SACPolicy's (see :class:`stable_baselines3.sac.policies.SACPolicy`) and:

    :param observation_space: goal-conditioned Dict observation space (vectors, or images with
        paired goal states)
    :param action_space: Box action space
    :param lr_schedule: learning-rate schedule of actor and critic
    :param n_subgoals: number of subgoals k (Eq. 6; paper default 1)
    :param subgoal_net_arch: hidden sizes of the subgoal network (paper: [256, 256])
    :param subgoal_learning_rate: learning rate of the subgoal network (paper: 1e-4)
    :param subgoal_distribution: distribution of pi^h, ``"gaussian"`` or ``"laplace"`` (authors)
    :param features_extractor_class: a GoalConditionedExtractor subclass (None: by observation space)
    :param share_features_extractor: share the extractor between actor and critics (None: True for
        an extractor with parameters, else SAC's False)
    :param kwargs: the remaining SACPolicy arguments (``net_arch``, ``activation_fn``, ...)
    """

    actor: VEActor
    actor_target: VEActor
    critic: VECritic
    critic_target: VECritic

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        n_subgoals: int = 1,
        subgoal_net_arch: list[int] | None = None,
        subgoal_learning_rate: float = 1e-4,
        subgoal_distribution: str = "gaussian",
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        share_features_extractor: bool | None = None,
        **kwargs: Any,
    ):
        check_vector_goal_space(observation_space)
        if kwargs.get("use_sde", False):
            raise ValueError("VESAC's KL term (Eq. 9) needs diagonal Gaussian actors: gSDE (use_sde=True) is not supported.")
        if features_extractor_class is None:
            features_extractor_class = default_extractor_class(observation_space)
        elif (
            features_extractor_class is CombinedExtractor and default_extractor_class(observation_space) is VectorGoalExtractor
        ):
            # Models saved before the goal-conditioned extractors used SB3's CombinedExtractor, whose features
            # on the three goal keys are VectorGoalExtractor's (neither has parameters): load them as such.
            warnings.warn(
                "VESAC replaces CombinedExtractor by VectorGoalExtractor (same features on observation, achieved_goal "
                "and desired_goal; its goal part can be swapped for subgoals)."
            )
            features_extractor_class = VectorGoalExtractor
        if not (isinstance(features_extractor_class, type) and issubclass(features_extractor_class, GoalConditionedExtractor)):
            raise TypeError(
                f"VESAC needs a goal-conditioned features extractor (a subclass of sb3_ve.vesac.extractors."
                f"GoalConditionedExtractor, whose goal part can be swapped for a subgoal), got {features_extractor_class}. "
                "Leave features_extractor_class unset to get VectorGoalExtractor or ImageGoalExtractor."
            )
        if n_subgoals < 1:
            raise ValueError(f"n_subgoals (k, subgoals per sequence) must be >= 1, got {n_subgoals}.")
        self.n_subgoals = n_subgoals
        self.subgoal_net_arch = [256, 256] if subgoal_net_arch is None else subgoal_net_arch
        self.subgoal_learning_rate = subgoal_learning_rate
        if subgoal_distribution not in SUBGOAL_DISTRIBUTIONS:
            raise ValueError(f"subgoal_distribution must be one of {SUBGOAL_DISTRIBUTIONS}, got {subgoal_distribution!r}.")
        self.subgoal_distribution = subgoal_distribution
        self._share_request = share_features_extractor
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            features_extractor_class=features_extractor_class,
            share_features_extractor=bool(share_features_extractor),
            **kwargs,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        # An extractor with parameters (an encoder) is shared: subgoals are representations of *one* space.
        with th.random.fork_rng(devices=[]):  # a throwaway instance: leave the seeded RNG stream as it was
            has_parameters = any(True for _ in self.make_features_extractor().parameters())
        if has_parameters and self._share_request is False:
            raise ValueError(
                f"{self.features_extractor_class.__name__} has parameters: VESAC shares it between actor and critics "
                "(App. G: one encoder, trained by the critic loss), since subgoals and the prior's goals are "
                "representations of one latent space. Leave share_features_extractor unset (or True)."
            )
        self.share_features_extractor = self.critic_kwargs["share_features_extractor"] = has_parameters or bool(
            self._share_request
        )
        self.actor_kwargs["detach_features"] = self.share_features_extractor
        super()._build(lr_schedule)
        if self.share_features_extractor:
            # SB3 trains a shared extractor with the actor loss; VE (App. G) trains it with the critic loss.
            actor_parameters = [param for name, param in self.actor.named_parameters() if "features_extractor" not in name]
            self.actor.optimizer = self.optimizer_class(actor_parameters, lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]
            self.critic.optimizer = self.optimizer_class(self.critic.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]
        # Prior policy pi_prior of Eq. 9: a polyak-averaged copy of the actor
        self.actor_target = self.make_actor(features_extractor=None)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.actor_target.set_training_mode(False)
        extractor = self.task_extractor
        self.subgoal_net = SubgoalNetwork(
            extractor.state_dim,
            extractor.goal_dim,
            n_subgoals=self.n_subgoals,
            net_arch=self.subgoal_net_arch,
            activation_fn=self.activation_fn,
            distribution=self.subgoal_distribution,
        ).to(self.device)
        self.subgoal_net.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.subgoal_net.parameters(), lr=self.subgoal_learning_rate, **self.optimizer_kwargs
        )

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> VEActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return VEActor(**actor_kwargs).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> VECritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return VECritic(**critic_kwargs).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            n_subgoals=self.n_subgoals,
            subgoal_net_arch=self.subgoal_net_arch,
            subgoal_learning_rate=self.subgoal_learning_rate,
            subgoal_distribution=self.subgoal_distribution,
            share_features_extractor=self._share_request,
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        self.subgoal_net.train(mode)

    # ------------------------------------------------------------------ task representations
    @property
    def task_extractor(self) -> GoalConditionedExtractor:
        """The online critic's extractor (shared with the actor when it has parameters): representations live here."""
        extractor = self.critic.features_extractor
        assert isinstance(extractor, GoalConditionedExtractor)
        return extractor

    def represent(self, obs: PyTorchObs) -> TaskRepresentation:
        """Task representations (z_s, z_g) of observation dicts (tensors, as sampled from the buffer)."""
        return self.task_extractor.represent(preprocess_obs(obs, self.observation_space, self.normalize_images))  # type: ignore[arg-type]

    def represent_states(self, states: dict[str, th.Tensor]) -> th.Tensor:
        """State representations z_s of ``observation`` / ``achieved_goal`` dicts (e.g. buffer states as subgoals)."""
        return self.task_extractor.encode_state(preprocess_obs(states, self.observation_space, self.normalize_images))  # type: ignore[arg-type]

    def goal_of_state(self, state: th.Tensor) -> th.Tensor:
        """Goal representations of the goals that state representations (subgoals) achieve."""
        return self.task_extractor.goal_of_state(state)

    def plan(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """pi^h(. | s, g) on observation dicts: mean and log-std of the subgoals, each (batch, k, state_dim)."""
        return self.subgoal_net(self.represent(obs))


MultiInputPolicy = VESACPolicy
# VESAC always works on goal-conditioned dict observations; "MlpPolicy" is accepted as the same policy.
MlpPolicy = VESACPolicy
