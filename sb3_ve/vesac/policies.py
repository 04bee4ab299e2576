"""
Policies for VESAC: SAC's actor and critics, a soft-updated target actor (the prior policy of
Eq. 9) and the subgoal network pi^h(s, g) of §4.2.

A *subgoal* is a state: the concatenation ``[observation, achieved_goal]`` of a goal-conditioned
observation. :meth:`VESACPolicy.goal_conditioned_obs` turns a (state, goal) pair into the
observation dict that actors and critics take, which is how VESAC evaluates V(s, sg), V(sg, g)
and pi_prior(. | s, sg).
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import SACPolicy
from torch import nn

# log-std bounds of the subgoal Gaussian (those of the authors' Laplace scale)
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


def check_vector_goal_space(observation_space: spaces.Space) -> spaces.Dict:
    """
    Check that an observation space holds vector ``observation``, ``achieved_goal`` and ``desired_goal``.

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
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise TypeError(f"VESAC needs a 1-D Box for '{key}', got {space}.")
    return observation_space


class SubgoalNetwork(nn.Module):
    """
    High-level policy pi^h(s, g) of §4.2: a diagonal Gaussian over k subgoal states.

    :param observation_space: goal-conditioned observation space
    :param n_subgoals: number of subgoals k of the sequence {sg}_k (Eq. 6)
    :param net_arch: hidden layer sizes (paper: [256, 256])
    :param activation_fn: activation (paper: ReLU)
    """

    optimizer: th.optim.Optimizer

    def __init__(
        self,
        observation_space: spaces.Dict,
        n_subgoals: int = 1,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
    ):
        super().__init__()
        net_arch = [256, 256] if net_arch is None else net_arch
        self.n_subgoals = n_subgoals
        self.obs_dim = get_flattened_obs_dim(observation_space.spaces["observation"])
        self.goal_dim = get_flattened_obs_dim(observation_space.spaces["achieved_goal"])
        #: dimension of a subgoal state [observation, achieved_goal]
        self.state_dim = self.obs_dim + self.goal_dim
        self.latent = nn.Sequential(*create_mlp(self.state_dim + self.goal_dim, -1, net_arch, activation_fn))
        last = net_arch[-1] if net_arch else self.state_dim + self.goal_dim
        self.mu = nn.Linear(last, n_subgoals * self.state_dim)
        self.log_std = nn.Linear(last, n_subgoals * self.state_dim)

    def forward(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """
        :param obs: observation dict with ``observation``, ``achieved_goal``, ``desired_goal``
        :return: mean and log-std, each (batch, k, state_dim)
        """
        x = th.cat([obs["observation"], obs["achieved_goal"], obs["desired_goal"]], dim=-1).float()  # type: ignore[index]
        latent = self.latent(x)
        shape = (x.shape[0], self.n_subgoals, self.state_dim)
        log_std = th.clamp(self.log_std(latent), LOG_STD_MIN, LOG_STD_MAX)
        return self.mu(latent).view(shape), log_std.view(shape)

    def distribution(self, obs: PyTorchObs) -> th.distributions.Normal:
        """pi^h(. | s, g) as a Normal of batch shape (batch, k, state_dim)."""
        mean, log_std = self(obs)
        return th.distributions.Normal(mean, log_std.exp())


class VESACPolicy(SACPolicy):
    """
    SAC policy plus the prior policy (target actor) and the subgoal network of VE.

    Arguments are SACPolicy's (see :class:`stable_baselines3.sac.policies.SACPolicy`) and:

    :param observation_space: goal-conditioned Dict observation space (vector parts)
    :param action_space: Box action space
    :param lr_schedule: learning-rate schedule of actor and critic
    :param n_subgoals: number of subgoals k (Eq. 6; paper default 1)
    :param subgoal_net_arch: hidden sizes of the subgoal network (paper: [256, 256])
    :param subgoal_learning_rate: learning rate of the subgoal network (paper: 1e-4)
    :param kwargs: the remaining SACPolicy arguments (``net_arch``, ``activation_fn``, ...)
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        n_subgoals: int = 1,
        subgoal_net_arch: list[int] | None = None,
        subgoal_learning_rate: float = 1e-4,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        **kwargs: Any,
    ):
        check_vector_goal_space(observation_space)
        if kwargs.get("use_sde", False):
            raise ValueError("VESAC's KL term (Eq. 9) needs diagonal Gaussian actors: gSDE (use_sde=True) is not supported.")
        self.n_subgoals = n_subgoals
        self.subgoal_net_arch = [256, 256] if subgoal_net_arch is None else subgoal_net_arch
        self.subgoal_learning_rate = subgoal_learning_rate
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_class=features_extractor_class, **kwargs
        )

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        # Prior policy pi_prior of Eq. 9: a polyak-averaged copy of the actor
        self.actor_target = self.make_actor(features_extractor=None)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.actor_target.set_training_mode(False)
        self.subgoal_net = SubgoalNetwork(
            self.observation_space,  # type: ignore[arg-type]
            n_subgoals=self.n_subgoals,
            net_arch=self.subgoal_net_arch,
            activation_fn=self.activation_fn,
        ).to(self.device)
        self.subgoal_net.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.subgoal_net.parameters(), lr=self.subgoal_learning_rate, **self.optimizer_kwargs
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            n_subgoals=self.n_subgoals,
            subgoal_net_arch=self.subgoal_net_arch,
            subgoal_learning_rate=self.subgoal_learning_rate,
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        self.subgoal_net.train(mode)

    def split_state(self, states: th.Tensor) -> dict[str, th.Tensor]:
        """Split subgoal state vectors (..., state_dim) into ``observation`` and ``achieved_goal``."""
        obs_dim = self.subgoal_net.obs_dim
        return {"observation": states[..., :obs_dim], "achieved_goal": states[..., obs_dim:]}

    @staticmethod
    def goal_conditioned_obs(state: dict[str, th.Tensor], goal: th.Tensor) -> dict[str, th.Tensor]:
        """Observation dict for the task (state, goal): the state's parts with ``desired_goal = goal``."""
        return {"observation": state["observation"], "achieved_goal": state["achieved_goal"], "desired_goal": goal}


MultiInputPolicy = VESACPolicy
# VESAC always works on goal-conditioned dict observations; "MlpPolicy" is accepted as the same policy.
MlpPolicy = VESACPolicy
