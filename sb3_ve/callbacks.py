"""
Goal-conditioned evaluation during training, as in the paper (§5.1, App. D.1).

:class:`GoalEvalCallback` is an SB3 callback that every ``eval_freq`` environment steps measures

* the success rate on **random tasks** (default 100 episodes) and on the **hardest task** (default 10
  episodes) of a maze (§5.1), and on **cross-side tasks** (default 100 episodes) for the constrained
  U-maze (Fig. 8);
* the mean **final distance** to the goal of each of these evaluations (xy for the mazes: the first two
  goal dims; the whole goal vector for other envs), measured at the last step of each episode (the
  success step for a successful episode, :func:`~sb3_ve.evaluation.goal_success_rate` stops there);
* for :class:`~sb3_ve.VESAC` models on envs with an oracle (the mazes), the **subgoal error** (App. D.1,
  Fig. 10): the MSE between the xy of the subgoal network's mean subgoal and the oracle subgoal's,
  on states visited during the random-task evaluation, and beside it the same error of the
  straight-line midpoint ``(achieved_goal_xy + desired_goal_xy) / 2`` on the same states (a
  baseline a planner should beat: the oracle subgoal follows the maze's corridors);
* the **training wall-clock without evaluation** (``train_time_s``): seconds since training started
  minus the seconds spent in the goal evaluations, the clock of the benchmarks' time to solve.

It logs them with SB3's logger (``eval/success_random``, ``eval/success_hardest``,
``eval/success_cross_side``, ``eval/final_distance_<task>``, ``eval/subgoal_mse``,
``eval/subgoal_mse_midpoint``, ``time/train_time_s``) and appends one row per evaluation to
``evaluations.csv`` in ``log_path``.

Optionally (``stop_metric``) it ends training early, once a success rate has been at least
``stop_threshold`` for ``stop_evaluations`` consecutive evaluations, and writes ``early_stop.json``
into ``log_path``.

The evaluation envs come from the training id (:func:`goal_eval_env_ids`): the registered
``-Hardest`` / ``-CrossSide`` / ``-Far`` ids of :mod:`sb3_ve.envs.registration` of the same version.

:class:`VirtualExperienceLoggerCallback` logs the curriculum statistics of a
:class:`~sb3_ve.buffers.VirtualExperienceReplayBuffer` with any SB3 algorithm.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

from sb3_ve.buffers import VirtualExperienceReplayBuffer, reward_goal_keys
from sb3_ve.envs.mazes import MazeOracle
from sb3_ve.envs.registration import MULTIWORLD_ANT_EVAL_IDS, maze_env_id
from sb3_ve.evaluation import goal_success_rate

#: evaluation tasks in the order of the CSV columns
EVAL_TASKS = ("random", "hardest", "cross_side")
#: default number of evaluation episodes per task (paper §5.1: 100 random-task, 10 hardest-task episodes)
DEFAULT_EVAL_EPISODES: dict[str, int] = {"random": 100, "hardest": 10, "cross_side": 100}
#: name of the per-run evaluation file
EVALUATIONS_FILE = "evaluations.csv"
#: name of the file written into ``log_path`` when the early-stop rule ends training
EARLY_STOP_FILE = "early_stop.json"


def read_evaluations(path: str | Path) -> dict[str, np.ndarray]:
    """
    Read a run's ``evaluations.csv`` (written by :class:`GoalEvalCallback`).

    :param path: the file, or the run directory holding it
    :return: column name -> float array (one entry per evaluation; empty cells are NaN)
    :raises ValueError: for a file without rows
    """
    path = Path(path)
    if path.is_dir():
        path = path / EVALUATIONS_FILE
    with open(path, newline="") as file:
        rows = list(csv.DictReader(file))
    if not rows:
        raise ValueError(f"{path} holds no evaluation yet.")
    return {key: np.array([float(row[key]) if row[key] not in ("", None) else math.nan for row in rows]) for key in rows[0]}


_MAZE_ID = re.compile(
    r"^sb3_ve/(?P<agent>PointMaze|AntMaze)-(?P<maze>U|S|W|Pi|Large|Giant)(?P<full>-FullState)?"
    r"(?P<task>-Hardest|-Constrained|-CrossSide|-Stitch|-Far)?-v(?P<version>[01])$"
)


def goal_eval_env_ids(env_id: str) -> dict[str, str]:
    """
    Registered ids of the evaluation envs of a training id.

    * mazes ``sb3_ve/{Agent}-{M}[-FullState][-Constrained|-Stitch]-v{0,1}``: ``random`` is the maze's
      uniform-task id of the same version (random start and goal cells over the whole maze, also for
      the constrained and stitching training ids), ``hardest`` its ``-Hardest`` id, for the
      constrained U-maze ``cross_side`` its ``-CrossSide`` id and for the stitching split of the big
      mazes (``-Stitch-v1``) ``far`` its ``-Far-v1`` id;
    * the authors' Ant mazes ``sb3_ve/{M}[-XY][-Hardest]-v0`` (``AntULong``, ...): ``random`` is the
      training-task id, ``hardest`` its ``-Hardest-v0`` id (:data:`~sb3_ve.envs.registration.MULTIWORLD_ANT_EVAL_IDS`);
    * any other id (``sb3_ve/Reacher7DoF-v0``, ``FetchReach-v4``, ...): ``random`` only, the id itself.

    :param env_id: the training env id
    :return: evaluation task name -> env id
    :raises ValueError: for a maze id of a maze, task or version that has no registered id
    """
    if env_id in MULTIWORLD_ANT_EVAL_IDS:
        return dict(MULTIWORLD_ANT_EVAL_IDS[env_id])
    match = _MAZE_ID.match(env_id)
    if match is None:
        return {"random": env_id}
    agent, maze, version = match["agent"], match["maze"], int(match["version"])
    goal_type = "full_state" if match["full"] else "xy"
    ids = {
        "random": maze_env_id(agent, maze, goal_type, "uniform", version),
        "hardest": maze_env_id(agent, maze, goal_type, "hardest", version),
    }
    if match["task"] in ("-Constrained", "-CrossSide"):
        ids["cross_side"] = maze_env_id(agent, maze, goal_type, "cross_side", version)
    if match["task"] in ("-Stitch", "-Far"):
        ids["far"] = maze_env_id(agent, maze, goal_type, "far", version)
    return ids


class EpisodeRecorder(gym.Wrapper):
    """
    Record, without changing anything, the final goal distance of each episode and the visited observations.

    :param env: a goal-conditioned env (dict observations with ``achieved_goal`` and ``desired_goal``)
    :param distance_dims: number of leading goal dims of the distance (2: xy of a maze goal); None: all
    :param record_observations: keep every observation (reset and step) for the subgoal error
    """

    def __init__(self, env: gym.Env, distance_dims: int | None = None, record_observations: bool = False):
        super().__init__(env)
        self.distance_dims = distance_dims
        # image goals: the distance between the paired goal states, not between pixels
        self._goal_keys = reward_goal_keys(env.observation_space)  # type: ignore[arg-type]
        self.record_observations = record_observations
        self.final_distances: list[float] = []
        self.observations: list[dict[str, np.ndarray]] = []
        self._last_distance: float | None = None

    def _distance(self, obs: dict[str, np.ndarray]) -> float:
        dims = slice(None) if self.distance_dims is None else slice(0, self.distance_dims)
        achieved_key, desired_key = self._goal_keys
        achieved = np.asarray(obs[achieved_key], dtype=np.float64)[dims]
        return float(np.linalg.norm(achieved - np.asarray(obs[desired_key], dtype=np.float64)[dims]))

    def _record(self, obs: dict[str, np.ndarray]) -> None:
        self._last_distance = self._distance(obs)
        if self.record_observations:
            self.observations.append({key: np.array(value, copy=True) for key, value in obs.items()})

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Close the previous episode's record and reset."""
        self.end_episode()
        obs, info = self.env.reset(**kwargs)
        self._record(obs)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step and record the distance (and the observation)."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._record(obs)
        return obs, reward, terminated, truncated, info

    def end_episode(self) -> None:
        """Store the current episode's last distance (called by ``reset``; call it after the last episode)."""
        if self._last_distance is not None:
            self.final_distances.append(self._last_distance)
            self._last_distance = None

    def clear(self) -> None:
        """Forget everything recorded so far."""
        self.final_distances, self.observations, self._last_distance = [], [], None


