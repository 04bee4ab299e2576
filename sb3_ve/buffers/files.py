"""
Saving and loading replay buffers: reading a file written by ``save_replay_buffer`` with errors that name it,
the checks a loaded buffer must pass before a model takes it (its env, its n-step returns), and building a
model's buffer without an env.
"""

from __future__ import annotations

import io
import math
import pathlib
import pickle

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.save_util import open_path
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_ve.buffers.goal_spaces import vec_env_id

#: What the readers take: a path (``.pkl`` is appended if it does not exist, as SB3 does) or an open binary file
ReplayBufferPath = str | pathlib.Path | io.BufferedIOBase


def _read_replay_buffer(path: ReplayBufferPath, verbose: int = 0) -> tuple[ReplayBuffer, str]:
    file = open_path(path, "r", verbose=verbose, suffix="pkl")
    name = str(getattr(file, "name", None) or path)
    try:
        buffer = pickle.load(file)
    except Exception as error:
        raise ValueError(
            f"Could not read the replay buffer file {name} ({type(error).__name__}: {error}). The file is truncated or "
            "corrupt (e.g. an interrupted save or a partial copy), is not a file written by save_replay_buffer, or was "
            "written by incompatible versions of sb3-ve / Stable-Baselines3. Save the buffer again with "
            "model.save_replay_buffer(path), or train on without it."
        ) from error
    finally:
        if isinstance(path, (str, pathlib.Path)):
            file.close()
    if not isinstance(buffer, ReplayBuffer):
        raise ValueError(
            f"{name} holds a {type(buffer).__name__}, not a replay buffer: pass a file written by save_replay_buffer."
        )
    return buffer, name


def read_replay_buffer(path: ReplayBufferPath, verbose: int = 0) -> ReplayBuffer:
    """
    Read a replay buffer written by ``save_replay_buffer``: SB3's ``load_from_pkl``, with errors that
    name the file.

    A truncated or corrupt file raises a ``ValueError`` that names it (SB3 raises a bare
    ``UnpicklingError``). Like every pickle, load only files you trust. The buffer comes back
    without its env (see :func:`load_replay_buffer`).

    :param path: the file (``.pkl`` is appended if the path does not exist, as SB3 does), or an open binary file
    :param verbose: SB3 verbosity of the file opening
    :return: the replay buffer
    :raises ValueError: if the file cannot be unpickled or does not hold a replay buffer
    """
    return _read_replay_buffer(path, verbose)[0]


def _check_n_step_settings(model: OffPolicyAlgorithm, buffer: ReplayBuffer, name: str) -> None:
    """
    Refuse a loaded buffer whose n-step returns differ from those the model trains with.

    The buffer computes each row's n-step return and discount at sampling time (``n_steps``, ``gamma``),
    so a file saved with other settings would silently change the critic's target: the model's
    current buffer (built from its ``n_steps`` / ``replay_buffer_kwargs``) sets what is expected.
    """
    expected = int(getattr(model.replay_buffer, "n_steps", 1)) if model.replay_buffer is not None else 1
    loaded = int(getattr(buffer, "n_steps", 1))
    how = (
        "build the model with the same setting (VESAC: n_steps=...; SAC with this buffer class: "
        "replay_buffer_kwargs=dict(n_steps=..., gamma=...)), or change the file's: "
        "buffer = read_replay_buffer(path); buffer.n_steps, buffer.gamma = ...; "
        "stable_baselines3.common.save_util.save_to_pkl(path, buffer) (the stored transitions do not depend on them)."
    )
    if loaded != expected:
        raise ValueError(
            f"Cannot load the replay buffer {name}: it samples {loaded}-step returns, the model trains with "
            f"{expected}-step returns. To load it, {how}"
        )
    gamma = float(getattr(buffer, "gamma", model.gamma))
    if loaded > 1 and not math.isclose(gamma, float(model.gamma)):
        raise ValueError(
            f"Cannot load the replay buffer {name}: its {loaded}-step returns discount with gamma={gamma}, "
            f"the model's gamma is {model.gamma}. To load it, {how}"
        )


