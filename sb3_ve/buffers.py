"""
Virtual experiences: generalized goal relabeling with a task-density curriculum (paper §4.1).

:class:`VirtualExperienceReplayBuffer` is a drop-in replacement for SB3's
:class:`~stable_baselines3.her.HerReplayBuffer`. Each sampled batch holds three kinds of rows:

* **real** rows keep the goal the episode was collected with;
* **actual-goal** rows are relabeled as HER does (Eq. 4): a goal achieved later in the *same*
  episode (``goal_selection_strategy``);
* **virtual-goal** rows are relabeled with a goal achieved in a *different*, finished episode
  anywhere in the buffer (Eq. 5, j != i). With ``virtual_goal_selection="density"`` the goal of a
  share ``density_scored_fraction`` of these rows (half by default, as in the authors' code) is
  chosen among ``n_candidates`` such goals by the task density e(s, g) (App. A): uniformly among
  the candidates with ``low * mean(e) < e < high * mean(e)``; the other virtual rows take one
  uniformly drawn goal of another episode.

Because the buffer owns the density model, any SB3 off-policy algorithm (SAC, TD3, TQC, ...) gets
the curriculum; :class:`sb3_ve.VESAC` adds subgoal planning and imitation on top.
"""

from __future__ import annotations

import copy
import io
import math
import pathlib
import pickle
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.preprocessing import get_obs_shape, is_image_space
from stable_baselines3.common.save_util import open_path
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecNormalize
from stable_baselines3.her.goal_selection_strategy import GoalSelectionStrategy
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_ve.density import TaskDensityModel, task_features

VIRTUAL_GOAL_SELECTIONS = ("density", "uniform")
RELABEL_DONES = ("keep", "success")
_GOAL_KEYS = ("achieved_goal", "desired_goal")
#: Paired goal states of envs whose goals are images (e.g. ``sb3_ve/PixelPush-v0``): the buffer relabels
#: them together with the goal images, from the same source transition, and rewards are computed on them.
GOAL_STATE_KEYS = ("achieved_goal_state", "desired_goal_state")
# Rejection rounds for candidates that fell in their row's own episode, before the exact redraw.
_REJECTION_ROUNDS = 2
# Per-transition storage (first axis: buffer_size) that a pickled buffer keeps only for the filled rows.
_TRANSITION_DICTS = ("observations", "next_observations")
_TRANSITION_ARRAYS = ("actions", "rewards", "dones", "timeouts", "infos", "ep_start", "ep_length")
#: Row kinds of a sampled batch (:attr:`BatchSources.kind`)
REAL, ACTUAL, VIRTUAL = 0, 1, 2
#: Trajectory subgoal candidates per row (:meth:`VirtualExperienceReplayBuffer.trajectory_subgoal_candidates`)
N_TRAJECTORY_CANDIDATES = 2


class BatchSources(NamedTuple):
    """
    Where each row of a sampled batch comes from, in the batch's row order (real, actual, virtual rows).

    :param batch_indices: buffer positions of the rows' transitions (n,)
    :param env_indices: env columns of the rows' transitions (n,)
    :param goal_batch: buffer positions of the transitions whose next ``achieved_goal`` is the row's goal
        (n,); -1 for real rows (their goal is the one the episode was collected with)
    :param goal_env: env columns of those transitions (n,); -1 for real rows
    :param kind: :data:`REAL`, :data:`ACTUAL` (HER, Eq. 4) or :data:`VIRTUAL` (Eq. 5) per row (n,)
    """

    batch_indices: np.ndarray
    env_indices: np.ndarray
    goal_batch: np.ndarray
    goal_env: np.ndarray
    kind: np.ndarray


def check_goal_observation_space(observation_space: spaces.Space, vector_goals: bool = True) -> spaces.Dict:
    """
    Check that an observation space is a goal-conditioned Dict space.

    The buffer takes what SB3's ``HerReplayBuffer`` takes: ``achieved_goal`` and ``desired_goal`` of
    any space (``Box`` of any shape, images, ``MultiBinary``, ``Discrete``, ``MultiDiscrete``) that
    the env's ``compute_reward`` works on, of equal shape. ``vector_goals=True`` also asks for the
    goals that ``compute_reward`` takes (:func:`reward_goal_keys`) to be vectors: VESAC's requirement
    (it plans subgoals in goal space), not the buffer's.

    :param observation_space: the space to check
    :param vector_goals: also require the reward goals to be a 1-D ``Box``: vector goals, or image
        goals with paired goal states (:data:`GOAL_STATE_KEYS`). The buffer passes False
    :return: the space, typed as a Dict
    :raises TypeError: if it is not a Dict space
    :raises ValueError: if ``achieved_goal`` / ``desired_goal`` are missing or differ in shape, if only
        one of the paired goal state keys exists, or (``vector_goals``) if the reward goals are not vectors
    """
    if not isinstance(observation_space, spaces.Dict):
        raise TypeError(
            f"VirtualExperienceReplayBuffer needs a goal-conditioned Dict observation space with keys "
            f"'observation', 'achieved_goal' and 'desired_goal', got {observation_space}. Use a "
            "gymnasium-robotics GoalEnv, or wrap your env so that it returns such a dict."
        )
    missing = [key for key in _GOAL_KEYS if key not in observation_space.spaces]
    if missing:
        raise ValueError(
            f"The observation space is missing the key(s) {missing}; it has {list(observation_space.spaces)}. "
            "Goal relabeling replaces 'desired_goal' with an 'achieved_goal' of another step, so both must exist."
        )
    paired = [key for key in GOAL_STATE_KEYS if key in observation_space.spaces]
    if len(paired) == 1:
        raise ValueError(
            f"The observation space has {paired[0]!r} but not its pair: paired goal states need both {GOAL_STATE_KEYS}."
        )
    pairs = [_GOAL_KEYS] + ([GOAL_STATE_KEYS] if paired else [])
    for achieved_key, desired_key in pairs:
        ag_shape = observation_space.spaces[achieved_key].shape
        dg_shape = observation_space.spaces[desired_key].shape
        if ag_shape != dg_shape:
            raise ValueError(
                f"{achieved_key!r} {ag_shape} and {desired_key!r} {dg_shape} must have the same shape: an achieved goal "
                "is used as a desired goal when relabeling."
            )
    reward_goal = observation_space.spaces[reward_goal_keys(observation_space)[1]]
    if vector_goals and (not isinstance(reward_goal, spaces.Box) or len(reward_goal.shape) != 1):
        raise ValueError(
            f"Vector goals are needed here, but 'desired_goal' is {reward_goal}. For image goals, also return the "
            f"paired low-dimensional goal states under the keys {GOAL_STATE_KEYS}: the buffer relabels them with the "
            "images and computes rewards on them, see sb3_ve/PixelPush-v0. (VirtualExperienceReplayBuffer alone takes "
            "any goal space that HerReplayBuffer takes, with any SB3 off-policy algorithm.)"
        )
    return observation_space


def reward_goal_keys(observation_space: spaces.Dict) -> tuple[str, str]:
    """
    The observation keys whose values ``compute_reward(achieved, desired, info)`` takes.

    :param observation_space: goal-conditioned Dict observation space
    :return: :data:`GOAL_STATE_KEYS` where the space has them (image goals with paired states),
        else ``("achieved_goal", "desired_goal")``
    """
    return GOAL_STATE_KEYS if GOAL_STATE_KEYS[0] in observation_space.spaces else _GOAL_KEYS


def sample_stored_goals(goal_space: spaces.Space, n: int) -> np.ndarray:
    """
    ``n`` random goals of ``goal_space`` in the layout the buffer stores (and passes to
    ``compute_reward``): shape ``(n, *get_obs_shape(goal_space))`` in the space's dtype, i.e.
    ``(n, 1)`` integers for ``Discrete`` goals.

    :param goal_space: the goal space
    :param n: number of goals
    :return: the goals
    """
    shape = get_obs_shape(goal_space)
    goals = np.array([goal_space.sample() for _ in range(n)])
    return goals.reshape((n, *shape)).astype(goal_space.dtype)  # type: ignore[arg-type]


def env_compute_reward(
    env: VecEnv, achieved_goal: np.ndarray, desired_goal: np.ndarray, infos: list[dict[str, Any]] | None = None
) -> np.ndarray:
    """
    Rewards of a batch of goals from the first env's vectorised ``compute_reward``.

    The goals are passed as the buffer stores them (``(batch, *goal_shape)``, the goal space's
    dtype), as ``HerReplayBuffer`` does. As in HerReplayBuffer, all envs of the VecEnv are assumed to
    share one reward function.

    :param env: the (vectorised) env
    :param achieved_goal: (batch, ...) achieved goals
    :param desired_goal: (batch, ...) desired goals
    :param infos: one info dict per row (empty dicts if None)
    :return: float32 rewards, (batch,) for a vectorised ``compute_reward`` (a (batch, 1) result is
        flattened)
    """
    if infos is None:
        infos = [{} for _ in range(len(achieved_goal))]
    rewards = np.asarray(
        env.env_method("compute_reward", achieved_goal, desired_goal, infos, indices=[0])[0], dtype=np.float32
    )
    if rewards.shape == (len(achieved_goal), 1):
        rewards = rewards.reshape(-1)
    return rewards


def _compute_reward_hint(goals: np.ndarray) -> str:
    return (
        "VirtualExperienceReplayBuffer, like HerReplayBuffer, calls env.compute_reward(achieved_goal, desired_goal, infos) "
        f"once per batch with the goals as the buffer stores them (here arrays of shape {goals.shape} and dtype "
        f"{goals.dtype}) and a list of info dicts, and needs an array of shape (batch,) back, as gymnasium-robotics "
        "envs do (e.g. np.linalg.norm(a - d, axis=-1) instead of np.linalg.norm(a - d))."
    )