class _NormalizeObservation(gym.ObservationWrapper):
    """Normalise observations with a training ``VecNormalize``'s current statistics (for ``model.predict``)."""

    def __init__(self, env: gym.Env, vec_normalize: VecNormalize):
        super().__init__(env)
        self.vec_normalize = vec_normalize

    def observation(self, observation: Any) -> Any:
        return self.vec_normalize.normalize_obs(observation)


def subgoal_error(model: Any, oracle: MazeOracle, observations: Mapping[str, np.ndarray], batch_size: int = 1024) -> float:
    """
    MSE between the xy of a VESAC subgoal network's mean subgoal and the oracle subgoal (App. D.1).

    :param model: a :class:`~sb3_ve.VESAC` model (it needs ``policy.plan`` and ``policy.obs_to_tensor``),
        trained without observation normalisation
    :param oracle: the env's oracle (``env.unwrapped.oracle``)
    :param observations: batch of goal-conditioned observations (dict of arrays with a leading batch dim)
    :param batch_size: rows per forward pass
    :return: mean over rows of the squared xy error. The oracle subgoal is the path midpoint, so
        with k > 1 subgoals the one at index ``k // 2`` (0-based) is compared
    """
    n = len(observations["desired_goal"])
    errors = []
    for start in range(0, n, batch_size):
        batch = {key: np.asarray(value[start : start + batch_size]) for key, value in observations.items()}
        obs_tensor, _ = model.policy.obs_to_tensor(batch)
        with th.no_grad():
            mean, _ = model.policy.plan(obs_tensor)
        subgoals = mean[:, mean.shape[1] // 2].cpu().numpy()
        errors.append(oracle.subgoal_mse(subgoals, batch, batch["desired_goal"]) * len(batch["desired_goal"]))
    return float(np.sum(errors) / n)


def midpoint_subgoal_error(oracle: MazeOracle, observations: Mapping[str, np.ndarray]) -> float:
    """
    The subgoal error (as :func:`subgoal_error`) of the straight-line midpoint, a planner-free baseline.

    The midpoint ``(achieved_goal_xy + desired_goal_xy) / 2`` ignores the walls; the oracle subgoal is
    the midpoint of the shortest path through the maze, so they differ where the path bends.

    :param oracle: the env's oracle (``env.unwrapped.oracle``)
    :param observations: batch of goal-conditioned observations (dict of arrays with a leading batch
        dim; ``achieved_goal`` and ``desired_goal`` are used)
    :return: mean over rows and the two xy dims of the squared difference between the straight-line
        midpoint and the oracle subgoal's xy
    """
    achieved = np.asarray(observations["achieved_goal"], dtype=np.float64)
    desired = np.asarray(observations["desired_goal"], dtype=np.float64)
    midpoint = (achieved[..., :2] + desired[..., :2]) / 2.0
    oracle_xy = oracle.subgoal_xy({"achieved_goal": achieved}, desired)
    return float(np.mean((midpoint - oracle_xy) ** 2))


class GoalEvalCallback(BaseCallback):
    """
    Periodic success-rate evaluation on random / hardest / cross-side tasks (paper §5.1) with CSV output.

    Each evaluation runs :func:`~sb3_ve.evaluation.goal_success_rate` (deterministic actions, episodes
    seeded ``seed, seed + 1, ...``, so every evaluation sees the same tasks) on each env of
    ``eval_envs``, logs ``eval/success_<task>`` and ``eval/final_distance_<task>`` (plus
    ``eval/subgoal_mse`` and ``eval/subgoal_mse_midpoint`` for VESAC on envs with an oracle) with the
    model's logger, dumps the logger, and appends a row to ``<log_path>/evaluations.csv`` with the
    columns ``timesteps``, ``time_elapsed`` (seconds since training started), ``train_time_s``
    (``time_elapsed`` minus the seconds spent in this callback's evaluations: the training
    wall-clock without evaluation), ``success_<task>``, ``final_distance_<task>`` per task and
    ``subgoal_mse``, ``subgoal_mse_midpoint`` when measured. Build it from a training id with
    :meth:`from_env_id`.

    With ``stop_metric``, training ends (``_on_step`` returns False) right after the evaluation at
    which ``stop_metric`` has been ``>= stop_threshold`` for the last ``stop_evaluations``
    evaluations in a row; :attr:`stopped_early` then holds the rule and the step, also written to
    ``<log_path>/early_stop.json``.

    :param eval_envs: task name -> single (non-vectorised) evaluation env; the task names are column
        names, usually ``random``, ``hardest`` and ``cross_side`` (:func:`goal_eval_env_ids`)
    :param n_eval_episodes: task name -> number of episodes; tasks left out take
        :data:`DEFAULT_EVAL_EPISODES` (100 random, 10 hardest, 100 cross-side; 100 for other names)
    :param eval_freq: evaluate every this many environment steps (counted over all training envs)
    :param log_path: folder of ``evaluations.csv``; None writes no file (logging only)
    :param seed: reset seed of the first episode of each evaluation
    :param distance_dims: leading goal dims of the final distance; None: 2 for envs with a maze
        oracle (xy), else all
    :param subgoal_error_states: at most this many states of the random-task evaluation (drawn
        uniformly with a fixed seed) enter the subgoal error; 0 disables it
    :param eval_at_end: also evaluate when training ends (unless the last evaluation was at that step)
    :param stop_metric: a success column (``success_<task>`` of a task of ``eval_envs``) whose value
        ends training early; None (default): never stop early
    :param stop_threshold: the value ``stop_metric`` must reach (``>=``)
    :param stop_evaluations: for this many consecutive evaluations
    :param verbose: 1 prints a line per evaluation
    """

    def __init__(
        self,
        eval_envs: Mapping[str, gym.Env],
        n_eval_episodes: Mapping[str, int] | None = None,
        eval_freq: int = 5_000,
        log_path: str | None = None,
        seed: int = 10_000,
        distance_dims: int | None = None,
        subgoal_error_states: int = 1024,
        eval_at_end: bool = True,
        stop_metric: str | None = None,
        stop_threshold: float = 0.8,
        stop_evaluations: int = 2,
        verbose: int = 1,
    ):
        super().__init__(verbose=verbose)
        if not eval_envs:
            raise ValueError("GoalEvalCallback needs at least one evaluation env, e.g. {'random': env}.")
        if eval_freq < 1:
            raise ValueError(f"eval_freq must be >= 1 environment step, got {eval_freq}.")
        n_eval_episodes = dict(n_eval_episodes or {})
        unknown = sorted(set(n_eval_episodes) - set(eval_envs))
        if unknown:
            raise ValueError(f"n_eval_episodes names tasks without an env: {unknown}; tasks are {sorted(eval_envs)}.")
        self.n_eval_episodes = {
            task: int(n_eval_episodes.get(task, DEFAULT_EVAL_EPISODES.get(task, 100))) for task in eval_envs
        }
        bad = {task: n for task, n in self.n_eval_episodes.items() if n < 1}
        if bad:
            raise ValueError(f"Every task needs at least one evaluation episode, got {bad}.")
        if stop_metric is not None:
            allowed = sorted(f"success_{task}" for task in eval_envs)
            if stop_metric not in allowed:
                raise ValueError(
                    f"stop_metric must be a success column of the evaluated tasks, one of {allowed}; got {stop_metric!r}."
                )
            if stop_evaluations < 1:
                raise ValueError(f"stop_evaluations must be >= 1 evaluation, got {stop_evaluations}.")
        self.stop_metric = stop_metric
        self.stop_threshold = float(stop_threshold)
        self.stop_evaluations = int(stop_evaluations)
        #: None, or the early stop: ``{"metric", "threshold", "evaluations", "timesteps"}``
        self.stopped_early: dict[str, Any] | None = None
        self.oracle = self._find_oracle(eval_envs)
        if distance_dims is None and self.oracle is not None:
            distance_dims = 2
        self.recorders = {
            task: EpisodeRecorder(env, distance_dims, record_observations=task == "random" and subgoal_error_states > 0)
            for task, env in eval_envs.items()
        }
        self.eval_freq = int(eval_freq)
        self.log_path = log_path
        self.seed = int(seed)
        self.subgoal_error_states = int(subgoal_error_states)
        self.eval_at_end = eval_at_end
        #: the rows written so far (also kept when ``log_path`` is None)
        self.evaluations: list[dict[str, float]] = []
        self._next_eval = self.eval_freq
        self._last_eval_timesteps = -1
        self._start_time = time.time()
        #: seconds spent in this callback's evaluations so far
        self.evaluation_time = 0.0
        self._warned_normalized_subgoals = False

    @classmethod
    def from_env_id(
        cls,
        env_id: str,
        env_kwargs: Mapping[str, Any] | None = None,
        wrapper: Callable[[gym.Env], gym.Env] | None = None,
        n_eval_episodes: Mapping[str, int] | None = None,
        **kwargs: Any,
    ) -> GoalEvalCallback:
        """
        Build the callback with the evaluation envs of a training id (:func:`goal_eval_env_ids`).

        :param env_id: training env id, e.g. ``sb3_ve/PointMaze-U-Constrained-v0``
        :param env_kwargs: keyword arguments of ``gym.make`` for every evaluation env (e.g. ``max_episode_steps``)
        :param wrapper: env wrapper of the training env (RL Zoo's ``env_wrapper``), applied to each
        :param n_eval_episodes: task name -> episodes (tasks the env id has no env for are ignored)
        :param kwargs: the other arguments of :class:`GoalEvalCallback`
        :return: the callback
        """
        ids = goal_eval_env_ids(env_id)
        envs: dict[str, gym.Env] = {}
        for task, task_id in ids.items():
            env = gym.make(task_id, **dict(env_kwargs or {}))
            envs[task] = wrapper(env) if wrapper is not None else env
        episodes = {task: n for task, n in (n_eval_episodes or {}).items() if task in envs}
        return cls(envs, n_eval_episodes=episodes, **kwargs)

    @staticmethod
    def _find_oracle(eval_envs: Mapping[str, gym.Env]) -> MazeOracle | None:
        env = eval_envs.get("random", next(iter(eval_envs.values())))
        oracle = getattr(env.unwrapped, "oracle", None)
        return oracle if isinstance(oracle, MazeOracle) else None

    @property
    def csv_path(self) -> str | None:
        """Path of ``evaluations.csv`` (None without ``log_path``)."""
        return None if self.log_path is None else os.path.join(self.log_path, EVALUATIONS_FILE)

    def _init_callback(self) -> None:
        if self.log_path is not None:
            os.makedirs(self.log_path, exist_ok=True)
        self._start_time = time.time()
        self.evaluation_time = 0.0
        self._next_eval = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next_eval:
            while self._next_eval <= self.num_timesteps:
                self._next_eval += self.eval_freq
            self.evaluate()
            if self.should_stop():
                self._stop()
                return False
        return True

    def should_stop(self) -> bool:
        """Whether the early-stop rule holds: ``stop_metric >= stop_threshold`` in the last ``stop_evaluations`` rows."""
        if self.stop_metric is None or len(self.evaluations) < self.stop_evaluations:
            return False
        recent = self.evaluations[-self.stop_evaluations :]
        return all(row.get(self.stop_metric, -np.inf) >= self.stop_threshold for row in recent)

    def _stop(self) -> None:
        self.stopped_early = {
            "metric": self.stop_metric,
            "threshold": self.stop_threshold,
            "evaluations": self.stop_evaluations,
            "timesteps": int(self.num_timesteps),
        }
        if self.verbose >= 1:
            print(
                f"Goal evaluation: {self.stop_metric} >= {self.stop_threshold:g} in {self.stop_evaluations} evaluations "
                f"in a row: training stops early at {self.num_timesteps} steps."
            )
        if self.log_path is not None:
            with open(os.path.join(self.log_path, EARLY_STOP_FILE), "w") as file:
                json.dump(self.stopped_early, file, indent=2)

    def _on_training_end(self) -> None:
        if self.eval_at_end and self._last_eval_timesteps != self.num_timesteps:
            self.evaluate()

    def _policy_env(self, recorder: EpisodeRecorder) -> gym.Env:
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None and vec_normalize.norm_obs:
            return _NormalizeObservation(recorder, vec_normalize)
        return recorder

    def evaluate(self) -> dict[str, float]:
        """
        Run one evaluation now, log it and append it to ``evaluations.csv``.

        :return: the row: ``timesteps``, ``time_elapsed``, ``train_time_s``, ``success_<task>``,
            ``final_distance_<task>`` and, when measured, ``subgoal_mse`` and ``subgoal_mse_midpoint``
        """
        started = time.time()
        elapsed = started - self._start_time
        row: dict[str, float] = {
            "timesteps": float(self.num_timesteps),
            "time_elapsed": elapsed,
            "train_time_s": elapsed - self.evaluation_time,
        }
        for task, recorder in self.recorders.items():
            recorder.clear()
            success = goal_success_rate(self.model, self._policy_env(recorder), self.n_eval_episodes[task], self.seed)
            recorder.end_episode()
            row[f"success_{task}"] = success
            row[f"final_distance_{task}"] = float(np.mean(recorder.final_distances))
        errors = self._subgoal_errors()
        if errors is not None:
            row["subgoal_mse"], row["subgoal_mse_midpoint"] = errors
        for key, value in row.items():
            if key not in ("timesteps", "time_elapsed", "train_time_s"):
                self.logger.record(f"eval/{key}", value)
        self.logger.record("time/train_time_s", row["train_time_s"])
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)
        if self.verbose >= 1:
            scores = ", ".join(f"{key}={value:.3g}" for key, value in row.items() if key != "time_elapsed")
            print(f"Goal evaluation: {scores}")
        self._write(row)
        self.evaluations.append(row)
        self._last_eval_timesteps = self.num_timesteps
        self.evaluation_time += time.time() - started
        return row

    def _subgoal_errors(self) -> tuple[float, float] | None:
        """(subgoal network's error, straight-line midpoint's error) on the same random-task states, or None."""
        recorder = self.recorders.get("random")
        if self.oracle is None or recorder is None or not recorder.observations or not hasattr(self.model, "subgoal_net"):
            return None
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None and vec_normalize.norm_obs:
            if not self._warned_normalized_subgoals:
                self._warned_normalized_subgoals = True
                warnings.warn("GoalEvalCallback: no subgoal error with VecNormalize(norm_obs=True) (subgoals are normalised).")
            return None
        rng = np.random.default_rng(self.seed)
        picked = rng.permutation(len(recorder.observations))[: self.subgoal_error_states]
        states = {key: np.stack([recorder.observations[i][key] for i in picked]) for key in recorder.observations[0]}
        return subgoal_error(self.model, self.oracle, states), midpoint_subgoal_error(self.oracle, states)

    def _write(self, row: dict[str, float]) -> None:
        path = self.csv_path
        if path is None:
            return
        new = not os.path.exists(path) or os.path.getsize(path) == 0
        with open(path, "a", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow(row)


class VirtualExperienceLoggerCallback(BaseCallback):
    """
    Log a :class:`~sb3_ve.buffers.VirtualExperienceReplayBuffer`'s curriculum statistics with any SB3 algorithm.

    :class:`~sb3_ve.VESAC` logs them itself; with SAC, TD3 or TQC pass this callback to ``learn``.
    The keys are listed in :meth:`~sb3_ve.buffers.VirtualExperienceReplayBuffer.log_stats`.

    :param verbose: verbosity level
    """

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        buffer = getattr(self.model, "replay_buffer", None)
        if not isinstance(buffer, VirtualExperienceReplayBuffer):
            raise TypeError(
                "VirtualExperienceLoggerCallback needs a model with replay_buffer_class=VirtualExperienceReplayBuffer."
            )
        buffer.log_stats(self.logger)
