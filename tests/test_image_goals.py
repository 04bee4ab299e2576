"""Image goals with paired goal states: relabeling, the image encoder, latent subgoals (paper App. G)."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.vec_env import DummyVecEnv, VecTransposeImage

from sb3_ve import VESAC, VirtualExperienceReplayBuffer
from sb3_ve.buffers.goal_spaces import GOAL_STATE_KEYS
from sb3_ve.vesac.extractors import ImageGoalExtractor, TaskRepresentation, VectorGoalExtractor

SIZE = 12


def render_dot(position: np.ndarray) -> np.ndarray:
    """A SIZE x SIZE RGB image with a 2x2 dot at ``position`` in [0, 1]^2 (deterministic in the state)."""
    image = np.zeros((SIZE, SIZE, 3), dtype=np.uint8)
    row, col = np.clip((np.asarray(position) * (SIZE - 2)).astype(int), 0, SIZE - 2)
    image[row : row + 2, col : col + 2] = (255, 128, 0)
    return image


class DotImageGoalEnv(gym.Env):
    """
    A point in [0, 1]^2 seen through images; goals are images with paired goal states.

    Rewards are -1 until the point is within 0.15 of the goal state, 0 there (the paper's
    convention), computed from the states only.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}
    threshold = 0.15

    def __init__(self):
        image = spaces.Box(0, 255, shape=(SIZE, SIZE, 3), dtype=np.uint8)
        state = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "observation": image,
                "achieved_goal": image,
                "desired_goal": image,
                "achieved_goal_state": state,
                "desired_goal_state": state,
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.position = np.zeros(2, dtype=np.float32)
        self.goal = np.zeros(2, dtype=np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        image = render_dot(self.position)
        return {
            "observation": image,
            "achieved_goal": image.copy(),
            "desired_goal": render_dot(self.goal),
            "achieved_goal_state": self.position.copy(),
            "desired_goal_state": self.goal.copy(),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(0, 1, 2).astype(np.float32)
        self.goal = self.np_random.uniform(0, 1, 2).astype(np.float32)
        return self._obs(), {}

    def step(self, action):
        self.position = np.clip(self.position + 0.1 * np.asarray(action, dtype=np.float32), 0, 1).astype(np.float32)
        obs = self._obs()
        reward = float(self.compute_reward(obs["achieved_goal_state"], obs["desired_goal_state"], {}))
        return obs, reward, False, False, {"is_success": reward == 0.0}

    def compute_reward(self, achieved_goal, desired_goal, info):
        achieved_goal, desired_goal = np.asarray(achieved_goal), np.asarray(desired_goal)
        if achieved_goal.shape[-1] != 2:
            raise TypeError("compute_reward takes the paired goal states, not images.")
        return -(np.linalg.norm(achieved_goal - desired_goal, axis=-1) > self.threshold).astype(np.float32)


def make_env(max_steps: int = 10) -> VecTransposeImage:
    return VecTransposeImage(DummyVecEnv([lambda: TimeLimit(DotImageGoalEnv(), max_steps)]))


def small_pixel_vesac(**kwargs) -> VESAC:
    params: dict[str, Any] = dict(
        batch_size=16,
        learning_starts=40,
        buffer_size=2_000,
        seed=0,
        n_subgoal_samples=2,
        policy_kwargs=dict(
            net_arch=[32, 32],
            subgoal_net_arch=[32, 32],
            features_extractor_kwargs=dict(latent_dim=8, channels=(8, 8), strides=(2, 1)),
        ),
        replay_buffer_kwargs=dict(n_candidates=8, density_batch_size=32, density_warmup_updates=2, density_train_freq=1),
    )
    policy_kwargs = {**params["policy_kwargs"], **kwargs.pop("policy_kwargs", {})}
    params.update(kwargs, policy_kwargs=policy_kwargs)
    return VESAC("MultiInputPolicy", make_env(), **params)


def test_relabeling_pairs_goal_images_and_states():
    """Relabeled rows take the goal image and the goal state from one transition; rewards use the states."""
    model = small_pixel_vesac()
    model.learn(120)
    buffer = model.replay_buffer
    assert buffer.paired_goals and buffer.reward_goal_keys == GOAL_STATE_KEYS
    data = buffer.sample(256)
    obs, next_obs = data.observations, data.next_observations
    for row in range(256):
        goal_state = obs["desired_goal_state"][row].numpy()
        # the goal image is the rendering of the goal state: image and state come from one source step
        np.testing.assert_array_equal(obs["desired_goal"][row].numpy(), render_dot(goal_state).transpose(2, 0, 1))
        np.testing.assert_array_equal(next_obs["desired_goal_state"][row].numpy(), goal_state)
    expected = DotImageGoalEnv().compute_reward(next_obs["achieved_goal_state"].numpy(), obs["desired_goal_state"].numpy(), {})
    np.testing.assert_array_equal(data.rewards.numpy()[:, 0], expected)
    # the relabeled goals really change (some rows reach them, some do not)
    assert 0 < (data.rewards == 0).float().mean() < 1
    # the density model is fitted on the paired goal states (2 + 2 dims), not on pixels
    assert buffer.density.n_updates > 0 and buffer.density.fifo.data.shape[-1] == 4


def test_image_goals_need_paired_states():
    """Image goals without goal states are refused with a message that names the keys."""
    image = spaces.Box(0, 255, shape=(3, SIZE, SIZE), dtype=np.uint8)
    space = spaces.Dict({"observation": image, "achieved_goal": image, "desired_goal": image})
    with pytest.raises(ValueError, match="achieved_goal_state"):
        VirtualExperienceReplayBuffer(100, space, spaces.Box(-1, 1, (2,)), env=None)
    half = spaces.Dict({**space.spaces, "achieved_goal_state": spaces.Box(0, 1, (2,))})
    with pytest.raises(ValueError, match="pair"):
        VirtualExperienceReplayBuffer(100, half, spaces.Box(-1, 1, (2,)), env=None)


def test_image_extractor_is_shared_and_trained_by_the_critic_only():
    """App. G: one encoder for actor and critic; the critic optimizer trains it, the actor's gradient is stopped."""
    model = small_pixel_vesac()
    policy = model.policy
    encoder = policy.critic.features_extractor
    assert isinstance(encoder, ImageGoalExtractor) and policy.actor.features_extractor is encoder
    encoder_params = {id(p) for p in encoder.parameters()}
    actor_opt = {id(p) for group in policy.actor.optimizer.param_groups for p in group["params"]}
    critic_opt = {id(p) for group in policy.critic.optimizer.param_groups for p in group["params"]}
    assert not encoder_params & actor_opt and encoder_params <= critic_opt
    model.learn(60)
    obs = model.replay_buffer.sample(8).observations
    policy.zero_grad(set_to_none=True)  # the last critic step leaves its gradients
    mean, log_std, _ = policy.actor.get_action_dist_params(obs)
    (mean.sum() + log_std.sum()).backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in encoder.parameters())
    q = policy.critic(obs, th.zeros(8, 2))
    q[0].sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in encoder.parameters())
    with pytest.raises(ValueError, match="share_features_extractor"):
        small_pixel_vesac(policy_kwargs=dict(share_features_extractor=False))


