"""Behaviour tests of VESAC: the maths of each loss, SB3 integration, save/load and seeding."""

from __future__ import annotations

import math

import gymnasium as gym
import gymnasium_robotics
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.her import HerReplayBuffer

from sb3_ve import VESAC
from sb3_ve.envs import MinusOneRewardWrapper
from sb3_ve.vesac.extractors import TaskRepresentation
from sb3_ve.vesac.imitation import gaussian_kl, reverse_mixture_kl
from sb3_ve.vesac.planner import PlannerConfig
from sb3_ve.vesac.subgoal_sampling import hindsight_subgoals, trajectory_subgoal_candidates
from sb3_ve.vesac.vesac import MOVED_PARAMETERS, nest_moved_parameters, soft_update

gym.register_envs(gymnasium_robotics)

SMALL = dict(net_arch=[32, 32], subgoal_net_arch=[32, 32])


def make_maze(max_episode_steps: int = 30) -> gym.Env:
    return MinusOneRewardWrapper(gym.make("PointMaze_UMaze-v3", max_episode_steps=max_episode_steps))


def small_vesac(env=None, **kwargs) -> VESAC:
    """A small VESAC; the settings of pi^h, the planner and the imitation may be given flat (moved into their dicts)."""
    params = dict(batch_size=32, learning_starts=64, buffer_size=5_000, seed=0, policy_kwargs=dict(SMALL))
    params.update(kwargs)
    return VESAC("MultiInputPolicy", env if env is not None else make_maze(), **nest_moved_parameters(params))


def test_gaussian_kl_matches_monte_carlo():
    """The analytic KL of diagonal Gaussians equals a Monte-Carlo estimate, also after tanh."""
    gen = th.Generator().manual_seed(0)
    mean_p, mean_q = th.randn(3, generator=gen), th.randn(3, generator=gen)
    log_std_p, log_std_q = 0.3 * th.randn(3, generator=gen), 0.3 * th.randn(3, generator=gen)
    p = th.distributions.Normal(mean_p, log_std_p.exp())
    q = th.distributions.Normal(mean_q, log_std_q.exp())
    x = p.sample((400_000,))
    mc = (p.log_prob(x) - q.log_prob(x)).sum(-1).mean()
    analytic = gaussian_kl(mean_p, log_std_p, mean_q, log_std_q)
    assert analytic.item() == pytest.approx(mc.item(), rel=0.02, abs=0.01)
    # tanh is the same bijection on both sides: the log-Jacobians cancel in log p - log q
    y = th.tanh(x)
    log_jac = th.log(1 - y**2 + 1e-12).sum(-1)
    mc_squashed = ((p.log_prob(x).sum(-1) - log_jac) - (q.log_prob(x).sum(-1) - log_jac)).mean()
    assert analytic.item() == pytest.approx(mc_squashed.item(), rel=0.02, abs=0.01)
    assert gaussian_kl(mean_p, log_std_p, mean_p, log_std_p).item() == pytest.approx(0.0, abs=1e-6)


def test_soft_update_is_sb3s_polyak_update():
    """The fused soft update gives SB3's polyak_update; a VESAC step moves both targets (critic, prior actor) by tau."""
    gen = th.Generator().manual_seed(0)
    params = [th.randn(5, 3, generator=gen), th.randn(3, generator=gen)]
    targets = [th.randn(5, 3, generator=gen), th.randn(3, generator=gen)]
    expected = [t.clone() for t in targets]
    polyak_update(params, expected, 0.005)
    soft_update(params, targets, 0.005)
    for got, want in zip(targets, expected, strict=True):
        th.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="2 parameters and 1 target"):
        soft_update(params, targets[:1], 0.005)

    model = small_vesac(tau=0.25)
    model.learn(64)
    _assert_one_step_moves_targets_by(model, critic_rate=0.25, prior_rate=0.25)


def _assert_one_step_moves_targets_by(model: VESAC, critic_rate: float, prior_rate: float) -> None:
    """One gradient step moves the target critic by critic_rate and the target actor (the prior) by prior_rate."""
    nets = {"critic": (critic_rate, model.critic, model.critic_target), "prior": (prior_rate, model.actor, model.actor_target)}
    before = {name: [t.detach().clone() for t in target.parameters()] for name, (_, _, target) in nets.items()}
    model.train(gradient_steps=1, batch_size=32)
    for name, (rate, online, target) in nets.items():
        for old, new, param in zip(before[name], target.parameters(), online.parameters(), strict=True):
            th.testing.assert_close(new, (1 - rate) * old + rate * param.detach(), rtol=1e-5, atol=1e-6)


