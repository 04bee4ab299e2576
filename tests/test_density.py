"""Behaviour tests of the task density model: RealNVP fit, bounded coupling, non-finite safety, FIFO, pickling."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch as th
from nflows.transforms.coupling import AffineCouplingTransform

import sb3_ve.density as density_module
from sb3_ve.density import (
    BoundedAffineCouplingTransform,
    TaskDensityModel,
    TaskFIFO,
    build_real_nvp,
    real_nvp_log_prob,
    task_features,
)

# 4 tight components at the corners of a square of side 2
MEANS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
STD = 0.05


def sample_mixture(rng: np.random.Generator, n: int) -> np.ndarray:
    return MEANS[rng.integers(0, len(MEANS), n)] + STD * rng.standard_normal((n, 2))


def mixture_log_pdf(x: np.ndarray) -> np.ndarray:
    """Exact log density of the equal-weight isotropic Gaussian mixture."""
    sq = ((x[:, None, :] - MEANS[None]) ** 2).sum(-1)
    return np.logaddexp.reduce(-sq / (2 * STD**2) - np.log(2 * np.pi * STD**2), axis=1) - np.log(len(MEANS))


def log_density_in_data_space(model: TaskDensityModel, x: np.ndarray) -> np.ndarray:
    """log_density is in the standardised space: add log|d standardise / dx| = -sum log std."""
    return model.log_density(x) - 0.5 * np.log(model.normalizer.var + 1e-8).sum()


def fit_mixture(seed: int, steps: int, lr_drop_at: float | None = None, **kwargs) -> tuple[float, float]:
    """Train a TaskDensityModel on mixture samples; return (held-out mean log-lik of the flow, of the true mixture)."""
    np.random.seed(seed)
    th.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = TaskDensityModel(feature_dim=2, fifo_size=20_000, batch_size=512, **kwargs)
    model.push(sample_mixture(rng, 20_000))
    for step in range(steps):
        if lr_drop_at is not None and step == int(lr_drop_at * steps):
            for group in model.optimizer.param_groups:  # test-side schedule: fine-tune the tight modes
                group["lr"] *= 0.2
        model.train_step()
    assert model.n_updates == steps and model.n_nonfinite_steps == 0
    held_out = sample_mixture(rng, 5_000)
    return float(log_density_in_data_space(model, held_out).mean()), float(mixture_log_pdf(held_out).mean())


def test_flow_fits_tight_gaussian_mixture():
    """Held-out log-likelihood of the trained flow is within 0.5 nats of the true mixture's (about 1.78 nats)."""
    flow_ll, true_ll = fit_mixture(seed=0, steps=1500, lr_drop_at=0.7, hidden_features=64, num_layers=6)
    assert true_ll == pytest.approx(1.78, abs=0.05)
    assert flow_ll > true_ll - 0.5
    assert flow_ll < true_ll + 0.05  # cannot beat the truth by more than sampling noise


class StockAffineCoupling(AffineCouplingTransform):
    """nflows 0.14's own coupling: scale = sigmoid(u + 2) + 1e-3, i.e. in (0.001, 1.001)."""

    def __init__(self, mask, transform_net_create_fn, log_scale_bound=None):
        super().__init__(mask, transform_net_create_fn)


def test_symmetric_scale_bound_beats_stock_coupling(monkeypatch):
    """
    Same flow, data and budget: the symmetric bound (|log scale| < 3) fits the tight mixture far better than stock nflows.

    With stock scales in (0.001, 1.001) every layer can only contract (data -> noise), so the
    log-Jacobian is <= 6 log(1.001) and, in the standardised space, log p <= log N(0; 0, I) + 0.006
    = -log(2 pi) + 0.006 ~ -1.83 whatever the training: the tight modes (about +3.2 nats each) are
    out of reach. The bounded layers can expand by up to e^3 ~ 20 per layer.
    """
    kwargs = dict(seed=1, steps=500, hidden_features=64, num_layers=6)
    bounded_ll, _ = fit_mixture(**kwargs)
    monkeypatch.setattr(density_module, "BoundedAffineCouplingTransform", StockAffineCoupling)
    stock_ll, _ = fit_mixture(**kwargs)
    assert stock_ll < -1.8
    assert bounded_ll > stock_ll + 2.0