def checked_compute_reward(
    env: VecEnv, achieved_goal: np.ndarray, desired_goal: np.ndarray, infos: list[dict[str, Any]] | None = None
) -> np.ndarray:
    """
    :func:`env_compute_reward`, checked: one reward per row, and an error that says what
    ``compute_reward`` is given and must return.

    :param env: the (vectorised) env
    :param achieved_goal: (batch, ...) achieved goals, as stored
    :param desired_goal: (batch, ...) desired goals, as stored
    :param infos: one info dict per row (empty dicts if None)
    :return: (batch,) float32 rewards
    :raises ValueError: if ``compute_reward`` raises or does not return shape (batch,)
    """
    batch = len(achieved_goal)
    if batch == 0:  # no relabeled rows (e.g. a tiny batch): nothing to ask the env
        return np.zeros(0, dtype=np.float32)
    try:
        rewards = env_compute_reward(env, achieved_goal, desired_goal, infos)
    except Exception as error:
        raise ValueError(
            f"compute_reward failed on a batch of {batch} goals ({error!r}). {_compute_reward_hint(achieved_goal)}"
        ) from error
    if rewards.shape != (batch,):
        hint = _compute_reward_hint(achieved_goal)
        raise ValueError(f"compute_reward returned shape {rewards.shape} for a batch of {batch} goals. {hint}")
    return rewards


def check_vectorised_compute_reward(env: VecEnv, observation_space: spaces.Dict, allow_unready_env: bool = False) -> bool:
    """
    Check that ``env.compute_reward`` accepts batches of goals and returns one reward per row.

    The batch holds random goals of the goal space in the buffer's layout (:func:`sample_stored_goals`).

    :param env: the (vectorised) training environment
    :param observation_space: its goal-conditioned observation space
    :param allow_unready_env: where ``compute_reward`` *raises* on the random goals, return False
        instead of raising: some envs compute rewards only after their first reset (SB3's
        ``BitFlippingEnv``), which SB3 does in ``learn``. The buffer passes True (for in-process
        VecEnvs only: a ``SubprocVecEnv`` worker dies on the exception), and checks the rewards of
        every batch it relabels (:func:`checked_compute_reward`); a wrong shape still raises here
    :return: True if the check ran, False if it was left to the first batch (``allow_unready_env``)
    :raises ValueError: if ``compute_reward`` fails on a batch or does not return shape (batch,)
    """
    goal_space = observation_space.spaces[reward_goal_keys(observation_space)[1]]
    batch = 3
    achieved, desired = sample_stored_goals(goal_space, batch), sample_stored_goals(goal_space, batch)
    if allow_unready_env:
        try:
            env_compute_reward(env, achieved, desired)
        except Exception:
            return False
    checked_compute_reward(env, achieved, desired)
    return True


def flat_goal_features(goals: np.ndarray) -> np.ndarray:
    """
    The default goal features of the task density: each goal flattened to float32.

    That is the goal vector for ``Box`` goals (of any shape, flattened), the bits as 0/1 for
    ``MultiBinary``, one float per component for ``MultiDiscrete`` and the *index* as one float for
    ``Discrete`` goals (stored as ``(n, 1)`` integers; for one-hot features pass a
    ``goal_feature_fn``). Images have none (see :func:`has_flat_goal_features`).

    :param goals: (n, ...) goals as the buffer stores them
    :return: (n, d) float32 features
    """
    goals = np.asarray(goals)
    return goals.reshape(len(goals), int(np.prod(goals.shape[1:]))).astype(np.float32)


def has_flat_goal_features(goal_space: spaces.Space) -> bool:
    """
    Whether :func:`flat_goal_features` gives the density usable features of ``goal_space``.

    :param goal_space: the space of the goals that rewards are computed on
    :return: True for ``Box`` (except images in SB3's sense: uint8, 3-D, bounds 0-255),
        ``MultiBinary``, ``Discrete`` and ``MultiDiscrete``
    """
    if isinstance(goal_space, spaces.Box):
        return not is_image_space(goal_space, check_channels=False)
    return isinstance(goal_space, (spaces.MultiBinary, spaces.Discrete, spaces.MultiDiscrete))


def vec_env_id(env: VecEnv | None) -> str | None:
    """
    The registered id (``env.spec.id``) of the first env of a VecEnv.

    :param env: the VecEnv (or None)
    :return: the id, or None where the env has no spec (an env made without ``gym.make``) or no env is given
    """
    if env is None:
        return None
    try:
        spec = env.get_attr("spec", indices=[0])[0]
    except AttributeError:
        return None
    return getattr(spec, "id", None)


def _with_capacity(rows: np.ndarray, capacity: int) -> np.ndarray:
    """``rows`` followed by empty rows up to ``capacity``: zeros, or empty info dicts for object arrays."""
    full = np.zeros((capacity, *rows.shape[1:]), dtype=rows.dtype)
    if rows.dtype == object:
        empty = full[len(rows) :].reshape(-1)
        empty[:] = [{} for _ in range(empty.size)]
    full[: len(rows)] = rows
    return full


def _batch_shares(virtual_fraction: float, actual_fraction: float | None, n_sampled_goal: int) -> float:
    """Validate the batch shares; return ``actual_fraction`` (HER's relabeled share minus the virtual one if None)."""
    if not 0.0 <= virtual_fraction <= 1.0:
        raise ValueError(
            f"virtual_fraction must be in [0, 1], got {virtual_fraction}: it is the share of each batch relabeled with "
            "virtual goals (the paper's default is 0.4)."
        )
    her_share = 1 - 1.0 / (n_sampled_goal + 1)
    if actual_fraction is None:
        if virtual_fraction > her_share + 1e-12:
            raise ValueError(
                f"virtual_fraction={virtual_fraction} exceeds the relabeled share {her_share:.3f} set by "
                f"n_sampled_goal={n_sampled_goal} (actual_fraction=None means actual = {her_share:.3f} - virtual). "
                f"Lower virtual_fraction to at most {her_share:.3f}, raise n_sampled_goal, or pass actual_fraction "
                f"explicitly, between 0 and 1 - virtual_fraction = {1 - virtual_fraction:.3f} (the real rows take the rest)."
            )
        return max(her_share - virtual_fraction, 0.0)
    if not 0.0 <= actual_fraction <= 1.0:
        raise ValueError(
            f"actual_fraction must be in [0, 1], got {actual_fraction}: pass a share between 0 and "
            f"1 - virtual_fraction = {1 - virtual_fraction:.3f}, or None for HER's relabeled share minus virtual_fraction."
        )
    if actual_fraction + virtual_fraction > 1.0 + 1e-9:
        raise ValueError(
            f"actual_fraction + virtual_fraction = {actual_fraction + virtual_fraction} > 1: they are shares of one "
            f"batch, and the real (original-goal) rows take the rest. Pass actual_fraction at most "
            f"1 - virtual_fraction = {1 - virtual_fraction:.3f}, or lower virtual_fraction."
        )
    return float(actual_fraction)


def _density_band(density_band: Sequence[float]) -> tuple[float, float]:
    """Validate ``density_band``: a pair ``(low, high)`` with ``0 <= low < high``."""
    try:
        low, high = (float(v) for v in density_band)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"density_band must be a pair of numbers (low, high), e.g. the paper's (0.8, 1.2), got {density_band!r}: "
            "candidates with low * mean(e) < e < high * mean(e) are kept."
        ) from error
    if not 0.0 <= low < high:
        raise ValueError(
            f"density_band=(low, high) must satisfy 0 <= low < high (e.g. the paper's (0.8, 1.2)), "
            f"got {tuple(density_band)}: an empty or inverted band keeps no candidate."
        )
    return low, high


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


