"""n-step returns of VirtualExperienceReplayBuffer (``n_steps``, ``gamma``): every row's return along its own episode."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest
import torch as th
from conftest import collect, make_buffer, make_id_vec_env, make_maze_vec_env
from stable_baselines3 import SAC

from sb3_ve import VESAC, VirtualExperienceReplayBuffer
from sb3_ve.buffers.files import load_replay_buffer

GAMMA = 0.9
MAX_STEPS = 10  # IdGoalEnv episodes: achieved goal [episode id, t], t = 0..10


def filled(n_steps: int, env_kwargs: dict | None = None, steps: int = 95, **kwargs):
    """A VE buffer with n-step returns on IdGoalEnv, 9 finished episodes of 10 steps (rewards -1, 0 at the goal step)."""
    vec_env = make_id_vec_env(max_steps=MAX_STEPS, **(env_kwargs or {}))
    buffer = make_buffer(vec_env, n_steps=n_steps, gamma=GAMMA, virtual_goal_selection="uniform", **kwargs)
    collect(buffer, vec_env, steps)
    return buffer


def expected_rows(obs_ag: np.ndarray, goal_step: np.ndarray, n_steps: int, episode_end: np.ndarray, stop_at_goal: bool):
    """
    By hand: the row at step t of an episode ending at step ``episode_end`` (its last transition's t + 1)
    sums gamma^k r_{t+k} for k < m, r = 0 iff the step reaches the goal (t + k + 1 == goal step) else -1,
    with m = min(n, steps left), shortened to the goal step where reaching it is terminal.
    """
    returns, n_used, terminal = [], [], []
    for t, goal, end in zip(obs_ag[:, 1].astype(int), goal_step.astype(int), episode_end.astype(int), strict=True):
        ret, m, done = 0.0, 0, 0.0
        for k in range(min(n_steps, end - t)):
            reached = t + k + 1 == goal
            ret += GAMMA**k * (0.0 if reached else -1.0)
            m += 1
            if reached and stop_at_goal:
                done = 1.0
                break
        returns.append(ret)
        n_used.append(m)
        terminal.append(done)
    return np.array(returns), np.array(n_used), np.array(terminal)


@pytest.mark.parametrize("n_steps", [2, 4])
@pytest.mark.parametrize("selection_kwargs", [{"virtual_fraction": 0.4}, {"virtual_fraction": 0.0}])
def test_every_row_gets_the_discounted_return_of_its_next_steps(n_steps, selection_kwargs):
    """Real, actual and virtual rows: return, discount gamma^m and next state of step t + m - 1, with the row's goal."""
    buffer = filled(n_steps, env_kwargs={"success_step": 4}, **selection_kwargs)
    np.random.seed(0)
    samples = buffer.sample(512)
    obs_ag = samples.observations["achieved_goal"].numpy()
    goal = samples.observations["desired_goal"].numpy()
    ends = np.full(len(obs_ag), MAX_STEPS)
    returns, n_used, _ = expected_rows(obs_ag, goal[:, 1], n_steps, ends, stop_at_goal=False)
    np.testing.assert_allclose(samples.rewards.numpy()[:, 0], returns, rtol=1e-6)
    np.testing.assert_allclose(samples.discounts.numpy()[:, 0], GAMMA**n_used, rtol=1e-6)
    next_ag = samples.next_observations["achieved_goal"].numpy()
    np.testing.assert_array_equal(next_ag[:, 0], obs_ag[:, 0])  # the row's own episode
    np.testing.assert_array_equal(next_ag[:, 1], obs_ag[:, 1] + n_used)  # state after step t + m - 1
    np.testing.assert_array_equal(samples.next_observations["desired_goal"].numpy(), goal)
    np.testing.assert_array_equal(samples.dones.numpy(), 0.0)  # time-limit ends are not terminal
    # windows both full and cut by the episode's end, and rewards of both kinds, occur
    assert {n_steps} < set(n_used.tolist()) and (returns > -sum(GAMMA**k for k in range(n_steps))).any()
    if selection_kwargs["virtual_fraction"] > 0:  # some goals come from other episodes
        assert (goal[:, 0] != obs_ag[:, 0]).any()


def test_a_window_ends_after_the_step_that_reaches_the_goal_where_that_is_terminal():
    """relabel_dones='success' with episodes ending on success: relabeled rows stop at their goal step (done = 1)."""
    env_kwargs = {"success_step": 5, "success_every": 2, "terminate_on_success": True}
    buffer = filled(4, env_kwargs=env_kwargs, relabel_dones="success", virtual_fraction=0.4)
    np.random.seed(1)
    batch = 512
    samples = buffer.sample(batch)
    n_real = batch - int(buffer.her_ratio * batch)
    obs_ag = samples.observations["achieved_goal"].numpy()
    goal = samples.observations["desired_goal"].numpy()
    episode_end = np.where(obs_ag[:, 0] % 2 == 0, 5, MAX_STEPS)  # even episodes end on success at step 5
    returns, n_used, terminal = expected_rows(obs_ag, goal[:, 1], 4, episode_end, stop_at_goal=True)
    np.testing.assert_allclose(samples.rewards.numpy()[:, 0], returns, rtol=1e-6)
    np.testing.assert_array_equal(samples.dones.numpy()[:, 0], terminal)
    np.testing.assert_array_equal(samples.next_observations["achieved_goal"].numpy()[:, 1], obs_ag[:, 1] + n_used)
    relabeled = slice(n_real, None)
    assert terminal[relabeled].any() and (n_used[relabeled][terminal[relabeled] == 1] < 4).any()


def test_one_step_samples_exactly_the_one_step_rows():
    """n_steps=1 (the default): the same rows as without the option, and no discounts (SB3 then uses gamma)."""
    vec_env = make_id_vec_env(max_steps=MAX_STEPS, success_step=4)
    default, explicit = make_buffer(vec_env), make_buffer(vec_env, n_steps=1, gamma=GAMMA)
    collect([default, explicit], vec_env, 95)
    np.random.seed(2)
    a = default.sample(128)
    np.random.seed(2)
    b = explicit.sample(128)
    assert a.discounts is None and b.discounts is None
    for key in a.observations:
        assert th.equal(a.observations[key], b.observations[key])
        assert th.equal(a.next_observations[key], b.next_observations[key])
    assert th.equal(a.rewards, b.rewards) and th.equal(a.dones, b.dones)


def test_n_steps_survive_pickling_and_old_buffers_load_as_one_step():
    buffer = filled(3)
    assert pickle.loads(pickle.dumps(buffer)).n_steps == 3
    state = buffer.__getstate__()
    del state["n_steps"], state["gamma"]
    old = VirtualExperienceReplayBuffer.__new__(VirtualExperienceReplayBuffer)
    old.__setstate__(state)
    assert old.n_steps == 1


@pytest.mark.parametrize(("kwargs", "match"), [({"n_steps": 0}, "n_steps must be an integer >= 1"), ({"gamma": 0.0}, "gamma")])
def test_bad_n_step_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_buffer(make_id_vec_env(), **kwargs)


def _model(algo=VESAC, **kwargs):
    return algo(
        "MultiInputPolicy",
        make_maze_vec_env(max_episode_steps=30),
        learning_starts=60,
        batch_size=32,
        buffer_size=1000,
        replay_buffer_class=VirtualExperienceReplayBuffer,
        policy_kwargs=dict(net_arch=[16, 16]),
        device="cpu",
        seed=0,
        **kwargs,
    )


def test_vesac_gives_the_buffer_its_gamma_and_refuses_another():
    """VESAC fills in its own gamma for n-step returns, refuses a different one, and trains on the n-step rows."""
    model = _model(gamma=0.95, replay_buffer_kwargs=dict(n_steps=3, density_warmup_updates=5))
    assert (model.n_steps, model.replay_buffer.n_steps, model.replay_buffer.gamma) == (3, 3, 0.95)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # a single finished episode at first: no virtual goals yet
        model.learn(150)
    assert model._n_updates > 50 and all(th.isfinite(p).all() for p in model.policy.parameters())
    with pytest.raises(ValueError, match=r"gamma=0\.99, VESAC with gamma=0\.95"):
        _model(gamma=0.95, replay_buffer_kwargs=dict(n_steps=3, gamma=0.99))


def test_sb3_sac_trains_on_n_step_rows(monkeypatch):
    """SB3's SAC (which bootstraps with the samples' ``discounts`` where given) trains on the n-step rows."""
    model = _model(SAC, replay_buffer_kwargs=dict(n_steps=3, gamma=0.99, density_warmup_updates=5))
    seen = []
    sample = model.replay_buffer.sample

    def recording_sample(*args, **kwargs):
        samples = sample(*args, **kwargs)
        seen.append(samples.discounts)
        return samples

    monkeypatch.setattr(model.replay_buffer, "sample", recording_sample)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        model.learn(100)
    assert seen and all(d is not None and th.all((d <= 0.99) & (d >= 0.99**3 - 1e-6)) for d in seen)
    assert all(th.isfinite(p).all() for p in model.policy.parameters())


def test_vesac_takes_sb3s_n_steps_parameter(tmp_path):
    """VESAC(n_steps=3), as SAC(n_steps=3): the buffer computes the returns (no 'n_steps is ignored' warning); kept by load."""
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*n_steps.*ignored")
        model = _model(n_steps=3, gamma=0.97)
    assert (model.n_steps, model.replay_buffer.n_steps, model.replay_buffer.gamma) == (3, 3, 0.97)
    model.save(tmp_path / "model")
    loaded = VESAC.load(tmp_path / "model", env=make_maze_vec_env(max_episode_steps=30), device="cpu")
    assert (loaded.n_steps, loaded.replay_buffer.n_steps, loaded.replay_buffer.gamma) == (3, 3, 0.97)
    with pytest.raises(ValueError, match="disagree"):
        _model(n_steps=3, replay_buffer_kwargs=dict(n_steps=5))


def test_a_saved_buffer_with_other_n_step_returns_is_refused_by_name(tmp_path):
    """load_replay_buffer refuses a file with other n_steps or gamma than the model's buffer, names it, keeps the buffer."""
    saver = _model(n_steps=3, gamma=0.97)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        saver.learn(60)
    path = tmp_path / "three_step.pkl"
    saver.save_replay_buffer(path)
    one_step = _model()
    kept = one_step.replay_buffer
    with pytest.raises(ValueError, match=r"three_step\.pkl.*3-step returns, the model trains with 1-step"):
        one_step.load_replay_buffer(path)
    assert one_step.replay_buffer is kept
    with pytest.raises(ValueError, match=r"three_step\.pkl.*gamma=0\.97, the model's gamma is 0\.99"):
        _model(n_steps=3, gamma=0.99).load_replay_buffer(path)
    same = _model(n_steps=3, gamma=0.97)
    same.load_replay_buffer(path)
    loaded = same.replay_buffer
    assert (loaded.n_steps, loaded.gamma, loaded.size()) == (3, 0.97, saver.replay_buffer.size())
    # SAC with the VE buffer, through sb3_ve.buffers.files.load_replay_buffer: its replay_buffer_kwargs set the expectation
    load_replay_buffer(_model(SAC, gamma=0.97, replay_buffer_kwargs=dict(n_steps=3, gamma=0.97)), path)
    with pytest.raises(ValueError, match="3-step returns, the model trains with 1-step"):
        load_replay_buffer(_model(SAC), path)