def test_prior_tau_sets_the_priors_soft_update_apart_from_the_critics(tmp_path):
    """prior_tau moves the target actor (the prior of Eq. 9) by its own coefficient; the critic keeps tau; saved."""
    model = small_vesac(tau=0.25, prior_tau=0.5)
    model.learn(64)
    _assert_one_step_moves_targets_by(model, critic_rate=0.25, prior_rate=0.5)
    model.save(tmp_path / "model")
    assert VESAC.load(tmp_path / "model").imitation_config.prior_tau == 0.5
    with pytest.raises(ValueError, match="prior_tau"):
        small_vesac(prior_tau=1.5)


def test_reward_convention_is_checked():
    """1/0 sparse rewards are refused with a message naming the wrapper and the parameter."""
    env = gym.make("PointMaze_UMaze-v3", max_episode_steps=30)
    with pytest.raises(ValueError, match=r"MinusOneRewardWrapper.*value_bounds"):
        VESAC("MultiInputPolicy", env, learning_starts=64, batch_size=32)
    model = VESAC("MultiInputPolicy", env, learning_starts=64, batch_size=32, value_bounds=(0.0, 100.0))
    assert (model.planner.v_min, model.planner.v_max) == (0.0, 100.0)
    assert (small_vesac().planner.v_min, small_vesac().planner.v_max) == (pytest.approx(-100.0), 0.0)


def test_bad_arguments():
    """Unsupported buffer classes and impossible settings give clear errors."""
    with pytest.raises(TypeError, match="VirtualExperienceReplayBuffer"):
        small_vesac(replay_buffer_class=HerReplayBuffer)
    with pytest.raises(ValueError, match=r"subgoal_oracle=callable.*`oracle` attribute"):
        small_vesac(subgoal_source="oracle")  # gymnasium-robotics' own maze has no oracle
    with pytest.raises(ValueError, match="kl_estimator"):
        small_vesac(kl_estimator="reverse")
    with pytest.raises(ValueError, match="subgoal_candidates"):
        small_vesac(subgoal_candidates="future")
    with pytest.raises(ValueError, match="n_subgoal_candidates"):
        small_vesac(subgoal_candidates="random", n_subgoal_candidates=0)
    with pytest.raises(ValueError, match="subgoal_batch_size"):
        small_vesac(subgoal_batch_size=0)
    with pytest.raises(ValueError, match="p_norm"):
        small_vesac(subgoal_p_norm=0.5)
    with pytest.raises(ValueError, match="gSDE"):
        small_vesac(use_sde=True)
    with pytest.raises(TypeError, match="Dict observation space"):
        VESAC("MultiInputPolicy", "Pendulum-v1")
    with pytest.raises(ValueError, match="n_subgoals"):
        small_vesac(n_subgoals=0)


@pytest.mark.parametrize(
    "name,value",
    [("batch_size", 0), ("batch_size", -8), ("buffer_size", 0), ("learning_starts", -1), ("gradient_steps", 0),
     ("gradient_steps", -2), ("n_subgoal_samples", 0), ("target_update_interval", 0), ("train_freq", 0),
     ("train_freq", (0, "step")), ("n_steps", 0)],
)  # fmt: skip
def test_sizes_are_checked_at_construction(name, value):
    """Sizes and counts that SB3 would only trip over inside numpy or torch are refused up front, naming the argument."""
    with pytest.raises(ValueError, match=name):
        small_vesac(**{name: value})
    assert small_vesac(gradient_steps=-1, learning_starts=0).gradient_steps == -1


