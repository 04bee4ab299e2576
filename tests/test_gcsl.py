"""GCSL (goal-conditioned supervised learning): its loss, its relabeling, SB3 plumbing, RL Zoo, and learning."""

from __future__ import annotations

import csv
import inspect
import math
import subprocess
import sys

import gymnasium as gym
import gymnasium_robotics
import numpy as np
import pytest
import torch as th
import yaml
from conftest import make_id_env
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_ve import GCSL, VirtualExperienceReplayBuffer
from sb3_ve.envs import MinusOneRewardWrapper
from sb3_ve.evaluation import goal_success_rate
from sb3_ve.gcsl import CategoricalActor, GCSLPolicy
from sb3_ve.zoo import HYPERPARAMS_DIR

gym.register_envs(gymnasium_robotics)

# gymnasium-robotics' U maze (1 = wall); start and goal uniform over the free cells (as tests/test_learning.py)
U_MAP = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 0, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]


def make_u_maze() -> gym.Env:
    return MinusOneRewardWrapper(gym.make("PointMaze_UMaze-v3", maze_map=U_MAP, max_episode_steps=50))


def tiny_gcsl(env: gym.Env, **kwargs) -> GCSL:
    params = dict(learning_starts=30, batch_size=16, buffer_size=1000, policy_kwargs=dict(net_arch=[16]), seed=0)
    params.update(kwargs)
    return GCSL("MultiInputPolicy", env, **params)  # type: ignore[arg-type]


def _record_loss(model: GCSL, batch: DictReplayBufferSamples) -> dict[str, float]:
    """Run one train() step on a given batch; return what it logged."""
    model.set_logger(configure(None, []))
    model.replay_buffer.sample = lambda *args, **kwargs: batch  # type: ignore[method-assign]
    model.train(gradient_steps=1, batch_size=len(batch.actions))
    return dict(model.logger.name_to_value)


def _batch(obs: dict[str, th.Tensor], actions: th.Tensor) -> DictReplayBufferSamples:
    n = len(actions)
    return DictReplayBufferSamples(obs, actions, obs, th.zeros(n, 1), th.zeros(n, 1))


# ---------------------------------------------------------------------------------------------- the loss
def test_loss_is_the_squashed_gaussian_negative_log_likelihood():
    """train/gcsl_loss is -mean log pi(a | s, g) of a tanh-Gaussian, computed here by hand (actions at ±1 clipped)."""
    model = tiny_gcsl(make_id_env())
    n = 6
    obs = {key: th.randn(n, 2) for key in ("observation", "achieved_goal", "desired_goal")}
    actions = th.tensor([[-0.9], [-0.3], [0.0], [0.5], [0.99], [1.0]])
    with th.no_grad():
        mean, log_std, _ = model.actor.get_action_dist_params(obs)
    mean, std = mean.numpy().astype(np.float64), np.exp(log_std.numpy().astype(np.float64))
    a = np.clip(actions.numpy().astype(np.float64), -1 + model.action_clip_eps, 1 - model.action_clip_eps)
    u = np.arctanh(a)
    log_normal = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * math.log(2 * math.pi)
    expected = -np.mean(np.sum(log_normal - np.log(1 - a**2), axis=1))
    logged = _record_loss(model, _batch(obs, actions))
    assert logged["train/gcsl_loss"] == pytest.approx(expected, rel=1e-4)
    assert logged["train/policy_std"] == pytest.approx(std.mean(), rel=1e-4)
    assert logged["train/n_updates"] == 1


def test_loss_is_the_categorical_negative_log_likelihood():
    """Discrete actions: train/gcsl_loss is the cross-entropy -mean log softmax(logits)[a]."""
    model = tiny_gcsl(BitFlippingEnv(n_bits=4, max_steps=4), replay_buffer_class=HerReplayBuffer)
    assert isinstance(model.actor, CategoricalActor)
    n = 5
    obs = {key: th.randint(0, 2, (n, 4)).float() for key in ("observation", "achieved_goal", "desired_goal")}
    actions = th.tensor([[0], [1], [2], [3], [1]])
    with th.no_grad():
        log_softmax = th.log_softmax(model.actor.logits(obs), dim=1).numpy()
    expected = -np.mean(log_softmax[np.arange(n), actions.numpy().flatten()])
    logged = _record_loss(model, _batch(obs, actions))
    assert logged["train/gcsl_loss"] == pytest.approx(expected, rel=1e-5)
    entropy = -(np.exp(log_softmax) * log_softmax).sum(axis=1).mean()
    assert logged["train/entropy"] == pytest.approx(entropy, rel=1e-4)


