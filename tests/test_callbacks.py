"""GoalEvalCallback: random / hardest / cross-side success, final distance, subgoal error, evaluations.csv."""

from __future__ import annotations

import csv
import json
import time

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.logger import configure

import sb3_ve
import sb3_ve.callbacks
from sb3_ve import VESAC, VirtualExperienceReplayBuffer
from sb3_ve.callbacks import (
    EARLY_STOP_FILE,
    EpisodeRecorder,
    GoalEvalCallback,
    goal_eval_env_ids,
    midpoint_subgoal_error,
    subgoal_error,
)
from sb3_ve.envs.mazes import make_maze_oracle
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
        policy_kwargs=dict(net_arch=[16, 16], subgoal_net_arch=[16, 16]),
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
        "train_time_s",
        "success_random",
        "final_distance_random",
        "success_hardest",
        "final_distance_hardest",
        "subgoal_mse",
        "subgoal_mse_midpoint",
    ]
    assert callback.n_eval_episodes == {"random": 3, "hardest": 2}
    for row in rows:
        assert float(row["success_random"]) in (0.0, 1 / 3, 2 / 3, 1.0)
        assert float(row["success_hardest"]) in (0.0, 0.5, 1.0)
        assert float(row["final_distance_random"]) > 0 and float(row["subgoal_mse"]) >= 0
        assert 0 < float(row["train_time_s"]) <= float(row["time_elapsed"])
    assert len(callback.recorders["random"].final_distances) == 3
    progress = _rows(folder / "progress.csv")
    logged = [row for row in progress if row.get("eval/success_random")]
    assert len(logged) == 2
    for key in (
        "eval/success_hardest",
        "eval/final_distance_random",
        "eval/final_distance_hardest",
        "eval/subgoal_mse",
        "eval/subgoal_mse_midpoint",
        "time/train_time_s",
    ):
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


def test_midpoint_baseline_is_the_straight_line_midpoints_error(trained_vesac):
    """
    subgoal_mse_midpoint is the oracle error of (achieved_xy + desired_xy) / 2 on the states of subgoal_mse;
    on the U-maze's hardest task the straight midpoint is in the wall, 2 cells from the oracle's.
    """
    _, callback, folder = trained_vesac
    observations = callback.recorders["random"].observations
    assert 0 < len(observations) <= callback.subgoal_error_states  # all states enter both errors
    achieved = np.stack([obs["achieved_goal"] for obs in observations])
    desired = np.stack([obs["desired_goal"] for obs in observations])
    oracle_xy = callback.oracle.grid.oracle_xy(achieved, desired)
    expected = np.mean(((achieved + desired) / 2 - oracle_xy) ** 2)
    assert callback.evaluations[-1]["subgoal_mse_midpoint"] == pytest.approx(expected, rel=1e-9)
    assert float(_rows(folder / "evaluations.csv")[-1]["subgoal_mse_midpoint"]) == pytest.approx(expected, rel=1e-9)
    # hardest U task: start (-1, 1), goal (-1, -1); straight midpoint (-1, 0) is in the wall, the oracle's is (1, 0)
    oracle = make_maze_oracle("U")
    states = {"achieved_goal": np.array([[-1.0, 1.0], [1.0, 1.0]]), "desired_goal": np.array([[-1.0, -1.0], [1.0, -1.0]])}
    # second row: start and goal on the right arm, path straight down: both midpoints at (1, 0)
    assert midpoint_subgoal_error(oracle, states) == pytest.approx((2.0**2 + 0.0) / 4)
    full = make_maze_oracle("U", agent="point", goal_type="full_state")
    full_states = {key: np.concatenate([value, np.zeros((2, 4))], axis=1) for key, value in states.items()}
    assert midpoint_subgoal_error(full, full_states) == pytest.approx(1.0)  # xy dims only