def test_moved_and_removed_arguments_name_their_new_spelling():
    """sb3-ve 0.1's flat arguments raise a TypeError naming their keyword dict; other unknown names get the nearest one."""
    env = make_maze()
    for name, target in MOVED_PARAMETERS.items():
        with pytest.raises(
            TypeError, match=rf"VESAC\({name}=\.\.\.\) was removed in sb3-ve 0\.2: pass {target}=dict\({name}="
        ):
            VESAC("MultiInputPolicy", env, **{name: 1})
    with pytest.raises(TypeError, match=r"VESAC\(prior=\.\.\.\) was removed.*target actor"):
        VESAC("MultiInputPolicy", env, prior="target")
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'imitaton_coef'\. Did you mean 'imitation_coef'"):
        VESAC("MultiInputPolicy", env, imitaton_coef=0.1)
    with pytest.raises(TypeError, match=r"planner_kwargs got an unknown key 'subgoal_weightng'.*'subgoal_weighting'"):
        small_vesac(planner_kwargs=dict(subgoal_weightng="softmax"))
    with pytest.raises(TypeError, match="imitation_kwargs got an unknown key 'kl'"):
        small_vesac(imitation_kwargs=dict(kl="reverse_mixture"))
    # the retired switches are refused by the configs
    for key, value in (("subgoal_weighting", "exp"), ("subgoal_objective", "awr+hindsight")):
        with pytest.raises(ValueError, match=key):
            small_vesac(planner_kwargs={key: value})
    with pytest.raises(ValueError, match="subgoal_source"):
        small_vesac(imitation_kwargs=dict(subgoal_source="random"))
    # the old spelling, nested, is today's
    old = {"subgoal_net_arch": [8], "policy_kwargs": {"net_arch": [4]}, "subgoal_train_freq": 1, "prior_tau": 0.1}
    assert nest_moved_parameters(old) == {
        "policy_kwargs": {"net_arch": [4], "subgoal_net_arch": [8]},
        "planner_kwargs": {"subgoal_train_freq": 1},
        "imitation_kwargs": {"prior_tau": 0.1},
    }


def test_distance_and_subgoal_cost():
    """|V| uses min over critics at the actor's mean action, clamped to [0, 100]; d is the p-norm of legs."""
    model = small_vesac()
    model.learn(100)
    data = model.replay_buffer.sample(16)
    obs = data.observations
    task = model.policy.represent(obs)
    # vector envs: z_s = [observation, achieved_goal], z_g = desired_goal
    th.testing.assert_close(task.state, th.cat([obs["observation"], obs["achieved_goal"]], dim=-1).float())
    th.testing.assert_close(task.goal, obs["desired_goal"].float())
    dist = model.planner.distance(task)
    with th.no_grad():
        full = {k: v.float() for k, v in obs.items()}
        q = th.cat(model.critic(full, model.actor(full, deterministic=True)), dim=1).min(dim=1)[0]
    assert th.allclose(dist, -q.clamp(-100.0, 0.0))
    assert (dist >= 0).all() and (dist <= 100).all()
    # another convention through value_bounds: distance = v_max - clamp(V), zero at v_max
    model.planner.v_min, model.planner.v_max = -50.0, -10.0
    assert th.allclose(model.planner.distance(task), -10.0 - q.clamp(-50.0, -10.0))
    model.planner.v_min, model.planner.v_max = -100.0, 0.0
    # cost of a subgoal sequence = ||[|V(s, sg)|, |V(sg, g)|]||_inf for k = 1
    subgoal = th.cat([obs["observation"], obs["achieved_goal"]], dim=-1).float()[th.randperm(16)]
    cost = model.planner.subgoal_cost(task, subgoal[:, None, None])[:, 0]
    sg_goal = subgoal[:, -obs["achieved_goal"].shape[-1] :]  # the goal a subgoal state achieves: its achieved_goal
    th.testing.assert_close(model.policy.goal_of_state(subgoal), sg_goal)
    leg1 = model.planner.distance(TaskRepresentation(task.state, sg_goal))
    leg2 = model.planner.distance(TaskRepresentation(subgoal, task.goal))
    assert th.allclose(cost, th.maximum(leg1, leg2), atol=1e-5)
    model.planner.p_norm = 2.0
    cost2 = model.planner.subgoal_cost(task, subgoal[:, None, None])[:, 0]
    assert th.allclose(cost2, th.sqrt(leg1**2 + leg2**2), atol=1e-4)


