"""Behaviour tests of VirtualExperienceReplayBuffer (goal relabeling, curriculum, SB3 integration)."""

from __future__ import annotations

import pickle
import re
import warnings

import numpy as np
import pytest
import torch as th
from conftest import ENV_ID_OFFSET, IdGoalEnv, collect, make_buffer, make_id_env, make_maze_vec_env
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.her import HerReplayBuffer
from test_her_dropin import GridGoalEnv

from sb3_ve import VirtualExperienceReplayBuffer
from sb3_ve.callbacks import VirtualExperienceLoggerCallback
from sb3_ve.envs import MinusOneRewardWrapper
from sb3_ve.vesac.subgoal_sampling import sample_states

# IdGoalEnv's episodes last MAX_STEPS steps; N_STEPS leaves episodes 0..6 finished and episode 7 unfinished.
MAX_STEPS = 10
N_STEPS = 75
FINISHED = set(range(7))
UNFINISHED = 7


# ---------------------------------------------------------------------------------------------- helpers
def row_slices(buffer: VirtualExperienceReplayBuffer, batch_size: int) -> tuple[slice, slice, slice]:
    """Rows are [real, actual, virtual]: n_relabel = int((a + v) B), n_virtual = int(v B)."""
    n_relabel = int((buffer.actual_fraction + buffer.virtual_fraction) * batch_size)
    n_virtual = int(buffer.virtual_fraction * batch_size)
    n_real = batch_size - n_relabel
    return slice(0, n_real), slice(n_real, batch_size - n_virtual), slice(batch_size - n_virtual, batch_size)


def as_numpy(samples) -> dict[str, np.ndarray]:
    return {
        "obs_ag": samples.observations["achieved_goal"].numpy(),
        "obs_dg": samples.observations["desired_goal"].numpy(),
        "next_ag": samples.next_observations["achieved_goal"].numpy(),
        "next_dg": samples.next_observations["desired_goal"].numpy(),
        "rewards": samples.rewards.numpy()[:, 0],
        "dones": samples.dones.numpy()[:, 0],
    }


def fresh_logger() -> Logger:
    return Logger(folder=None, output_formats=[])


def assert_samples_equal(a, b) -> None:
    for key in a.observations:
        assert a.observations[key].dtype == b.observations[key].dtype
        assert th.equal(a.observations[key], b.observations[key]), key
        assert th.equal(a.next_observations[key], b.next_observations[key]), key
    for name in ("actions", "rewards", "dones"):
        assert getattr(a, name).dtype == getattr(b, name).dtype
        assert th.equal(getattr(a, name), getattr(b, name)), name


def stored_flags(buffer) -> dict[tuple[int, int], tuple[float, float]]:
    """(episode id, t) of a stored observation -> its stored (done, timeout) flags."""
    flags = {}
    for pos in range(buffer.pos):
        for env_idx in range(buffer.n_envs):
            key = tuple(int(v) for v in buffer.observations["achieved_goal"][pos, env_idx])
            flags[key] = (float(buffer.dones[pos, env_idx]), float(buffer.timeouts[pos, env_idx]))
    return flags


def chosen_in_band(recorded_features, recorded_log_e, virtual_goals, band, n_candidates):
    """
    For each virtual row: (in-band candidates exist, chosen goal is an in-band candidate, chosen goal is usable).

    Recomputes the band by hand: e = exp(log e), mean over usable finite candidates (candidates of
    other episodes), in band iff low * mean < e < high * mean.
    """
    feats = recorded_features.reshape(len(virtual_goals), n_candidates, -1)
    log_e = recorded_log_e.reshape(len(virtual_goals), n_candidates)
    results = []
    for row in range(len(virtual_goals)):
        row_episode = feats[row, 0, 0]
        cand_goals = feats[row, :, 2:]
        usable = (cand_goals[:, 0] != row_episode) & np.isfinite(log_e[row])
        e = np.exp(log_e[row] - log_e[row][usable].max()) if usable.any() else np.zeros(n_candidates)
        mean = e[usable].mean() if usable.any() else 0.0
        in_band = usable & (e > band[0] * mean) & (e < band[1] * mean)
        is_chosen = np.all(cand_goals == virtual_goals[row], axis=1)
        results.append((in_band.any(), (is_chosen & in_band).any(), (is_chosen & usable).any()))
    return np.array(results)


# ---------------------------------------------------------------------------------------------- 1-3: goals and rewards
@pytest.mark.parametrize("selection", ["uniform", "density"])
def test_virtual_goals_come_from_other_finished_episodes(filled_id_buffer, selection):
    """Virtual rows get a next achieved goal of a different, finished episode; never their own, never the open one."""
    buffer, _ = filled_id_buffer(
        virtual_fraction=0.3, actual_fraction=0.5, virtual_goal_selection=selection, n_candidates=8, density_warmup_updates=0
    )
    assert buffer.density_ready or selection == "uniform"
    np.random.seed(0)
    batch_size = 100
    goal_steps = []
    for _ in range(10):
        rows = as_numpy(buffer.sample(batch_size))
        _, _, virtual = row_slices(buffer, batch_size)
        assert virtual.stop - virtual.start == 30
        row_episode, goal = rows["obs_ag"][virtual, 0], rows["obs_dg"][virtual]
        assert np.all(goal[:, 0] != row_episode), "virtual goal from the row's own episode"
        assert set(goal[:, 0].astype(int)) <= FINISHED, "virtual goal from an unfinished episode"
        assert UNFINISHED not in set(goal[:, 0].astype(int))
        np.testing.assert_array_equal(rows["next_dg"][virtual], goal)
        goal_steps.extend(goal[:, 1].astype(int))
    # next_observations["achieved_goal"] hold t = 1..MAX_STEPS; observations hold t = 0..MAX_STEPS - 1
    assert set(goal_steps) <= set(range(1, MAX_STEPS + 1))
    assert MAX_STEPS in goal_steps


