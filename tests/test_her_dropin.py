"""
VirtualExperienceReplayBuffer as a drop-in for SB3's HerReplayBuffer: every goal space
and algorithm that HER takes, SB3's own HER env (BitFlippingEnv), save/load, bad files.
"""

from __future__ import annotations

import functools
import pickle
import re
import time
import warnings
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib import TQC
from stable_baselines3 import DDPG, DQN, SAC, TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
from stable_baselines3.her import HerReplayBuffer

import sb3_ve  # noqa: F401  (registers the sb3_ve/... ids)
from sb3_ve import VESAC, VirtualExperienceLoggerCallback, VirtualExperienceReplayBuffer
from sb3_ve.buffers.files import load_replay_buffer, read_replay_buffer
from sb3_ve.buffers.goal_spaces import flat_goal_features

N_BITS = 4
CONTINUOUS_ALGOS = (DDPG, TD3, SAC, TQC)


# ---------------------------------------------------------------------------------------------- envs
class GridGoalEnv(gym.Env):
    """
    A point on a ``size x size`` grid that must reach a goal cell, with the cell encoded as one of
    several goal spaces: ``"box"`` (``Box(2,)`` coordinates), ``"box_2d"`` (``Box(1, 2)``, a goal
    Box of another shape), ``"multidiscrete"`` (``MultiDiscrete([size, size])``) or ``"discrete"``
    (``Discrete(size**2)``, the cell index).

    Actions: ``Discrete(4)`` moves, or (``continuous=True``) ``Box(-1, 1, (2,))`` whose larger
    component moves one cell along its axis. Reward -1 per step, 0 at the goal; episodes are
    truncated after ``max_steps`` and never terminate. ``compute_reward`` is vectorised over the
    goals as the buffer stores them.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}
    MOVES = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])

    def __init__(self, goal_kind: str = "box", continuous: bool = False, size: int = 5, max_steps: int = 8):
        self.goal_kind, self.continuous, self.size, self.max_steps = goal_kind, continuous, size, max_steps
        goal_space = {
            "box": spaces.Box(0.0, size - 1.0, (2,), dtype=np.float32),
            "box_2d": spaces.Box(0.0, size - 1.0, (1, 2), dtype=np.float32),
            "multidiscrete": spaces.MultiDiscrete([size, size]),
            "discrete": spaces.Discrete(size * size),
        }[goal_kind]
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(0.0, size - 1.0, (2,), dtype=np.float32),
                "achieved_goal": goal_space,
                "desired_goal": goal_space,
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32) if continuous else spaces.Discrete(4)
        self.cell = np.zeros(2, dtype=np.int64)
        self.goal = np.zeros(2, dtype=np.int64)
        self.t = 0

    def encode(self, cell: np.ndarray) -> Any:
        if self.goal_kind == "box":
            return cell.astype(np.float32)
        if self.goal_kind == "box_2d":
            return cell.astype(np.float32).reshape(1, 2)
        if self.goal_kind == "multidiscrete":
            return cell.astype(np.int64)
        return int(cell[0] * self.size + cell[1])

    def cells(self, goals: Any) -> np.ndarray:
        """(n, 2) cells of a batch of goals in any of the stored layouts (or of one goal)."""
        goals = np.asarray(goals)
        if self.goal_kind == "discrete":
            index = goals.reshape(-1).astype(np.int64)
            return np.stack([index // self.size, index % self.size], axis=1)
        return np.rint(goals.reshape(-1, 2)).astype(np.int64)

    def _obs(self) -> dict[str, Any]:
        return {
            "observation": self.cell.astype(np.float32),
            "achieved_goal": self.encode(self.cell),
            "desired_goal": self.encode(self.goal),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.cell = self.np_random.integers(0, self.size, 2)
        self.goal = self.np_random.integers(0, self.size, 2)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        if self.continuous:
            axis = int(np.argmax(np.abs(action)))
            move = np.zeros(2, dtype=np.int64)
            move[axis] = 1 if action[axis] > 0 else -1
        else:
            move = self.MOVES[int(action)]
        self.cell = np.clip(self.cell + move, 0, self.size - 1)
        self.t += 1
        obs = self._obs()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], {})[0])
        return obs, reward, False, self.t >= self.max_steps, {"is_success": reward == 0.0}

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        return -np.any(self.cells(achieved_goal) != self.cells(desired_goal), axis=1).astype(np.float32)


def bitflip_image_bits(goals: np.ndarray, n_bits: int) -> np.ndarray:
    """Goal features of BitFlippingEnv's image goals: the ``n_bits`` first pixels, as 0/1 (a picklable goal_feature_fn)."""
    return goals.reshape(len(goals), -1)[:, :n_bits] / 255.0