@pytest.mark.parametrize(
    "weighting,baseline,max_ratio",
    [("softmax", "mean", 0.85), ("normalized", "mean", 0.6), ("normalized", "direct", 0.8)],
)
def test_subgoal_loss_moves_toward_lower_cost_candidate(monkeypatch, weighting, baseline, max_ratio):
    """With a known cost, AWR updates pull pi^h toward cheaper buffer candidates: the mean's cost drops.

    The batch softmax with lambda = 0.1 puts almost all weight on the row with the largest advantage,
    so it moves slower than the normalized weights (measured: x0.74 against x0.40 in 150 steps). The "direct"
    baseline is a fixed cost of the task without subgoal (3): pi^h moves to the weighted mean of the best
    candidates, not beyond it (measured: x0.69).
    """
    model = small_vesac(
        subgoal_candidates="random",
        n_subgoal_candidates=8,
        subgoal_learning_rate=1e-2,
        subgoal_weighting=weighting,
        subgoal_baseline=baseline,
        subgoal_train_freq=1,  # the start the ratios were measured from: pi^h trained on every step of learn(100)
    )
    model.learn(100)
    data, sources = model.replay_buffer.sample_with_sources(64)
    task = model.policy.represent(data.observations)
    target_state = th.full((model.subgoal_net.state_dim,), 0.5)

    def fake_cost(task_, subgoals):  # cost = distance to a fixed "ideal" subgoal, subgoals (n, k, S)
        return (subgoals - target_state).norm(dim=-1).amax(dim=-1)

    monkeypatch.setattr(model.planner, "sequence_cost", fake_cost)
    monkeypatch.setattr(model.planner, "distance", lambda task_: th.full((task_.state.shape[0],), 3.0))
    before = fake_cost(task, model.subgoal_net(task)[0].detach()).mean()
    for _ in range(150):
        mean, log_std = model.subgoal_net(task)
        loss, stats = model.planner.awr_loss(task, mean, log_std, sources, model.replay_buffer, None)  # all 64 rows
        model.subgoal_net.optimizer.zero_grad()
        loss.backward()
        model.subgoal_net.optimizer.step()
    after = fake_cost(task, model.subgoal_net(task)[0].detach()).mean()
    assert after < max_ratio * before
    assert set(stats) == {"advantage", "distance", "weight_ess"}


def test_normalized_weights_have_a_sizeable_effective_sample_size():
    """
    On a constructed batch, "normalized" weights are exp(A / std(A)) over the rows with A > 0, normalised to
    sum 1: their effective sample size is a sizeable share of the batch, while the authors' softmax(A / 0.1)
    leaves about one row.
    """
    model = small_vesac()
    gen = th.Generator().manual_seed(0)
    advantage = th.randn(256, generator=gen)  # spread 1, half of the rows positive
    planner = model.planner
    planner.config, planner.temperature = PlannerConfig(subgoal_weighting="normalized"), 1.0
    weights = planner.weights(advantage)
    positive = advantage > 0
    expected = th.where(positive, th.exp(advantage / advantage.std()), th.zeros_like(advantage))
    th.testing.assert_close(weights, expected / expected.sum())
    ess = weights.sum() ** 2 / (weights**2).sum()
    # measured 50 of 256 rows (expected about 0.53 of the positive half for Gaussian advantages)
    assert ess > 0.15 * len(advantage)
    assert (weights[~positive] == 0).all()
    planner.config, planner.temperature = PlannerConfig(subgoal_weighting="softmax"), 0.1
    softmax = planner.weights(advantage)
    assert softmax.sum() ** 2 / (softmax**2).sum() < 3
    # no row beats pi^h's mean: no update
    planner.config, planner.temperature = PlannerConfig(subgoal_weighting="normalized"), 1.0
    assert (planner.weights(-advantage.abs()) == 0).all()


def test_trajectory_candidates_are_the_buffer_states_plus_random_ones():
    """The default candidates: the buffer's two trajectory slots (as state representations) and n random states."""
    model = small_vesac(n_subgoal_candidates=3)
    assert model.planner_config.subgoal_candidates == "trajectory"
    model.learn(100)
    _, sources = model.replay_buffer.sample_with_sources(16)
    np.random.seed(5)
    candidates, valid = model.planner.candidates(model.replay_buffer, sources, None)
    assert candidates.shape == (16, 2 + 3, 1, model.subgoal_net.state_dim)
    np.random.seed(5)
    states, traj_valid = trajectory_subgoal_candidates(model.replay_buffer, sources, 1)
    expected = th.cat([states["observation"], states["achieved_goal"]], dim=-1).float()
    th.testing.assert_close(candidates[:, :2], expected)
    np.testing.assert_array_equal(valid[:, :2].numpy(), traj_valid)
    assert valid[:, 2:].all()
    random_only = small_vesac(subgoal_candidates="random", n_subgoal_candidates=3)
    random_only.learn(100)
    candidates, valid = random_only.planner.candidates(random_only.replay_buffer, sources, None)
    assert candidates.shape == (16, 3, 1, random_only.subgoal_net.state_dim) and valid.all()