@pytest.mark.parametrize("features", [2, 3, 4, 5])
@pytest.mark.parametrize("num_blocks", [1, 2])
@pytest.mark.parametrize("stock", [False, True])
def test_lean_log_prob_equals_nflows_in_value_and_gradient(features, num_blocks, stock, monkeypatch):
    """real_nvp_log_prob computes nflows' Flow.log_prob (bounded or stock couplings), gradients included."""
    if stock:
        monkeypatch.setattr(density_module, "BoundedAffineCouplingTransform", StockAffineCoupling)
    th.manual_seed(features + 10 * num_blocks)
    flow = build_real_nvp(features, hidden_features=16, num_layers=5, num_blocks_per_layer=num_blocks).double()
    for parameter in flow.parameters():  # away from the near-identity initialisation
        parameter.data.normal_(0.0, 0.3)
    x = th.randn(64, features, dtype=th.float64, requires_grad=True)
    expected, lean = flow.log_prob(x), real_nvp_log_prob(flow, x)
    np.testing.assert_allclose(lean.detach().numpy(), expected.detach().numpy(), rtol=1e-10)
    inputs = [x, *flow.parameters()]
    for got, want in zip(th.autograd.grad(lean.sum(), inputs), th.autograd.grad(expected.sum(), inputs), strict=True):
        np.testing.assert_allclose(got.numpy(), want.numpy(), rtol=1e-8, atol=1e-8)


def test_density_model_scores_with_the_flows_own_log_prob():
    """The model's log_density (and so the curriculum) is the nflows flow's log-density of the standardised rows."""
    np.random.seed(0)
    th.manual_seed(0)
    model = TaskDensityModel(feature_dim=4, fifo_size=5_000, batch_size=256)
    model.push(np.random.randn(5_000, 4) * [1.0, 2.0, 3.0, 0.5])
    for _ in range(50):
        model.train_step()
    rows = np.random.randn(300, 4)
    with th.no_grad():
        expected = model.flow.log_prob(model._standardise(rows)).numpy()
    np.testing.assert_allclose(model.log_density(rows), expected, rtol=1e-5, atol=1e-5)


def test_bounded_coupling_scale_range_and_identity_init():
    """Scale = exp(b tanh(u / b)): in (e^-b, e^b), 1 at u = 0; a non-positive bound is rejected."""
    mask = th.tensor([-1.0, 1.0])
    transform = BoundedAffineCouplingTransform(mask, lambda i, o: th.nn.Linear(i, o), log_scale_bound=2.0)
    u = th.tensor([[-1e4], [-1.0], [0.0], [1.0], [1e4]])
    params = th.cat([th.zeros_like(u), u], dim=1)  # [shift, unconstrained scale]
    scale, shift = transform._scale_and_shift(params)
    np.testing.assert_allclose(scale[:, 0].numpy(), np.exp(2.0 * np.tanh(u[:, 0].numpy() / 2.0)), rtol=1e-6)
    assert scale[2, 0].item() == 1.0 and th.all(shift == 0)
    assert scale[0, 0].item() == pytest.approx(np.exp(-2.0)) and scale[-1, 0].item() == pytest.approx(np.exp(2.0))
    assert scale[-1, 0].item() > 1.001  # expands, unlike stock nflows
    with pytest.raises(ValueError, match="log_scale_bound must be > 0"):
        BoundedAffineCouplingTransform(mask, lambda i, o: th.nn.Linear(i, o), log_scale_bound=0.0)
    with pytest.raises(ValueError, match="at least 2 input features"):
        build_real_nvp(1)


