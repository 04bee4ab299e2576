"""
Goal-conditioned features extractors whose goal part can be swapped for a subgoal.

VESAC evaluates the actor, the critics and the prior on tasks that are not in any observation:
V(s, sg_1), V(sg_1, sg_2), ..., V(sg_k, g) and pi_prior(. | s, sg) (Eq. 6-9). Both extractors
here split the features of an observation into two *representations*:

* the **state representation** z_s of s: where a subgoal lives (pi^h outputs a z_s);
* the **goal representation** z_g of g, and :meth:`~GoalConditionedExtractor.goal_of_state`, the
  goal representation of the goal a state achieves (how a subgoal is used as a goal).

``features(s, g) = combine(z_s, z_g)``. A :class:`TaskRepresentation` ``(z_s, z_g)`` can be passed
to VESAC's actors and critics in place of an observation dict, so one code path serves vector and
pixel environments:

* :class:`VectorGoalExtractor` (vector goals): z_s = ``[observation, achieved_goal]``, z_g =
  ``desired_goal``; a subgoal is a state vector and its goal part is its ``achieved_goal``.
* :class:`ImageGoalExtractor` (image goals, paper App. G): a CNN encoder maps the observation
  image and goal images to one latent space (32 dimensions); z_s = enc(observation), z_g =
  enc(desired_goal), and a latent subgoal is its own goal representation. The paired goal states
  of image-goal envs (``achieved_goal_state``, ``desired_goal_state``) are never read.
"""

from __future__ import annotations

from typing import NamedTuple

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim, is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn
from torch.nn import functional as F


class TaskRepresentation(NamedTuple):
    """
    A task (s, g) as representations: what VESAC's actors and critics take in place of an observation.

    :param state: state representations z_s, (batch, state_dim)
    :param goal: goal representations z_g, (batch, goal_dim)
    """

    state: th.Tensor
    goal: th.Tensor