def test_subgoal_batch_size_trains_pi_h_on_a_subset_and_imitation_on_all_rows(monkeypatch):
    """subgoal_batch_size rows feed the AWR loss; the KL term still takes subgoals for every row of the batch."""
    model = small_vesac(subgoal_batch_size=8, n_subgoal_samples=2, subgoal_train_freq=1)
    model.learn(100)
    seen = {}
    loss_fn, kl_fn = model.planner.awr_loss, model.imitation.kl

    def spy_loss(task, mean, log_std, sources, *args):
        seen["subgoal_rows"] = mean.shape[0]
        seen["sources_rows"] = len(sources.kind)
        return loss_fn(task, mean, log_std, sources, *args)

    def spy_kl(task, subgoals, *args):
        seen["kl_rows"] = subgoals.shape[0]
        return kl_fn(task, subgoals, *args)

    monkeypatch.setattr(model.planner, "awr_loss", spy_loss)
    monkeypatch.setattr(model.imitation, "kl", spy_kl)
    model.train(gradient_steps=1, batch_size=32)
    assert seen == {"subgoal_rows": 8, "sources_rows": 8, "kl_rows": 32}


def test_subgoal_train_freq_trains_pi_h_every_nth_step_and_imitation_every_step(monkeypatch):
    """subgoal_train_freq=2: pi^h's loss and optimizer run on every second gradient step; the KL term on every step."""
    model = small_vesac(subgoal_train_freq=2)
    model.learn(100)
    calls = {"subgoal_loss": 0, "kl": 0}
    loss_fn, kl_fn = model.planner.loss, model.imitation.kl

    def spy_loss(*args):
        calls["subgoal_loss"] += 1
        return loss_fn(*args)

    def spy_kl(*args):
        calls["kl"] += 1
        return kl_fn(*args)

    monkeypatch.setattr(model.planner, "loss", spy_loss)
    monkeypatch.setattr(model.imitation, "kl", spy_kl)
    before = [p.detach().clone() for p in model.subgoal_net.parameters()]
    start = model._n_updates
    model.train(gradient_steps=6, batch_size=32)
    assert calls == {"subgoal_loss": 3, "kl": 6}
    assert model._n_updates == start + 6
    assert any(not th.equal(a, b) for a, b in zip(before, model.subgoal_net.parameters(), strict=True))
    # an odd update does not train pi^h: it stays as it is
    model._n_updates = 2 * model._n_updates + 1
    before = [p.detach().clone() for p in model.subgoal_net.parameters()]
    model.train(gradient_steps=1, batch_size=32)
    assert all(th.equal(a, b) for a, b in zip(before, model.subgoal_net.parameters(), strict=True))
    with pytest.raises(ValueError, match="subgoal_train_freq must be >= 1"):
        small_vesac(subgoal_train_freq=0)


def test_hindsight_objective_regresses_on_path_midpoints_without_values(monkeypatch):
    """
    subgoal_objective="hindsight": the loss is -mean log pi^h(midpoint | s, g) over the actual rows, with the buffer's
    hindsight subgoals as targets, and no value of the critic is evaluated.
    """
    model = small_vesac(subgoal_objective="hindsight")
    model.learn(100)
    data, sources = model.replay_buffer.sample_with_sources(32)
    task = model.policy.represent(data.observations)
    mean, log_std = model.subgoal_net(task)

    def no_values(*args, **kwargs):
        raise AssertionError("the hindsight objective evaluates no value")

    monkeypatch.setattr(model.planner, "sequence_cost", no_values)
    monkeypatch.setattr(model.planner, "distance", no_values)
    loss, stats = model.planner.loss(task, mean, log_std, sources, model.replay_buffer, None)
    states, has_path = hindsight_subgoals(model.replay_buffer, sources, 1)
    targets = th.cat([states["observation"], states["achieved_goal"]], dim=-1).float()
    rows = th.as_tensor(has_path)
    expected = -th.distributions.Normal(mean[rows], log_std[rows].exp()).log_prob(targets[rows]).sum(dim=(1, 2)).mean()
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
    assert set(stats) == {"hindsight_loss"} and has_path.sum() == int(0.8 * 32) - int(0.4 * 32)  # the actual rows
    with pytest.raises(ValueError, match="subgoal_objective"):
        small_vesac(subgoal_objective="bc")