def test_standardisation_makes_scores_invariant_to_affine_rescaling():
    """Inputs are standardised with running stats: data x and 50 x + 100 give the same (standardised) scores."""
    x = sample_mixture(np.random.default_rng(2), 4_000)
    scores = []
    for data in (x, 50.0 * x + 100.0):
        np.random.seed(2)
        th.manual_seed(2)
        model = TaskDensityModel(feature_dim=2, fifo_size=4_000, batch_size=256)
        model.push(data)
        for _ in range(30):  # early, stable phase: float32 rounding differences are not yet amplified
            model.train_step()
        scores.append(model.log_density(data[:200]))
    assert np.ptp(scores[0]) > 0.5
    np.testing.assert_allclose(scores[0], scores[1], atol=1e-3)


# ---------------------------------------------------------------------------------------------- non-finite input
def trained_model(seed: int = 0) -> TaskDensityModel:
    np.random.seed(seed)
    th.manual_seed(seed)
    model = TaskDensityModel(feature_dim=2, fifo_size=256, batch_size=64)
    model.push(np.random.default_rng(seed).normal(size=(256, 2)))
    for _ in range(3):
        assert model.train_step() is not None
    return model


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("bad_value", [np.nan, np.inf, -np.inf])
def test_non_finite_rows_in_the_fifo_skip_the_step_and_keep_parameters_finite(bad_value):
    """A non-finite batch is skipped (None), counted in n_nonfinite_steps, and never changes the parameters."""
    model = trained_model()
    before = [p.detach().clone() for p in model.flow.parameters()]
    n_updates = model.n_updates
    model.fifo.push(np.array([[np.nan, 0.0], [0.5, np.nan]] * 32))  # FIFO only: the loss guard alone
    for i in range(5):
        assert model.train_step() is None
        assert model.n_nonfinite_steps == i + 1
    assert model.n_updates == n_updates
    for p, q in zip(model.flow.parameters(), before, strict=True):
        assert th.isfinite(p).all()
        assert th.equal(p, q)
    assert all(th.isfinite(v).all() for s in model.optimizer.state.values() for v in s.values() if th.is_tensor(v))
    # once the bad rows are overwritten, training resumes
    model.fifo.push(np.random.default_rng(1).normal(size=(256, 2)))
    assert model.train_step() is not None and model.n_updates == n_updates + 1
    # rows pushed through push() are filtered before they reach the FIFO or the normaliser
    mean, var = model.normalizer.mean.copy(), model.normalizer.var.copy()
    model.push(np.array([[bad_value, 0.0], [0.5, bad_value], [0.1, 0.2]]))
    assert model.n_nonfinite_rows == 2
    assert np.isfinite(model.fifo.data).all()
    assert np.isfinite(model.normalizer.mean).all() and not np.allclose(model.normalizer.mean, mean)
    assert np.isfinite(model.normalizer.var).all() and model.normalizer.var.shape == var.shape
    assert model.train_step() is not None


def test_infinite_fifo_rows_are_clipped_not_propagated():
    """With finite normaliser stats, +-inf task features are clipped to +-clip_obs std: the step is finite."""
    model = trained_model()
    model.fifo.push(np.array([[np.inf, 0.0], [0.5, -np.inf]] * 32))
    loss = model.train_step()
    assert loss is not None and np.isfinite(loss)
    assert all(th.isfinite(p).all() for p in model.flow.parameters())
    assert np.isfinite(model.log_density(np.array([[np.inf, -np.inf]]))).all()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_training_recovers_once_non_finite_rows_left_the_fifo():
    """After the FIFO has been refilled with finite rows, training and scoring work again."""
    model = trained_model()
    model.push(np.array([[np.nan, 0.0]]))
    model.push(np.random.default_rng(1).normal(size=(512, 2)))  # overwrites the whole FIFO (256)
    assert np.isfinite(model.fifo.data).all()
    assert model.train_step() is not None
    assert np.isfinite(model.log_density(np.zeros((3, 2)))).all()


