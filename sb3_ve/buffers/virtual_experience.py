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

Because the buffer owns the density model (:class:`~sb3_ve.buffers.curriculum.TaskDensityCurriculum`),
any SB3 off-policy algorithm (SAC, TD3, TQC, ...) gets the curriculum; :class:`sb3_ve.VESAC` adds
subgoal planning and imitation on top.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.her.goal_selection_strategy import GoalSelectionStrategy
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_ve.buffers.arguments import batch_shares, check_counts, check_options, refuse_removed, removed_argument_message
from sb3_ve.buffers.curriculum import TaskDensityCurriculum
from sb3_ve.buffers.files import check_env_matches
from sb3_ve.buffers.goal_spaces import (
    GOAL_STATE_KEYS,
    check_goal_observation_space,
    probe_compute_reward,
    reward_goal_keys,
    vec_env_id,
)
from sb3_ve.buffers.n_step import real_n_step, relabeled_n_step
from sb3_ve.buffers.relabeling import actual_goal_sources, infos_at, new_goals, relabeled_rewards, relabeled_samples
from sb3_ve.buffers.virtual_goals import sample_virtual_goal_sources
from sb3_ve.density import TaskDensityModel

# Per-transition storage (first axis: buffer_size) that a pickled buffer keeps only for the filled rows.
_TRANSITION_DICTS = ("observations", "next_observations")
_TRANSITION_ARRAYS = ("actions", "rewards", "dones", "timeouts", "infos", "ep_start", "ep_length")
_SINGLE_EPISODE_WARNING = (
    "Virtual goals need a second finished episode: rows without one were relabeled with actual (HER) goals instead. "
    "The realized share is logged as train/virtual_fraction; raise learning_starts above two episode lengths to avoid this."
)
_TERMINAL_RELABEL_WARNING = (
    "A relabeled row carries a termination of its original goal (the env ends episodes, e.g. on success). With "
    "relabel_dones='keep' (HerReplayBuffer's behaviour) that flag is kept although the goal changed; use "
    "relabel_dones='success' to make relabeled rows terminal exactly when their new goal is reached."
)
#: Row kinds of a sampled batch (:attr:`BatchSources.kind`)
REAL, ACTUAL, VIRTUAL = 0, 1, 2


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