def test_policy_never_reads_the_goal_states():
    """Changing the paired state keys changes neither actions nor values."""
    model = small_pixel_vesac()
    model.learn(60)
    obs = model.replay_buffer.sample(8).observations
    tampered = {**obs, "achieved_goal_state": th.rand(8, 2), "desired_goal_state": th.rand(8, 2)}
    with th.no_grad():
        th.testing.assert_close(model.actor(obs, deterministic=True), model.actor(tampered, deterministic=True))
        th.testing.assert_close(model.critic(obs, th.zeros(8, 2))[0], model.critic(tampered, th.zeros(8, 2))[0])


def test_latent_subgoals_share_the_vector_code_path():
    """Subgoals are encoder latents; a task representation (z_s, z_g) gives the same values as the observation."""
    model = small_pixel_vesac()
    model.learn(60)
    model.policy.set_training_mode(False)
    obs = model.replay_buffer.sample(8).observations
    task = model.policy.represent(obs)
    assert task.state.shape == task.goal.shape == (8, 8)
    with th.no_grad():
        th.testing.assert_close(model.actor(task, deterministic=True), model.actor(obs, deterministic=True))
        th.testing.assert_close(model.critic(task, th.zeros(8, 2))[0], model.critic(obs, th.zeros(8, 2))[0])
    mean, _ = model.policy.plan(obs)
    assert mean.shape == (8, 1, 8)
    # a latent subgoal is its own goal representation; V(s, sg) is one batched pass
    th.testing.assert_close(model.policy.goal_of_state(mean), mean)
    costs = model.planner.subgoal_cost(task, mean.detach()[:, None])
    assert costs.shape == (8, 1) and th.isfinite(costs).all() and (costs >= 0).all()
    with pytest.raises(ValueError, match="oracle"):
        small_pixel_vesac(imitation_kwargs=dict(subgoal_source="oracle", subgoal_oracle=lambda o, g: g))