def make_space_env(space: str, continuous: bool):
    """The env of a goal space of the test matrix."""
    if space == "grid_box":
        return GridGoalEnv("box", continuous=continuous)
    return BitFlippingEnv(
        n_bits=N_BITS,
        continuous=continuous,
        discrete_obs_space=space == "bitflip_discrete",
        image_obs_space=space == "bitflip_image",
    )


def space_buffer_kwargs(space: str) -> dict[str, Any]:
    """Image goals have no default task features: the density gets the bits through goal_feature_fn."""
    return dict(goal_feature_fn=functools.partial(bitflip_image_bits, n_bits=N_BITS)) if space == "bitflip_image" else {}


def recording_logger() -> Logger:
    return Logger(folder=None, output_formats=[])


def assert_relabeled_rewards_are_compute_reward(model) -> None:
    """Every sampled row's reward equals the env's compute_reward(next_achieved_goal, desired_goal)."""
    data = model.replay_buffer.sample(64)
    expected = model.env.env_method(
        "compute_reward",
        data.next_observations["achieved_goal"].numpy(),
        data.observations["desired_goal"].numpy(),
        [{}] * 64,
        indices=[0],
    )[0]
    np.testing.assert_array_equal(data.rewards.numpy()[:, 0], np.asarray(expected, dtype=np.float32))
    assert th.equal(data.observations["desired_goal"], data.next_observations["desired_goal"])


# ---------------------------------------------------------------------------------------------- every algorithm, every space
@pytest.mark.filterwarnings("ignore:A relabeled row carries a termination")
@pytest.mark.parametrize("space", ["bitflip_multibinary", "bitflip_discrete", "bitflip_image", "grid_box"])
@pytest.mark.parametrize("algo", [DQN, *CONTINUOUS_ALGOS])
def test_every_algorithm_learns_on_every_space(algo, space):
    """DQN, DDPG, TD3, SAC and TQC learn a few hundred steps with the VE buffer on MultiBinary, Discrete, image, Box goals."""
    env = make_space_env(space, continuous=algo is not DQN)
    model = algo(
        "MultiInputPolicy",
        env,
        replay_buffer_class=VirtualExperienceReplayBuffer,
        replay_buffer_kwargs=dict(
            copy_info_dict=True, n_candidates=8, density_batch_size=64, density_warmup_updates=2, **space_buffer_kwargs(space)
        ),
        learning_starts=60,
        train_freq=4,
        batch_size=32,
        buffer_size=2_000,
        policy_kwargs=dict(net_arch=[32]),
        device="cpu",
        seed=0,
    )
    model.learn(260, callback=VirtualExperienceLoggerCallback())
    buffer = model.replay_buffer
    assert isinstance(buffer, VirtualExperienceReplayBuffer)
    assert model._n_updates >= 40
    logger = recording_logger()
    buffer.log_stats(logger)  # the last update's batch
    assert logger.name_to_value["train/virtual_fraction"] == pytest.approx(int(0.4 * 32) / 32)
    assert buffer.density is not None and buffer.density.n_updates > 2 and buffer.density_ready
    assert_relabeled_rewards_are_compute_reward(model)
    assert all(th.isfinite(p).all() for p in model.policy.parameters())