class VirtualExperienceReplayBuffer(HerReplayBuffer):
    """
    Replay buffer with actual (HER) and virtual goals (paper §4.1, Eq. 5) and a task-density curriculum (App. A).

    Row composition of a batch of size B: ``int(virtual_fraction * B)`` virtual-goal rows,
    ``int((actual_fraction + virtual_fraction) * B)`` relabeled rows in all, the rest real.
    With ``virtual_fraction=0`` and the default ``actual_fraction`` the buffer samples exactly what
    :class:`~stable_baselines3.her.HerReplayBuffer` samples (same rows, same goals, same random
    stream).

    **Goal spaces**: every space that HerReplayBuffer takes (``Box`` goals of any shape, images,
    ``MultiBinary``, ``Discrete``, ``MultiDiscrete``), with any SB3 off-policy algorithm (DQN, DDPG,
    TD3, SAC, TQC) and any number of envs. Rewards of relabeled rows, image goals with paired goal
    states and the terminal flags of relabeled rows (``relabel_dones``): :mod:`sb3_ve.buffers.relabeling`;
    task features of the density: :mod:`sb3_ve.buffers.curriculum`; n-step returns (``n_steps > 1``, SB3's
    ``replay_buffer_kwargs={"n_steps": n, "gamma": gamma}``): :mod:`sb3_ve.buffers.n_step`.

    ``buffer_size``, ``observation_space`` (a goal-conditioned Dict space), ``action_space``, ``env`` (the training
    VecEnv, used for ``compute_reward``), ``device``, ``n_envs``, ``optimize_memory_usage`` (not supported),
    ``handle_timeout_termination``, ``goal_selection_strategy`` (of the actual goals) and ``copy_info_dict`` (the infos
    are passed to ``compute_reward``) are HerReplayBuffer's parameters.

    :param n_sampled_goal: HER's relabeled rows per real row; sets the relabeled share ``1 - 1 / (n_sampled_goal + 1)``
        when ``actual_fraction`` is None
    :param virtual_fraction: Share of each batch relabeled with virtual goals. The default 0.4 with HER's default 0.8
        relabeled share is the paper's actual:virtual = 0.5:0.5 (Table 1)
    :param actual_fraction: Share of each batch relabeled with actual (HER) goals. None means
        ``1 - 1 / (n_sampled_goal + 1) - virtual_fraction``
    :param virtual_goal_selection: ``"density"`` (the curriculum) or ``"uniform"`` (random goals from other episodes,
        the paper's "w/o curriculum" ablation)
    :param n_candidates: Candidate goals scored per virtual row (``"density"`` only; the authors' code scores 500)
    :param density_scored_fraction: Share of the virtual rows whose candidates the flow scores; the others
        take a uniform candidate of another episode (0.5, the authors' code: it scores the first half of its
        virtual batch; 1 scores every virtual row). Logged fallbacks count the scored rows only
    :param density_band: ``(low, high)``: keep candidates with ``low * mean < e < high * mean`` (paper: (0.8, 1.2))
    :param task_feature_indices: Goal feature dimensions (columns of ``goal_feature_fn``'s output; by
        default the flattened goal's dimensions) that form the task feature of the density model, e.g.
        ``[0, 1]`` for the xy of a full-state goal; None keeps every dimension
    :param goal_feature_fn: ``f(goals) -> features``: maps a batch of goals as the buffer stores them
        (``(n, *goal_shape)`` in the goal space's dtype; the goal states for image goals with paired
        states) to float features ``(n, d)``, ``d >= 1``; a task's feature is ``[f(achieved_goal(s)), f(g)]``.
        None: :func:`~sb3_ve.buffers.goal_spaces.flat_goal_features`, for every goal space but images. Needed
        for the curriculum on image goals without paired states. It must pickle (a module-level function, or a
        ``functools.partial`` of one; not a lambda), since ``save_replay_buffer`` pickles the buffer
    :param density_fifo_size: Capacity of ``B_l``, the FIFO of recently trained tasks
    :param density_train_freq: One flow gradient step every this many ``sample()`` calls
    :param density_batch_size: Flow training batch size (paper: 1024)
    :param density_learning_rate: Flow learning rate (paper: 1e-3)
    :param density_warmup_updates: Flow updates before its scores are used; until then virtual goals are uniform
        candidates and are counted as fallbacks
    :param density_kwargs: Extra arguments of :class:`~sb3_ve.density.TaskDensityModel` (``hidden_features``,
        ``num_layers``, ``log_scale_bound``, ``device``, ...)
    :param relabel_dones: Terminal flags of relabeled rows: ``"keep"`` the stored ones (HerReplayBuffer's behaviour)
        or ``"success"``: terminal iff the new goal is reached (the authors' code)
    :param n_steps: Steps of the n-step return of every row (1: the usual 1-step target, as in the paper)
    :param gamma: Discount of the n-step return; must be the algorithm's ``gamma`` (VESAC checks it)
    :param removed: Only to refuse, with the reason, an argument that sb3-ve 0.2 removed
        (:data:`~sb3_ve.buffers.arguments.REMOVED_ARGUMENTS`); any other unknown keyword is a ``TypeError`` as usual
    """

    #: the constructor's ``**removed`` only refuses names: this explains each (RL Zoo's checks read it)
    removed_argument_message = staticmethod(removed_argument_message)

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
        density_batch_size: int = 1024,
        density_learning_rate: float = 1e-3,
        density_warmup_updates: int = 100,
        density_kwargs: dict[str, Any] | None = None,
        relabel_dones: str = "keep",
        n_steps: int = 1,
        gamma: float = 0.99,
        **removed: Any,
    ):
        refuse_removed(removed)
        observation_space = check_goal_observation_space(observation_space, vector_goals=False)
        check_counts(
            buffer_size=buffer_size,
            n_envs=n_envs,
            n_sampled_goal=n_sampled_goal,
            n_candidates=n_candidates,
            density_fifo_size=density_fifo_size,
            density_train_freq=density_train_freq,
            density_batch_size=density_batch_size,
            density_warmup_updates=density_warmup_updates,
        )
        check_options(virtual_goal_selection, relabel_dones, n_steps, gamma, density_scored_fraction, density_learning_rate)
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
        actual_fraction = batch_shares(virtual_fraction, actual_fraction, n_sampled_goal)
        self.n_steps = int(n_steps)
        self.gamma = float(gamma)
        self.actual_fraction = float(actual_fraction)
        self.virtual_fraction = float(virtual_fraction)
        # HerReplayBuffer's attribute: share of relabeled rows
        self.her_ratio = self.actual_fraction + self.virtual_fraction
        self.virtual_goal_selection = virtual_goal_selection
        self.relabel_dones = relabel_dones
        #: keys of the goals that rewards and task features are computed on (the paired states for image goals)
        self.reward_goal_keys = reward_goal_keys(observation_space)
        #: the task-density curriculum (§4.1, App. A): e(s, g), ``B_l`` and the band filter
        self.curriculum = TaskDensityCurriculum(
            observation_space.spaces[self.reward_goal_keys[1]],
            self.reward_goal_keys[1],
            band=density_band,
            n_candidates=n_candidates,
            scored_fraction=density_scored_fraction,
            task_feature_indices=task_feature_indices,
            goal_feature_fn=goal_feature_fn,
            fifo_size=density_fifo_size,
            train_freq=density_train_freq,
            batch_size=density_batch_size,
            learning_rate=density_learning_rate,
            warmup_updates=density_warmup_updates,
            density_kwargs=density_kwargs,
            device=self.device,
            require_features=self.virtual_goal_selection == "density" and self.virtual_fraction > 0,
        )
        #: registered id of the env the buffer is filled on (``env.spec.id``; None where the env has none)
        self.env_id = vec_env_id(env)
        self._warned_terminal_relabel = False
        self._warned_single_episode = False
        # flat indices of the valid transitions, recomputed only when an episode ends or is overwritten
        self._episodes_version = 0
        self._valid_cache: tuple[int, np.ndarray] | None = None
        self._reset_stats()
        if env is not None:
            probe_compute_reward(env, self.observation_space)  # type: ignore[arg-type]

    @property
    def density(self) -> TaskDensityModel | None:
        """The task density e(s, g) of the curriculum; None where the goals have no features."""
        return self.curriculum.density

    @property
    def density_ready(self) -> bool:
        """Whether the flow has had ``density_warmup_updates`` updates and its scores are used."""
        return self.curriculum.ready

    @property
    def paired_goals(self) -> bool:
        """Whether goals are images with paired goal states (:data:`~sb3_ve.buffers.goal_spaces.GOAL_STATE_KEYS`)."""
        return self.reward_goal_keys == GOAL_STATE_KEYS

    # ------------------------------------------------------------------ env, device, pickling
    def set_env(self, env: VecEnv) -> None:
        """
        Attach the env (after unpickling: SB3's ``load_replay_buffer`` calls this), after checking that it is the env
        the buffer was filled on (:func:`~sb3_ve.buffers.files.check_env_matches`) and that its ``compute_reward`` is
        vectorised.

        :param env: the VecEnv
        :raises ValueError: if its spaces or its registered id differ from the buffer's (the message names both sides)
        """
        check_env_matches(self, env)
        super().set_env(env)
        probe_compute_reward(env, self.observation_space)  # type: ignore[arg-type]
        if self.env_id is None:
            self.env_id = vec_env_id(env)

    @property
    def device(self) -> th.device:
        """Torch device of the sampled tensors and of the task-density flow (setting it moves the flow)."""
        return self._device

    @device.setter
    def device(self, device: th.device | str) -> None:
        self._device = get_device(device)
        curriculum = self.__dict__.get("curriculum")
        if curriculum is not None and curriculum.density is not None:
            curriculum.density.to(self._device)

    def __getstate__(self) -> dict[str, Any]:
        """
        State for pickling (``save_replay_buffer``): HerReplayBuffer's (no env), with every per-transition array cut to
        the filled rows (all of them once the buffer has wrapped around).

        :return: the state
        """
        state = _resize_transitions(super().__getstate__(), self.buffer_size if self.full else self.pos, cut=True)
        state["_n_saved_rows"] = state.pop("_n_rows")
        state["_valid_cache"] = None  # recomputed on first use
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """
        Restore a pickled buffer: re-allocate the full capacity around the saved rows. The env is None until :meth:`set_env`.

        :param state: the pickled state
        """
        n_saved = state.pop("_n_saved_rows", None)
        if "device" in state:  # pickled before `device` was a property
            state["_device"] = state.pop("device")
        if "curriculum" not in state:  # pickled by sb3-ve 0.1, whose buffer held the curriculum's attributes
            goal_key = reward_goal_keys(state["observation_space"])[1]
            goal_space = state["observation_space"].spaces[goal_key]
            state["curriculum"] = TaskDensityCurriculum.from_buffer_state(state, goal_space, goal_key)
        if n_saved is not None:
            state = _resize_transitions(state, state["buffer_size"], cut=False)
            state.pop("_n_rows")
        super().__setstate__(state)
        # buffers pickled before these attributes existed
        for name, default in (("env_id", None), ("n_steps", 1), ("gamma", 0.99), ("_episodes_version", 0)):
            self.__dict__.setdefault(name, default)
        self.__dict__.setdefault("_valid_cache", None)

    # ------------------------------------------------------------------ statistics
    def _reset_stats(self) -> None:
        self._stats: dict[str, int] = {"rows": 0, "virtual_rows": 0}
        self.curriculum.reset_stats()

    def log_stats(self, logger: Logger) -> None:
        """
        Record the curriculum statistics since the last call in an SB3 logger and reset them:
        ``train/virtual_fraction`` (realized share of virtual-goal rows) and the keys of
        :meth:`~sb3_ve.buffers.curriculum.TaskDensityCurriculum.log` (``train/density_fallback_rate``, ...).

        :param logger: the SB3 logger
        """
        if self._stats["rows"] > 0:
            logger.record("train/virtual_fraction", self._stats["virtual_rows"] / self._stats["rows"])
        self.curriculum.log(logger)
        self._reset_stats()

    # ------------------------------------------------------------------ episodes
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

    def valid_indices(self) -> np.ndarray:
        """
        Flat indices (into ``ep_length``'s shape) of the transitions of finished, not overwritten episodes.

        :return: the indices, cached until an episode ends or is overwritten
        :raises RuntimeError: before the end of the first episode
        """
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
        Sample a batch of real, actual-goal and virtual-goal rows (in this order); also push the batch's tasks into
        ``B_l`` and train the density model every ``density_train_freq`` calls.

        :param batch_size: Number of rows
        :param env: Associated VecNormalize to normalize the observations/rewards when sampling
        :return: Samples
        """
        return self.sample_with_sources(batch_size, env)[0]

    def sample_with_sources(
        self, batch_size: int, env: VecNormalize | None = None
    ) -> tuple[DictReplayBufferSamples, BatchSources]:
        """
        :meth:`sample`, also returning where each row and its goal come from (for VESAC's trajectory subgoal
        candidates, :func:`sb3_ve.vesac.subgoal_sampling.trajectory_subgoal_candidates`).

        :param batch_size: Number of rows
        :param env: Associated VecNormalize to normalize the observations/rewards when sampling
        :return: the samples and their :class:`BatchSources`, both in the batch's row order
        """
        valid_indices = self.valid_indices()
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
            real_data = real_n_step(self, real_batch, real_env, self.n_steps, self.gamma, env)
        goal_batch, goal_env = actual_goal_sources(self, relabel_batch[:n_actual], relabel_env[:n_actual])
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

        samples = _concatenate(real_data, relabeled_data)
        no_goal = np.full(len(real_batch), -1)
        sources = BatchSources(
            batch_indices=np.concatenate([real_batch, relabel_batch]),
            env_indices=np.concatenate([real_env, relabel_env]),
            goal_batch=np.concatenate([no_goal, goal_batch]),
            goal_env=np.concatenate([no_goal, goal_env]),
            kind=np.concatenate([np.full(len(real_batch), REAL, dtype=np.int8), relabel_kind]),
        )
        return samples, sources

    def sample_virtual_goal_indices(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, valid_indices: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Source transitions of the virtual goals (Eq. 5, j != i) of the rows at ``(batch_indices, env_indices)``:
        :func:`~sb3_ve.buffers.virtual_goals.sample_virtual_goal_sources`, scored by the curriculum with ``"density"``
        selection. A row for which no other finished episode exists (only one in the buffer) keeps an actual goal of
        its own episode; the returned mask says which rows are virtual (their share is ``train/virtual_fraction``).

        :param batch_indices: buffer positions of the rows
        :param env_indices: env columns of the rows
        :param valid_indices: flat indices of the valid transitions (computed if None)
        :return: buffer positions and env columns (n,) of the goal transitions (their next ``achieved_goal``, and goal
            state, is the goal), and a boolean mask (n,) of rows that got a virtual goal
        """
        if valid_indices is None:
            valid_indices = self.valid_indices()
        curriculum = self.curriculum if self.virtual_goal_selection == "density" else None
        goal_batch, goal_env, is_virtual = sample_virtual_goal_sources(
            self, batch_indices, env_indices, valid_indices, self.reward_goal_keys[0], curriculum
        )
        if not is_virtual.all():
            # No other finished episode: keep an actual goal rather than a same-episode "virtual" one.
            actual_batch, actual_env = actual_goal_sources(self, batch_indices[~is_virtual], env_indices[~is_virtual])
            goal_batch[~is_virtual], goal_env[~is_virtual] = actual_batch, actual_env
            if not self._warned_single_episode:
                self._warned_single_episode = True
                warnings.warn(_SINGLE_EPISODE_WARNING)
        return goal_batch, goal_env, is_virtual

    def _relabeled_rewards(
        self,
        next_achieved: np.ndarray,
        goals: np.ndarray,
        batch_indices: np.ndarray,
        env_indices: np.ndarray,
        stored_terminal: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """
        :func:`~sb3_ve.buffers.relabeling.relabeled_rewards` of the transitions at ``(batch_indices, env_indices)``
        with this buffer's env and ``relabel_dones``; warns once where ``"keep"`` keeps a termination of the old goal.
        """
        assert self.env is not None, (
            "VirtualExperienceReplayBuffer needs a VecEnv to compute rewards of relabeled rows: "
            "call set_env(env) after loading."
        )
        infos = infos_at(self, batch_indices, env_indices)
        rewards, terminal = relabeled_rewards(self.env, next_achieved, goals, infos, stored_terminal, self.relabel_dones)
        keep = self.relabel_dones == "keep"
        if keep and not self._warned_terminal_relabel and len(goals) > 0 and stored_terminal.any():
            self._warned_terminal_relabel = True
            warnings.warn(_TERMINAL_RELABEL_WARNING)
        return rewards, terminal

    def _get_relabeled_samples(
        self,
        batch_indices: np.ndarray,
        env_indices: np.ndarray,
        goal_batch: np.ndarray,
        goal_env: np.ndarray,
        env: VecNormalize | None = None,
    ) -> tuple[DictReplayBufferSamples, tuple[np.ndarray, np.ndarray]]:
        """
        Rows at ``(batch_indices, env_indices)`` with their desired goal replaced by the next achieved goal of the
        transitions at ``(goal_batch, goal_env)`` (for image goals: the goal image and the goal state, both from that
        transition), with 1-step or n-step rewards (:mod:`sb3_ve.buffers.relabeling`, :mod:`sb3_ve.buffers.n_step`).

        :return: the samples, and the (unnormalized) tasks (achieved goal of s, new goal) of rewards and task features
        """
        goals = new_goals(self, goal_batch, goal_env, self.paired_goals)
        if self.n_steps > 1:
            args = (self.reward_goal_keys, self._relabeled_rewards, self.n_steps, self.gamma, env)
            return relabeled_n_step(self, batch_indices, env_indices, goals, *args)
        return relabeled_samples(self, batch_indices, env_indices, goals, self.reward_goal_keys, self._relabeled_rewards, env)

    def _record_tasks(
        self, real_batch: np.ndarray, real_env: np.ndarray, relabeled_obs_ag: np.ndarray, relabeled_goals: np.ndarray
    ) -> None:
        """Push the batch's tasks into ``B_l`` and train the flow on schedule (Alg. 1, lines 5-6)."""
        if self.virtual_goal_selection != "density" or self.virtual_fraction == 0.0 or self.density is None:
            return
        real_ag, real_goals = (self.observations[key][real_batch, real_env] for key in self.reward_goal_keys)
        self.curriculum.record((real_ag, real_goals), (relabeled_obs_ag, relabeled_goals))


def _concatenate(first: DictReplayBufferSamples, second: DictReplayBufferSamples) -> DictReplayBufferSamples:
    """The rows of ``first`` followed by those of ``second`` (``discounts`` None where ``first`` has none)."""
    return DictReplayBufferSamples(
        observations={key: th.cat((first.observations[key], second.observations[key])) for key in first.observations},
        actions=th.cat((first.actions, second.actions)),
        next_observations={
            key: th.cat((first.next_observations[key], second.next_observations[key])) for key in first.next_observations
        },
        dones=th.cat((first.dones, second.dones)),
        rewards=th.cat((first.rewards, second.rewards)),
        discounts=None if first.discounts is None else th.cat((first.discounts, second.discounts)),  # type: ignore[arg-type]
    )


def _resize_transitions(state: dict[str, Any], n_rows: int, cut: bool) -> dict[str, Any]:
    """
    ``state`` with every per-transition array cut to its first ``n_rows`` rows (``cut``), or re-allocated to
    ``n_rows`` rows around the saved ones; ``state["_n_rows"]`` records ``n_rows``.
    """
    resize = (lambda rows: rows[:n_rows]) if cut else (lambda rows: _with_capacity(rows, n_rows))
    for key in _TRANSITION_DICTS:
        state[key] = {name: resize(array) for name, array in state[key].items()}
    for key in _TRANSITION_ARRAYS:
        state[key] = resize(state[key])
    state["_n_rows"] = n_rows
    return state


def _with_capacity(rows: np.ndarray, capacity: int) -> np.ndarray:
    """``rows`` followed by empty rows up to ``capacity``: zeros, or empty info dicts for object arrays."""
    full = np.zeros((capacity, *rows.shape[1:]), dtype=rows.dtype)
    if rows.dtype == object:
        empty = full[len(rows) :].reshape(-1)
        empty[:] = [{} for _ in range(empty.size)]
    full[: len(rows)] = rows
    return full