def test_gradient_step_raises_the_likelihood():
    """Repeated steps on one batch lower its NLL (the sign of the update is right)."""
    model = tiny_gcsl(make_id_env(), learning_rate=1e-2)
    obs = {key: th.randn(32, 2) for key in ("observation", "achieved_goal", "desired_goal")}
    actions = th.tanh(obs["desired_goal"][:, :1])  # a function of the goal
    batch = _batch(obs, actions)
    first = _record_loss(model, batch)["train/gcsl_loss"]
    for _ in range(100):
        model.train(gradient_steps=1, batch_size=32)
    assert _record_loss(model, batch)["train/gcsl_loss"] < first - 1.0


# ---------------------------------------------------------------------------------------------- relabeling
def test_batches_hold_future_goals_of_the_rows_own_episode():
    """
    Every row of a GCSL batch (default buffer) is relabeled with the achieved goal of a later step
    t + h, h >= 1, of its own episode; h covers 1 ... T - t. IdGoalEnv's achieved goal is [episode, t].
    """
    episode_steps = 10
    model = tiny_gcsl(make_id_env(max_steps=episode_steps), learning_starts=200)
    model.learn(200)  # random actions only: fill the buffer with 20 finished episodes
    assert isinstance(model.replay_buffer, VirtualExperienceReplayBuffer)
    data = model.replay_buffer.sample(2000)
    achieved, goal = data.observations["achieved_goal"].numpy(), data.observations["desired_goal"].numpy()
    assert np.array_equal(goal[:, 0], achieved[:, 0]), "a goal from another episode"
    h = goal[:, 1] - achieved[:, 1]
    assert h.min() >= 1, "a goal achieved at or before the row's step"
    assert np.all(goal[:, 1] <= episode_steps)
    remaining = episode_steps - achieved[:, 1]
    assert np.any(h == 1) and np.any(h == remaining)  # both ends of U{1, ..., T - t}
    # uniform: for rows at t = 0, h is uniform on 1..10
    counts = np.bincount(h[achieved[:, 1] == 0].astype(int), minlength=episode_steps + 1)[1:]
    assert counts.min() > 0.4 * counts.mean()


def test_buffer_choices():
    """HER buffers are accepted (future / final), the rest refused with a message that says why."""
    model = tiny_gcsl(make_id_env(), replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=4))
    assert model.replay_buffer.her_ratio == pytest.approx(0.8)
    model = tiny_gcsl(make_id_env(), replay_buffer_kwargs=dict(goal_selection_strategy="final"))
    assert model.replay_buffer.her_ratio == 1.0
    with pytest.raises(TypeError, match="goal-relabeling buffer"):
        tiny_gcsl(make_id_env(), replay_buffer_class=DictReplayBuffer)
    with pytest.raises(ValueError, match="'episode'"):
        tiny_gcsl(make_id_env(), replay_buffer_kwargs=dict(goal_selection_strategy="episode"))
    with pytest.raises(ValueError, match="exploration"):
        tiny_gcsl(make_id_env(), exploration="epsilon")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(batch_size=0), "batch_size must be an integer >= 1, got 0"),
        (dict(batch_size=32.0), "batch_size must be an integer >= 1, got 32.0"),
        (dict(buffer_size=0), "buffer_size must be an integer >= 1"),
        (dict(stats_window_size=0), "stats_window_size must be an integer >= 1"),
        (dict(learning_starts=-1), "learning_starts must be >= 0"),
        (dict(gradient_steps=0), "0 would never train"),
        (dict(gradient_steps=-2), "gradient_steps must be an integer >= 1, or -1"),
        (dict(train_freq=0), "train_freq must update every n >= 1"),
        (dict(train_freq=(0, "episode")), "train_freq must update every n >= 1"),
        (dict(train_freq=(1, "episodes")), r'train_freq must be n or \(n, "step" \| "episode"\)'),
        (dict(learning_rate=0.0), "learning_rate must be a number > 0 or a schedule"),
    ],
)
def test_sizes_are_validated_at_construction(kwargs, message):
    """Sizes GCSL cannot train with are refused when it is built, before any env step, with the valid range."""
    with pytest.raises(ValueError, match=message):
        tiny_gcsl(make_id_env(), **kwargs)