class GoalConditionedExtractor(BaseFeaturesExtractor):
    """
    Base class: ``forward(obs) = combine(encode_state(obs), encode_goal(obs["desired_goal"]))``.

    :param observation_space: goal-conditioned Dict observation space
    :param state_dim: size of a state representation (a subgoal)
    :param goal_dim: size of a goal representation
    :param features_dim: size of ``combine(z_s, z_g)``
    """

    def __init__(self, observation_space: spaces.Dict, state_dim: int, goal_dim: int, features_dim: int):
        super().__init__(observation_space, features_dim)
        self.state_dim = state_dim
        self.goal_dim = goal_dim

    def encode_state(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        """State representations z_s of preprocessed observations (``observation``, ``achieved_goal``)."""
        raise NotImplementedError

    def encode_goal(self, goal: th.Tensor) -> th.Tensor:
        """Goal representations z_g of preprocessed goals (``desired_goal`` or ``achieved_goal`` values)."""
        raise NotImplementedError

    def goal_of_state(self, state: th.Tensor) -> th.Tensor:
        """Goal representation of the goal that a state representation achieves (a subgoal used as a goal)."""
        raise NotImplementedError

    def combine(self, state: th.Tensor, goal: th.Tensor) -> th.Tensor:
        """Features of the task (z_s, z_g)."""
        raise NotImplementedError

    def represent(self, obs: dict[str, th.Tensor]) -> TaskRepresentation:
        """(z_s, z_g) of preprocessed observations."""
        return TaskRepresentation(self.encode_state(obs), self.encode_goal(obs["desired_goal"]))

    def forward(self, observations: PyTorchObs) -> th.Tensor:
        assert isinstance(observations, dict)
        return self.combine(*self.represent(observations))


class VectorGoalExtractor(GoalConditionedExtractor):
    """
    Vector goals: z_s = ``[observation, achieved_goal]``, z_g = ``desired_goal``.

    The features are ``[achieved_goal, desired_goal, observation]``, the key order (and so the
    values) of SB3's ``CombinedExtractor`` on these three keys.

    :param observation_space: Dict space with 1-D ``observation``, ``achieved_goal``, ``desired_goal``
    """

    def __init__(self, observation_space: spaces.Dict):
        self.obs_dim = get_flattened_obs_dim(observation_space.spaces["observation"])
        goal_dim = get_flattened_obs_dim(observation_space.spaces["desired_goal"])
        state_dim = self.obs_dim + goal_dim
        super().__init__(observation_space, state_dim, goal_dim, state_dim + goal_dim)

    def encode_state(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        return th.cat([obs["observation"].flatten(1), obs["achieved_goal"].flatten(1)], dim=-1).float()

    def encode_goal(self, goal: th.Tensor) -> th.Tensor:
        return goal.flatten(1).float()

    def goal_of_state(self, state: th.Tensor) -> th.Tensor:
        return state[..., self.obs_dim :]

    def combine(self, state: th.Tensor, goal: th.Tensor) -> th.Tensor:
        return th.cat([state[..., self.obs_dim :], goal, state[..., : self.obs_dim]], dim=-1)

    def split_state(self, state: th.Tensor) -> dict[str, th.Tensor]:
        """Split state vectors (..., state_dim) into ``observation`` and ``achieved_goal``."""
        return {"observation": state[..., : self.obs_dim], "achieved_goal": state[..., self.obs_dim :]}


class ImageGoalExtractor(GoalConditionedExtractor):
    """
    Image goals (paper App. G): one CNN encoder for the observation image and the goal images.

    ``enc(x) = tanh(LayerNorm(Linear(CNN(x))))`` maps an image to a ``latent_dim`` vector (the
    paper compresses to 32); z_s = enc(observation), z_g = enc(desired_goal), and a latent subgoal
    is used as a goal as it is (``goal_of_state`` is the identity). VESAC trains the encoder through
    the critic loss only: the actor sees detached features (see
    :class:`~sb3_ve.vesac.policies.VESACPolicy`).

    The ``achieved_goal`` image is not encoded: in image-goal envs it is the observation image.
    The paired goal states (``achieved_goal_state``, ``desired_goal_state``) are never read.

    :param observation_space: Dict space with channel-first image ``observation`` and
        ``desired_goal`` (SB3 transposes channel-last images with ``VecTransposeImage``)
    :param latent_dim: size of the latent (paper: 32)
    :param channels: output channels of the 3x3 convolutions
    :param strides: their strides
    :param random_shift: pad-and-crop augmentation by up to this many pixels in training mode
        (DrQ's random shift, used by the authors' code; 0 disables it). The same shift is applied to
        an observation and its goal image
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        latent_dim: int = 32,
        channels: tuple[int, ...] = (32, 32, 32),
        strides: tuple[int, ...] = (2, 2, 1),
        random_shift: int = 0,
    ):
        image_space = observation_space.spaces["observation"]
        for key in ("observation", "desired_goal"):
            space = observation_space.spaces[key]
            if not is_image_space(space, check_channels=False, normalized_image=False):
                raise TypeError(f"ImageGoalExtractor needs an image Box for {key!r}, got {space}.")
            if space.shape != image_space.shape:
                raise ValueError(f"'observation' {image_space.shape} and {key!r} {space.shape} images must have one shape.")
        if len(channels) != len(strides) or not channels:
            raise ValueError(f"channels {channels} and strides {strides} must be non-empty and of one length.")
        if random_shift < 0:
            raise ValueError(f"random_shift must be >= 0 pixels, got {random_shift}.")
        super().__init__(observation_space, latent_dim, latent_dim, 2 * latent_dim)
        image_shape = tuple(image_space.shape or ())
        n_input_channels = image_shape[0]
        layers: list[nn.Module] = []
        for out_channels, stride in zip(channels, strides, strict=True):
            layers += [nn.Conv2d(n_input_channels, out_channels, kernel_size=3, stride=stride), nn.ReLU()]
            n_input_channels = out_channels
        self.cnn = nn.Sequential(*layers, nn.Flatten())
        try:
            with th.no_grad():
                n_flatten = self.cnn(th.zeros(1, *image_shape)).shape[1]
        except RuntimeError as error:
            raise ValueError(
                f"Images of shape {image_shape} are too small for the convolutions channels={channels}, "
                f"strides={strides} ({error}). Use fewer layers or stride 1 (features_extractor_kwargs), or larger images."
            ) from error
        self.head = nn.Sequential(nn.Linear(n_flatten, latent_dim), nn.LayerNorm(latent_dim), nn.Tanh())
        self.latent_dim = latent_dim
        self.random_shift = random_shift

    def encode(self, images: th.Tensor) -> th.Tensor:
        """Latents (batch, latent_dim) of preprocessed images (batch, C, H, W)."""
        return self.head(self.cnn(images.float()))

    def _shift(self, images: th.Tensor, shifts: th.Tensor) -> th.Tensor:
        """Random shift: replicate-pad by ``random_shift`` and crop back at offsets ``shifts`` (batch, 2)."""
        pad = self.random_shift
        height, width = images.shape[-2:]
        padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
        rows = th.arange(height, device=images.device)[None, :] + shifts[:, :1]  # (batch, H)
        cols = th.arange(width, device=images.device)[None, :] + shifts[:, 1:]  # (batch, W)
        batch = th.arange(images.shape[0], device=images.device)[:, None, None]
        # (batch, H, W, C) gather, back to (batch, C, H, W)
        return padded.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2)

    def represent(self, obs: dict[str, th.Tensor]) -> TaskRepresentation:
        observation, goal = obs["observation"], obs["desired_goal"]
        if self.training and self.random_shift > 0:
            shifts = th.randint(0, 2 * self.random_shift + 1, (observation.shape[0], 2), device=observation.device)
            observation, goal = self._shift(observation, shifts), self._shift(goal, shifts)
        return TaskRepresentation(self.encode(observation), self.encode(goal))

    def encode_state(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        return self.encode(obs["observation"])

    def encode_goal(self, goal: th.Tensor) -> th.Tensor:
        return self.encode(goal)

    def goal_of_state(self, state: th.Tensor) -> th.Tensor:
        return state

    def combine(self, state: th.Tensor, goal: th.Tensor) -> th.Tensor:
        return th.cat([state, goal], dim=-1)


def default_extractor_class(observation_space: spaces.Dict) -> type[GoalConditionedExtractor]:
    """
    The extractor VESAC uses by default for an observation space.

    :param observation_space: goal-conditioned Dict observation space
    :return: :class:`ImageGoalExtractor` when the goals are images (3-D), else :class:`VectorGoalExtractor`
    """
    goal_space = observation_space.spaces["desired_goal"]
    return ImageGoalExtractor if len(goal_space.shape or ()) == 3 else VectorGoalExtractor