def test_train_step_on_empty_fifo_does_nothing():
    """No data: no step, nothing counted."""
    model = TaskDensityModel(feature_dim=2, fifo_size=16, batch_size=8)
    assert model.train_step() is None
    assert (model.n_updates, model.n_nonfinite_steps) == (0, 0)


# ---------------------------------------------------------------------------------------------- FIFO
def oldest_to_newest(fifo: TaskFIFO) -> np.ndarray:
    if not fifo.full:
        return fifo.data[: fifo.pos]
    return fifo.data[(fifo.pos + np.arange(fifo.capacity)) % fifo.capacity]


def rows(start: int, stop: int) -> np.ndarray:
    return np.arange(start, stop, dtype=np.float32)[:, None] * np.array([[1.0, -1.0]], dtype=np.float32)


def test_fifo_keeps_the_most_recent_rows_in_order():
    """TaskFIFO holds the last `capacity` pushed rows, oldest overwritten first, in any chunking."""
    fifo = TaskFIFO(capacity=5, feature_dim=2)
    assert len(fifo) == 0
    fifo.push(rows(0, 3))
    assert len(fifo) == 3 and not fifo.full
    np.testing.assert_array_equal(oldest_to_newest(fifo), rows(0, 3))
    fifo.push(rows(3, 7))  # wraps: 0 and 1 are overwritten
    assert len(fifo) == 5 and fifo.full
    np.testing.assert_array_equal(oldest_to_newest(fifo), rows(2, 7))
    fifo.push(rows(7, 8))
    np.testing.assert_array_equal(oldest_to_newest(fifo), rows(3, 8))
    fifo.push(rows(8, 20))  # more than the capacity at once
    np.testing.assert_array_equal(oldest_to_newest(fifo), rows(15, 20))
    fifo.push(rows(20, 20))  # empty push is a no-op
    np.testing.assert_array_equal(oldest_to_newest(fifo), rows(15, 20))


def test_fifo_samples_only_stored_rows():
    """sample() draws among stored rows only (not the zero padding of a partly filled FIFO); empty raises."""
    fifo = TaskFIFO(capacity=100, feature_dim=2)
    with pytest.raises(RuntimeError, match="empty"):
        fifo.sample(4)
    fifo.push(rows(1, 4))
    np.random.seed(0)
    drawn = fifo.sample(300)
    assert drawn.shape == (300, 2)
    assert {tuple(r) for r in drawn} == {tuple(r) for r in rows(1, 4)}
    with pytest.raises(ValueError, match="capacity must be >= 1"):
        TaskFIFO(capacity=0, feature_dim=2)


def test_task_features_concatenate_projected_goals():
    """task_features = [proj(ag), proj(g)] with optional goal-dimension projection."""
    ag = np.array([[1.0, 2.0, 3.0]])
    g = np.array([[4.0, 5.0, 6.0]])
    np.testing.assert_array_equal(task_features(ag, g), [[1, 2, 3, 4, 5, 6]])
    np.testing.assert_array_equal(task_features(ag, g, [0, 2]), [[1, 3, 4, 6]])
    assert task_features(ag, g).dtype == np.float32


# ---------------------------------------------------------------------------------------------- pickling
def test_density_model_survives_pickle_round_trip():
    """Flow, optimizer, normaliser and FIFO survive pickling: same scores now and after further identical training."""
    model = trained_model(seed=3)
    for _ in range(20):
        model.train_step()
    restored = pickle.loads(pickle.dumps(model))
    points = np.random.default_rng(4).normal(size=(50, 2))
    np.testing.assert_array_equal(model.log_density(points), restored.log_density(points))
    np.testing.assert_array_equal(model.fifo.data, restored.fifo.data)
    assert (model.fifo.pos, model.fifo.full, model.n_updates) == (restored.fifo.pos, restored.fifo.full, restored.n_updates)
    np.testing.assert_array_equal(model.normalizer.mean, restored.normalizer.mean)
    np.testing.assert_array_equal(model.normalizer.var, restored.normalizer.var)
    assert len(restored.optimizer.state) == len(list(restored.flow.parameters()))
    scores_before = restored.log_density(points)
    for model_i in (model, restored):
        np.random.seed(5)
        th.manual_seed(5)
        for _ in range(5):
            model_i.train_step()
    # the restored optimizer (with its Adam moments) still drives the restored flow
    np.testing.assert_array_equal(model.log_density(points), restored.log_density(points))
    assert not np.array_equal(restored.log_density(points), scores_before)