def test_valid_sizes_pass():
    """The edge values of each range and SB3's other spellings (-1 gradient steps, episode units, schedules) build."""
    model = tiny_gcsl(
        make_id_env(),
        batch_size=1,
        learning_starts=0,
        train_freq=(1, "episode"),
        gradient_steps=-1,
        learning_rate=lambda _: 1e-3,
    )
    assert (model.batch_size, model.learning_starts, model.gradient_steps) == (1, 0, -1)
    assert model.train_freq.unit.value == "episode"


# ---------------------------------------------------------------------------------------------- SB3 plumbing
def test_learn_logs_and_explores_with_the_policy():
    """learn() takes one gradient step per env step after learning_starts, and logs the GCSL keys."""
    env = make_id_env(max_steps=10)
    model = tiny_gcsl(env, learning_starts=20)
    model.set_logger(configure(None, []))
    recorded: dict[str, float] = {}
    record = model.logger.record
    model.logger.record = lambda key, value, exclude=None: (recorded.__setitem__(key, value), record(key, value, exclude))  # type: ignore[method-assign]
    model.learn(60)
    assert model._n_updates == 60 - 20
    assert {"train/gcsl_loss", "train/policy_std", "train/n_updates"} <= set(recorded)
    # exploration samples the stochastic policy; deterministic predictions are its mode
    obs = env.reset(seed=0)[0]
    assert len({float(model.predict(obs, deterministic=False)[0][0]) for _ in range(5)}) > 1
    assert len({float(model.predict(obs, deterministic=True)[0][0]) for _ in range(5)}) == 1


def test_save_load_round_trip(tmp_path):
    """Loaded models predict identically (with and without an env), keep their optimizer, and train on with their buffer."""
    env = make_id_env(max_steps=10)
    model = tiny_gcsl(env, learning_starts=20, exploration="greedy", action_clip_eps=1e-4)
    model.learn(60)
    model.save(tmp_path / "gcsl")
    model.save_replay_buffer(tmp_path / "buffer")
    obs = {key: np.random.default_rng(0).normal(size=(8, 2)).astype(np.float32) for key in env.observation_space.spaces}
    expected = model.predict(obs, deterministic=True)[0]
    for loaded in (GCSL.load(tmp_path / "gcsl", env=make_id_env(max_steps=10)), GCSL.load(tmp_path / "gcsl")):
        assert isinstance(loaded.policy, GCSLPolicy) and loaded.actor is loaded.policy.actor
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], expected)
        assert (loaded.exploration, loaded.action_clip_eps) == ("greedy", 1e-4)
        assert loaded.replay_buffer_kwargs["actual_fraction"] == 1.0
        state, original = loaded.policy.optimizer.state_dict()["state"], model.policy.optimizer.state_dict()["state"]
        assert state.keys() == original.keys()
        for key in state:
            th.testing.assert_close(state[key]["exp_avg"], original[key]["exp_avg"])
    loaded.set_env(make_id_env(max_steps=10))
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert loaded.replay_buffer.size() == 60 and loaded.replay_buffer.env is not None
    loaded.learn(30, reset_num_timesteps=False)
    assert loaded.num_timesteps == 90


def test_seeding_is_reproducible():
    """Two runs with one seed give the same policy."""
    models = [tiny_gcsl(make_id_env(max_steps=10), learning_starts=20, seed=3).learn(50) for _ in range(2)]
    for a, b in zip(models[0].policy.parameters(), models[1].policy.parameters(), strict=True):
        th.testing.assert_close(a, b)