def test_train_time_excludes_evaluation_time(monkeypatch, tmp_path):
    """train_time_s = time_elapsed minus the time of the earlier evaluations (slowed down here by 0.3 s each)."""
    real = sb3_ve.callbacks.goal_success_rate

    def slow(*args, **kwargs):
        time.sleep(0.3)
        return real(*args, **kwargs)

    monkeypatch.setattr(sb3_ve.callbacks, "goal_success_rate", slow)
    env = gym.make("sb3_ve/PointMaze-U-v0", max_episode_steps=5)
    model = SAC("MultiInputPolicy", env, policy_kwargs=dict(net_arch=[8]), learning_starts=1000, seed=0)
    model.set_logger(configure(None, []))
    callback = GoalEvalCallback.from_env_id(
        "sb3_ve/PointMaze-U-v0",
        env_kwargs={"max_episode_steps": 5},
        n_eval_episodes={"random": 1, "hardest": 1},
        eval_freq=20,
        log_path=str(tmp_path),
        verbose=0,
    )
    model.learn(60, callback=callback)
    rows = callback.evaluations
    assert [row["timesteps"] for row in rows] == [20.0, 40.0, 60.0]
    gaps = [row["time_elapsed"] - row["train_time_s"] for row in rows]
    assert gaps[0] == pytest.approx(0.0, abs=1e-6)
    # two tasks per evaluation, 0.3 s each: at least 0.6 s more evaluation time before each later row
    assert gaps[1] >= 0.6 and gaps[2] >= gaps[1] + 0.6
    assert callback.evaluation_time >= 1.8
    # and the training clock is far below the wall clock (60 steps of a tiny SAC take well under 1.8 s)
    assert rows[-1]["train_time_s"] < rows[-1]["time_elapsed"] - 1.2


def _stop_callback(tmp_path, **kwargs):
    return GoalEvalCallback.from_env_id(
        "sb3_ve/PointMaze-U-v0",
        env_kwargs={"max_episode_steps": 5},
        n_eval_episodes={"random": 1, "hardest": 1},
        log_path=str(tmp_path),
        verbose=0,
        **kwargs,
    )


def test_early_stop_rule(tmp_path):
    """The rule needs stop_evaluations consecutive rows >= threshold; training then ends at that evaluation."""
    callback = _stop_callback(tmp_path, stop_metric="success_hardest", stop_threshold=0.8, stop_evaluations=2)
    callback.evaluations = [{"success_hardest": value} for value in (0.9, 0.5, 0.8)]
    assert not callback.should_stop()  # 0.5 breaks the run: only one row in a row
    callback.evaluations.append({"success_hardest": 1.0})
    assert callback.should_stop()
    assert not _stop_callback(tmp_path).should_stop()  # no rule: never
    with pytest.raises(ValueError, match="success column"):
        _stop_callback(tmp_path, stop_metric="success_cross_side")  # no cross-side task on this maze
    with pytest.raises(ValueError, match="stop_evaluations"):
        _stop_callback(tmp_path, stop_metric="success_random", stop_evaluations=0)

    # threshold 0: reached at every evaluation, so training stops at the 2nd (step 40 of 1000)
    env = gym.make("sb3_ve/PointMaze-U-v0", max_episode_steps=5)
    model = SAC("MultiInputPolicy", env, policy_kwargs=dict(net_arch=[8]), learning_starts=1000, seed=0)
    model.set_logger(configure(None, []))
    callback = _stop_callback(tmp_path, eval_freq=20, stop_metric="success_random", stop_threshold=0.0, stop_evaluations=2)
    model.learn(1000, callback=callback)
    assert model.num_timesteps == 40
    assert [row["timesteps"] for row in callback.evaluations] == [20.0, 40.0]  # no extra evaluation at the end
    expected = {"metric": "success_random", "threshold": 0.0, "evaluations": 2, "timesteps": 40}
    assert callback.stopped_early == expected
    assert json.loads((tmp_path / EARLY_STOP_FILE).read_text()) == expected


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
        "train_time_s",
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