@pytest.mark.parametrize(("capacity", "pushed"), [(1000, 0), (1000, 30), (1000, 1000), (10, 37)])
def test_fifo_pickles_only_its_stored_rows(capacity, pushed):
    """A partly filled FIFO pickles its stored rows only and comes back with its full capacity and the same samples."""
    fifo = TaskFIFO(capacity=capacity, feature_dim=2)
    fifo.push(rows(0, pushed))
    data = pickle.dumps(fifo)
    stored = min(pushed, capacity)
    assert len(data) < stored * 2 * 4 + 1_000  # float32 rows plus a small header, not the zero padding
    restored = pickle.loads(data)
    assert restored.data.shape == (capacity, 2) and restored.data.dtype == np.float32
    np.testing.assert_array_equal(restored.data, fifo.data)
    assert (restored.pos, restored.full, len(restored)) == (fifo.pos, fifo.full, len(fifo))
    restored.push(rows(100, 103))
    fifo.push(rows(100, 103))
    np.testing.assert_array_equal(oldest_to_newest(restored), oldest_to_newest(fifo))


def test_pickled_density_holds_cpu_state_dicts_and_scores_the_same():
    """The flow and its optimizer pickle as CPU state dicts (a GPU buffer loads without a GPU) and score the same."""

    model = TaskDensityModel(4, fifo_size=500, batch_size=64)
    model.push(np.random.default_rng(0).normal(size=(300, 4)))
    for _ in range(5):
        model.train_step()
    state = model.__getstate__()
    assert "flow" not in state and state["device"] == "cpu"
    assert all(value.device.type == "cpu" for value in state["flow_state"].values())
    loaded = pickle.loads(pickle.dumps(model))
    features = np.random.default_rng(1).normal(size=(20, 4))
    np.testing.assert_allclose(loaded.log_density(features), model.log_density(features), rtol=1e-6)
    assert loaded.optimizer.state_dict()["state"].keys() == model.optimizer.state_dict()["state"].keys()
    assert loaded.train_step() is not None and loaded.n_updates == model.n_updates + 1


def test_buffer_device_change_moves_the_density(filled_id_buffer, monkeypatch):
    """Setting the buffer's device (as SB3's load_replay_buffer does) moves the task-density flow with it."""
    buffer, _ = filled_id_buffer()
    moved = []
    monkeypatch.setattr(buffer.density, "to", lambda device: moved.append(device))
    buffer.device = "cpu"
    assert moved == [th.device("cpu")] and buffer.device == th.device("cpu")


def test_model_pickled_before_the_state_dicts_loads_and_round_trips():
    """A model pickled whole (sb3-ve 0.1: the flow object, no flow settings) loads, keeps its scores and saves again."""
    model = TaskDensityModel(2, hidden_features=16, num_layers=6, learning_rate=3e-4)
    model.push(np.random.default_rng(0).normal(size=(64, 2)))
    model.train_step()
    old_state = {key: value for key, value in model.__dict__.items() if key not in ("flow_kwargs", "learning_rate")}
    old = TaskDensityModel.__new__(TaskDensityModel)
    old.__setstate__(old_state)
    assert old.flow_kwargs == model.flow_kwargs and old.learning_rate == 3e-4
    again = pickle.loads(pickle.dumps(old))
    points = np.random.default_rng(1).normal(size=(10, 2))
    np.testing.assert_array_equal(again.log_density(points), model.log_density(points))
