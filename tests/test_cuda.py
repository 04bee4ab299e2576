"""
device="cuda" end to end: the buffer's tensors, the density flow, the subgoal candidates,
VESAC learning, save/load on the GPU, and loading a GPU model and buffer onto the CPU.

Skipped without CUDA. ``SB3_VE_TEST_DEVICE=cpu`` runs the same tests on the CPU (``benchmarks/gpu.sh``'s
``DEVICE=cpu`` dry run uses it to check the tests themselves on a machine without a GPU).
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_ve  # noqa: F401  (registers the env ids)
from sb3_ve import VESAC, VirtualExperienceReplayBuffer
from sb3_ve.vesac.subgoal_sampling import sample_states

DEVICE = os.environ.get("SB3_VE_TEST_DEVICE", "cuda")
pytestmark = pytest.mark.skipif(
    DEVICE.startswith("cuda") and not th.cuda.is_available(), reason="needs CUDA (or SB3_VE_TEST_DEVICE=cpu)"
)
STEPS = 40  # episode length


def _env() -> gym.Env:
    return gym.make("sb3_ve/PointMaze-U-v0", max_episode_steps=STEPS)


def _device_type(tensor: th.Tensor) -> str:
    return tensor.device.type


@pytest.fixture(scope="module")
def model() -> VESAC:
    """A tiny VESAC trained 400 steps on the device (density warm-up done, gradient steps taken)."""
    th.set_num_threads(1)
    model = VESAC(
        "MultiInputPolicy",
        _env(),
        replay_buffer_class=VirtualExperienceReplayBuffer,
        replay_buffer_kwargs=dict(n_candidates=8, density_batch_size=64, density_warmup_updates=2),
        batch_size=32,
        learning_starts=100,
        buffer_size=2_000,
        policy_kwargs=dict(net_arch=[32, 32], subgoal_net_arch=[32, 32]),
        n_subgoal_samples=2,
        device=DEVICE,
        seed=0,
    )
    model.learn(400)
    return model


def test_policy_and_buffer_tensors_on_the_device(model):
    """The networks, the sampled batch and the sampled states (subgoal candidates) live on the device."""
    device = th.device(DEVICE).type
    assert model.device.type == device
    assert {p.device.type for p in model.policy.parameters()} == {device}
    assert {p.device.type for p in model.subgoal_net.parameters()} == {device}
    batch = model.replay_buffer.sample(16)
    assert {_device_type(value) for value in batch.observations.values()} == {device}
    assert _device_type(batch.actions) == _device_type(batch.rewards) == device
    states = sample_states(model.replay_buffer, 8)
    assert {_device_type(value) for value in states.values()} == {device}


def test_density_flow_on_the_buffer_device(model):
    """The task-density flow trained during learn, scores tasks, and sits on the buffer's device."""
    buffer = model.replay_buffer
    assert buffer.density.n_updates >= 2 and buffer.density_ready
    assert {p.device.type for p in buffer.density.flow.parameters()} == {buffer.device.type}
    features = buffer.curriculum.task_features(np.zeros((5, 2)), np.ones((5, 2)))
    log_e = buffer.density.log_density(features)
    assert log_e.shape == (5,) and np.isfinite(log_e).all()


def test_subgoal_candidates_and_gradient_steps_on_the_device(model):
    """pi^h plans on the device, the candidate states are on it, and gradient steps run there."""
    device = th.device(DEVICE).type
    candidates = model.planner.buffer_states(model.replay_buffer, 12, None)
    assert candidates.shape[0] == 12 and _device_type(candidates) == device
    obs = _env().reset(seed=0)[0]
    obs_tensor, _ = model.policy.obs_to_tensor(obs)
    mean, log_std = model.policy.plan(obs_tensor)
    assert _device_type(mean) == _device_type(log_std) == device and th.isfinite(mean).all()
    before = model._n_updates
    model.train(gradient_steps=2, batch_size=32)
    assert model._n_updates == before + 2


def test_save_load_on_the_device_and_onto_the_cpu(model, tmp_path):
    """Model and buffer saved from the device load back on it and onto the CPU, with the same actions."""
    path = tmp_path / "vesac.zip"
    model.save(path)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    obs = _env().reset(seed=1)[0]
    action, _ = model.predict(obs, deterministic=True)
    same = VESAC.load(path, env=_env(), device=DEVICE)
    assert {p.device.type for p in same.subgoal_net.parameters()} == {th.device(DEVICE).type}
    np.testing.assert_allclose(same.predict(obs, deterministic=True)[0], action, atol=1e-6)
    cpu = VESAC.load(path, env=_env(), device="cpu")
    assert {p.device.type for p in cpu.policy.parameters()} == {"cpu"}
    assert {p.device.type for p in cpu.subgoal_net.parameters()} == {"cpu"}
    np.testing.assert_allclose(cpu.predict(obs, deterministic=True)[0], action, atol=1e-5)
    cpu.load_replay_buffer(tmp_path / "buffer.pkl")
    assert cpu.replay_buffer.size() == model.replay_buffer.size()
    batch = cpu.replay_buffer.sample(8)
    assert {_device_type(value) for value in batch.observations.values()} == {"cpu"}
    assert {p.device.type for p in cpu.replay_buffer.density.flow.parameters()} == {"cpu"}
    cpu.learn(50, reset_num_timesteps=False)  # training goes on on the CPU with the GPU's buffer
    assert cpu.num_timesteps == model.num_timesteps + 50