# ---------------------------------------------------------------------------------------------- RL Zoo
def test_hyperparameter_file():
    """gcsl.yml covers sac.yml's state-based env ids with GCSL's constructor keys and sac.yml's sizes."""
    entries = yaml.safe_load((HYPERPARAMS_DIR / "gcsl.yml").read_text())
    sac = yaml.safe_load((HYPERPARAMS_DIR / "sac.yml").read_text())
    assert set(entries) == set(sac) - {"sb3_ve/PixelPush-v0"}
    zoo_keys = {"n_timesteps", "policy", "env_kwargs", "monitor_kwargs", "normalize", "n_envs", "env_wrapper", "callback"}
    constructor = set(inspect.signature(GCSL.__init__).parameters)
    buffer_args = set(inspect.signature(VirtualExperienceReplayBuffer.__init__).parameters)
    for env_id, entry in entries.items():
        assert env_id in gym.registry, env_id
        assert set(entry) - zoo_keys <= constructor, (env_id, set(entry) - zoo_keys - constructor)
        assert entry["replay_buffer_class"] == "VirtualExperienceReplayBuffer"
        assert set(entry["replay_buffer_kwargs"]) <= buffer_args
        assert entry["replay_buffer_kwargs"] == dict(
            virtual_fraction=0.0, actual_fraction=1.0, goal_selection_strategy="future"
        )
        for key in ("n_timesteps", "batch_size", "buffer_size", "learning_starts", "policy_kwargs"):
            assert entry[key] == sac[env_id][key], (env_id, key)
    for line in (HYPERPARAMS_DIR / "gcsl.yml").read_text().splitlines():
        if line.strip().startswith("batch_size:"):
            assert "CPU" in line, line


def test_train_cli_writes_goal_evaluations(tmp_path):
    """python -m sb3_ve.train --algo gcsl uses gcsl.yml and writes the model, evaluations.csv and the GCSL logs."""
    command = [sys.executable, "-m", "sb3_ve.train", "--algo", "gcsl", "--env", "sb3_ve/PointMaze-U-v0", "-f", str(tmp_path)]
    command += ["-n", "400", "--seed", "0", "--env-kwargs", "max_episode_steps:50", "--no-progress-bar"]
    command += ["--goal-eval-freq", "200", "--goal-eval-episodes", "2", "--goal-eval-hardest-episodes", "1"]
    command += [
        "--hyperparams",
        "batch_size:32",
        "learning_starts:100",
        "buffer_size:5000",
        "policy_kwargs:dict(net_arch=[32])",
    ]
    process = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
    assert process.returncode == 0, process.stderr[-3000:]
    run = tmp_path / "gcsl" / "sb3_ve-PointMaze-U-v0_1"
    assert (run / "sb3_ve-PointMaze-U-v0.zip").is_file()
    config = yaml.load((run / "sb3_ve-PointMaze-U-v0" / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(config)["exploration"] == "sample" and dict(config)["batch_size"] == 32
    with open(run / "evaluations.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert [int(float(row["timesteps"])) for row in rows] == [200, 400]
    assert "subgoal_mse" not in rows[0] and 0.0 <= float(rows[-1]["success_random"]) <= 1.0
    with open(run / "progress.csv", newline="") as file:
        progress = list(csv.DictReader(file))
    assert any(row.get("train/gcsl_loss") for row in progress)


# ---------------------------------------------------------------------------------------------- learning
@pytest.mark.slow
def test_gcsl_learns_pointmaze_u():
    """
    Budget: 6,000 env steps, batch 64, [64, 64] network, learning_starts 500, seed 0 (about 25-35 s on one core).
    Measured here (50 random tasks, reset seeds 1000+): success 0.34 (seed 0) and 0.54 (seed 1); seeds 2-4:
    0.44, 0.38, 0.48. A uniformly random policy reaches 0.00 / 0.04 (two action seeds). Broken variants at the
    same budget (seed 0): no hindsight goals (every row keeps its commanded goal) 0.00, goals from other
    episodes 0.02. Threshold 0.25.
    """
    model = GCSL(
        "MultiInputPolicy",
        make_u_maze(),
        batch_size=64,
        learning_starts=500,
        buffer_size=100_000,
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=0,
    )
    model.learn(6_000)
    assert goal_success_rate(model, make_u_maze(), n_episodes=50, seed=1000) >= 0.25