def test_laplace_subgoal_distribution(tmp_path):
    """pi^h as a Laplace (the authors'): its log-likelihood in the AWR loss, its samples in the KL term, kept by save/load."""
    model = small_vesac(subgoal_distribution="laplace")
    model.learn(100)
    obs = model.replay_buffer.sample(8).observations
    mean, log_std = model.policy.plan(obs)
    assert isinstance(model.subgoal_net.make_distribution(mean, log_std), th.distributions.Laplace)
    th.manual_seed(0)
    samples = model.imitation.subgoals(obs, mean.detach(), log_std.detach())
    th.manual_seed(0)
    expected = th.distributions.Laplace(mean.detach(), log_std.detach().exp()).sample((model.n_subgoal_samples,))
    th.testing.assert_close(samples, expected.transpose(0, 1))
    model.save(tmp_path / "laplace")
    assert VESAC.load(tmp_path / "laplace").subgoal_net.distribution_name == "laplace"
    with pytest.raises(ValueError, match="subgoal_distribution"):
        small_vesac(subgoal_distribution="cauchy")


def test_vesac_without_imitation_and_virtual_goals_equals_sac():
    """imitation_coef=0 and virtual_fraction=0: one update gives SAC+HER's losses and parameters."""
    env = make_maze()
    common = dict(batch_size=32, learning_starts=64, buffer_size=5_000, seed=3, learning_rate=1e-3)
    vesac = VESAC(
        "MultiInputPolicy",
        env,
        imitation_coef=0.0,
        replay_buffer_kwargs=dict(virtual_fraction=0.0),
        policy_kwargs=dict(net_arch=[32, 32]),
        **common,
    )
    sac = SAC(
        "MultiInputPolicy", make_maze(), replay_buffer_class=HerReplayBuffer, policy_kwargs=dict(net_arch=[32, 32]), **common
    )
    vesac.learn(64)
    sac.learn(64)
    # same stored data and same weights
    for key in sac.replay_buffer.observations:
        np.testing.assert_array_equal(vesac.replay_buffer.observations[key], sac.replay_buffer.observations[key])
    sac.policy.load_state_dict({k: v for k, v in vesac.policy.state_dict().items() if k in sac.policy.state_dict()})
    sac.actor.optimizer.load_state_dict(vesac.actor.optimizer.state_dict())
    sac.critic.optimizer.load_state_dict(vesac.critic.optimizer.state_dict())
    logs = []
    for model in (vesac, sac):
        model.set_logger(Logger(None, []))
        np.random.seed(7)
        th.manual_seed(7)
        model.train(gradient_steps=1, batch_size=32)
        logs.append(dict(model.logger.name_to_value))
    for key in ("train/critic_loss", "train/actor_loss", "train/ent_coef"):
        assert logs[0][key] == pytest.approx(logs[1][key], rel=1e-6), key
    for name, param in sac.policy.state_dict().items():
        th.testing.assert_close(vesac.policy.state_dict()[name], param, msg=name)


def test_kl_term_uses_target_actor_and_planned_subgoals():
    """The KL term is the analytic KL from the prior (target actor at (s, sg)) to pi(.|s, g)."""
    model = small_vesac()
    model.learn(100)
    obs = model.replay_buffer.sample(8).observations
    task = model.policy.represent(obs)
    mean_h, log_std_h = model.policy.plan(obs)
    subgoals = model.imitation.subgoals(obs, mean_h.detach(), log_std_h.detach())
    assert subgoals.shape == (8, model.n_subgoal_samples, 1, model.subgoal_net.state_dim)
    mean_pi, log_std_pi, _ = model.actor.get_action_dist_params(obs)
    kl = model.imitation.kl(task, subgoals, mean_pi, log_std_pi, mean_pi)
    # by hand, row by row
    expected = []
    for b in range(8):
        for i in range(model.n_subgoal_samples):
            sg_goal = subgoals[b, i, 0, -obs["achieved_goal"].shape[-1] :]  # the subgoal state's achieved_goal
            prior_obs = {
                "observation": obs["observation"][b : b + 1].float(),
                "achieved_goal": obs["achieved_goal"][b : b + 1].float(),
                "desired_goal": sg_goal[None],
            }
            mp, lp, _ = model.actor_target.get_action_dist_params(prior_obs)
            expected.append(gaussian_kl(mp, lp, mean_pi[b : b + 1], log_std_pi[b : b + 1]))
    assert kl.item() == pytest.approx(th.cat(expected).mean().item(), rel=1e-4)
    # the prior is the target actor: moving it moves the term
    with th.no_grad():
        for param in model.actor_target.parameters():
            param.add_(0.1)
    assert model.imitation.kl(task, subgoals, mean_pi, log_std_pi, mean_pi).item() != pytest.approx(kl.item(), rel=1e-6)


