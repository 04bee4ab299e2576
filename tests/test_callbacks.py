"""GoalEvalCallback: random / hardest / cross-side success, final distance, subgoal error, evaluations.csv."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.logger import configure

import sb3_ve  # noqa: F401  (registers the env ids)
from sb3_ve import VESAC, VirtualExperienceReplayBuffer
from sb3_ve.callbacks import EpisodeRecorder, GoalEvalCallback, goal_eval_env_ids, subgoal_error
from sb3_ve.evaluation import goal_success_rate

STEPS = 30  # episode length of the test mazes


def _rows(path) -> list[dict[str, str]]:
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


class ZeroPolicy:
    """Stands in for a model: always the zero action (the point mass stays where it starts)."""

    def predict(self, obs, deterministic=True):
        return np.zeros(2, dtype=np.float32), None


def test_eval_env_ids_from_training_ids():
    """Hardest and cross-side ids are derived from the training id; other envs evaluate on themselves."""
    assert goal_eval_env_ids("sb3_ve/PointMaze-U-v0") == {
        "random": "sb3_ve/PointMaze-U-v0",
        "hardest": "sb3_ve/PointMaze-U-Hardest-v0",
    }
    assert goal_eval_env_ids("sb3_ve/AntMaze-W-FullState-v0")["hardest"] == "sb3_ve/AntMaze-W-FullState-Hardest-v0"
    assert goal_eval_env_ids("sb3_ve/AntMaze-U-FullState-Constrained-v0") == {
        "random": "sb3_ve/AntMaze-U-FullState-v0",
        "hardest": "sb3_ve/AntMaze-U-FullState-Hardest-v0",
        "cross_side": "sb3_ve/AntMaze-U-FullState-CrossSide-v0",
    }
    assert goal_eval_env_ids("sb3_ve/Reacher7DoF-v0") == {"random": "sb3_ve/Reacher7DoF-v0"}
    for ids in map(goal_eval_env_ids, ["sb3_ve/PointMaze-Pi-v0", "sb3_ve/PointMaze-U-Constrained-v0"]):
        assert all(env_id in gym.registry for env_id in ids.values())


def test_recorder_final_distance_matches_a_manual_rollout():
    """The recorded final xy distance is the distance at the last step of each episode of goal_success_rate."""
    recorder = EpisodeRecorder(gym.make("sb3_ve/PointMaze-U-v0", max_episode_steps=10), distance_dims=2)
    goal_success_rate(ZeroPolicy(), recorder, n_episodes=3, seed=5)
    recorder.end_episode()
    env = gym.make("sb3_ve/PointMaze-U-v0", max_episode_steps=10)
    expected = []
    for episode in range(3):
        obs, _ = env.reset(seed=5 + episode)
        for _ in range(10):
            obs, *_ = env.step(np.zeros(2, dtype=np.float32))
        expected.append(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
    np.testing.assert_allclose(recorder.final_distances, expected)


@pytest.fixture(scope="module")
def trained_vesac(tmp_path_factory):
    """A tiny VESAC trained 300 steps with the callback (eval every 150 steps), and its log folder."""
    folder = tmp_path_factory.mktemp("eval")
    model = VESAC(
        "MultiInputPolicy",
        gym.make("sb3_ve/PointMaze-U-v0", max_episode_steps=STEPS),
        replay_buffer_class=VirtualExperienceReplayBuffer,
        replay_buffer_kwargs=dict(n_candidates=4, density_batch_size=32, density_warmup_updates=2),
        batch_size=16,
        learning_starts=100,
        buffer_size=2_000,
        policy_kwargs=dict(net_arch=[16, 16]),
        subgoal_net_arch=[16, 16],
        n_subgoal_samples=2,
        seed=0,
    )
    model.set_logger(configure(str(folder), ["csv"]))
    callback = GoalEvalCallback.from_env_id(
        "sb3_ve/PointMaze-U-v0",
        env_kwargs={"max_episode_steps": STEPS},
        n_eval_episodes={"random": 3, "hardest": 2, "cross_side": 5},
        eval_freq=150,
        log_path=str(folder),
        verbose=0,
    )
    model.learn(300, callback=callback)
    return model, callback, folder


def test_callback_logs_and_writes_evaluations(trained_vesac):
    """Every eval_freq steps (and not twice at the end): success, final distance and subgoal error, logged and in CSV."""
    _, callback, folder = trained_vesac
    rows = _rows(folder / "evaluations.csv")
    assert [float(row["timesteps"]) for row in rows] == [150.0, 300.0]
    assert list(rows[0]) == [
        "timesteps",
        "time_elapsed",
        "success_random",
        "final_distance_random",
        "success_hardest",
        "final_distance_hardest",
        "subgoal_mse",
    ]
    assert callback.n_eval_episodes == {"random": 3, "hardest": 2}
    for row in rows:
        assert float(row["success_random"]) in (0.0, 1 / 3, 2 / 3, 1.0)
        assert float(row["success_hardest"]) in (0.0, 0.5, 1.0)
        assert float(row["final_distance_random"]) > 0 and float(row["subgoal_mse"]) >= 0
    assert len(callback.recorders["random"].final_distances) == 3
    progress = _rows(folder / "progress.csv")
    logged = [row for row in progress if row.get("eval/success_random")]
    assert len(logged) == 2
    for key in ("eval/success_hardest", "eval/final_distance_random", "eval/final_distance_hardest", "eval/subgoal_mse"):
        assert logged[-1][key] != ""


def test_subgoal_error_is_the_oracle_mse(trained_vesac):
    """subgoal_error equals the oracle's MSE of the subgoal network's mean on the same states."""
    model, callback, _ = trained_vesac
    observations = callback.recorders["random"].observations
    states = {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}
    oracle = callback.oracle
    mean, _ = model.policy.plan(model.policy.obs_to_tensor(states)[0])
    expected = oracle.subgoal_mse(mean[:, 0].detach().numpy(), states, states["desired_goal"])
    assert subgoal_error(model, oracle, states, batch_size=7) == pytest.approx(expected, rel=1e-5)


def test_cross_side_success_for_constrained_envs(tmp_path):
    """A constrained U-maze adds the cross-side evaluation; a SAC model gets no subgoal error."""
    env = gym.make("sb3_ve/PointMaze-U-Constrained-v0", max_episode_steps=STEPS)
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, policy_kwargs=dict(net_arch=[8]), seed=0)
    model.set_logger(configure(None, []))
    callback = GoalEvalCallback.from_env_id(
        "sb3_ve/PointMaze-U-Constrained-v0",
        env_kwargs={"max_episode_steps": STEPS},
        n_eval_episodes={"random": 2, "hardest": 1, "cross_side": 2},
        log_path=str(tmp_path),
        verbose=0,
    )
    callback.init_callback(model)
    row = callback.evaluate()
    assert set(row) == {
        "timesteps",
        "time_elapsed",
        "success_random",
        "final_distance_random",
        "success_hardest",
        "final_distance_hardest",
        "success_cross_side",
        "final_distance_cross_side",
    }
    cross = callback.recorders["cross_side"]
    assert len(cross.final_distances) == 2
    assert list(_rows(tmp_path / "evaluations.csv")[0]) == list(row)


def test_callback_rejects_bad_arguments():
    """Missing envs, tasks without envs, zero episodes and a zero frequency are refused."""
    env = gym.make("sb3_ve/PointMaze-U-v0", max_episode_steps=STEPS)
    with pytest.raises(ValueError, match="at least one evaluation env"):
        GoalEvalCallback({})
    with pytest.raises(ValueError, match="tasks without an env"):
        GoalEvalCallback({"random": env}, n_eval_episodes={"hardest": 3})
    with pytest.raises(ValueError, match="at least one evaluation episode"):
        GoalEvalCallback({"random": env}, n_eval_episodes={"random": 0})
    with pytest.raises(ValueError, match="eval_freq"):
        GoalEvalCallback({"random": env}, eval_freq=0)