@pytest.mark.filterwarnings("ignore:A relabeled row carries a termination")
@pytest.mark.parametrize("goal_kind", ["box_2d", "multidiscrete", "discrete"])
def test_dqn_learns_on_other_goal_spaces(goal_kind):
    """Box goals of shape (1, 2), MultiDiscrete and Discrete goals: the curriculum runs on the flattened float goals."""
    model = DQN(
        "MultiInputPolicy",
        GridGoalEnv(goal_kind),
        replay_buffer_class=VirtualExperienceReplayBuffer,
        replay_buffer_kwargs=dict(n_candidates=8, density_batch_size=64, density_warmup_updates=2),
        learning_starts=60,
        train_freq=4,
        batch_size=32,
        buffer_size=2_000,
        policy_kwargs=dict(net_arch=[32]),
        device="cpu",
        seed=0,
    )
    model.learn(200)
    buffer = model.replay_buffer
    assert buffer.density_ready
    # default features: 2 floats per cell for Box / MultiDiscrete goals, the index for Discrete goals
    assert buffer.density.feature_dim == (2 if goal_kind == "discrete" else 4)
    goals = buffer.next_observations["achieved_goal"][:5, 0]
    features = buffer.curriculum.task_features(goals, goals)
    np.testing.assert_array_equal(features[:, : features.shape[1] // 2], goals.reshape(5, -1).astype(np.float32))
    assert_relabeled_rewards_are_compute_reward(model)


@pytest.mark.filterwarnings("ignore:A relabeled row carries a termination")
@pytest.mark.parametrize(("strategy", "n_sampled_goal"), [("future", 4), ("final", 2), ("episode", 6)])
def test_goal_selection_strategies_and_n_sampled_goal(strategy, n_sampled_goal):
    """SAC learns on BitFlippingEnv with every goal_selection_strategy; n_sampled_goal sets the relabeled share."""
    model = SAC(
        "MultiInputPolicy",
        BitFlippingEnv(n_bits=N_BITS, continuous=True),
        replay_buffer_class=VirtualExperienceReplayBuffer,
        replay_buffer_kwargs=dict(goal_selection_strategy=strategy, n_sampled_goal=n_sampled_goal, virtual_fraction=0.3),
        learning_starts=60,
        train_freq=4,
        batch_size=32,
        buffer_size=2_000,
        policy_kwargs=dict(net_arch=[32]),
        device="cpu",
        seed=0,
    )
    model.learn(150)
    buffer = model.replay_buffer
    assert buffer.actual_fraction == pytest.approx(1 - 1 / (n_sampled_goal + 1) - 0.3)
    assert buffer.goal_selection_strategy.name.lower() == strategy
    assert_relabeled_rewards_are_compute_reward(model)


@pytest.mark.filterwarnings("ignore:A relabeled row carries a termination")
@pytest.mark.parametrize(("algo", "image"), [(DQN, False), (TD3, True)])
def test_two_envs_in_subprocesses(algo, image):
    """n_envs=2 with SubprocVecEnv (as SB3's test_multiprocessing): compute_reward and the env id go through the pipes."""
    env = make_vec_env(
        BitFlippingEnv,
        n_envs=2,
        vec_env_cls=SubprocVecEnv,
        env_kwargs=dict(n_bits=N_BITS, continuous=algo is not DQN, image_obs_space=image),
    )
    try:
        model = algo(
            "MultiInputPolicy",
            env,
            replay_buffer_class=VirtualExperienceReplayBuffer,
            replay_buffer_kwargs=dict(
                n_candidates=8,
                density_batch_size=64,
                density_warmup_updates=2,
                density_train_freq=1,  # a flow step per sample, so that 200 steps make it ready
                **space_buffer_kwargs("bitflip_image" if image else ""),
            ),
            learning_starts=60,
            train_freq=4,
            batch_size=32,
            buffer_size=2_000,
            policy_kwargs=dict(net_arch=[32]),
            device="cpu",
            seed=0,
        )
        model.learn(200)
        buffer = model.replay_buffer
        assert buffer.n_envs == 2 and buffer.env_id == "BitFlippingEnv-v0"
        assert (buffer.ep_length[: buffer.pos] > 0).any(axis=0).all(), "both env columns hold finished episodes"
        assert buffer.density_ready
        assert_relabeled_rewards_are_compute_reward(model)
    finally:
        env.close()


# ---------------------------------------------------------------------------------------------- task features
def bitflip_image_buffer(**kwargs: Any) -> VirtualExperienceReplayBuffer:
    env = DummyVecEnv([lambda: BitFlippingEnv(n_bits=N_BITS, image_obs_space=True)])
    return VirtualExperienceReplayBuffer(100, env.observation_space, env.action_space, env=env, device="cpu", **kwargs)


def test_image_goals_without_features_refuse_the_density_naming_both_fixes():
    """Image goals, no goal_feature_fn: virtual_goal_selection='density' is refused at construction, naming both fixes."""
    with pytest.raises(ValueError, match=r"Box\(0, 255, \(1, 36, 36\), uint8\), an image") as error:
        bitflip_image_buffer()
    message = str(error.value)
    assert "virtual_goal_selection='uniform'" in message and "goal_feature_fn" in message
    # no density needed: uniform virtual goals, or no virtual goals (HER), are accepted
    uniform = bitflip_image_buffer(virtual_goal_selection="uniform")
    assert uniform.density is None and not uniform.density_ready
    assert bitflip_image_buffer(virtual_fraction=0.0).density is None
    with_features = bitflip_image_buffer(goal_feature_fn=functools.partial(bitflip_image_bits, n_bits=N_BITS))
    assert with_features.density.feature_dim == 2 * N_BITS


def test_goal_feature_fn_is_checked_at_construction():
    """An unpicklable, failing or wrongly shaped goal_feature_fn, or out-of-range task_feature_indices, are refused."""
    with pytest.raises(ValueError, match=r"cannot be pickled.*module-level function"):
        bitflip_image_buffer(goal_feature_fn=lambda goals: goals.reshape(len(goals), -1)[:, :4])
    with pytest.raises(ValueError, match=r"goal_feature_fn failed on a batch of 2 goals of shape \(2, 1, 36, 36\)"):
        bitflip_image_buffer(goal_feature_fn=functools.partial(np.take, indices=10**9))
    with pytest.raises(ValueError, match=r"returned shape \(2,\)"):
        bitflip_image_buffer(goal_feature_fn=functools.partial(np.mean, axis=(1, 2, 3)))
    fn = functools.partial(bitflip_image_bits, n_bits=N_BITS)
    with pytest.raises(ValueError, match=r"task_feature_indices \[4\] out of range for goal features of dimension 4"):
        bitflip_image_buffer(goal_feature_fn=fn, task_feature_indices=[4])
    buffer = bitflip_image_buffer(goal_feature_fn=fn, task_feature_indices=[0, 2])
    assert buffer.density.feature_dim == 4


@pytest.mark.filterwarnings("ignore:A relabeled row carries a termination")
def test_goal_feature_fn_scores_the_candidates():
    """With goal_feature_fn, the density is fitted on [f(achieved_goal(s)), f(g)] and scores candidates on these features."""
    fn = functools.partial(bitflip_image_bits, n_bits=N_BITS)
    model = DQN(
        "MultiInputPolicy",
        BitFlippingEnv(n_bits=N_BITS, image_obs_space=True),
        replay_buffer_class=VirtualExperienceReplayBuffer,
        replay_buffer_kwargs=dict(
            goal_feature_fn=fn,
            n_candidates=4,
            density_batch_size=32,
            density_warmup_updates=1,
            # every virtual row scored, flow trained on every sample: this test checks the features, not those defaults
            density_scored_fraction=1.0,
            density_train_freq=1,
        ),
        learning_starts=60,
        batch_size=16,
        buffer_size=500,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
        seed=0,
    )
    model.learn(100)
    buffer = model.replay_buffer
    fifo = buffer.density.fifo.data[: len(buffer.density.fifo)]
    assert fifo.shape[1] == 2 * N_BITS and set(np.unique(fifo)) <= {0.0, 1.0}
    seen = []
    original = buffer.density.log_density
    buffer.density.log_density = lambda features: seen.append(features.copy()) or original(features)
    buffer.sample(16)
    assert seen and seen[0].shape == (int(0.4 * 16) * 4, 2 * N_BITS) and set(np.unique(seen[0])) <= {0.0, 1.0}


def test_flat_goal_features_of_each_space():
    """Default features: Box (any shape), MultiBinary, MultiDiscrete goals flattened to floats; Discrete goals: the index."""
    for space in (spaces.Box(-1, 1, (2, 3)), spaces.MultiBinary(5), spaces.MultiDiscrete([3, 4]), spaces.Discrete(9)):
        goals = np.stack([np.asarray(space.sample()) for _ in range(3)]).reshape(3, -1)
        features = flat_goal_features(goals)
        assert features.dtype == np.float32 and features.shape == (3, int(np.prod(space.shape)) if space.shape else 1)
        np.testing.assert_array_equal(features, goals.astype(np.float32))


# ---------------------------------------------------------------------------------------------- learning
@pytest.mark.slow
def test_dqn_with_ve_buffer_solves_bitflipping_15_bits():
    """
    DQN + VE buffer reaches the success that DQN + SB3's HerReplayBuffer reaches on BitFlippingEnv(n_bits=15).

    Measured with these DQN settings (SB3's test_performance_her's, one env, 1 torch thread, 2-core
    CI machine), rollout success over the last 100 episodes at 8k / 9k / 10k steps:

    * HerReplayBuffer (n_sampled_goal=4, "future"), seed 0: 0.68 / 0.95 / 0.99 and, in a later run,
      0.84 / 0.98 / -; seed 1: 0.81 / 0.99 / 0.99;
    * VE buffer, defaults and relabel_dones="success" (the env terminates on success), seed 0:
      0.82 / 0.98 / 1.00 (twice) and 0.29 / 0.75 / - (three runs in between: runs of one seed on this
      machine do not always follow the same floating-point trajectory); seed 1: 0.96 / 0.99 / 1.00;
    * VE buffer with relabel_dones="keep" (HER's flags), seed 0: 0.12 / 0.48 / 0.85;
    * no relabeling (DQN's plain buffer): 0.00 at 9k.

    Threshold: success >= 0.9 after 10k steps (seed 0): every HER and VE run measured that far was at
    0.99 or more; no relabeling stays at 0. About 65 s of CPU time.
    """
    model = DQN(
        "MultiInputPolicy",
        BitFlippingEnv(n_bits=15),
        replay_buffer_class=VirtualExperienceReplayBuffer,
        replay_buffer_kwargs=dict(relabel_dones="success"),
        learning_rate=5e-4,
        train_freq=1,
        gradient_steps=1,
        learning_starts=100,
        exploration_final_eps=0.02,
        target_update_interval=500,
        batch_size=32,
        buffer_size=100_000,
        device="cpu",
        seed=0,
    )
    start = time.time()
    model.learn(10_000)
    success = float(np.mean(model.ep_success_buffer))
    assert success >= 0.9, f"rollout success {success:.2f} after 10k steps ({time.time() - start:.0f} s)"
    assert model.replay_buffer.density_ready


# ---------------------------------------------------------------------------------------------- save / load
def small_dqn(env=None, buffer_size: int = 100_000, **buffer_kwargs: Any) -> DQN:
    return DQN(
        "MultiInputPolicy",
        env if env is not None else BitFlippingEnv(n_bits=N_BITS),
        replay_buffer_class=VirtualExperienceReplayBuffer,
        replay_buffer_kwargs=dict(n_candidates=8, density_batch_size=64, density_warmup_updates=2, **buffer_kwargs),
        learning_starts=50,
        train_freq=4,
        batch_size=32,
        buffer_size=buffer_size,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
        seed=0,
    )


def assert_same_samples(buffer_a, buffer_b, seed: int) -> None:
    np.random.seed(seed)
    a = buffer_a.sample(64)
    np.random.seed(seed)
    b = buffer_b.sample(64)
    for key in a.observations:
        assert th.equal(a.observations[key], b.observations[key]), key
        assert th.equal(a.next_observations[key], b.next_observations[key]), key
    for name in ("actions", "rewards", "dones"):
        assert th.equal(getattr(a, name), getattr(b, name)), name


def assert_same_storage(old, new) -> None:
    assert (new.pos, new.full, new.buffer_size) == (old.pos, old.full, old.buffer_size)
    for key in old.observations:
        np.testing.assert_array_equal(new.observations[key], old.observations[key])
        np.testing.assert_array_equal(new.next_observations[key], old.next_observations[key])
    for name in ("actions", "rewards", "dones", "timeouts", "ep_start", "ep_length"):
        np.testing.assert_array_equal(getattr(new, name), getattr(old, name))
    # info dicts hold arrays (terminal observations): compare them pickled
    assert new.infos.shape == old.infos.shape
    assert pickle.dumps(new.infos.tolist()) == pickle.dumps(old.infos.tolist())


@pytest.mark.filterwarnings("ignore:A relabeled row carries a termination")
def test_saved_buffer_holds_only_the_filled_rows(tmp_path):
    """A buffer of capacity 100k with 300 transitions saves small, and loads back whole: same storage, same samples."""
    model = small_dqn(copy_info_dict=True)
    model.learn(300)
    buffer = model.replay_buffer
    path = tmp_path / "buffer.pkl"
    model.save_replay_buffer(path)
    # HerReplayBuffer pickles every preallocated row: about 100k * 2 * 3 * 4 bytes of observations alone
    her = HerReplayBuffer(100_000, buffer.observation_space, buffer.action_space, env=model.env, device="cpu")
    her_size = len(pickle.dumps(her))
    density_size = len(pickle.dumps(buffer.density))
    size = path.stat().st_size
    assert size - density_size < 300 * 500  # the 300 rows: < 0.5 kB per transition, info dicts included
    assert size < her_size / 10

    model2 = small_dqn(copy_info_dict=True)
    model2.load_replay_buffer(path, truncate_last_traj=False)
    loaded = model2.replay_buffer
    assert loaded.env is model2.env and loaded.observations["observation"].shape == (100_000, 1, N_BITS)
    assert_same_storage(buffer, loaded)
    assert any(info for info in loaded.infos[: loaded.pos, 0])  # copy_info_dict's infos are kept
    assert loaded.density.n_updates == buffer.density.n_updates > 0
    np.testing.assert_array_equal(loaded.density.fifo.data, buffer.density.fifo.data)
    for seed in (0, 1):
        assert_same_samples(buffer, loaded, seed)
    model2.learn(100, reset_num_timesteps=False)  # filling goes on past the saved rows
    assert loaded.pos > buffer.pos


@pytest.mark.filterwarnings("ignore:A relabeled row carries a termination")
def test_save_load_after_wrap_around(tmp_path):
    """A full (wrapped) buffer saves every row; after loading it samples and overwrites exactly as the original."""
    model = small_dqn(buffer_size=64)
    model.learn(300)
    buffer = model.replay_buffer
    assert buffer.full and buffer.pos != 0
    path = tmp_path / "buffer.pkl"
    model.save_replay_buffer(path)
    model2 = small_dqn(buffer_size=64)
    model2.load_replay_buffer(path, truncate_last_traj=False)
    loaded = model2.replay_buffer
    assert_same_storage(buffer, loaded)
    for seed in (2, 3):
        assert_same_samples(buffer, loaded, seed)


@pytest.mark.filterwarnings("ignore:A relabeled row carries a termination")
@pytest.mark.parametrize("loader", ["sb3", "sb3_ve"])
def test_truncate_last_trajectory_after_loading(tmp_path, loader):
    """Saved mid-episode: truncate_last_traj=True closes the open episode (sampleable), False keeps it open."""
    env = BitFlippingEnv(n_bits=15)  # 15-step episodes: 110 steps end mid-episode
    model = small_dqn(env)
    model.learn(110)
    buffer = model.replay_buffer
    open_rows = buffer.pos - buffer._current_ep_start[0]
    assert 0 < open_rows and (buffer.ep_length[buffer.pos - open_rows : buffer.pos, 0] == 0).all()
    path = tmp_path / "buffer.pkl"
    model.save_replay_buffer(path)

    for truncate in (True, False):
        model2 = small_dqn(BitFlippingEnv(n_bits=15))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if loader == "sb3":
                model2.load_replay_buffer(path, truncate_last_traj=truncate)
            else:
                load_replay_buffer(model2, path, truncate_last_traj=truncate)
        loaded = model2.replay_buffer
        assert any("truncated" in str(w.message) for w in caught) == truncate
        lengths = loaded.ep_length[loaded.pos - open_rows : loaded.pos, 0]
        np.testing.assert_array_equal(lengths, open_rows if truncate else 0)
        assert bool(loaded.timeouts[loaded.pos - 1, 0]) == truncate
        model2.learn(60, reset_num_timesteps=truncate)
        assert model2._n_updates > 0


# ---------------------------------------------------------------------------------------------- bad files, other envs
def saved_buffer(tmp_path, model) -> str:
    path = str(tmp_path / "saved_buffer.pkl")
    model.save_replay_buffer(path)
    return path


@pytest.mark.filterwarnings("ignore:A relabeled row carries a termination")
@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_corrupt_file_error_names_the_file(tmp_path, damage):
    """A truncated or corrupt file gives an error that names it, with VESAC, with load_replay_buffer and read_replay_buffer."""
    model = small_dqn()
    model.learn(60)
    path = saved_buffer(tmp_path, model)
    data = open(path, "rb").read()
    with open(path, "wb") as file:
        file.write(data[: len(data) // 2] if damage == "truncated" else b"not a pickle" + data[:100])
    pattern = rf"Could not read the replay buffer file {re.escape(path)}.*truncated or corrupt"
    with pytest.raises(ValueError, match=pattern):
        read_replay_buffer(path)
    model2 = small_dqn()
    previous = model2.replay_buffer
    with pytest.raises(ValueError, match=pattern):
        load_replay_buffer(model2, path)
    assert model2.replay_buffer is previous  # the model keeps its buffer
    # the suffix is added as SB3 does
    with pytest.raises(ValueError, match=pattern):
        read_replay_buffer(path.removesuffix(".pkl"))
    if damage == "truncated":
        vesac = VESAC("MultiInputPolicy", gym.make("sb3_ve/PointMaze-U-v0"), learning_starts=10_000, device="cpu")
        with pytest.raises(ValueError, match=pattern):
            vesac.load_replay_buffer(path)


@pytest.mark.filterwarnings("ignore:A relabeled row carries a termination")
def test_buffer_of_another_env_is_refused_naming_both(tmp_path):
    """Other observation / action spaces: SB3's load_replay_buffer (via set_env) and sb3-ve's loader refuse, naming both."""
    model = small_dqn(BitFlippingEnv(n_bits=N_BITS))
    model.learn(60)
    path = saved_buffer(tmp_path, model)
    other = small_dqn(BitFlippingEnv(n_bits=N_BITS + 1))
    pattern = r"observation space Dict\(.*MultiBinary\(4\).*\) vs Dict\(.*MultiBinary\(5\).*\)"
    with pytest.raises(ValueError, match=pattern):
        other.load_replay_buffer(path)
    previous = other.replay_buffer
    with pytest.raises(
        ValueError, match=rf"Cannot load the replay buffer {re.escape(path)}: .*action space Discrete\(4\) vs Discrete\(5\)"
    ):
        load_replay_buffer(other, path)
    assert other.replay_buffer is previous


def test_buffer_of_another_maze_is_refused_naming_both_ids(tmp_path):
    """Same spaces, another maze (env id): refused by set_env with both ids, for SAC and VESAC; the same maze loads."""

    def sac(env_id: str):
        return SAC(
            "MultiInputPolicy",
            gym.make(env_id),
            replay_buffer_class=VirtualExperienceReplayBuffer,
            learning_starts=10_000,
            buffer_size=1_000,
            device="cpu",
        )

    model = sac("sb3_ve/PointMaze-U-v0")
    assert model.replay_buffer.env_id == "sb3_ve/PointMaze-U-v0"
    model.learn(40)
    path = saved_buffer(tmp_path, model)
    pattern = r"env id 'sb3_ve/PointMaze-U-v0' vs 'sb3_ve/PointMaze-S-v0'"
    with pytest.raises(ValueError, match=pattern):
        sac("sb3_ve/PointMaze-S-v0").load_replay_buffer(path)
    vesac = VESAC("MultiInputPolicy", gym.make("sb3_ve/PointMaze-S-v0"), learning_starts=10_000, device="cpu")
    with pytest.raises(ValueError, match=rf"{re.escape(path)}.*{pattern}"):
        vesac.load_replay_buffer(path)
    same = sac("sb3_ve/PointMaze-U-v0")
    same.load_replay_buffer(path, truncate_last_traj=False)
    assert same.replay_buffer.pos == 40 and same.replay_buffer.env is same.env


def test_set_env_refuses_another_env_after_unpickling():
    """set_env itself compares the spaces and ids of an unpickled buffer's env with the new env's."""
    model = small_dqn()
    restored = pickle.loads(pickle.dumps(model.replay_buffer))
    assert restored.env_id == "BitFlippingEnv-v0"
    with pytest.raises(ValueError, match=r"env id 'BitFlippingEnv-v0'.*MultiBinary\(4\).*vs.*MultiBinary\(6\)"):
        restored.set_env(DummyVecEnv([lambda: BitFlippingEnv(n_bits=6)]))
    restored.set_env(DummyVecEnv([lambda: BitFlippingEnv(n_bits=N_BITS)]))
    assert restored.env is not None