def test_oracle_subgoals_are_used_as_given():
    """The oracle's subgoals are used as given."""
    calls = []

    def oracle(observations, desired_goal):
        calls.append(len(desired_goal))
        return np.concatenate([observations["observation"], desired_goal], axis=-1)

    model = small_vesac(subgoal_source="oracle", subgoal_oracle=oracle)
    model.learn(80)
    assert calls and all(n == 32 for n in calls)
    obs = model.replay_buffer.sample(4).observations
    mean_h, log_std_h = model.policy.plan(obs)
    sg = model.imitation.subgoals(obs, mean_h, log_std_h)
    np.testing.assert_allclose(sg[:, 0, 0, -2:].numpy(), obs["desired_goal"].numpy(), rtol=1e-6)


def test_oracle_subgoals_from_the_env():
    """subgoal_source="oracle" without a callable takes the sb3_ve maze env's oracle (the ve_oracle method)."""
    model = small_vesac(gym.make("sb3_ve/PointMaze-U-v0", max_episode_steps=30), subgoal_source="oracle")
    assert model.imitation_config.subgoal_oracle is not None
    model.learn(80)
    obs = model.replay_buffer.sample(4).observations
    mean_h, log_std_h = model.policy.plan(obs)
    sg = model.imitation.subgoals(obs, mean_h, log_std_h)
    numpy_obs = {key: value.numpy() for key, value in obs.items()}
    expected = model.env.get_attr("oracle")[0](numpy_obs, numpy_obs["desired_goal"])
    np.testing.assert_allclose(sg[:, 0, 0].numpy(), expected, rtol=1e-6)


def test_reverse_mixture_kl_estimator():
    """
    RIS's estimator log p(u) - log(mean_j q_j(u) + eps), averaged over u ~ p, matches the numerical
    KL(p || mixture) (quadrature on a fine grid), is >= 0, and is at most the mean of the single-component KLs.
    """
    gen = th.Generator().manual_seed(0)
    n_components = 10
    mean_p, log_std_p = th.tensor([[0.3]]), th.tensor([[-0.2]])
    mean_q = th.randn(1, n_components, 1, generator=gen)
    log_std_q = 0.3 * th.randn(1, n_components, 1, generator=gen)
    p = th.distributions.Normal(mean_p, log_std_p.exp())
    u = p.sample((200_000,))[:, 0]  # (N, 1)
    n = len(u)
    estimates = reverse_mixture_kl(
        mean_p.expand(n, 1), log_std_p.expand(n, 1), u, mean_q.expand(n, -1, -1), log_std_q.expand(n, -1, -1)
    )
    grid = th.linspace(-8.0, 8.0, 200_001, dtype=th.float64)
    p_grid = th.distributions.Normal(mean_p.double(), log_std_p.double().exp()).log_prob(grid[:, None]).exp()[:, 0]
    q_grid = th.distributions.Normal(mean_q[0, :, 0].double(), log_std_q[0, :, 0].double().exp()).log_prob(grid[:, None])
    mixture = q_grid.exp().mean(dim=1)
    numerical = th.trapezoid(p_grid * (th.log(p_grid + 1e-300) - th.log(mixture + 1e-300)), grid).item()
    assert estimates.mean().item() == pytest.approx(numerical, rel=0.02, abs=0.01)
    assert estimates.mean().item() >= 0
    single = gaussian_kl(mean_p, log_std_p, mean_q[0], log_std_q[0]).mean().item()
    assert numerical <= single + 1e-9
    assert estimates.mean().item() <= single


def test_reverse_mixture_estimator_trains_and_uses_the_actor_sample(monkeypatch):
    """kl_estimator="reverse_mixture" evaluates RIS's estimator at the pre-tanh sample of SAC's actor loss."""
    model = small_vesac(kl_estimator="reverse_mixture", ent_coef=0.0, n_subgoal_samples=3)
    model.learn(80)
    seen = {}
    original = model.imitation.kl

    def spy(task, subgoals, mean_pi, log_std_pi, gaussian_actions):
        seen["u"] = gaussian_actions
        seen["n"] = subgoals.shape[1]
        return original(task, subgoals, mean_pi, log_std_pi, gaussian_actions)

    monkeypatch.setattr(model.imitation, "kl", spy)
    model.set_logger(Logger(None, []))
    model.train(gradient_steps=1, batch_size=32)
    assert seen["n"] == 3 and seen["u"].shape == (32, 2) and seen["u"].requires_grad
    assert np.isfinite(model.logger.name_to_value["train/kl_imitation"])
    assert model.ent_coef_optimizer is None and float(model.ent_coef_tensor) == 0.0  # RIS: no entropy term