def load_replay_buffer(model: OffPolicyAlgorithm, path: ReplayBufferPath, truncate_last_traj: bool = True) -> None:
    """
    ``model.load_replay_buffer(path, truncate_last_traj)`` with every check: use it with SAC, TD3,
    DQN, DDPG or TQC (:class:`~sb3_ve.VESAC`'s ``load_replay_buffer`` calls it).

    As SB3's method, it attaches the model's env to a ``HerReplayBuffer`` (and so to a
    :class:`VirtualExperienceReplayBuffer`, whose ``set_env`` refuses an env with other spaces or another
    id), truncates the last trajectory if asked and moves the buffer to the model's device. On top, a
    truncated or corrupt file gives an error that names it (:func:`read_replay_buffer`), every refusal
    names the file, and the model keeps its current buffer when the new one is refused.

    :param model: the off-policy model that gets the buffer
    :param path: the file written by ``save_replay_buffer`` (or an open binary file)
    :param truncate_last_traj: for HER buffers: treat the last, unfinished trajectory as finished
        (True) or continue it (False), as in SB3
    :raises ValueError: if the file cannot be read, the buffer belongs to another env, or its n-step
        returns (``n_steps``, ``gamma``) differ from those of the model's current buffer
    """
    buffer, name = _read_replay_buffer(path, model.verbose)
    # SB3 < 2.1 buffers, as in SB3's load_replay_buffer: timeouts are not handled separately
    if not hasattr(buffer, "handle_timeout_termination"):
        buffer.handle_timeout_termination = False
        buffer.timeouts = np.zeros_like(buffer.dones)
    if isinstance(buffer, HerReplayBuffer):
        if model.env is None:
            raise ValueError(f"{name} holds a {type(buffer).__name__}, which needs the env: give the model an env first.")
        try:
            buffer.set_env(model.env)
        except ValueError as error:
            raise ValueError(f"Cannot load the replay buffer {name}: {error}") from error
        if truncate_last_traj:
            buffer.truncate_last_trajectory()
    elif buffer.observation_space != model.observation_space or buffer.action_space != model.action_space:
        raise ValueError(
            f"Cannot load the replay buffer {name}: it holds observations {buffer.observation_space} and actions "
            f"{buffer.action_space}, the model takes {model.observation_space} and {model.action_space}."
        )
    _check_n_step_settings(model, buffer, name)
    buffer.device = model.device
    model.replay_buffer = buffer


def build_replay_buffer_without_env(model: OffPolicyAlgorithm) -> None:
    """
    Build ``model.replay_buffer`` as SB3's ``_setup_model`` does, but without an env.

    SB3's ``OffPolicyAlgorithm._setup_model`` asserts an env for HerReplayBuffer-type buffers, which need
    it only to compute rewards when sampling; ``VESAC.load(path)`` and ``GCSL.load(path)`` without an env
    (e.g. only to predict) call this first and attach the env later through ``set_env``. SB3's own set-up
    then keeps the buffer.

    :param model: an off-policy algorithm whose ``replay_buffer`` is None and whose env is None
    """
    model.set_random_seed(model.seed)
    model.replay_buffer = model.replay_buffer_class(  # type: ignore[misc, call-arg]
        model.buffer_size,
        model.observation_space,
        model.action_space,
        env=None,
        device=model.device,
        n_envs=model.n_envs,
        optimize_memory_usage=model.optimize_memory_usage,
        **model.replay_buffer_kwargs,
    )


def check_env_matches(buffer: ReplayBuffer, env: VecEnv) -> None:
    """
    Refuse an env other than the one a buffer was filled on: different observation or action
    spaces, or (same spaces, e.g. another maze) a different registered id (the buffer's ``env_id``,
    where it records one).

    :param buffer: the replay buffer
    :param env: the VecEnv to compare with
    :raises ValueError: naming both sides of every difference
    """
    env_id, buffer_env_id = vec_env_id(env), getattr(buffer, "env_id", None)
    differences = []
    if env.observation_space != buffer.observation_space:
        differences.append(f"observation space {buffer.observation_space} vs {env.observation_space}")
    if env.action_space != buffer.action_space:
        differences.append(f"action space {buffer.action_space} vs {env.action_space}")
    if buffer_env_id is not None and env_id is not None and env_id != buffer_env_id:
        differences.append(f"env id {buffer_env_id!r} vs {env_id!r}")
    if differences:
        raise ValueError(
            f"This replay buffer was filled on another env (env id {buffer_env_id!r}) than the one it is attached to "
            f"(env id {env_id!r}): {'; '.join(differences)} (buffer vs env). Its goals, rewards and episodes belong "
            "to the env it was filled on: attach it to that env, or start with a fresh replay buffer."
        )
