"""
Task probability density e(s, g) (paper §4.1 and Appendix A).

VE tracks which tasks the agent has recently been trained on with a RealNVP normalizing flow
over *task features* ``[achieved_goal(s), g]`` (optionally projected, e.g. to the xy dimensions of
a full-state goal, as the authors' code does). The flow is fitted on ``B_l``, a FIFO of the tasks
that appeared in recently sampled training batches; its density then acts as a curriculum filter
for virtual goals (see :class:`sb3_ve.buffers.VirtualExperienceReplayBuffer`).

Three pieces live here:

* :class:`TaskFIFO`: the ring buffer ``B_l`` of recent task features;
* :class:`BoundedAffineCouplingTransform`: nflows' affine coupling with a symmetric scale bound
  (and :func:`real_nvp_log_prob`, the flow's log-density in fewer tensor operations than nflows' modules);
* :class:`TaskDensityModel`: flow + running input standardisation + FIFO + optimizer.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from nflows.distributions.normal import StandardNormal
from nflows.flows.base import Flow
from nflows.nn.nets import ResidualNet
from nflows.transforms.base import CompositeTransform
from nflows.transforms.coupling import AffineCouplingTransform
from stable_baselines3.common.running_mean_std import RunningMeanStd

#: Per-layer bound on ``|log scale|`` of :class:`BoundedAffineCouplingTransform`.
#: Each coupling layer can contract or expand a coordinate by at most ``exp(3) ~ 20``.
DEFAULT_LOG_SCALE_BOUND = 3.0


class BoundedAffineCouplingTransform(AffineCouplingTransform):
    """
    Affine coupling layer (Dinh et al., 2017) whose scale can both shrink and expand.

    nflows 0.14's :class:`~nflows.transforms.coupling.AffineCouplingTransform` uses
    ``scale = sigmoid(u + 2) + 1e-3``, i.e. scale in (0.001, 1.001): in the data-to-noise direction
    a layer can only *contract* a coordinate. A flow built from such layers cannot map a
    concentrated distribution (a narrow mode, a thin corridor of a maze) onto a unit Gaussian, so
    it underestimates the density peaks. Here ``log scale = b * tanh(u / b)``, so the scale lies in
    ``(exp(-b), exp(b))`` with ``b = log_scale_bound`` (3 by default), and a freshly initialised
    layer (u ~ 0) is close to the identity.

    :param mask: coupling mask, as in nflows (entries > 0 are transformed)
    :param transform_net_create_fn: ``(in_features, out_features) -> nn.Module``
    :param log_scale_bound: bound ``b`` on ``|log scale|`` per layer
    """

    def __init__(self, mask: th.Tensor, transform_net_create_fn: Any, log_scale_bound: float = DEFAULT_LOG_SCALE_BOUND):
        super().__init__(mask, transform_net_create_fn)
        if log_scale_bound <= 0:
            raise ValueError(f"log_scale_bound must be > 0, got {log_scale_bound}")
        self.log_scale_bound = float(log_scale_bound)

    def log_scale_and_shift(self, transform_params: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param transform_params: the coupling network's output, ``[shift, unconstrained scale]``
        :return: ``log scale = b * tanh(u / b)`` and the shift
        """
        unconstrained_scale = transform_params[:, self.num_transform_features :, ...]
        shift = transform_params[:, : self.num_transform_features, ...]
        bound = self.log_scale_bound
        return bound * th.tanh(unconstrained_scale / bound), shift

    def _scale_and_shift(self, transform_params: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        log_scale, shift = self.log_scale_and_shift(transform_params)
        return th.exp(log_scale), shift


def build_real_nvp(
    features: int,
    hidden_features: int = 32,
    num_layers: int = 4,
    num_blocks_per_layer: int = 1,
    log_scale_bound: float = DEFAULT_LOG_SCALE_BOUND,
) -> Flow:
    """
    Build a RealNVP flow (alternating-mask affine couplings, standard normal base) with nflows.

    :param features: input dimension (at least 2)
    :param hidden_features: width of each coupling network
    :param num_layers: number of coupling layers (pairs of layers cover every coordinate once)
    :param num_blocks_per_layer: residual blocks in each coupling network
    :param log_scale_bound: per-layer bound on ``|log scale|``, see :class:`BoundedAffineCouplingTransform`
    :return: the flow
    """
    if features < 2:
        raise ValueError(f"A coupling flow needs at least 2 input features, got {features}.")
    mask = th.ones(features)
    mask[::2] = -1
    layers = []
    for _ in range(num_layers):

        def create_net(in_features: int, out_features: int) -> th.nn.Module:
            return ResidualNet(
                in_features, out_features, hidden_features=hidden_features, num_blocks=num_blocks_per_layer, activation=F.relu
            )

        layers.append(BoundedAffineCouplingTransform(mask.clone(), create_net, log_scale_bound=log_scale_bound))
        mask = -mask
    return Flow(CompositeTransform(layers), StandardNormal([features]))


def real_nvp_log_prob(flow: Flow, inputs: th.Tensor) -> th.Tensor:
    """
    ``flow.log_prob(inputs)`` of a flow made by :func:`build_real_nvp`, in fewer tensor operations.

    The same parameters and the same maths as nflows' modules (the affine couplings of
    :class:`BoundedAffineCouplingTransform`, their residual networks, the standard normal base), but
    the alternating masks are used as two halves of the input (the even and the odd coordinates), so
    that no layer gathers or scatters coordinates, and ``log scale`` enters the log-determinant
    directly, in about half the tensor operations (the docs' Method page has the measured saving).
    Gradients flow as through ``flow.log_prob``; the tests check both against nflows.

    :param flow: a flow of :func:`build_real_nvp` (affine couplings with alternating masks, the first
        layer's identity part the even coordinates; residual coupling networks without batch norm or dropout)
    :param inputs: (n, features) points
    :return: (n,) log-densities
    """
    halves = [inputs[:, 0::2], inputs[:, 1::2]]  # [the first layer's identity part, its transformed part]
    logabsdet = inputs.new_zeros(inputs.shape[0])
    for index, layer in enumerate(flow._transform._transforms):
        identity, transformed = halves[index % 2], halves[1 - index % 2]
        net = layer.transform_net
        hidden = net.initial_layer(identity)
        for block in net.blocks:
            hidden = hidden + block.linear_layers[1](F.relu(block.linear_layers[0](F.relu(hidden))))
        params = net.final_layer(hidden)
        if hasattr(layer, "log_scale_and_shift"):  # BoundedAffineCouplingTransform
            log_scale, shift = layer.log_scale_and_shift(params)
            scale = log_scale.exp()
        else:  # another affine coupling (nflows' own): its scale function
            scale, shift = layer._scale_and_shift(params)
            log_scale = scale.log()
        halves[1 - index % 2] = th.addcmul(shift, transformed, scale)
        logabsdet = logabsdet + log_scale.sum(dim=1)
    squares = halves[0].square().sum(dim=1) + halves[1].square().sum(dim=1)
    return -0.5 * squares - flow._distribution._log_z + logabsdet


class TaskFIFO:
    """
    ``B_l``: a first-in-first-out ring buffer of recently trained task features.

    :param capacity: number of task features kept
    :param feature_dim: dimension of one task feature
    """

    def __init__(self, capacity: int, feature_dim: int):
        if capacity < 1:
            raise ValueError(f"The task FIFO capacity must be >= 1, got {capacity}.")
        self.capacity = int(capacity)
        self.data = np.zeros((self.capacity, feature_dim), dtype=np.float32)
        self.pos = 0
        self.full = False

    def __len__(self) -> int:
        return self.capacity if self.full else self.pos

    def __getstate__(self) -> dict[str, Any]:
        """State for pickling: only the stored rows of ``data`` (all of them once the FIFO is full)."""
        state = self.__dict__.copy()
        state["data"] = self.data[: len(self)]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Restore a pickled FIFO, re-allocating its full capacity around the stored rows."""
        self.__dict__.update(state)
        rows = state["data"]
        if len(rows) < self.capacity:
            self.data = np.zeros((self.capacity, *rows.shape[1:]), dtype=rows.dtype)
            self.data[: len(rows)] = rows

    def push(self, features: np.ndarray) -> None:
        """Append task features (n, feature_dim); the oldest are overwritten when full."""
        features = np.asarray(features, dtype=np.float32)[-self.capacity :]
        n = len(features)
        idx = (self.pos + np.arange(n)) % self.capacity
        self.data[idx] = features
        if self.pos + n >= self.capacity:
            self.full = True
        self.pos = int((self.pos + n) % self.capacity)

    def sample(self, batch_size: int) -> np.ndarray:
        """Uniformly sample ``batch_size`` stored features (with replacement)."""
        if len(self) == 0:
            raise RuntimeError("The task FIFO is empty: push sampled tasks before training the density model.")
        return self.data[np.random.randint(0, len(self), size=batch_size)]


class TaskDensityModel:
    """
    Task probability density e(s, g) (paper App. A): RealNVP flow, running standardisation, FIFO.

    The model is plain Python (no ``nn.Module``) so that it pickles together with the replay
    buffer that owns it: ``save_replay_buffer`` / ``load_replay_buffer`` keep the flow weights,
    the optimizer state, the normaliser statistics and the FIFO (its stored rows; the capacity is
    re-allocated on load).

    :param feature_dim: dimension of a task feature ``[proj(achieved_goal(s)), proj(g)]``
    :param fifo_size: capacity of ``B_l``
    :param batch_size: flow training batch size (paper: 1024)
    :param learning_rate: Adam learning rate (paper: 1e-3)
    :param hidden_features: width of the coupling networks
    :param num_layers: number of coupling layers
    :param log_scale_bound: per-layer bound on ``|log scale|`` (see :class:`BoundedAffineCouplingTransform`)
    :param max_grad_norm: gradient clipping of the flow's parameters
    :param device: torch device of the flow
    """

    def __init__(
        self,
        feature_dim: int,
        fifo_size: int = 100_000,
        batch_size: int = 1024,
        learning_rate: float = 1e-3,
        hidden_features: int = 32,
        num_layers: int = 4,
        log_scale_bound: float = DEFAULT_LOG_SCALE_BOUND,
        max_grad_norm: float = 10.0,
        device: th.device | str = "cpu",
    ):
        self.feature_dim = int(feature_dim)
        self.batch_size = int(batch_size)
        self.max_grad_norm = float(max_grad_norm)
        self.device = th.device(device)
        #: the flow's architecture and learning rate (rebuilt from them when unpickled)
        self.flow_kwargs = {
            "hidden_features": int(hidden_features),
            "num_layers": int(num_layers),
            "log_scale_bound": float(log_scale_bound),
        }
        self.learning_rate = float(learning_rate)
        self.flow = build_real_nvp(self.feature_dim, **self.flow_kwargs).to(self.device)  # type: ignore[arg-type]
        self.optimizer = th.optim.Adam(self.flow.parameters(), lr=self.learning_rate)
        self.normalizer = RunningMeanStd(shape=(self.feature_dim,))
        self.fifo = TaskFIFO(fifo_size, self.feature_dim)
        #: number of successful optimisation steps
        self.n_updates = 0
        #: number of steps skipped because the loss or the gradient was not finite
        self.n_nonfinite_steps = 0
        #: number of pushed task rows dropped because they held a non-finite value
        self.n_nonfinite_rows = 0
        self.clip_obs = 10.0

    def to(self, device: th.device | str) -> TaskDensityModel:
        """
        Move the flow and its optimizer state to ``device`` (the replay buffer does so when its device changes).

        :param device: torch device
        :return: the model
        """
        self.device = th.device(device)
        self.flow.to(self.device)
        for state in self.optimizer.state.values():
            for key, value in state.items():
                if isinstance(value, th.Tensor):
                    state[key] = value.to(self.device)
        return self

    def __getstate__(self) -> dict[str, Any]:
        """
        State for pickling: the flow's and the optimizer's state dicts on the CPU (so that a buffer saved on a GPU
        loads on a machine without one), the rest as it is.

        :return: the state
        """
        state = dict(self.__dict__)
        flow, optimizer = state.pop("flow"), state.pop("optimizer")
        state["flow_state"] = {key: value.detach().cpu() for key, value in flow.state_dict().items()}
        optimizer_state = optimizer.state_dict()
        optimizer_state["state"] = {
            index: {key: value.cpu() if isinstance(value, th.Tensor) else value for key, value in entry.items()}
            for index, entry in optimizer_state["state"].items()
        }
        state["optimizer_state"] = optimizer_state
        state["device"] = "cpu"
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """
        Restore a pickled model on the CPU (the owning buffer moves it to its device).

        :param state: the pickled state
        """
        if "flow" in state:  # pickled before the state dicts were saved: read the flow's settings from the flow
            self.__dict__.update(state)
            transforms = list(self.flow._transform._transforms)
            self.flow_kwargs = {
                "hidden_features": int(transforms[0].transform_net.initial_layer.out_features),
                "num_layers": len(transforms),
                "log_scale_bound": float(transforms[0].log_scale_bound),
            }
            self.learning_rate = float(self.optimizer.param_groups[0]["lr"])
            return
        flow_state, optimizer_state = state.pop("flow_state"), state.pop("optimizer_state")
        self.__dict__.update(state)
        self.device = th.device("cpu")
        self.flow = build_real_nvp(self.feature_dim, **self.flow_kwargs)  # type: ignore[arg-type]
        self.flow.load_state_dict(flow_state)
        self.optimizer = th.optim.Adam(self.flow.parameters(), lr=self.learning_rate)
        self.optimizer.load_state_dict(optimizer_state)

    def push(self, features: np.ndarray) -> None:
        """
        Record trained tasks in ``B_l`` and update the running input statistics.

        Rows with a non-finite entry are not tasks the flow can learn: they are dropped (and
        counted in :attr:`n_nonfinite_rows`) so that they can poison neither the normaliser nor
        the FIFO.
        """
        features = np.asarray(features, dtype=np.float64)
        finite = np.isfinite(features).all(axis=1)
        if not finite.all():
            self.n_nonfinite_rows += int((~finite).sum())
            features = features[finite]
        if len(features) == 0:
            return
        self.normalizer.update(features)
        self.fifo.push(features)

    def _standardise(self, features: np.ndarray) -> th.Tensor:
        mean = self.normalizer.mean
        std = np.sqrt(self.normalizer.var + 1e-8)
        x = np.clip((np.asarray(features, dtype=np.float64) - mean) / std, -self.clip_obs, self.clip_obs)
        return th.as_tensor(x, dtype=th.float32, device=self.device)

    def train_step(self) -> float | None:
        """
        One maximum-likelihood step on a batch from ``B_l``.

        A non-finite loss or gradient never reaches the parameters: the step is skipped and
        counted in :attr:`n_nonfinite_steps`.

        :return: the negative log-likelihood of the batch, or None when the step was skipped
        """
        if len(self.fifo) == 0:
            return None
        x = self._standardise(self.fifo.sample(self.batch_size))
        loss = -real_nvp_log_prob(self.flow, x).mean()
        if not th.isfinite(loss):
            self.n_nonfinite_steps += 1
            return None
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = th.nn.utils.clip_grad_norm_(self.flow.parameters(), self.max_grad_norm)
        if not th.isfinite(grad_norm):
            self.optimizer.zero_grad(set_to_none=True)
            self.n_nonfinite_steps += 1
            return None
        self.optimizer.step()
        self.n_updates += 1
        return float(loss.item())

    @th.no_grad()
    def log_density(self, features: np.ndarray) -> np.ndarray:
        """
        Log task density of each feature row, in the standardised space.

        Standardisation only adds a constant to every log-density, so ratios e_i / e_j (all that
        the curriculum band uses) are those of the density in the original space.

        :param features: (n, feature_dim) task features
        :return: (n,) log e(s, g); may hold non-finite values, which callers must mask
        """
        return real_nvp_log_prob(self.flow, self._standardise(features)).cpu().numpy()


def task_features(achieved_goal: np.ndarray, goal: np.ndarray, indices: Sequence[int] | None = None) -> np.ndarray:
    """
    Task features ``[proj(achieved_goal(s)), proj(g)]`` for the density model.

    The replay buffer passes goal *features* (the goals themselves, flattened, for vector goals; see
    :meth:`sb3_ve.buffers.curriculum.TaskDensityCurriculum.goal_features`).

    :param achieved_goal: (..., goal_dim) achieved goal (features) of the state s
    :param goal: (..., goal_dim) goal (features) g
    :param indices: goal dimensions to keep (e.g. ``[0, 1]`` for the xy of a full-state goal);
        None keeps all
    :return: (..., 2 * len(indices)) float32 features
    """
    if indices is not None:
        achieved_goal = achieved_goal[..., indices]
        goal = goal[..., indices]
    return np.concatenate([achieved_goal, goal], axis=-1).astype(np.float32)