def test_logger_keys():
    """train() records the VE keys of the subgoal network, the KL term and the buffer's curriculum."""
    model = small_vesac(replay_buffer_kwargs=dict(density_warmup_updates=0, density_train_freq=1, density_batch_size=64))
    model.set_logger(Logger(None, []))
    model.learn(100, reset_num_timesteps=False)
    model.set_logger(Logger(None, []))
    model.train(gradient_steps=5, batch_size=32)
    values = model.logger.name_to_value
    for key in (
        "train/subgoal_loss",
        "train/kl_imitation",
        "train/subgoal_advantage",
        "train/subgoal_distance",
        "train/subgoal_weight_ess",
        "train/virtual_fraction",
        "train/density_loss",
        "train/density_fallback_rate",
        "train/critic_loss",
        "train/actor_loss",
    ):
        assert key in values, key
    assert values["train/virtual_fraction"] == pytest.approx(0.4, abs=0.05)
    assert values["train/kl_imitation"] >= 0


def test_save_load_roundtrip(tmp_path):
    """save/load restores the subgoal net, its optimizer and the target actor; predict works without env."""
    model = small_vesac()
    model.learn(150)
    model.save(tmp_path / "vesac")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = VESAC.load(tmp_path / "vesac")
    assert loaded.env is None
    for name, param in model.policy.state_dict().items():
        th.testing.assert_close(loaded.policy.state_dict()[name], param, msg=name)
    assert any("subgoal_net" in name for name in model.policy.state_dict())
    assert any("actor_target" in name for name in model.policy.state_dict())
    opt_a, opt_b = model.subgoal_net.optimizer.state_dict(), loaded.subgoal_net.optimizer.state_dict()
    assert opt_a["state"] and opt_a["state"].keys() == opt_b["state"].keys()
    for key in opt_a["state"]:
        th.testing.assert_close(opt_a["state"][key]["exp_avg"], opt_b["state"][key]["exp_avg"])
    obs, _ = make_maze().reset(seed=1)
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    # training continues after load
    loaded.set_env(make_maze())
    loaded.load_replay_buffer(tmp_path / "buffer")
    n_updates = loaded._n_updates
    loaded.learn(50, reset_num_timesteps=False)
    assert loaded._n_updates > n_updates
    assert loaded.replay_buffer.density.n_updates >= model.replay_buffer.density.n_updates


def test_vec_env_and_float64():
    """Two envs and float64 observations train; subgoal states are sampled as float tensors."""
    env = make_vec_env(make_maze, n_envs=2, seed=0)
    assert env.observation_space["observation"].dtype == np.float64
    model = small_vesac(env)
    model.learn(160)
    assert model._n_updates > 0
    assert model.replay_buffer.sample(8).observations["observation"].dtype == th.float64


def test_seeding_is_reproducible():
    """Same seed, same first 1,000 updates (CPU): identical parameters afterwards."""
    params = []
    for _ in range(2):
        model = small_vesac(
            make_maze(),
            batch_size=16,
            n_subgoal_samples=2,
            replay_buffer_kwargs=dict(density_warmup_updates=5, density_batch_size=64),
        )
        model.learn(1064)
        assert model._n_updates == 1000
        params.append(model.policy.state_dict())
    for name in params[0]:
        th.testing.assert_close(params[0][name], params[1][name], msg=name)


@pytest.mark.parametrize("n_subgoals,p", [(2, math.inf), (1, 1.0)])
def test_k_and_p_variants(n_subgoals, p):
    """k = 2 subgoal sequences and the 1-norm train without error and log finite losses."""
    model = small_vesac(n_subgoals=n_subgoals, subgoal_p_norm=p)
    model.set_logger(Logger(None, []))
    model.learn(100, reset_num_timesteps=False)
    assert model.policy.plan(model.replay_buffer.sample(4).observations)[0].shape[1] == n_subgoals
    assert np.isfinite(model.logger.name_to_value["train/subgoal_loss"])