def test_random_shift_augmentation():
    """Random shift keeps shapes, moves image content, uses one shift for an observation and its goal, and is off in eval."""
    space = make_env().observation_space
    extractor = ImageGoalExtractor(space, latent_dim=4, channels=(4,), strides=(1,), random_shift=2)
    images = th.rand(5, 3, SIZE, SIZE)
    shifted = extractor._shift(images, th.full((5, 2), 2))  # offset = pad: the identity crop
    th.testing.assert_close(shifted, images)
    moved = extractor._shift(images, th.zeros(5, 2, dtype=th.long))  # content moves down-right by 2
    th.testing.assert_close(moved[..., 2:, 2:], images[..., :-2, :-2])
    obs = {"observation": images, "desired_goal": images.clone()}
    extractor.train()
    task = extractor.represent(obs)
    th.testing.assert_close(task.state, task.goal)  # same image, same shift, same latent
    extractor.eval()
    th.testing.assert_close(extractor.represent(obs).state, extractor.encode(images))
    with pytest.raises(ValueError, match="random_shift"):
        ImageGoalExtractor(space, random_shift=-1)
    with pytest.raises(ValueError, match="too small"):
        ImageGoalExtractor(space, channels=(4, 4, 4, 4), strides=(2, 2, 2, 2))


def test_pixel_vesac_trains_saves_and_loads(tmp_path):
    """A few hundred pixel steps run; save/load keeps the encoder, subgoal net and predictions."""
    extractor = dict(latent_dim=8, channels=(8, 8), strides=(2, 1), random_shift=1)
    model = small_pixel_vesac(policy_kwargs=dict(features_extractor_kwargs=extractor))
    model.learn(300)
    assert model.logger.name_to_value.get("train/kl_imitation", 0.0) >= 0.0
    obs = model.replay_buffer.sample(4).observations
    numpy_obs = {key: value.numpy() for key, value in obs.items()}
    action = model.predict(numpy_obs, deterministic=True)[0]
    model.save(tmp_path / "pixel")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = VESAC.load(tmp_path / "pixel", env=make_env())
    loaded.load_replay_buffer(tmp_path / "buffer")
    for key in ("desired_goal", "desired_goal_state"):
        np.testing.assert_array_equal(loaded.replay_buffer.observations[key], model.replay_buffer.observations[key])
    assert isinstance(loaded.policy.task_extractor, ImageGoalExtractor)
    np.testing.assert_allclose(loaded.predict(numpy_obs, deterministic=True)[0], action, rtol=1e-5, atol=1e-6)
    for name, value in model.policy.state_dict().items():
        th.testing.assert_close(loaded.policy.state_dict()[name], value, msg=name)
    loaded.learn(50, reset_num_timesteps=False)


def test_vector_extractor_matches_combined_extractor_layout():
    """Vector goals: z_s = [observation, achieved_goal], z_g = desired_goal, features in CombinedExtractor's key order."""
    box = spaces.Box(-1, 1, (3,))
    space = spaces.Dict(
        {"observation": box, "achieved_goal": spaces.Box(-1, 1, (2,)), "desired_goal": spaces.Box(-1, 1, (2,))}
    )
    extractor = VectorGoalExtractor(space)
    obs = {"observation": th.rand(4, 3), "achieved_goal": th.rand(4, 2), "desired_goal": th.rand(4, 2)}
    task = extractor.represent(obs)
    assert isinstance(task, TaskRepresentation)
    th.testing.assert_close(extractor(obs), th.cat([obs["achieved_goal"], obs["desired_goal"], obs["observation"]], dim=1))
    th.testing.assert_close(extractor.goal_of_state(task.state), obs["achieved_goal"])


def test_models_with_combined_extractor_load_as_vector_goal_extractor(tmp_path):
    """A VESAC checkpoint saved with SB3's CombinedExtractor (before the goal-conditioned extractors) still loads."""
    import gymnasium_robotics
    from stable_baselines3.common.torch_layers import CombinedExtractor

    from sb3_ve.envs import MinusOneRewardWrapper

    gym.register_envs(gymnasium_robotics)
    env = MinusOneRewardWrapper(gym.make("PointMaze_UMaze-v3", max_episode_steps=30))
    with pytest.warns(UserWarning, match="VectorGoalExtractor"):
        model = VESAC(
            "MultiInputPolicy",
            env,
            learning_starts=64,
            batch_size=16,
            policy_kwargs=dict(features_extractor_class=CombinedExtractor),
        )
    assert isinstance(model.policy.task_extractor, VectorGoalExtractor)
    model.learn(80)
    model.save(tmp_path / "old")
    with pytest.warns(UserWarning, match="VectorGoalExtractor"):
        loaded = VESAC.load(tmp_path / "old", env=env)
    obs = model.replay_buffer.sample(4).observations
    th.testing.assert_close(loaded.actor(obs, deterministic=True), model.actor(obs, deterministic=True))