def test_actual_goals_come_from_the_future_of_the_same_episode(filled_id_buffer):
    """Actual-goal rows ("future"): a next achieved goal of the same episode at an index >= the row's index."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.3, actual_fraction=0.5, virtual_goal_selection="uniform")
    np.random.seed(1)
    batch_size = 100
    strictly_before_end = False
    for _ in range(10):
        rows = as_numpy(buffer.sample(batch_size))
        _, actual, _ = row_slices(buffer, batch_size)
        row_ag, goal = rows["obs_ag"][actual], rows["obs_dg"][actual]
        np.testing.assert_array_equal(goal[:, 0], row_ag[:, 0])
        # transition index j >= t has next achieved goal step j + 1 >= t + 1
        assert np.all(goal[:, 1] >= row_ag[:, 1] + 1)
        assert np.all(goal[:, 1] <= MAX_STEPS)
        strictly_before_end |= bool(np.any(goal[:, 1] < MAX_STEPS))
    assert strictly_before_end, "'future' should not only pick the final goal"


def test_real_rows_keep_the_original_goal_and_reward(filled_id_buffer):
    """Real rows keep the episode's desired goal and its stored reward."""
    buffer, _ = filled_id_buffer(
        virtual_fraction=0.3, actual_fraction=0.5, virtual_goal_selection="uniform", env_kwargs={"success_step": 4}
    )
    np.random.seed(2)
    rows = as_numpy(buffer.sample(200))
    real, _, _ = row_slices(buffer, 200)
    np.testing.assert_array_equal(rows["obs_dg"][real][:, 0], rows["obs_ag"][real][:, 0])
    np.testing.assert_array_equal(rows["obs_dg"][real][:, 1], 4)
    np.testing.assert_array_equal(rows["rewards"][real], np.where(rows["next_ag"][real][:, 1] == 4, 0.0, -1.0))


@pytest.mark.parametrize("env_name", ["id", "maze"])
@pytest.mark.parametrize("selection", ["uniform", "density"])
def test_rewards_equal_compute_reward_for_every_row(filled_id_buffer, env_name, selection):
    """Every row's reward is env.compute_reward(next_achieved_goal, desired_goal); both outcomes occur among virtual rows."""
    kwargs = dict(virtual_fraction=0.4, actual_fraction=0.4, virtual_goal_selection=selection, density_warmup_updates=0)
    if env_name == "id":
        buffer, vec_env = filled_id_buffer(env_kwargs={"success_step": 4}, **kwargs)
    else:
        vec_env = make_maze_vec_env(max_episode_steps=20)
        buffer = make_buffer(vec_env, **kwargs)
        collect(buffer, vec_env, 200)
    np.random.seed(3)
    batch_size = 256
    virtual_rewards = []
    for _ in range(3):
        rows = as_numpy(buffer.sample(batch_size))
        expected = vec_env.env_method("compute_reward", rows["next_ag"], rows["obs_dg"], [{}] * batch_size, indices=[0])[0]
        np.testing.assert_allclose(rows["rewards"], expected.astype(np.float32))
        np.testing.assert_array_equal(rows["next_dg"], rows["obs_dg"])
        virtual_rewards.extend(rows["rewards"][row_slices(buffer, batch_size)[2]])
    assert {0.0, -1.0} <= set(virtual_rewards)


# ---------------------------------------------------------------------------------------------- 4: fractions and errors
@pytest.mark.parametrize("selection", ["uniform", "density"])
@pytest.mark.parametrize(("virtual_fraction", "actual_fraction"), [(0.4, None), (0.3, 0.5), (0.7, 0.1), (1.0, 0.0)])
def test_realized_virtual_share_matches_virtual_fraction(filled_id_buffer, selection, virtual_fraction, actual_fraction):
    """train/virtual_fraction over many batches equals int(virtual_fraction * B) / B (>= 2 finished episodes)."""
    buffer, _ = filled_id_buffer(
        virtual_fraction=virtual_fraction,
        actual_fraction=actual_fraction,
        virtual_goal_selection=selection,
        n_candidates=4,
        density_warmup_updates=0,
    )
    np.random.seed(4)
    batch_size = 128
    for _ in range(20):
        buffer.sample(batch_size)
    logger = fresh_logger()
    buffer.log_stats(logger)
    realized = logger.name_to_value["train/virtual_fraction"]
    assert realized == pytest.approx(int(virtual_fraction * batch_size) / batch_size)
    assert abs(realized - virtual_fraction) <= 1 / batch_size


def test_default_actual_fraction_fills_hers_relabel_share(filled_id_buffer):
    """actual_fraction=None: actual = 1 - 1/(n_sampled_goal + 1) - virtual; real share unchanged from HER."""
    buffer, _ = filled_id_buffer(n_sampled_goal=3, virtual_fraction=0.25)
    assert buffer.actual_fraction == pytest.approx(0.75 - 0.25)
    assert buffer.her_ratio == pytest.approx(0.75)


def test_single_finished_episode_gives_actual_goals_not_virtual(filled_id_buffer):
    """With one finished episode there is no other episode: virtual rows keep an actual goal and the share is 0."""
    buffer, _ = filled_id_buffer(n_steps=15, virtual_fraction=0.4, virtual_goal_selection="uniform")
    np.random.seed(5)
    with pytest.warns(UserWarning, match="second finished episode"):
        rows = as_numpy(buffer.sample(50))
    np.testing.assert_array_equal(rows["obs_dg"][:, 0], 0)  # only episode 0 exists (and the open episode 1)
    _, _, virtual = row_slices(buffer, 50)
    assert np.all(rows["obs_dg"][virtual, 1] >= rows["obs_ag"][virtual, 1] + 1)
    logger = fresh_logger()
    buffer.log_stats(logger)
    assert logger.name_to_value["train/virtual_fraction"] == 0.0