class VirtualExperienceReplayBuffer(HerReplayBuffer):
    """
    Replay buffer with actual (HER) and virtual goals and a task-density curriculum.

    Paper: Goal-Conditioned Reinforcement Learning with Virtual Experiences, §4.1 (Eq. 5), App. A.

    Row composition of a batch of size B: ``int(virtual_fraction * B)`` virtual-goal rows,
    ``int((actual_fraction + virtual_fraction) * B)`` relabeled rows in all, the rest real.
    With ``virtual_fraction=0`` and the default ``actual_fraction`` the buffer samples exactly what
    :class:`~stable_baselines3.her.HerReplayBuffer` samples (same rows, same goals, same random
    stream).

    **Goal spaces**: every space that HerReplayBuffer takes (``Box`` goals of any shape, images,
    ``MultiBinary``, ``Discrete``, ``MultiDiscrete``), with any SB3 off-policy algorithm (DQN, DDPG,
    TD3, SAC, TQC) and any number of envs. **Rewards** of every relabeled row are recomputed with the
    env's vectorised ``compute_reward(next_achieved_goal, new_goal, infos)``, on the goals as stored.

    **Task features** (the density's input, ``"density"`` selection only): ``[f(achieved_goal(s)), f(g)]``
    with ``f = goal_feature_fn``, by default :func:`flat_goal_features` (the goals flattened to floats;
    a ``Discrete`` goal gives its index). Image goals have no default features: pass a
    ``goal_feature_fn``, paired goal states, or ``virtual_goal_selection="uniform"``; the buffer
    refuses ``"density"`` without features at construction. Virtual goals themselves need no features.

    **Image goals** (paired goal representations): when the observation space also has
    ``achieved_goal_state`` and ``desired_goal_state`` (:data:`GOAL_STATE_KEYS`), a relabeled row
    takes both the goal image and the goal state from the same source transition, rewards are
    ``compute_reward(next_achieved_goal_state, new_goal_state, infos)``, and the task density is
    fitted on the goal states. The policy must not read the state keys (VESAC's image extractor
    ignores them).

    **Terminal flags of relabeled rows** (``relabel_dones``): a stored termination belongs to the
    goal the episode was collected with.

    * ``"keep"`` (default, HerReplayBuffer's behaviour): relabeled rows keep the stored flags
      (timeouts removed when ``handle_timeout_termination``). This is exact for envs that never
      terminate on success, such as gymnasium-robotics mazes with ``continuing_task=True`` and
      Fetch. If a relabeled row carries a real termination, the buffer warns once, since the
      flag then describes the old goal.
    * ``"success"`` (the authors' code): a relabeled row is terminal iff its new goal is reached at
      ``s_{t+1}``, i.e. iff ``compute_reward(next_ag, g) == compute_reward(g, g)``. Use it with envs
      that end episodes on success.

    Real rows always keep their stored flags.

    **n-step returns** (``n_steps > 1``, SB3's ``replay_buffer_kwargs={"n_steps": n, "gamma": gamma}``
    convention of :class:`~stable_baselines3.common.buffers.NStepReplayBuffer`, which takes no Dict
    observations): every row ``(s_t, a_t, g)`` gets the return ``sum_k gamma^k r_{t+k}`` over the next
    ``m <= n`` steps of its own episode, each reward for the row's goal (the stored rewards for real rows,
    ``compute_reward(next_achieved_goal_{t+k}, g)`` for relabeled ones), ``next_observations`` of step
    ``t + m - 1`` with the row's goal, and ``discounts = gamma^m`` for the bootstrap (read by SB3's SAC
    and TD3 and by VESAC). The window ends early at the episode's end and after a terminal step (a
    stored termination; for relabeled rows with ``relabel_dones="success"``, the step that reaches ``g``).
    Like SB3's n-step buffer it bootstraps from the behaviour policy's next ``n - 1`` actions without
    correction (biased toward the data's returns off-policy). ``n_steps=1`` samples exactly the 1-step
    rows (and ``discounts`` None).

    :param buffer_size: Max number of transitions in the buffer
    :param observation_space: Goal-conditioned Dict observation space
    :param action_space: Action space
    :param env: The training VecEnv (used for ``compute_reward``)
    :param device: PyTorch device of the sampled tensors
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Not supported (as in HerReplayBuffer)
    :param handle_timeout_termination: Treat time-limit truncations as non-terminal
    :param n_sampled_goal: HER's relabeled rows per real row; sets the relabeled share
        ``1 - 1 / (n_sampled_goal + 1)`` when ``actual_fraction`` is None
    :param goal_selection_strategy: Actual-goal strategy: ``"future"``, ``"final"`` or ``"episode"``
    :param copy_info_dict: Store info dicts and pass them to ``compute_reward``
    :param virtual_fraction: Share of each batch relabeled with virtual goals. The default 0.4
        with HER's default 0.8 relabeled share is the paper's actual:virtual = 0.5:0.5 (Table 1)
    :param actual_fraction: Share of each batch relabeled with actual (HER) goals. None means
        ``1 - 1 / (n_sampled_goal + 1) - virtual_fraction``
    :param virtual_goal_selection: ``"density"`` (the curriculum) or ``"uniform"`` (random goals
        from other episodes, the paper's "w/o curriculum" ablation)
    :param n_candidates: Candidate goals scored per virtual row (``"density"`` only; the authors' code scores
        500). The default 32 is chosen by the sampling cost (issue 12): with 32 candidates about 8-12 % of the
        scored rows find no candidate in the band (``train/density_fallback_rate``, median over training on
        the point-mass U maze), against 1-3 % with 64 and 15-20 % with 16
    :param density_scored_fraction: Share of the virtual rows whose candidates the flow scores; the others
        take a uniform candidate of another episode (0.5, the authors' code: it scores the first half of its
        virtual batch; 1 scores every virtual row). Logged fallbacks count the scored rows only
    :param density_band: ``(low, high)``: keep candidates with ``low * mean < e < high * mean``
        (paper: (0.8, 1.2))
    :param task_feature_indices: Goal feature dimensions (columns of ``goal_feature_fn``'s output; by
        default the flattened goal's dimensions) that form the task feature of the density model, e.g.
        ``[0, 1]`` for the xy of a full-state goal; None keeps every dimension
    :param goal_feature_fn: ``f(goals) -> features``: maps a batch of goals as the buffer stores them
        (``(n, *goal_shape)`` in the goal space's dtype; the goal states for image goals with paired
        states) to float features ``(n, d)``, ``d >= 1``; a task's feature is ``[f(achieved_goal(s)), f(g)]``.
        None: :func:`flat_goal_features`, for every goal space but images. Needed for the curriculum on
        image goals without paired states. It must pickle (a module-level function, or a
        ``functools.partial`` of one; not a lambda), since ``save_replay_buffer`` pickles the buffer
    :param density_fifo_size: Capacity of ``B_l``, the FIFO of recently trained tasks
    :param density_train_freq: Train the flow every this many ``sample()`` calls (16: one 1024-row flow step
        costs about 7 ms on one CPU thread, i.e. 0.45 ms per sample; the reference code runs about 100 rounds
        per 600-step episode, one every 6 steps)
    :param density_gradient_steps: Flow gradient steps per training round
    :param density_batch_size: Flow training batch size (paper: 1024)
    :param density_learning_rate: Flow learning rate (paper: 1e-3)
    :param density_warmup_updates: Flow updates before its scores are used; until then virtual
        goals are uniform candidates and are counted as fallbacks
    :param density_kwargs: Extra arguments of :class:`~sb3_ve.density.TaskDensityModel`
        (``hidden_features``, ``num_layers``, ``log_scale_bound``, ``device``, ...)
    :param relabel_dones: ``"keep"`` or ``"success"``, see above
    :param n_steps: Steps of the n-step return of every row, see above (1: the usual 1-step target, as in
        the paper)
    :param gamma: Discount of the n-step return; must be the algorithm's ``gamma`` (VESAC checks it)
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        env: VecEnv,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_sampled_goal: int = 4,
        goal_selection_strategy: GoalSelectionStrategy | str = "future",
        copy_info_dict: bool = False,
        virtual_fraction: float = 0.4,
        actual_fraction: float | None = None,
        virtual_goal_selection: str = "density",
        n_candidates: int = 32,
        density_scored_fraction: float = 0.5,
        density_band: Sequence[float] = (0.8, 1.2),
        task_feature_indices: Sequence[int] | None = None,
        goal_feature_fn: Callable[[np.ndarray], np.ndarray] | None = None,
        density_fifo_size: int = 100_000,
        density_train_freq: int = 16,
        density_gradient_steps: int = 1,
        density_batch_size: int = 1024,
        density_learning_rate: float = 1e-3,
        density_warmup_updates: int = 100,
        density_kwargs: dict[str, Any] | None = None,
        relabel_dones: str = "keep",
        n_steps: int = 1,
        gamma: float = 0.99,
    ):
        observation_space = check_goal_observation_space(observation_space, vector_goals=False)
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            env,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
            n_sampled_goal=n_sampled_goal,
            goal_selection_strategy=goal_selection_strategy,
            copy_info_dict=copy_info_dict,
        )
        actual_fraction = _batch_shares(virtual_fraction, actual_fraction, n_sampled_goal)
        if virtual_goal_selection not in VIRTUAL_GOAL_SELECTIONS:
            raise ValueError(
                f"virtual_goal_selection must be one of {VIRTUAL_GOAL_SELECTIONS}, got {virtual_goal_selection!r}."
            )
        if n_candidates < 1:
            raise ValueError(f"n_candidates must be >= 1 (candidate goals per virtual row), got {n_candidates}.")
        low, high = _density_band(density_band)
        if relabel_dones not in RELABEL_DONES:
            raise ValueError(f"relabel_dones must be one of {RELABEL_DONES}, got {relabel_dones!r}.")
        if density_train_freq < 1 or density_gradient_steps < 0:
            raise ValueError("density_train_freq must be >= 1 and density_gradient_steps >= 0.")
        if int(n_steps) != n_steps or n_steps < 1:
            raise ValueError(f"n_steps must be an integer >= 1 (steps of the n-step return), got {n_steps!r}.")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1] (the algorithm's discount), got {gamma!r}.")
        self.n_steps = int(n_steps)
        self.gamma = float(gamma)

        self.actual_fraction = float(actual_fraction)
        self.virtual_fraction = float(virtual_fraction)
        # HerReplayBuffer's attribute: share of relabeled rows
        self.her_ratio = self.actual_fraction + self.virtual_fraction
        self.virtual_goal_selection = virtual_goal_selection
        self.n_candidates = int(n_candidates)
        if not 0.0 <= density_scored_fraction <= 1.0:
            raise ValueError(
                f"density_scored_fraction must be in [0, 1] (the share of virtual rows scored by the flow), "
                f"got {density_scored_fraction}."
            )
        self.density_scored_fraction = float(density_scored_fraction)
        self.density_band = (low, high)
        self.relabel_dones = relabel_dones
        self.task_feature_indices = None if task_feature_indices is None else [int(i) for i in task_feature_indices]
        #: keys of the goals that rewards and task features are computed on (the paired states for image goals)
        self.reward_goal_keys = reward_goal_keys(observation_space)
        self.goal_feature_fn = goal_feature_fn
        self._goal_shape = get_obs_shape(observation_space.spaces[self.reward_goal_keys[1]])
        feature_dim = self._task_feature_dim()
        self.density_train_freq = int(density_train_freq)
        self.density_gradient_steps = int(density_gradient_steps)
        self.density_warmup_updates = int(density_warmup_updates)
        #: the task density e(s, g); None where the goals have no features (then only "uniform" selection runs)
        self.density: TaskDensityModel | None = None
        if feature_dim is not None:
            self.density = TaskDensityModel(
                feature_dim,
                fifo_size=density_fifo_size,
                batch_size=density_batch_size,
                learning_rate=density_learning_rate,
                **{"device": self.device, **(density_kwargs or {})},
            )
        elif self.virtual_goal_selection == "density" and self.virtual_fraction > 0:
            raise ValueError(self._no_features_message())
        #: registered id of the env the buffer is filled on (``env.spec.id``; None where the env has none)
        self.env_id = vec_env_id(env)
        self.n_samples = 0
        self._warned_terminal_relabel = False
        self._warned_single_episode = False
        # flat indices of the valid transitions, recomputed only when an episode ends or is overwritten
        self._episodes_version = 0
        self._valid_cache: tuple[int, np.ndarray] | None = None
        self._reset_stats()
        if env is not None:
            self._probe_compute_reward(env)

    # ------------------------------------------------------------------ task features
    def _task_feature_dim(self) -> int | None:
        """
        Dimension of a task feature, from ``goal_feature_fn`` (checked on two random goals) or
        :func:`flat_goal_features`; None where the goals have no features (images without a function).
        """
        goal_space = self.observation_space.spaces[self.reward_goal_keys[1]]  # type: ignore[attr-defined]
        fn = self.goal_feature_fn
        if fn is None and not has_flat_goal_features(goal_space):
            return None
        if fn is not None:
            try:
                pickle.dumps(fn)
            except Exception as error:
                raise ValueError(
                    f"goal_feature_fn={fn!r} cannot be pickled ({error!r}), so save_replay_buffer could not save the buffer. "
                    "Pass a module-level function, or a functools.partial of one, instead of a lambda or a local function."
                ) from error
        goals = sample_stored_goals(goal_space, 2)
        try:
            features = np.asarray((fn or flat_goal_features)(goals), dtype=np.float32)
        except Exception as error:
            raise ValueError(
                f"goal_feature_fn failed on a batch of 2 goals of shape {goals.shape} and dtype {goals.dtype} ({error!r}); "
                "it must map (n, *goal_shape) goals, as the buffer stores them, to (n, d) float features."
            ) from error
        if features.ndim != 2 or len(features) != 2 or features.shape[1] < 1:
            raise ValueError(
                f"goal_feature_fn must map (n, *goal_shape) goals to (n, d) float features with d >= 1; for goals of shape "
                f"{goals.shape} it returned shape {features.shape}."
            )
        goal_dim = features.shape[1]
        if self.task_feature_indices is None:
            return 2 * goal_dim
        if any(not 0 <= i < goal_dim for i in self.task_feature_indices):
            raise ValueError(
                f"task_feature_indices {self.task_feature_indices} out of range for goal features of dimension {goal_dim}."
            )
        return 2 * len(self.task_feature_indices)

    def _no_features_message(self) -> str:
        goal_key = self.reward_goal_keys[1]
        return (
            f"virtual_goal_selection='density' needs float task features for the task density, but {goal_key!r} is "
            f"{self.observation_space.spaces[goal_key]}, an image, which has no default features. "  # type: ignore[attr-defined]
            "Either pass virtual_goal_selection='uniform' (virtual goals without the curriculum, the paper's ablation), "
            "or pass goal_feature_fn, a picklable function that maps a batch of goal images (n, C, H, W) to float "
            f"features (n, d), or have the env return paired low-dimensional goal states under the keys {GOAL_STATE_KEYS} "
            "(see sb3_ve/PixelPush-v0)."
        )

    def goal_features(self, goals: np.ndarray) -> np.ndarray:
        """
        Features of goals for the task density: ``goal_feature_fn`` or :func:`flat_goal_features`.

        :param goals: ``(..., *goal_shape)`` goals as the buffer stores them, any leading dimensions
        :return: (..., d) float32 features
        :raises ValueError: if the goals have no features (image goals without ``goal_feature_fn``)
        """
        goals = np.asarray(goals)
        lead = goals.shape[: goals.ndim - len(self._goal_shape)]
        fn = self.goal_feature_fn
        if fn is None:
            goal_space = self.observation_space.spaces[self.reward_goal_keys[1]]  # type: ignore[attr-defined]
            if not has_flat_goal_features(goal_space):
                raise ValueError(self._no_features_message())
            fn = flat_goal_features
        flat = goals.reshape((-1, *self._goal_shape))
        features = np.asarray(fn(flat), dtype=np.float32)
        if features.ndim != 2 or len(features) != len(flat):
            raise ValueError(
                f"goal_feature_fn must map (n, *goal_shape) goals to (n, d) float features; for goals of shape {flat.shape} "
                f"it returned shape {features.shape}."
            )
        return features.reshape((*lead, features.shape[-1]))

    def task_features(self, achieved_goal: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """
        Task features ``[proj(f(achieved_goal(s))), proj(f(g))]`` of the density model, with ``f`` =
        :meth:`goal_features` and ``proj`` = ``task_feature_indices`` (on the goal states for image goals
        with paired states).

        :param achieved_goal: ``(..., *goal_shape)`` achieved goals of the states s
        :param goal: ``(..., *goal_shape)`` goals g
        :return: (..., feature_dim) float32 features
        """
        return task_features(self.goal_features(achieved_goal), self.goal_features(goal), self.task_feature_indices)

    def candidate_task_features(self, achieved_goal: np.ndarray, candidate_goals: np.ndarray) -> np.ndarray:
        """
        Task features of ``n_cand`` candidate goals per row, the features of each row's achieved goal
        computed once.

        :param achieved_goal: ``(n, *goal_shape)`` achieved goals of the rows' states
        :param candidate_goals: ``(n, n_cand, *goal_shape)`` candidate goals
        :return: (n, n_cand, feature_dim) float32 features
        """
        goal_features = self.goal_features(candidate_goals)
        state_features = np.broadcast_to(self.goal_features(achieved_goal)[:, None], goal_features.shape)
        return task_features(state_features, goal_features, self.task_feature_indices)

    # ------------------------------------------------------------------ bookkeeping
    def set_env(self, env: VecEnv) -> None:
        """
        Attach the env (after unpickling: SB3's ``load_replay_buffer`` calls this), after checking that
        it is the env the buffer was filled on and that its ``compute_reward`` is vectorised.

        :param env: the VecEnv
        :raises ValueError: if its observation or action space differs from the buffer's, or its
            registered id differs from the recorded :attr:`env_id` (where both exist): the message
            names both sides
        """
        self.check_env_matches(env)
        super().set_env(env)
        self._probe_compute_reward(env)
        if self.env_id is None:
            self.env_id = vec_env_id(env)

    def _probe_compute_reward(self, env: VecEnv) -> None:
        """
        Check ``compute_reward`` on random goals now where that is harmless: in-process VecEnvs
        (``DummyVecEnv``, possibly wrapped). A ``SubprocVecEnv`` worker dies when ``compute_reward``
        raises (e.g. SB3's ``BitFlippingEnv`` before its first reset), so there the check waits for the
        first relabeled batch, as for an in-process env whose ``compute_reward`` raised here
        (:func:`checked_compute_reward` checks every batch).
        """
        base = env
        while isinstance(base, VecEnvWrapper):
            base = base.venv
        if isinstance(base, DummyVecEnv):
            check_vectorised_compute_reward(env, self.observation_space, allow_unready_env=True)  # type: ignore[arg-type]

    def check_env_matches(self, env: VecEnv) -> None:
        """
        Refuse an env other than the one the buffer was filled on: different observation or action
        spaces, or (same spaces, e.g. another maze) a different registered id.

        :param env: the VecEnv to compare with
        :raises ValueError: naming both sides of every difference
        """
        env_id = vec_env_id(env)
        differences = []
        if env.observation_space != self.observation_space:
            differences.append(f"observation space {self.observation_space} vs {env.observation_space}")
        if env.action_space != self.action_space:
            differences.append(f"action space {self.action_space} vs {env.action_space}")
        if self.env_id is not None and env_id is not None and env_id != self.env_id:
            differences.append(f"env id {self.env_id!r} vs {env_id!r}")
        if differences:
            raise ValueError(
                f"This replay buffer was filled on another env (env id {self.env_id!r}) than the one it is attached to "
                f"(env id {env_id!r}): {'; '.join(differences)} (buffer vs env). Its goals, rewards and episodes belong "
                "to the env it was filled on: attach it to that env, or start with a fresh replay buffer."
            )

    @property
    def device(self) -> th.device:
        """Torch device of the sampled tensors and of the task-density flow (setting it moves the flow)."""
        return self._device

    @device.setter
    def device(self, device: th.device | str) -> None:
        self._device = get_device(device)
        density = self.__dict__.get("density")
        if density is not None:
            density.to(self._device)

    def __getstate__(self) -> dict[str, Any]:
        """
        State for pickling (``save_replay_buffer``): HerReplayBuffer's (no env), with every per-transition
        array cut to the filled rows (all of them once the buffer has wrapped around).

        :return: the state
        """
        state = super().__getstate__()
        n_filled = self.buffer_size if self.full else self.pos
        for key in _TRANSITION_DICTS:
            state[key] = {name: array[:n_filled] for name, array in state[key].items()}
        for key in _TRANSITION_ARRAYS:
            state[key] = state[key][:n_filled]
        state["_n_saved_rows"] = n_filled
        state["_valid_cache"] = None  # recomputed on first use
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """
        Restore a pickled buffer: re-allocate the full capacity around the saved rows. The env is
        None until :meth:`set_env`.

        :param state: the pickled state
        """
        n_saved = state.pop("_n_saved_rows", None)
        if "device" in state:  # pickled before `device` was a property
            state["_device"] = state.pop("device")
        super().__setstate__(state)
        if n_saved is not None:
            for key in _TRANSITION_DICTS:
                setattr(self, key, {name: _with_capacity(array, self.buffer_size) for name, array in state[key].items()})
            for key in _TRANSITION_ARRAYS:
                setattr(self, key, _with_capacity(state[key], self.buffer_size))
        # buffers pickled before these attributes existed
        self.__dict__.setdefault("goal_feature_fn", None)
        self.__dict__.setdefault("env_id", None)
        self.__dict__.setdefault("density_scored_fraction", 1.0)
        self.__dict__.setdefault("_episodes_version", 0)
        self.__dict__.setdefault("_valid_cache", None)
        self.__dict__.setdefault("n_steps", 1)
        self.__dict__.setdefault("gamma", 0.99)
        if "_goal_shape" not in self.__dict__:
            self._goal_shape = get_obs_shape(self.observation_space.spaces[self.reward_goal_keys[1]])  # type: ignore[attr-defined]

    def _reset_stats(self) -> None:
        self._stats: dict[str, int] = {"rows": 0, "virtual_rows": 0, "scored_rows": 0, "fallback_rows": 0}
        self._density_losses: list[float] = []

    def log_stats(self, logger: Logger) -> None:
        """
        Record the curriculum statistics since the last call in an SB3 logger and reset them.

        Keys: ``train/virtual_fraction`` (realized share of virtual-goal rows),
        ``train/density_fallback_rate`` (share of scored virtual rows with no in-band candidate,
        including all rows before the flow is warmed up), ``train/density_loss`` (flow NLL),
        ``train/density_updates``, ``train/density_nonfinite_steps`` (skipped flow steps) and
        ``train/density_nonfinite_rows`` (dropped task rows).

        :param logger: the SB3 logger
        """
        stats = self._stats
        if stats["rows"] > 0:
            logger.record("train/virtual_fraction", stats["virtual_rows"] / stats["rows"])
        if stats["scored_rows"] > 0:
            logger.record("train/density_fallback_rate", stats["fallback_rows"] / stats["scored_rows"])
        if self._density_losses:
            logger.record("train/density_loss", float(np.mean(self._density_losses)))
        if self.density is not None:
            logger.record("train/density_updates", self.density.n_updates)
            logger.record("train/density_nonfinite_steps", self.density.n_nonfinite_steps)
            logger.record("train/density_nonfinite_rows", self.density.n_nonfinite_rows)
        self._reset_stats()

    @property
    def density_ready(self) -> bool:
        """Whether the flow has had ``density_warmup_updates`` updates and its scores are used."""
        return self.density is not None and self.density.n_updates >= self.density_warmup_updates

    @property
    def paired_goals(self) -> bool:
        """Whether goals are images with paired goal states (:data:`GOAL_STATE_KEYS`)."""
        return self.reward_goal_keys == GOAL_STATE_KEYS

    def _goal_indices(self, batch_indices: np.ndarray, env_indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Where HER's actual goals (Eq. 4) of the rows come from: HerReplayBuffer._sample_goals's draw
        (same strategies, same random stream), returning the source transitions instead of the goals,
        so that paired goal images and states are taken from the same step.

        :return: buffer positions and env columns of the goal transitions
        """
        batch_ep_start = self.ep_start[batch_indices, env_indices]
        batch_ep_length = self.ep_length[batch_indices, env_indices]
        if self.goal_selection_strategy == GoalSelectionStrategy.FINAL:
            in_episode = batch_ep_length - 1
        elif self.goal_selection_strategy == GoalSelectionStrategy.FUTURE:
            current = (batch_indices - batch_ep_start) % self.buffer_size
            in_episode = np.random.randint(current, batch_ep_length)
        elif self.goal_selection_strategy == GoalSelectionStrategy.EPISODE:
            in_episode = np.random.randint(0, batch_ep_length)
        else:
            raise ValueError(f"Strategy {self.goal_selection_strategy} for sampling goals not supported!")
        return (in_episode + batch_ep_start) % self.buffer_size, env_indices

    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # The valid transitions change only when an episode is overwritten or ends: count those events.
        if np.any(self.ep_length[self.pos] > 0) or np.any(done):
            self._episodes_version += 1
        super().add(obs, next_obs, action, reward, done, infos)

    def truncate_last_trajectory(self) -> None:
        self._episodes_version += 1
        super().truncate_last_trajectory()

    def reset(self) -> None:
        super().reset()
        if hasattr(self, "_episodes_version"):  # ReplayBuffer.__init__ calls reset() before our attributes exist
            self._episodes_version += 1

    def _valid_indices(self) -> np.ndarray:
        """Flat indices (into ``ep_length``'s shape) of the transitions of finished, not overwritten episodes."""
        cache = getattr(self, "_valid_cache", None)
        version = getattr(self, "_episodes_version", 0)
        if cache is not None and cache[0] == version:
            return cache[1]
        is_valid = self.ep_length > 0
        if not np.any(is_valid):
            raise RuntimeError(
                "Unable to sample before the end of the first episode: goals are relabeled within and across finished "
                "episodes only. Choose learning_starts greater than the maximum episode length (the env's "
                "max_episode_steps), e.g. learning_starts = 2 * max_episode_steps."
            )
        valid = np.flatnonzero(is_valid)
        self._valid_cache = (version, valid)
        return valid

    # ------------------------------------------------------------------ sampling
    def sample(self, batch_size: int, env: VecNormalize | None = None) -> DictReplayBufferSamples:  # type: ignore[override]
        """
        Sample a batch of real, actual-goal and virtual-goal rows (in this order).

        Also pushes the batch's tasks into ``B_l`` and trains the density model every
        ``density_train_freq`` calls.

        :param batch_size: Number of rows
        :param env: Associated VecNormalize to normalize the observations/rewards when sampling
        :return: Samples
        """
        return self.sample_with_sources(batch_size, env)[0]

    def sample_with_sources(
        self, batch_size: int, env: VecNormalize | None = None
    ) -> tuple[DictReplayBufferSamples, BatchSources]:
        """
        :meth:`sample`, also returning where each row and its goal come from (for VESAC's trajectory
        subgoal candidates, :meth:`trajectory_subgoal_candidates`).

        :param batch_size: Number of rows
        :param env: Associated VecNormalize to normalize the observations/rewards when sampling
        :return: the samples and their :class:`BatchSources`, both in the batch's row order
        """
        valid_indices = self._valid_indices()
        # Same random stream as HerReplayBuffer.sample: rows first, then the goals.
        sampled_indices = np.random.choice(valid_indices, size=batch_size, replace=True)
        batch_indices, env_indices = np.unravel_index(sampled_indices, self.ep_length.shape)
        n_relabel = int(self.her_ratio * batch_size)
        n_virtual = min(int(self.virtual_fraction * batch_size), n_relabel)
        n_actual = n_relabel - n_virtual
        relabel_batch, real_batch = np.split(batch_indices, [n_relabel])
        relabel_env, real_env = np.split(env_indices, [n_relabel])

        if self.n_steps == 1:
            real_data = self._get_real_samples(real_batch, real_env, env)
        else:
            real_data = self._real_n_step(real_batch, real_env, env)
        goal_batch, goal_env = self._goal_indices(relabel_batch[:n_actual], relabel_env[:n_actual])
        relabel_kind = np.full(n_relabel, ACTUAL, dtype=np.int8)
        n_realized_virtual = 0
        if n_virtual > 0:
            virtual_batch, virtual_env, is_virtual = self.sample_virtual_goal_indices(
                relabel_batch[n_actual:], relabel_env[n_actual:], valid_indices
            )
            n_realized_virtual = int(is_virtual.sum())
            relabel_kind[n_actual:][is_virtual] = VIRTUAL
            goal_batch, goal_env = np.concatenate([goal_batch, virtual_batch]), np.concatenate([goal_env, virtual_env])
        relabeled_data, relabeled_tasks = self._get_relabeled_samples(relabel_batch, relabel_env, goal_batch, goal_env, env)

        self._record_tasks(real_batch, real_env, *relabeled_tasks)
        self._stats["rows"] += batch_size
        self._stats["virtual_rows"] += n_realized_virtual

        samples = DictReplayBufferSamples(
            observations={
                key: th.cat((real_data.observations[key], relabeled_data.observations[key])) for key in real_data.observations
            },
            actions=th.cat((real_data.actions, relabeled_data.actions)),
            next_observations={
                key: th.cat((real_data.next_observations[key], relabeled_data.next_observations[key]))
                for key in real_data.next_observations
            },
            dones=th.cat((real_data.dones, relabeled_data.dones)),
            rewards=th.cat((real_data.rewards, relabeled_data.rewards)),
            discounts=None if self.n_steps == 1 else th.cat((real_data.discounts, relabeled_data.discounts)),  # type: ignore[arg-type]
        )
        no_goal = np.full(len(real_batch), -1)
        sources = BatchSources(
            batch_indices=np.concatenate([real_batch, relabel_batch]),
            env_indices=np.concatenate([real_env, relabel_env]),
            goal_batch=np.concatenate([no_goal, goal_batch]),
            goal_env=np.concatenate([no_goal, goal_env]),
            kind=np.concatenate([np.full(len(real_batch), REAL, dtype=np.int8), relabel_kind]),
        )
        return samples, sources

    def sample_virtual_goals(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, valid_indices: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """
        Virtual goals (Eq. 5, j != i) for the transitions at ``(batch_indices, env_indices)``: the
        ``achieved_goal`` of the transitions chosen by :meth:`sample_virtual_goal_indices`.

        :param batch_indices: buffer positions of the rows
        :param env_indices: env columns of the rows
        :param valid_indices: flat indices of the valid transitions (computed if None)
        :return: goals (n, goal_dim) and a boolean mask (n,) of rows that got a virtual goal
        """
        goal_batch, goal_env, is_virtual = self.sample_virtual_goal_indices(batch_indices, env_indices, valid_indices)
        return self.next_observations["achieved_goal"][goal_batch, goal_env], is_virtual

    def sample_virtual_goal_indices(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, valid_indices: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Source transitions of the virtual goals (Eq. 5, j != i) of the rows at ``(batch_indices, env_indices)``.

        Candidates are ``next_achieved_goal`` of uniformly drawn valid transitions (transitions of
        finished, not overwritten episodes) of *other* episodes. With ``"density"`` selection and a
        warmed-up flow, the first ``ceil(density_scored_fraction * n)`` rows (a uniform subset: rows come
        in random order) each draw ``n_candidates`` candidates, score e(s, g) and keep one uniformly
        among those inside ``(low * mean, high * mean)`` (App. A); a scored row with none in the band
        takes a uniform candidate and is counted as a fallback. The other rows draw one candidate.

        A candidate that falls in the row's own episode is redrawn among the other episodes. A row
        for which no other finished episode exists (only one in the buffer) keeps an actual goal of
        its own episode; the returned mask says which rows are virtual, and the realized
        share is logged as ``train/virtual_fraction``.

        :param batch_indices: buffer positions of the rows
        :param env_indices: env columns of the rows
        :param valid_indices: flat indices of the valid transitions (computed if None)
        :return: buffer positions and env columns (n,) of the goal transitions (their next
            ``achieved_goal``, and goal state, is the goal), and a boolean mask (n,) of rows that got a
            virtual goal
        """
        if valid_indices is None:
            valid_indices = self._valid_indices()
        n = len(batch_indices)
        use_density = self.virtual_goal_selection == "density"
        # the first `m` rows (a uniform subset: rows come in random order) are scored by the flow; the
        # others draw a single candidate, which they keep
        m = 0
        if use_density:
            m = n if self.density_scored_fraction >= 1.0 else math.ceil(self.density_scored_fraction * n - 1e-9)
            self._stats["scored_rows"] += m
        scoring = use_density and self.density_ready and m > 0
        n_cand = self.n_candidates if scoring else 1
        cand_batch = np.zeros((n, n_cand), dtype=np.int64)
        cand_env = np.zeros((n, n_cand), dtype=np.int64)
        usable = np.zeros((n, n_cand), dtype=bool)
        for rows, width in ((slice(0, m), n_cand), (slice(m, n), 1)) if scoring else ((slice(0, n), 1),):
            cand_batch[rows, :width], cand_env[rows, :width], usable[rows, :width] = self._other_episode_candidates(
                batch_indices[rows], env_indices[rows], width, valid_indices
            )
        achieved_key = self.reward_goal_keys[0]

        keys = np.random.random_sample((n, n_cand))
        chooser = usable.copy()
        if scoring:
            assert self.density is not None
            obs_ag = self.observations[achieved_key][batch_indices[:m], env_indices[:m]]
            cand_goals = self.next_observations[achieved_key][cand_batch[:m], cand_env[:m]]  # (m, n_cand, *goal_shape)
            features = self.candidate_task_features(obs_ag, cand_goals)
            log_e = self.density.log_density(features.reshape(m * n_cand, -1)).reshape(m, n_cand)
            in_band = self.density_filter(log_e, usable[:m])
            has_band = np.asarray(in_band.any(axis=1))
            self._stats["fallback_rows"] += int((~has_band & usable[:m].any(axis=1)).sum())
            # uniform choice among in-band candidates, else among usable ones
            chooser[:m] = np.where(has_band[:, None], in_band, usable[:m])
        elif use_density:
            self._stats["fallback_rows"] += m  # the flow is still warming up
        choice = np.argmax(np.where(chooser, keys, -1.0), axis=1)
        is_virtual = chooser[np.arange(n), choice]
        goal_batch, goal_env = cand_batch[np.arange(n), choice], cand_env[np.arange(n), choice]
        if not is_virtual.all():
            # No other finished episode: keep an actual goal rather than a same-episode "virtual" one.
            actual_batch, actual_env = self._goal_indices(batch_indices[~is_virtual], env_indices[~is_virtual])
            goal_batch[~is_virtual], goal_env[~is_virtual] = actual_batch, actual_env
            if not self._warned_single_episode:
                self._warned_single_episode = True
                warnings.warn(
                    "Virtual goals need a second finished episode: rows without one were relabeled with actual (HER) "
                    "goals instead. The realized share is logged as train/virtual_fraction; raise learning_starts "
                    "above two episode lengths to avoid this."
                )
        return goal_batch, goal_env, is_virtual

    def _other_episode_candidates(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, n_cand: int, valid_indices: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        ``n_cand`` uniformly drawn valid transitions per row, none in the row's own episode where another exists.

        :return: buffer positions, env columns (n, n_cand) of the candidates, and whether each lies in another
            episode (False only where the buffer holds no other finished episode)
        """
        n = len(batch_indices)
        row_ep_start = self.ep_start[batch_indices, env_indices][:, None]
        cand = np.random.choice(valid_indices, size=(n, n_cand), replace=True)
        cand_batch, cand_env = np.unravel_index(cand, self.ep_length.shape)
        same_episode = (cand_env == env_indices[:, None]) & (self.ep_start[cand_batch, cand_env] == row_ep_start)
        # Cheap rejection rounds first (they resolve nearly every collision when the buffer holds many
        # episodes), then an exact draw among the other episodes for what is left.
        for _ in range(_REJECTION_ROUNDS):
            if not same_episode.any():
                break
            redraw = np.random.choice(valid_indices, size=int(same_episode.sum()), replace=True)
            redraw_batch, redraw_env = np.unravel_index(redraw, self.ep_length.shape)
            cand_batch[same_episode], cand_env[same_episode] = redraw_batch, redraw_env
            rows = np.nonzero(same_episode)[0]
            same_episode[same_episode] = np.logical_and(
                redraw_env == env_indices[rows], self.ep_start[redraw_batch, redraw_env] == row_ep_start[rows, 0]
            )
        if same_episode.any():
            self._redraw_from_other_episodes(
                cand_batch, cand_env, same_episode, env_indices, row_ep_start[:, 0], valid_indices
            )
        return cand_batch, cand_env, ~same_episode

    def _redraw_from_other_episodes(
        self,
        cand_batch: np.ndarray,
        cand_env: np.ndarray,
        same_episode: np.ndarray,
        row_env: np.ndarray,
        row_ep_start: np.ndarray,
        valid_indices: np.ndarray,
    ) -> None:
        """
        Redraw, in place, the candidates that fell in their row's own episode, uniformly among the
        valid transitions of the other episodes. An episode is identified by its env column and
        start position. Entries of ``same_episode`` stay True only where no other episode exists.
        """
        valid_batch, valid_env = np.unravel_index(valid_indices, self.ep_length.shape)
        valid_ep_start = self.ep_start[valid_batch, valid_env]
        rows, cols = np.nonzero(same_episode)
        episodes = np.stack([row_env[rows], row_ep_start[rows]], axis=1)
        for env_idx, ep_start in np.unique(episodes, axis=0):
            others = valid_indices[(valid_env != env_idx) | (valid_ep_start != ep_start)]
            if len(others) == 0:
                continue
            of_episode = (episodes[:, 0] == env_idx) & (episodes[:, 1] == ep_start)
            picked = np.random.choice(others, size=int(of_episode.sum()), replace=True)
            picked_batch, picked_env = np.unravel_index(picked, self.ep_length.shape)
            cand_batch[rows[of_episode], cols[of_episode]] = picked_batch
            cand_env[rows[of_episode], cols[of_episode]] = picked_env
            same_episode[rows[of_episode], cols[of_episode]] = False

    def density_filter(self, log_density: np.ndarray, usable: np.ndarray | None = None) -> np.ndarray:
        """
        The curriculum band of §4.1: ``low * mean(e) < e < high * mean(e)`` per row.

        ``e`` is the density (not its log); the row mean is over the row's usable, finite
        candidates. Densities are computed as ``exp(log e - max log e)`` per row, which leaves the
        band unchanged (it is scale-invariant) and avoids overflow.

        :param log_density: (n, n_cand) log e(s, g)
        :param usable: (n, n_cand) mask of candidates allowed (default: all)
        :return: (n, n_cand) boolean mask of in-band candidates
        """
        usable = np.ones_like(log_density, dtype=bool) if usable is None else usable
        ok = usable & np.isfinite(log_density)
        masked = np.where(ok, log_density, -np.inf)
        row_max = masked.max(axis=1, keepdims=True)
        row_max = np.where(np.isfinite(row_max), row_max, 0.0)
        e = np.where(ok, np.exp(masked - row_max), 0.0)
        count = ok.sum(axis=1, keepdims=True)
        mean = e.sum(axis=1, keepdims=True) / np.maximum(count, 1)
        low, high = self.density_band
        return ok & (e > low * mean) & (e < high * mean)

    def _infos_at(self, batch_indices: np.ndarray, env_indices: np.ndarray) -> list[dict[str, Any]]:
        """The stored info dicts of these transitions (copies) with ``copy_info_dict``, else empty ones."""
        if self.copy_info_dict:
            return list(copy.deepcopy(self.infos[batch_indices, env_indices]))
        return [{} for _ in range(len(batch_indices))]

    def _new_goals(self, goal_batch: np.ndarray, goal_env: np.ndarray) -> dict[str, np.ndarray]:
        """Desired-goal key -> the next achieved goal of the source transitions (also the goal states for image goals)."""
        pairs = [_GOAL_KEYS] + ([GOAL_STATE_KEYS] if self.paired_goals else [])
        return {desired_key: self.next_observations[achieved_key][goal_batch, goal_env] for achieved_key, desired_key in pairs}

    def _relabeled_rewards(
        self, next_achieved: np.ndarray, goals: np.ndarray, infos: list[dict[str, Any]], stored_terminal: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """
        Rewards ``compute_reward(next_achieved, goals, infos)`` of relabeled transitions and their terminal
        flags by ``relabel_dones``: ``stored_terminal`` (the stored dones without timeouts) for ``"keep"``,
        with a one-time warning where one is set; reaching the goal for ``"success"``.

        :return: rewards and terminal flags (float32), one per transition
        """
        assert self.env is not None, (
            "VirtualExperienceReplayBuffer needs a VecEnv to compute rewards of relabeled rows: "
            "call set_env(env) after loading."
        )
        n = len(goals)
        if self.relabel_dones == "success":
            # One call: rewards of (s', g) and the reward of a reached goal (g, g).
            both = checked_compute_reward(
                self.env, np.concatenate([next_achieved, goals]), np.concatenate([goals, goals]), infos + infos
            )
            rewards, success_rewards = np.split(both, [n])
            return rewards, (rewards == success_rewards).astype(np.float32)
        rewards = checked_compute_reward(self.env, next_achieved, goals, infos)
        if not self._warned_terminal_relabel and n > 0 and stored_terminal.any():
            self._warned_terminal_relabel = True
            warnings.warn(
                "A relabeled row carries a termination of its original goal (the env ends episodes, e.g. on success). "
                "With relabel_dones='keep' (HerReplayBuffer's behaviour) that flag is kept although the goal changed; "
                "use relabel_dones='success' to make relabeled rows terminal exactly when their new goal is reached."
            )
        return rewards, stored_terminal

    def _get_relabeled_samples(
        self,
        batch_indices: np.ndarray,
        env_indices: np.ndarray,
        goal_batch: np.ndarray,
        goal_env: np.ndarray,
        env: VecNormalize | None = None,
    ) -> tuple[DictReplayBufferSamples, tuple[np.ndarray, np.ndarray]]:
        """
        Rows at ``(batch_indices, env_indices)`` with their desired goal replaced by the next achieved
        goal of the transitions at ``(goal_batch, goal_env)`` (for image goals: the goal image and the
        goal state, both from that transition).

        Rewards come from one vectorised ``compute_reward(next_achieved_goal, goal, infos)`` call (on
        the goal states for image goals); terminal flags follow ``relabel_dones``.

        :return: the samples, and the (unnormalized) tasks (achieved goal of s, new goal) that rewards
            and task features are computed on
        """
        if self.n_steps > 1:
            return self._relabeled_n_step(batch_indices, env_indices, goal_batch, goal_env, env)
        obs = {key: obs[batch_indices, env_indices, :] for key, obs in self.observations.items()}
        next_obs = {key: obs[batch_indices, env_indices, :] for key, obs in self.next_observations.items()}
        infos = self._infos_at(batch_indices, env_indices)
        new_goals = self._new_goals(goal_batch, goal_env)
        obs.update(new_goals)
        next_obs.update(new_goals)
        achieved_key, desired_key = self.reward_goal_keys
        obs_ag, goals = obs[achieved_key], obs[desired_key]
        # the new state depends on s_t and a_t, so r_t = reward(next_achieved_goal, new goal)
        stored = self.dones[batch_indices, env_indices] * (1 - self.timeouts[batch_indices, env_indices])
        rewards, dones = self._relabeled_rewards(next_obs[achieved_key], goals, infos, stored)
        obs = self._normalize_obs(obs, env)  # type: ignore[assignment]
        next_obs = self._normalize_obs(next_obs, env)  # type: ignore[assignment]
        samples = DictReplayBufferSamples(
            observations={key: self.to_torch(value) for key, value in obs.items()},
            actions=self.to_torch(self.actions[batch_indices, env_indices]),
            next_observations={key: self.to_torch(value) for key, value in next_obs.items()},
            dones=self.to_torch(dones).reshape(-1, 1),
            rewards=self.to_torch(self._normalize_reward(rewards.reshape(-1, 1), env)),  # type: ignore[arg-type]
        )
        return samples, (obs_ag, goals)

    # ------------------------------------------------------------------ n-step returns
    def n_step_window(self, batch_indices: np.ndarray, env_indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        The next ``n_steps`` transitions of each row's episode.

        :param batch_indices: rows' buffer positions (of finished episodes)
        :param env_indices: rows' env indices
        :return: ``indices`` (B, n_steps), the buffer positions of steps t, ..., t + n - 1 (modulo the
            capacity), and ``inside`` (B, n_steps), False for the steps past the episode's end
        """
        offsets = np.arange(self.n_steps)
        step_in_episode = (batch_indices - self.ep_start[batch_indices, env_indices]) % self.buffer_size
        steps_left = self.ep_length[batch_indices, env_indices] - step_in_episode  # >= 1
        indices = (batch_indices[:, None] + offsets[None, :]) % self.buffer_size
        return indices, offsets[None, :] < steps_left[:, None]

    def _n_step_return(
        self, rewards: np.ndarray, terminal: np.ndarray, inside: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Discounted return of each row over its window, ending at the window's end or after its first terminal step.

        :param rewards: (B, n) per-step rewards (normalized where a VecNormalize is given)
        :param terminal: (B, n) per-step terminal flags (timeouts excluded)
        :param inside: (B, n) steps inside the episode
        :return: returns (B,), the index of each row's last used step (B,), its terminal flag (B,), and the
            bootstrap discounts gamma^m (B,)
        """
        terminal = terminal.astype(bool) & inside
        after_terminal = (np.cumsum(terminal, axis=1) - terminal) > 0
        used = inside & ~after_terminal
        n_used = used.sum(axis=1)  # >= 1: step t is always inside
        powers = self.gamma ** np.arange(self.n_steps, dtype=np.float64)
        returns = (rewards * powers[None, :] * used).sum(axis=1)
        last = n_used - 1
        done = terminal[np.arange(len(last)), last].astype(np.float32)
        return returns.astype(np.float32), last, done, (self.gamma**n_used).astype(np.float32)

    def _real_n_step(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> DictReplayBufferSamples:
        """Real rows with n-step returns of the stored rewards (their own goal) and stored terminal flags."""
        indices, inside = self.n_step_window(batch_indices, env_indices)
        envs = env_indices[:, None]
        rewards = self._normalize_reward(self.rewards[indices, envs], env)
        terminal = self.dones[indices, envs] * (1 - self.timeouts[indices, envs])
        returns, last, done, discounts = self._n_step_return(rewards, terminal, inside)
        last_indices = indices[np.arange(len(last)), last]
        obs = {key: array[batch_indices, env_indices] for key, array in self.observations.items()}
        next_obs = {key: array[last_indices, env_indices] for key, array in self.next_observations.items()}
        return self._n_step_samples(batch_indices, env_indices, obs, next_obs, returns, done, discounts, env)

    def _n_step_samples(
        self,
        batch_indices: np.ndarray,
        env_indices: np.ndarray,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        returns: np.ndarray,
        done: np.ndarray,
        discounts: np.ndarray,
        env: VecNormalize | None = None,
    ) -> DictReplayBufferSamples:
        """n-step rows as tensors: normalized observations, the rows' actions, returns, terminal flags and discounts."""
        obs_n = self._normalize_obs(obs, env)
        next_obs_n = self._normalize_obs(next_obs, env)
        return DictReplayBufferSamples(
            observations={key: self.to_torch(value) for key, value in obs_n.items()},  # type: ignore[union-attr]
            actions=self.to_torch(self.actions[batch_indices, env_indices]),
            next_observations={key: self.to_torch(value) for key, value in next_obs_n.items()},  # type: ignore[union-attr]
            dones=self.to_torch(done).reshape(-1, 1),
            rewards=self.to_torch(returns).reshape(-1, 1),
            discounts=self.to_torch(discounts).reshape(-1, 1),
        )

    def _relabeled_n_step(
        self,
        batch_indices: np.ndarray,
        env_indices: np.ndarray,
        goal_batch: np.ndarray,
        goal_env: np.ndarray,
        env: VecNormalize | None = None,
    ) -> tuple[DictReplayBufferSamples, tuple[np.ndarray, np.ndarray]]:
        """:meth:`_get_relabeled_samples` with n-step returns: rewards of the new goal along the row's own episode."""
        indices, inside = self.n_step_window(batch_indices, env_indices)
        n, n_steps = indices.shape
        flat, envs = indices.reshape(-1), np.repeat(env_indices, n_steps)
        obs = {key: array[batch_indices, env_indices] for key, array in self.observations.items()}
        new_goals = self._new_goals(goal_batch, goal_env)
        obs.update(new_goals)
        achieved_key, desired_key = self.reward_goal_keys
        goals = new_goals[desired_key]
        # the steps past the episode's end belong to another episode: their flags do not count
        stored = self.dones[flat, envs] * (1 - self.timeouts[flat, envs]) * inside.reshape(-1)
        step_rewards, terminal = self._relabeled_rewards(
            self.next_observations[achieved_key][flat, envs],
            np.repeat(goals, n_steps, axis=0),
            self._infos_at(flat, envs),
            stored,
        )
        terminal = terminal.reshape(n, n_steps)
        rewards = self._normalize_reward(step_rewards.reshape(n, n_steps).astype(np.float32), env)
        returns, last, done, discounts = self._n_step_return(rewards, terminal, inside)
        last_indices = indices[np.arange(n), last]
        next_obs = {key: array[last_indices, env_indices] for key, array in self.next_observations.items()}
        next_obs.update(new_goals)
        samples = self._n_step_samples(batch_indices, env_indices, obs, next_obs, returns, done, discounts, env)
        return samples, (obs[achieved_key], goals)

    def _record_tasks(
        self, real_batch: np.ndarray, real_env: np.ndarray, relabeled_obs_ag: np.ndarray, relabeled_goals: np.ndarray
    ) -> None:
        """Push the batch's tasks into ``B_l`` and train the flow on schedule (Alg. 1, lines 5-6)."""
        if self.virtual_goal_selection != "density" or self.virtual_fraction == 0.0 or self.density is None:
            return
        achieved_key, desired_key = self.reward_goal_keys
        real_features = self.task_features(
            self.observations[achieved_key][real_batch, real_env], self.observations[desired_key][real_batch, real_env]
        )
        self.density.push(np.concatenate([real_features, self.task_features(relabeled_obs_ag, relabeled_goals)]))
        self.n_samples += 1
        if self.n_samples % self.density_train_freq == 0:
            for _ in range(self.density_gradient_steps):
                loss = self.density.train_step()
                if loss is not None:
                    self._density_losses.append(loss)

    def sample_states(self, n: int, env: VecNormalize | None = None) -> dict[str, th.Tensor]:
        """
        Uniformly sample ``n`` states from finished episodes (candidate subgoals of VESAC, Eq. 8).

        A state is the ``observation`` and ``achieved_goal`` of a stored ``next_observation``
        (normalized like sampled observations when ``env`` is a VecNormalize).

        :param n: number of states
        :param env: Associated VecNormalize, if any
        :return: dict with ``observation`` and ``achieved_goal`` tensors of shape (n, ...)
        """
        flat = np.random.choice(self._valid_indices(), size=n, replace=True)
        batch_indices, env_indices = np.unravel_index(flat, self.ep_length.shape)
        return self._states_at(batch_indices, env_indices, env)

    def _states_at(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> dict[str, th.Tensor]:
        """States (``observation``, ``achieved_goal`` of the next observation) of transitions, as tensors."""
        # every key is normalized (VecNormalize expects all of them), two are returned
        states = {key: self.next_observations[key][batch_indices, env_indices] for key in self.next_observations}
        states = self._normalize_obs(states, env)  # type: ignore[assignment]
        return {key: self.to_torch(states[key]) for key in ("observation", "achieved_goal")}

    def trajectory_subgoal_candidates(
        self, sources: BatchSources, n_subgoals: int = 1, env: VecNormalize | None = None
    ) -> tuple[dict[str, th.Tensor], np.ndarray]:
        """
        Subgoal candidates from the trajectories of a batch's rows (the authors' candidates, §4.2, Eq. 8).

        Each row gets :data:`N_TRAJECTORY_CANDIDATES` candidate *sequences* of ``n_subgoals`` states,
        each sequence ordered along its trajectory (k sorted uniform steps of an interval):

        * **actual rows** (a goal achieved later in the row's own episode): one sequence of steps
          between the row's step ``t`` and its goal's step, i.e. states on the path actually travelled
          from s toward g. The authors draw two uniform steps in [t, end], the later one the goal and the
          earlier one the candidate; given the goal this is the same uniform draw in [t, goal's step];
        * **real rows** (the episode's own goal): one sequence of steps between ``t`` and the end of the
          episode (the hindsight path toward the episode's goal);
        * **virtual rows** (a goal from another episode): one sequence of uniform steps of the row's own
          episode and one of the goal's episode (the authors' two trajectory candidates).

        A state is the ``next_observation`` (``observation`` and ``achieved_goal``) of the drawn step,
        as in :meth:`sample_states`. Slots a row does not use are marked invalid.

        :param sources: the batch's :class:`BatchSources` (from :meth:`sample_with_sources`), or a subset of its rows
        :param n_subgoals: k, the length of each sequence
        :param env: Associated VecNormalize, if any
        :return: states ``{"observation": (n, C, k, ...), "achieved_goal": (n, C, k, ...)}`` with C =
            :data:`N_TRAJECTORY_CANDIDATES`, and a boolean mask (n, C) of the valid candidates
        """
        n = len(sources.batch_indices)
        row_start = self.ep_start[sources.batch_indices, sources.env_indices]
        row_length = self.ep_length[sources.batch_indices, sources.env_indices]
        row_step = (sources.batch_indices - row_start) % self.buffer_size
        is_goal_row = sources.kind != REAL
        goal_batch = np.where(is_goal_row, sources.goal_batch, sources.batch_indices)
        goal_env = np.where(is_goal_row, sources.goal_env, sources.env_indices)
        goal_start = self.ep_start[goal_batch, goal_env]
        goal_length = self.ep_length[goal_batch, goal_env]
        goal_step = (goal_batch - goal_start) % self.buffer_size

        # per row and slot: episode (start, env column) and the in-episode interval [low, high]
        start = np.stack([row_start, np.where(sources.kind == VIRTUAL, goal_start, row_start)], axis=1)
        env_col = np.stack([sources.env_indices, np.where(sources.kind == VIRTUAL, goal_env, sources.env_indices)], axis=1)
        low = np.zeros((n, N_TRAJECTORY_CANDIDATES), dtype=np.int64)
        high = np.stack([row_length - 1, goal_length - 1], axis=1).astype(np.int64)
        actual = sources.kind == ACTUAL
        low[actual, 0] = np.minimum(row_step, goal_step)[actual]
        high[actual, 0] = np.maximum(row_step, goal_step)[actual]
        real = sources.kind == REAL
        low[real, 0] = row_step[real]
        valid = np.zeros((n, N_TRAJECTORY_CANDIDATES), dtype=bool)
        valid[:, 0] = True
        valid[:, 1] = sources.kind == VIRTUAL

        steps = low[..., None] + np.floor(
            np.random.random_sample((n, N_TRAJECTORY_CANDIDATES, n_subgoals)) * (high - low + 1)[..., None]
        )
        steps = np.sort(steps.astype(np.int64), axis=-1)
        positions = (start[..., None] + steps) % self.buffer_size
        columns = np.broadcast_to(env_col[..., None], positions.shape)
        states = self._states_at(positions.reshape(-1), columns.reshape(-1), env)
        shape = (n, N_TRAJECTORY_CANDIDATES, n_subgoals)
        return {key: value.reshape(*shape, *value.shape[1:]) for key, value in states.items()}, valid

    def hindsight_subgoals(
        self, sources: BatchSources, n_subgoals: int = 1, env: VecNormalize | None = None
    ) -> tuple[dict[str, th.Tensor], np.ndarray]:
        """
        The states that split the travelled path from each actual row's state to its goal into ``n_subgoals + 1``
        equal stretches of time (the temporal midpoint for k = 1), for hindsight subgoal regression.

        An actual (HER) row at step t whose goal is the achieved goal after step j (j >= t, same episode)
        gets the next observations of steps ``t + round(i * (j - t) / (k + 1))``, i = 1..k: states that the
        episode actually went through on its way from s to g, whatever the walls. Other rows (real and
        virtual: no travelled path leads from s to their goal) are masked out.

        :param sources: the batch's :class:`BatchSources` (from :meth:`sample_with_sources`), or a subset of its rows
        :param n_subgoals: k
        :param env: Associated VecNormalize, if any
        :return: states ``{"observation": (n, k, ...), "achieved_goal": (n, k, ...)}`` and a boolean mask (n,) of
            the rows that have them (the actual rows)
        """
        n = len(sources.batch_indices)
        actual = sources.kind == ACTUAL
        row_start = self.ep_start[sources.batch_indices, sources.env_indices]
        row_step = (sources.batch_indices - row_start) % self.buffer_size
        goal_batch = np.where(actual, sources.goal_batch, sources.batch_indices)
        goal_step = (goal_batch - row_start) % self.buffer_size
        fractions = np.arange(1, n_subgoals + 1) / (n_subgoals + 1)
        steps = row_step[:, None] + np.rint(fractions[None] * (goal_step - row_step)[:, None]).astype(np.int64)
        positions = (row_start[:, None] + steps) % self.buffer_size
        columns = np.broadcast_to(sources.env_indices[:, None], positions.shape)
        states = self._states_at(positions.reshape(-1), columns.reshape(-1), env)
        return {key: value.reshape(n, n_subgoals, *value.shape[1:]) for key, value in states.items()}, actual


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


class VirtualExperienceLoggerCallback(BaseCallback):
    """
    Log a :class:`VirtualExperienceReplayBuffer`'s curriculum statistics with any SB3 algorithm.

    :class:`~sb3_ve.VESAC` logs them itself; with SAC, TD3 or TQC pass this callback to ``learn``.
    The keys are listed in :meth:`VirtualExperienceReplayBuffer.log_stats`.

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