def test_two_finished_episodes_suffice_for_all_virtual_rows(filled_id_buffer):
    """With two finished episodes every virtual row can (and should) take a goal from the other one."""
    buffer, _ = filled_id_buffer(n_steps=25, virtual_fraction=0.4, virtual_goal_selection="uniform")
    np.random.seed(22)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(50):
            rows = as_numpy(buffer.sample(100))
            virtual = row_slices(buffer, 100)[2]
            assert np.all(rows["obs_dg"][virtual, 0] != rows["obs_ag"][virtual, 0])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(virtual_fraction=1.5, actual_fraction=0.0), r"virtual_fraction must be in \[0, 1\]"),
        (dict(virtual_fraction=1.5), r"virtual_fraction must be in \[0, 1\]"),
        (dict(virtual_fraction=-0.1), r"virtual_fraction must be in \[0, 1\]"),
        (dict(virtual_fraction=0.2, actual_fraction=-0.1), r"actual_fraction must be in \[0, 1\]"),
        (dict(virtual_fraction=0.0, actual_fraction=1.1), r"actual_fraction must be in \[0, 1\]"),
        (dict(virtual_fraction=0.5, actual_fraction=0.7), r"actual_fraction \+ virtual_fraction = 1.2 > 1"),
        (dict(virtual_fraction=0.9), r"virtual_fraction=0.9 exceeds the relabeled share"),
        (dict(n_candidates=0), r"n_candidates must be >= 1"),
        (dict(n_candidates=2.5), r"n_candidates must be >= 1, an integer"),
        (dict(buffer_size=0), r"buffer_size must be >= 1"),
        (dict(n_sampled_goal=0), r"n_sampled_goal must be >= 1"),
        (dict(density_batch_size=0), r"density_batch_size must be >= 1"),
        (dict(density_fifo_size=0), r"density_fifo_size must be >= 1"),
        (dict(density_train_freq=0), r"density_train_freq must be >= 1"),
        (dict(density_warmup_updates=-1), r"density_warmup_updates must be >= 0"),
        (dict(density_learning_rate=0.0), r"density_learning_rate must be > 0"),
        (dict(density_scored_fraction=1.5), r"density_scored_fraction must be in \[0, 1\]"),
        (dict(density_band=(0.5, 0.5)), r"density_band"),
        (dict(density_band=(1.2, 0.8)), r"density_band"),
        (dict(density_band=(-0.1, 1.0)), r"density_band"),
        (dict(density_band=(0.8,)), r"density_band must be a pair of numbers \(low, high\).*got \(0.8,\)"),
        (dict(density_band=0.8), r"density_band must be a pair of numbers"),
        (dict(density_band=(0.8, 1.2, 1.5)), r"density_band must be a pair of numbers"),
        (dict(density_band=("low", "high")), r"density_band must be a pair of numbers"),
        (dict(virtual_goal_selection="greedy"), r"virtual_goal_selection"),
        (dict(relabel_dones="always"), r"relabel_dones"),
    ],
)
def test_invalid_arguments_raise_value_error(id_vec_env, kwargs, match):
    """Bad fractions, candidate counts, bands and options are rejected with a message naming the parameter."""
    with pytest.raises(ValueError, match=match):
        make_buffer(id_vec_env(), **kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(virtual_fraction=0.9),
        dict(virtual_fraction=0.5, actual_fraction=0.7),
        dict(virtual_fraction=0.3, actual_fraction=1.1),
        dict(virtual_fraction=0.7, n_sampled_goal=1),
    ],
)
def test_fraction_errors_name_a_fix_that_works(id_vec_env, kwargs):
    """Each fraction error names the values to pass instead; passing them builds the buffer (no second error)."""
    with pytest.raises(ValueError) as error:
        make_buffer(id_vec_env(), **kwargs)
    message = str(error.value)
    bound = float(re.search(r"1 - virtual_fraction = ([0-9.]+)", message).group(1))
    assert bound == pytest.approx(1 - kwargs["virtual_fraction"], abs=1e-3)
    fixed = {**kwargs, "actual_fraction": bound}
    buffer = make_buffer(id_vec_env(), **fixed)
    assert buffer.actual_fraction + buffer.virtual_fraction == pytest.approx(1.0, abs=1e-3)
    lower = re.search(r"Lower virtual_fraction to at most ([0-9.]+)", message)
    if lower is not None:  # actual_fraction=None: HER's relabeled share caps virtual_fraction
        assert make_buffer(id_vec_env(), **{**kwargs, "virtual_fraction": float(lower.group(1))}).actual_fraction == 0.0


@pytest.mark.parametrize("steps", [1, 4])
def test_density_gradient_steps_was_removed_with_its_reason(id_vec_env, steps):
    """density_gradient_steps (one flow step per round in every run) is refused, naming the release and the reason."""
    with pytest.raises(TypeError, match=r"density_gradient_steps was removed in sb3-ve 0\.2: .*one gradient step per"):
        make_buffer(id_vec_env(), density_gradient_steps=steps)
    with pytest.raises(TypeError, match=r"unexpected keyword argument\(s\) \['no_such_option'\]"):
        make_buffer(id_vec_env(), no_such_option=1)


def test_one_flow_step_every_density_train_freq_samples(filled_id_buffer):
    """The flow takes exactly one gradient step per training round: n_updates = number of samples // train_freq."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.4, density_train_freq=3, density_batch_size=32)
    for calls in range(1, 10):
        buffer.sample(16)
        assert buffer.density.n_updates == calls // 3


def test_non_dict_observation_space_raises_type_error():
    """A flat Box observation space is not goal-conditioned."""
    box = spaces.Box(-1, 1, (3,))
    with pytest.raises(TypeError, match="Dict observation space"):
        VirtualExperienceReplayBuffer(100, box, box, env=None)


def test_missing_achieved_goal_key_raises():
    """Relabeling needs an 'achieved_goal' key."""
    box = spaces.Box(-1, 1, (2,))
    obs_space = spaces.Dict({"observation": box, "desired_goal": box})
    with pytest.raises(ValueError, match=r"missing the key\(s\) \['achieved_goal'\]"):
        VirtualExperienceReplayBuffer(100, obs_space, box, env=None)


def test_non_vectorised_compute_reward_raises():
    """compute_reward returning one scalar for a batch is caught at construction."""
    vec_env = DummyVecEnv([lambda: make_id_env(scalar_reward=True)])
    with pytest.raises(ValueError, match=r"compute_reward returned shape \(\) for a batch of 3 goals"):
        make_buffer(vec_env)


class UnreadyScalarRewardEnv(IdGoalEnv):
    """compute_reward raises before the first reset (as SB3's BitFlippingEnv does), then returns one scalar per batch."""

    def __init__(self):
        super().__init__(scalar_reward=True)
        self.was_reset = False

    def reset(self, *, seed=None, options=None):
        self.was_reset = True
        return super().reset(seed=seed, options=options)

    def compute_reward(self, achieved_goal, desired_goal, info):
        if not self.was_reset:
            raise AttributeError("no state before reset")
        return super().compute_reward(achieved_goal, desired_goal, info)


def test_compute_reward_of_an_env_before_reset_is_checked_on_the_first_batch():
    """An env whose compute_reward needs a reset is accepted at construction; its rewards are checked on every batch."""
    vec_env = DummyVecEnv([lambda: MinusOneRewardWrapper(TimeLimit(UnreadyScalarRewardEnv(), max_episode_steps=10))])
    buffer = make_buffer(vec_env, virtual_goal_selection="uniform")
    collect(buffer, vec_env, 30)
    with pytest.raises(ValueError, match=r"compute_reward returned shape \(\) for a batch of \d+ goals"):
        buffer.sample(8)


def test_sampling_before_first_finished_episode_raises(filled_id_buffer):
    """No finished episode yet: RuntimeError that points at learning_starts."""
    buffer, _ = filled_id_buffer(n_steps=MAX_STEPS - 1)
    with pytest.raises(RuntimeError, match="learning_starts"):
        buffer.sample(8)


# ---------------------------------------------------------------------------------------------- 5: HER equivalence
EQUIVALENCE_ENVS = {
    "maze": lambda: make_maze_vec_env(max_episode_steps=20),
    "bitflip_multibinary": lambda: DummyVecEnv([lambda: BitFlippingEnv(n_bits=4, continuous=True)]),
    "bitflip_discrete": lambda: DummyVecEnv([lambda: BitFlippingEnv(n_bits=4, discrete_obs_space=True)]),
    "bitflip_image": lambda: DummyVecEnv([lambda: BitFlippingEnv(n_bits=4, image_obs_space=True)]),
    "bitflip_2_envs": lambda: DummyVecEnv([lambda: BitFlippingEnv(n_bits=4, max_steps=6)] * 2),
    "grid_multidiscrete": lambda: DummyVecEnv([lambda: GridGoalEnv("multidiscrete")]),
    "grid_box_2d": lambda: DummyVecEnv([lambda: GridGoalEnv("box_2d", continuous=True)]),
}


@pytest.mark.filterwarnings("ignore:A relabeled row carries a termination")
@pytest.mark.parametrize("env_name", list(EQUIVALENCE_ENVS))
@pytest.mark.parametrize(("strategy", "n_sampled_goal"), [("future", 4), ("final", 4), ("episode", 2)])
def test_zero_virtual_fraction_samples_exactly_like_her(env_name, strategy, n_sampled_goal):
    """
    virtual_fraction=0 with default actual_fraction: same tensors as HerReplayBuffer for the same data and seed,
    on Box (maze, (1, 2)-shaped), MultiBinary, Discrete, MultiDiscrete and image goals, with one or two envs.
    """
    vec_env = EQUIVALENCE_ENVS[env_name]()
    vec_env.seed(0)
    vec_env.action_space.seed(0)
    common = dict(goal_selection_strategy=strategy, n_sampled_goal=n_sampled_goal)
    her = make_buffer(vec_env, buffer_class=HerReplayBuffer, **common)
    ve = make_buffer(vec_env, virtual_fraction=0.0, **common)
    collect([her, ve], vec_env, 130)
    for seed in range(3):
        np.random.seed(seed)
        her_samples = [her.sample(64) for _ in range(2)]
        np.random.seed(seed)
        ve_samples = [ve.sample(64) for _ in range(2)]
        for a, b in zip(her_samples, ve_samples, strict=True):
            assert_samples_equal(a, b)
    # relabeling happened: some relabeled desired goals differ from the stored episode goals
    n_real = 64 - int(her.her_ratio * 64)
    stored = {her_samples[0].observations["desired_goal"][row].numpy().tobytes() for row in range(n_real)}
    relabeled = {her_samples[0].observations["desired_goal"][row].numpy().tobytes() for row in range(n_real, 64)}
    assert relabeled - stored


# ---------------------------------------------------------------------------------------------- 6-7: density curriculum
def test_density_filter_hand_computed(id_vec_env):
    """density_filter keeps exactly the usable, finite candidates with low*mean < e < high*mean (e = density)."""
    buffer = make_buffer(id_vec_env(), density_band=(0.8, 1.2))
    log = np.log
    log_e = np.array(
        [
            log([1.0, 2.0, 3.0, 2.0]),  # mean 2, band (1.6, 2.4)
            log([1.0, 1.0, 1.0, 1.0]),  # all equal: all in band
            log([1.0, 2.0, 3.0, 100.0]),  # last one masked out: mean 2
            [log(2.0), np.nan, log(1.0), log(3.0)],  # NaN ignored: mean 2
            1000.0 + np.array([log(1.0), log(2.0), log(3.0), -np.inf]),  # huge logs, -inf ignored
            log([1.0, 2.0, 3.0, 2.0]),  # nothing usable
        ]
    )
    usable = np.ones_like(log_e, dtype=bool)
    usable[2, 3] = False
    usable[5] = False
    expected = np.array(
        [
            [False, True, False, True],
            [True, True, True, True],
            [False, True, False, False],
            [True, False, False, False],
            [False, True, False, False],
            [False, False, False, False],
        ]
    )
    np.testing.assert_array_equal(buffer.curriculum.density_filter(log_e, usable), expected)
    # default usable = all
    np.testing.assert_array_equal(buffer.curriculum.density_filter(log_e[:2]), expected[:2])
    # the band is the configured one
    wide = make_buffer(id_vec_env(), density_band=(0.5, 1.0))
    np.testing.assert_array_equal(wide.curriculum.density_filter(np.log([[1.0, 1.5, 3.5]])), [[False, True, False]])
    np.testing.assert_array_equal(buffer.curriculum.density_filter(np.log([[1.0, 1.5, 3.5]])), [[False, False, False]])


def _fake_log_density(features: np.ndarray) -> np.ndarray:
    """A known density over tasks [ag_id, ag_t, g_id, g_t]: peaked at goals two steps after the state."""
    return -((features[:, 3] - features[:, 1] - 2.0) ** 2) / 8.0


def test_density_choice_is_in_band_with_fake_density(filled_id_buffer, monkeypatch):
    """With a known density, every virtual goal is an in-band candidate whenever its row has one; fallbacks are counted."""
    n_candidates = 8
    buffer, _ = filled_id_buffer(
        virtual_fraction=0.4,
        actual_fraction=0.4,
        n_candidates=n_candidates,
        density_warmup_updates=0,
        density_scored_fraction=1.0,  # every virtual row scored
    )
    calls = []

    def spy(features):
        out = _fake_log_density(features)
        calls.append((features.copy(), out))
        return out

    monkeypatch.setattr(buffer.density, "log_density", spy)
    np.random.seed(6)
    batch_size = 128
    has_band_rows, fallback_rows = 0, 0
    out_of_band_share = []
    for _ in range(5):
        calls.clear()
        rows = as_numpy(buffer.sample(batch_size))
        assert len(calls) == 1
        features, log_e = calls[0]
        virtual = row_slices(buffer, batch_size)[2]
        # scored rows are the batch's virtual rows, in order
        np.testing.assert_array_equal(features.reshape(-1, n_candidates, 4)[:, 0, :2], rows["obs_ag"][virtual])
        result = chosen_in_band(features, log_e, rows["obs_dg"][virtual], buffer.curriculum.band, n_candidates)
        has_band, chosen_ok, usable_ok = result.T
        assert np.all(chosen_ok[has_band]), "a virtual goal outside the band although an in-band candidate existed"
        assert np.all(usable_ok)
        has_band_rows += has_band.sum()
        fallback_rows += (~has_band).sum()
        e = np.exp(log_e.reshape(-1, n_candidates))
        out_of_band_share.append(np.mean((e < 0.8 * e.mean(1, keepdims=True)) | (e > 1.2 * e.mean(1, keepdims=True))))
    # the filter has work to do: many candidates lie outside the band
    assert np.mean(out_of_band_share) > 0.3
    assert has_band_rows > 0
    logger = fresh_logger()
    buffer.log_stats(logger)
    expected_rate = fallback_rows / (has_band_rows + fallback_rows)
    assert logger.name_to_value["train/density_fallback_rate"] == pytest.approx(expected_rate)


def test_density_choice_is_in_band_with_trained_flow(filled_id_buffer):
    """After the flow has trained on sampled tasks, chosen virtual goals still lie in the band of its scores."""
    n_candidates = 16
    buffer, _ = filled_id_buffer(
        virtual_fraction=0.4,
        n_candidates=n_candidates,
        density_scored_fraction=1.0,  # every virtual row scored
        density_warmup_updates=20,
        density_train_freq=1,
        density_batch_size=256,
    )
    np.random.seed(7)
    th.manual_seed(7)
    for _ in range(21):
        buffer.sample(128)
    assert buffer.density_ready and buffer.density.n_updates >= 20
    original = buffer.density.log_density
    calls = []

    def spy(features):
        out = original(features)
        calls.append((features.copy(), out.copy()))
        return out

    buffer.density.log_density = spy
    rows = as_numpy(buffer.sample(128))
    features, log_e = calls[0]
    assert np.isfinite(log_e).all() and np.ptp(log_e) > 0.1  # the flow is not constant
    result = chosen_in_band(features, log_e, rows["obs_dg"][row_slices(buffer, 128)[2]], buffer.curriculum.band, n_candidates)
    has_band, chosen_ok, _ = result.T
    assert has_band.any()
    assert np.all(chosen_ok[has_band])


def test_fallback_when_no_candidate_can_be_in_band(filled_id_buffer):
    """Band (5, 6) with 4 candidates is unreachable (e <= 4 * mean): every scored row falls back, goals stay virtual."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.4, n_candidates=4, density_band=(5.0, 6.0), density_warmup_updates=0)
    np.random.seed(8)
    for _ in range(3):
        rows = as_numpy(buffer.sample(64))
        virtual = row_slices(buffer, 64)[2]
        assert np.all(rows["obs_dg"][virtual, 0] != rows["obs_ag"][virtual, 0])
    logger = fresh_logger()
    buffer.log_stats(logger)
    assert logger.name_to_value["train/density_fallback_rate"] == 1.0
    assert logger.name_to_value["train/virtual_fraction"] == pytest.approx(int(0.4 * 64) / 64)


def test_no_fallback_when_all_densities_equal(filled_id_buffer, monkeypatch):
    """Equal densities are all in the default band: fallback rate 0."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.4, n_candidates=4, density_warmup_updates=0)
    monkeypatch.setattr(buffer.density, "log_density", lambda features: np.zeros(len(features)))
    np.random.seed(9)
    buffer.sample(64)
    logger = fresh_logger()
    buffer.log_stats(logger)
    assert logger.name_to_value["train/density_fallback_rate"] == 0.0


def test_rows_before_warmup_count_as_fallbacks(filled_id_buffer, monkeypatch):
    """Until density_warmup_updates flow updates, the flow is not consulted and every virtual row is a fallback."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.4, density_warmup_updates=1000)

    def fail(features):
        raise AssertionError("log_density called before warm-up")

    monkeypatch.setattr(buffer.density, "log_density", fail)
    assert not buffer.density_ready
    np.random.seed(10)
    rows = as_numpy(buffer.sample(64))
    virtual = row_slices(buffer, 64)[2]
    assert np.all(rows["obs_dg"][virtual, 0] != rows["obs_ag"][virtual, 0])
    logger = fresh_logger()
    buffer.log_stats(logger)
    assert logger.name_to_value["train/density_fallback_rate"] == 1.0


def test_sampling_trains_density_on_sampled_tasks(filled_id_buffer):
    """Each sample() pushes the batch's tasks [ag(s), g] into B_l; the flow trains every density_train_freq calls."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.4, density_train_freq=2, density_batch_size=64)
    np.random.seed(11)
    rows = as_numpy(buffer.sample(32))
    assert len(buffer.density.fifo) == 32 and buffer.density.n_updates == 0
    # pushed in batch order: real rows, then relabeled rows with their new goals
    np.testing.assert_array_equal(buffer.density.fifo.data[:32], np.c_[rows["obs_ag"], rows["obs_dg"]])
    buffer.sample(32)
    assert len(buffer.density.fifo) == 64 and buffer.density.n_updates == 1


# ---------------------------------------------------------------------------------------------- 8: terminal flags
TERMINATING = dict(env_kwargs={"success_step": 5, "success_every": 2, "terminate_on_success": True}, n_steps=60)


def test_relabel_dones_keep_uses_stored_flags_without_timeouts(filled_id_buffer):
    """'keep': every row's done is the stored done with timeouts removed (terminations kept on relabeled rows)."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.4, virtual_goal_selection="uniform", relabel_dones="keep", **TERMINATING)
    flags = stored_flags(buffer)
    assert any(d == 1 and t == 0 for d, t in flags.values()) and any(t == 1 for _, t in flags.values())
    np.random.seed(12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rows = as_numpy(buffer.sample(256))
    expected = np.array([d * (1 - t) for d, t in (flags[tuple(ag.astype(int))] for ag in rows["obs_ag"])])
    np.testing.assert_array_equal(rows["dones"], expected)
    relabeled = slice(row_slices(buffer, 256)[0].stop, None)
    assert rows["dones"][relabeled].any()


def test_relabel_dones_success_marks_reached_goals(filled_id_buffer):
    """'success': relabeled rows are terminal iff the new goal is reached; real rows keep stored flags."""
    buffer, _ = filled_id_buffer(
        virtual_fraction=0.4, virtual_goal_selection="uniform", relabel_dones="success", **TERMINATING
    )
    flags = stored_flags(buffer)
    np.random.seed(13)
    rows = as_numpy(buffer.sample(256))
    real = row_slices(buffer, 256)[0]
    relabeled = slice(real.stop, None)
    stored = np.array([d * (1 - t) for d, t in (flags[tuple(ag.astype(int))] for ag in rows["obs_ag"])])
    np.testing.assert_array_equal(rows["dones"][real], stored[real])
    np.testing.assert_array_equal(rows["dones"][relabeled], (rows["rewards"][relabeled] == 0.0).astype(np.float32))
    # differs from 'keep' both ways
    assert np.any((rows["dones"][relabeled] == 1) & (stored[relabeled] == 0))
    assert np.any((rows["dones"][relabeled] == 0) & (stored[relabeled] == 1))


def test_keep_warns_once_when_relabeled_row_is_terminal(filled_id_buffer):
    """terminate_on_success + 'keep': one warning (not one per batch) that a relabeled row carries a termination."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.4, virtual_goal_selection="uniform", **TERMINATING)
    np.random.seed(14)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(3):
            buffer.sample(256)
    messages = [str(w.message) for w in caught if "relabel_dones" in str(w.message)]
    assert len(messages) == 1
    assert "termination" in messages[0]


def test_no_terminal_warning_without_terminations(filled_id_buffer):
    """Episodes that only time out never trigger the relabeled-termination warning."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.4, virtual_goal_selection="uniform")
    np.random.seed(15)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        buffer.sample(256)
    assert not [w for w in caught if "relabel_dones" in str(w.message)]


# ---------------------------------------------------------------------------------------------- 9: save / load
BUFFER_KWARGS = dict(
    virtual_fraction=0.4,
    n_candidates=8,
    density_train_freq=1,
    density_batch_size=128,
    density_warmup_updates=10,
    density_fifo_size=500,
)


def make_sac(max_episode_steps: int = 30) -> SAC:
    env = make_maze_vec_env(max_episode_steps=max_episode_steps)
    return SAC(
        "MultiInputPolicy",
        env,
        buffer_size=1000,
        learning_starts=10_000,  # random actions, no training
        replay_buffer_class=VirtualExperienceReplayBuffer,
        replay_buffer_kwargs=BUFFER_KWARGS,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
        seed=0,
    )


@pytest.mark.filterwarnings("ignore:Virtual goals need a second finished episode")
def test_save_load_round_trip_keeps_density_and_sampling(tmp_path):
    """save_replay_buffer / load_replay_buffer keep flow, optimizer, normaliser and FIFO; samples are identical."""
    model = make_sac()
    model.learn(75)  # 2 finished episodes, the third 15 steps in
    buffer = model.replay_buffer
    np.random.seed(16)
    th.manual_seed(16)
    for _ in range(12):
        buffer.sample(64)  # FIFO (500) wraps around, flow trains
    assert buffer.density.fifo.full and buffer.density.fifo.pos != 0 and buffer.density_ready
    path = tmp_path / "buffer.pkl"
    model.save_replay_buffer(path)

    model2 = make_sac()
    model2.load_replay_buffer(path, truncate_last_traj=False)
    loaded = model2.replay_buffer
    assert isinstance(loaded, VirtualExperienceReplayBuffer) and loaded.env is model2.env
    d1, d2 = buffer.density, loaded.density
    for (name, p1), (_, p2) in zip(d1.flow.state_dict().items(), d2.flow.state_dict().items(), strict=True):
        assert th.equal(p1, p2), name
    s1, s2 = d1.optimizer.state_dict(), d2.optimizer.state_dict()
    assert s1["param_groups"] == s2["param_groups"]
    assert s1["state"].keys() == s2["state"].keys() and len(s1["state"]) > 0
    for key in s1["state"]:
        for name, value in s1["state"][key].items():
            assert th.equal(value, s2["state"][key][name]), name
    # the loaded optimizer updates the loaded flow's parameters
    assert {id(p) for g in d2.optimizer.param_groups for p in g["params"]} == {id(p) for p in d2.flow.parameters()}
    np.testing.assert_array_equal(d1.normalizer.mean, d2.normalizer.mean)
    np.testing.assert_array_equal(d1.normalizer.var, d2.normalizer.var)
    assert d1.normalizer.count == d2.normalizer.count
    np.testing.assert_array_equal(d1.fifo.data, d2.fifo.data)
    assert (d1.fifo.pos, d1.fifo.full, d1.n_updates) == (d2.fifo.pos, d2.fifo.full, d2.n_updates)

    for seed in (17, 18):
        np.random.seed(seed)
        th.manual_seed(seed)
        a = buffer.sample(64)
        np.random.seed(seed)
        th.manual_seed(seed)
        b = loaded.sample(64)
        assert_samples_equal(a, b)
    for p1, p2 in zip(d1.flow.parameters(), d2.flow.parameters(), strict=True):
        assert th.equal(p1, p2)


@pytest.mark.filterwarnings("ignore:Virtual goals need a second finished episode")
def test_load_with_truncate_last_trajectory_makes_open_episode_sampleable(tmp_path):
    """Saved mid-episode before any episode finished: unsampleable; loading with truncation closes the episode."""
    model = make_sac()
    model.learn(20)  # first episode (30 steps) still open
    with pytest.raises(RuntimeError, match="learning_starts"):
        model.replay_buffer.sample(8)
    path = tmp_path / "buffer.pkl"
    model.save_replay_buffer(path)

    model2 = make_sac()
    with pytest.warns(UserWarning, match="truncated"):
        model2.load_replay_buffer(path, truncate_last_traj=True)
    loaded = model2.replay_buffer
    np.testing.assert_array_equal(loaded.ep_length[:20, 0], 20)
    samples = loaded.sample(16)
    assert samples.observations["observation"].shape[0] == 16

    model3 = make_sac()
    model3.load_replay_buffer(path, truncate_last_traj=False)
    with pytest.raises(RuntimeError, match="learning_starts"):
        model3.replay_buffer.sample(8)


def legacy_state(buffer: VirtualExperienceReplayBuffer) -> dict:
    """The pickled state of ``buffer`` in sb3-ve 0.1's layout: the curriculum's attributes on the buffer."""
    state = buffer.__getstate__()
    curriculum = state.pop("curriculum")
    state.update(
        density=curriculum.density,
        density_band=curriculum.band,
        n_candidates=curriculum.n_candidates,
        density_scored_fraction=curriculum.scored_fraction,
        task_feature_indices=curriculum.task_feature_indices,
        goal_feature_fn=curriculum.goal_feature_fn,
        _goal_shape=curriculum.goal_shape,
        density_train_freq=curriculum.train_freq,
        density_gradient_steps=1,
        density_warmup_updates=curriculum.warmup_updates,
        n_samples=curriculum.n_batches,
        _density_losses=[],
    )
    return state


@pytest.mark.filterwarnings("ignore:Virtual goals need a second finished episode")
def test_buffer_pickled_by_sb3_ve_0_1_loads_its_curriculum_and_samples_identically():
    """A 0.1 buffer (curriculum attributes on the buffer) loads with the same flow, B_l and schedule, and samples alike."""
    model = make_sac()
    model.learn(75)
    buffer = model.replay_buffer
    for _ in range(6):
        buffer.sample(64)
    state = legacy_state(buffer)
    old = VirtualExperienceReplayBuffer.__new__(VirtualExperienceReplayBuffer)
    old.__setstate__(pickle.loads(pickle.dumps(state)))
    old.set_env(model.get_env())
    assert old.curriculum.band == buffer.curriculum.band and old.curriculum.n_batches == buffer.curriculum.n_batches
    np.testing.assert_array_equal(old.density.fifo.data, buffer.density.fifo.data)
    for attr in ("density", "density_band", "n_samples", "density_train_freq", "_goal_shape"):
        assert attr not in old.__dict__, attr
    np.random.seed(3)
    th.manual_seed(3)
    a = buffer.sample(64)
    np.random.seed(3)
    th.manual_seed(3)
    b = old.sample(64)
    for key in a.observations:
        assert th.equal(a.observations[key], b.observations[key])
    assert th.equal(a.rewards, b.rewards)
    state["density_gradient_steps"] = 2
    with pytest.raises(ValueError, match=r"density_gradient_steps=2, which sb3-ve 0\.2 removed"):
        VirtualExperienceReplayBuffer.__new__(VirtualExperienceReplayBuffer).__setstate__(state)


def test_buffer_pickled_before_the_valid_index_cache_truncates_and_samples():
    """A buffer pickled without the valid-index cache's attributes (sb3-ve 0.1) truncates, stores and samples."""
    model = make_sac()
    model.learn(50)  # one finished episode (30 steps), the second open
    state = model.replay_buffer.__getstate__()
    del state["_episodes_version"], state["_valid_cache"]
    old = VirtualExperienceReplayBuffer.__new__(VirtualExperienceReplayBuffer)
    old.__setstate__(state)
    old.set_env(model.get_env())
    with pytest.warns(UserWarning, match="truncated"):
        old.truncate_last_trajectory()
    assert old.sample(8).observations["observation"].shape[0] == 8


def test_set_env_after_unpickling_checks_compute_reward(filled_id_buffer):
    """An unpickled buffer has no env; set_env accepts a vectorised env and rejects a scalar compute_reward."""
    buffer, vec_env = filled_id_buffer()
    restored = pickle.loads(pickle.dumps(buffer))
    assert restored.env is None
    with pytest.raises(ValueError, match="compute_reward returned shape"):
        restored.set_env(DummyVecEnv([lambda: make_id_env(scalar_reward=True)]))
    fresh = pickle.loads(pickle.dumps(buffer))
    fresh.set_env(vec_env)
    assert fresh.sample(8).rewards.shape == (8, 1)


# ------------------------------------------------------------------------------------ 10-11: n_envs, dtypes, timeouts
@pytest.mark.parametrize("selection", ["uniform", "density"])
def test_two_envs_virtual_goals_from_other_episodes(filled_id_buffer, selection):
    """n_envs=2: episode identity is (env column, ep_start); virtual goals come from other finished episodes of any column."""
    buffer, _ = filled_id_buffer(
        n_envs=2, n_steps=45, virtual_fraction=0.4, virtual_goal_selection=selection, n_candidates=4, density_warmup_updates=0
    )
    finished = set(range(4)) | {ENV_ID_OFFSET + k for k in range(4)}
    np.random.seed(19)
    batch_size = 128
    other_column, twin, n_virtual = 0, 0, 0
    for _ in range(5):
        rows = as_numpy(buffer.sample(batch_size))
        _, actual, virtual = row_slices(buffer, batch_size)
        row_id, goal_id = rows["obs_ag"][virtual, 0], rows["obs_dg"][virtual, 0]
        assert np.all(goal_id != row_id)
        assert set(goal_id.astype(int)) <= finished
        np.testing.assert_array_equal(rows["obs_dg"][actual, 0], rows["obs_ag"][actual, 0])
        other_column += np.sum(goal_id // ENV_ID_OFFSET != row_id // ENV_ID_OFFSET)
        # same k in the other column: same ep_start, different episode
        twin += np.sum(goal_id == (row_id + ENV_ID_OFFSET) % (2 * ENV_ID_OFFSET))
        n_virtual += len(goal_id)
    # uniform over the 7 other finished episodes: the twin is picked ~1/7 of the time, the other column ~4/7
    assert other_column / n_virtual > 0.4
    assert twin / n_virtual > 0.07


def test_float64_observations_stay_float64(maze_vec_env):
    """Maze float64 observations come back as float64 tensors (as HerReplayBuffer) with exact stored goals."""
    vec_env = maze_vec_env(max_episode_steps=20)
    her = make_buffer(vec_env, buffer_class=HerReplayBuffer)
    ve = make_buffer(vec_env, virtual_fraction=0.4, virtual_goal_selection="uniform")
    collect([her, ve], vec_env, 100)
    stored = ve.next_observations["achieved_goal"][: ve.pos, 0]
    assert stored.dtype == np.float64
    assert np.any(stored.astype(np.float32).astype(np.float64) != stored)  # not float32-representable
    samples, her_samples = ve.sample(64), her.sample(64)
    for key in samples.observations:
        assert samples.observations[key].dtype == th.float64 == her_samples.observations[key].dtype
        assert samples.next_observations[key].dtype == th.float64
    virtual_goals = samples.observations["desired_goal"][row_slices(ve, 64)[2]].numpy()
    for goal in virtual_goals:
        assert np.any(np.all(stored == goal, axis=1)), "virtual goal is not an exact stored achieved goal"


@pytest.mark.parametrize("handle_timeout_termination", [True, False])
def test_handle_timeout_termination(filled_id_buffer, handle_timeout_termination):
    """Time-limit truncations are non-terminal for every row iff handle_timeout_termination."""
    buffer, _ = filled_id_buffer(
        virtual_fraction=0.4, virtual_goal_selection="uniform", handle_timeout_termination=handle_timeout_termination
    )
    np.random.seed(20)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # without timeout handling, truncations look like terminations
        rows = as_numpy(buffer.sample(256))
    last_step = rows["next_ag"][:, 1] == MAX_STEPS
    assert last_step.any()
    expected = np.zeros(256) if handle_timeout_termination else last_step.astype(np.float32)
    np.testing.assert_array_equal(rows["dones"], expected)


def test_sample_states_come_from_finished_episodes(filled_id_buffer):
    """sample_states draws next-observation states of finished episodes only."""
    buffer, _ = filled_id_buffer()
    np.random.seed(21)
    states = sample_states(buffer, 200)
    assert set(states) == {"observation", "achieved_goal"}
    ag = states["achieved_goal"].numpy()
    assert set(ag[:, 0].astype(int)) <= FINISHED
    assert set(ag[:, 1].astype(int)) <= set(range(1, MAX_STEPS + 1))
    np.testing.assert_array_equal(states["observation"].numpy(), ag)


# ---------------------------------------------------------------------------------------------- 12: SB3 algorithms
class RecordingWriter(KVWriter):
    """Keeps every dumped key/value dict."""

    def __init__(self):
        self.dumps: list[dict] = []

    def write(self, key_values, key_excluded, step=0):
        self.dumps.append(dict(key_values))

    def close(self):
        pass


@pytest.mark.filterwarnings("ignore:Virtual goals need a second finished episode")
@pytest.mark.parametrize("algo", [SAC, TD3])
def test_sb3_algorithm_trains_with_ve_buffer(algo):
    """SAC / TD3 learn with the VE buffer; the callback logs train/virtual_fraction and density updates."""
    env = make_maze_vec_env(max_episode_steps=50)
    model = algo(
        "MultiInputPolicy",
        env,
        learning_starts=100,
        batch_size=64,
        buffer_size=1000,
        replay_buffer_class=VirtualExperienceReplayBuffer,
        replay_buffer_kwargs=dict(density_warmup_updates=5),
        policy_kwargs=dict(net_arch=[32, 32]),
        device="cpu",
        seed=0,
    )
    writer = RecordingWriter()
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    model.learn(400, callback=VirtualExperienceLoggerCallback(), log_interval=1)
    assert model._n_updates >= 250
    logged = [d for d in [*writer.dumps, dict(model.logger.name_to_value)] if "train/virtual_fraction" in d]
    assert logged
    assert logged[-1]["train/virtual_fraction"] == pytest.approx(int(0.4 * 64) / 64)
    assert model.replay_buffer.density.n_updates > 5
    assert all(th.isfinite(p).all() for p in model.policy.parameters())


def test_logger_callback_requires_ve_buffer():
    """The callback refuses a model whose buffer is not a VirtualExperienceReplayBuffer."""
    model = SAC(
        "MultiInputPolicy",
        make_maze_vec_env(max_episode_steps=20),
        learning_starts=10_000,
        replay_buffer_class=HerReplayBuffer,
        policy_kwargs=dict(net_arch=[16]),
        device="cpu",
    )
    with pytest.raises(TypeError, match="replay_buffer_class=VirtualExperienceReplayBuffer"):
        model.learn(5, callback=VirtualExperienceLoggerCallback())


# ---------------------------------------------------------------------------------------------- copy_info_dict
class InfoRewardEnv:
    """Factory of IdGoalEnvs whose reward reads ``info["bonus"]`` (= the episode id) when present."""

    @staticmethod
    def make(env_id: int = 0):
        class _Env(IdGoalEnv):
            def step(self, action):
                obs, reward, terminated, truncated, _ = super().step(action)
                return obs, reward, terminated, truncated, {"bonus": float(self.episode_id)}

            def compute_reward(self, achieved_goal, desired_goal, info):
                base = super().compute_reward(achieved_goal, desired_goal, info)
                infos = [info] if isinstance(info, dict) else list(info)
                return base + np.array([i.get("bonus", 0.0) for i in infos]).reshape(np.shape(base))

        return MinusOneRewardWrapper(TimeLimit(_Env(env_id=env_id), max_episode_steps=10))


@pytest.mark.parametrize("copy_info_dict", [True, False])
def test_copy_info_dict_passes_stored_infos_to_compute_reward(copy_info_dict):
    """With copy_info_dict, relabeled rewards use each transition's own stored info dict; without, empty dicts."""
    vec_env = DummyVecEnv([InfoRewardEnv.make])
    buffer = make_buffer(vec_env, copy_info_dict=copy_info_dict, virtual_fraction=0.4, virtual_goal_selection="uniform")
    collect(buffer, vec_env, 75)
    rows = as_numpy(buffer.sample(200))
    relabeled = slice(row_slices(buffer, 200)[0].stop, 200)
    reached = (np.abs(rows["next_ag"][relabeled, 1] - rows["obs_dg"][relabeled, 1]) < 0.5).astype(np.float32)
    bonus = rows["next_ag"][relabeled, 0] if copy_info_dict else 0.0  # the row's own episode id
    np.testing.assert_allclose(rows["rewards"][relabeled], reached + bonus - 1.0)
    # episode ids >= 1 make rewards positive only when the infos reach compute_reward
    assert bool((rows["rewards"][relabeled] > 0).any()) == copy_info_dict


def test_density_scored_fraction_scores_part_of_the_virtual_rows(filled_id_buffer, monkeypatch):
    """density_scored_fraction=0.5 sends half of the virtual rows' candidates to the flow; the rest stay virtual goals."""
    buffer, _ = filled_id_buffer(virtual_fraction=0.4, n_candidates=8, density_warmup_updates=0, density_scored_fraction=0.5)
    scored = []
    original = buffer.density.log_density

    def spy(features):
        scored.append(len(features))
        return original(features)

    monkeypatch.setattr(buffer.density, "log_density", spy)
    buffer._reset_stats()
    rows = as_numpy(buffer.sample(100))
    _, _, virtual = row_slices(buffer, 100)
    assert scored == [20 * 8], "half of the 40 virtual rows, 8 candidates each"
    assert buffer.curriculum.stats["scored_rows"] == 20
    assert np.all(rows["obs_dg"][virtual][:, 0] != rows["obs_ag"][virtual][:, 0]), "every virtual row keeps a virtual goal"
    with pytest.raises(ValueError, match="density_scored_fraction"):
        filled_id_buffer(density_scored_fraction=1.5)
