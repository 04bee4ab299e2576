"""Pixel-based pushing (the paper's Sawyer push task) on gymnasium-robotics' Fetch arm: FetchPixelPushEnv."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import NO_OFFSCREEN_GL, can_render
from gymnasium.utils.env_checker import check_env as gym_check_env

from sb3_ve.envs import FetchPixelPushEnv
from sb3_ve.envs.pixel_push import CAMERA_VIEW, PUCK_HALF_HEIGHT, WORKSPACE_CENTER

PUSH_ID = "sb3_ve/PixelPush-v0"


pytestmark = pytest.mark.skipif(not can_render(), reason=NO_OFFSCREEN_GL)


@pytest.fixture(scope="module")
def env():
    """One 48-pixel env for the module (each test resets it)."""
    env = FetchPixelPushEnv(image_size=48)
    yield env
    env.close()


def pixel_of(xy: np.ndarray, image_size: int) -> np.ndarray:
    """(row, column) of world ``xy`` in the top-down image: rows go along +x (robot at the top), columns along +y."""
    corner = np.asarray(WORKSPACE_CENTER) - CAMERA_VIEW / 2
    return (np.asarray(xy) - corner) / CAMERA_VIEW * image_size - 0.5


def blob_centre(image: np.ndarray, colour: str) -> np.ndarray:
    """(row, column) centroid of the blue (puck) or red (hand) pixels."""
    r, g, b = (image[..., i].astype(int) for i in range(3))
    mask = (b > 150) & (r < 110) if colour == "blue" else (r > 150) & (g < 110) & (b < 110)
    assert mask.sum() > 0, f"no {colour} pixels"
    return np.argwhere(mask).mean(axis=0)


def tilt_degrees(env: FetchPixelPushEnv) -> float:
    """Angle between the puck's axis and the vertical."""
    adr = env.model.jnt_qposadr[env.model.joint("object0:joint").id]
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, env.data.qpos[adr + 3 : adr + 7])
    return float(np.degrees(np.arccos(np.clip(rotation[8], -1.0, 1.0))))


def test_registered_id_spaces_and_keys():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        made = gym.make(PUSH_ID)
    try:
        assert made.spec.max_episode_steps == 50
        assert made.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        space = made.observation_space
        keys = {"observation", "achieved_goal", "desired_goal", "achieved_goal_state", "desired_goal_state"}
        assert set(space.spaces) == keys
        for key in ("observation", "achieved_goal", "desired_goal"):
            assert space[key].shape == (84, 84, 3) and space[key].dtype == np.uint8
        for key in ("achieved_goal_state", "desired_goal_state"):
            assert space[key].shape == (4,) and space[key].dtype == np.float32
        assert made.unwrapped.goal_state_keys == ("achieved_goal_state", "desired_goal_state")
        assert made.unwrapped.goal_image_keys == ("achieved_goal", "desired_goal")
        obs, info = made.reset(seed=0)
        assert space.contains(obs)
        # GoalMethodsWrapper outermost: compute_reward on the made env
        reward = made.compute_reward(obs["achieved_goal_state"], obs["desired_goal_state"], info)
        assert reward == (0.0 if info["is_success"] else -1.0)
    finally:
        made.close()


def test_images_render_the_configuration(env):
    obs, _ = env.reset(seed=1)
    image, goal_image = obs["observation"], obs["desired_goal"]
    assert image.shape == goal_image.shape == (48, 48, 3) and image.dtype == goal_image.dtype == np.uint8
    assert image.std() > 10  # not constant
    assert not np.array_equal(image, goal_image)
    np.testing.assert_array_equal(obs["achieved_goal"], image)
    assert not np.shares_memory(obs["achieved_goal"], image)
    # the puck (blue) and the hand (red) are where the paired states say, in both images
    for picture, state in ((image, obs["achieved_goal_state"]), (goal_image, obs["desired_goal_state"])):
        np.testing.assert_allclose(blob_centre(picture, "red"), pixel_of(state[:2], 48), atol=1.5)
        np.testing.assert_allclose(blob_centre(picture, "blue"), pixel_of(state[2:], 48), atol=1.5)
    np.testing.assert_array_equal(obs["desired_goal_state"], env.goal_state.astype(np.float32))


def test_goal_image_render_restores_the_state(env):
    env.reset(seed=2)
    before = env.get_sim_state()
    env.render_goal_image(env.goal_state)
    np.testing.assert_array_equal(env.get_sim_state(), before)

    # stepping after a reset (which renders the goal) == stepping after a reset without the goal render
    actions = np.random.default_rng(0).uniform(-1, 1, (10, 2)).astype(np.float32)
    reference = FetchPixelPushEnv(image_size=16)
    reference.render_goal_image = lambda goal_state: np.zeros((16, 16, 3), dtype=np.uint8)  # no goal render
    try:
        env.reset(seed=3)
        reference.reset(seed=3)
        np.testing.assert_array_equal(env.get_sim_state(), reference.get_sim_state())
        for action in actions:
            obs, *_ = env.step(action)
            ref_obs, *_ = reference.step(action)
            np.testing.assert_array_equal(obs["achieved_goal_state"], ref_obs["achieved_goal_state"])
        np.testing.assert_array_equal(env.get_sim_state(), reference.get_sim_state())
    finally:
        reference.close()


def test_hand_moves_in_the_plane_at_a_fixed_height(env):
    env.reset(seed=0, options={"start_state": [1.22, 0.60, 1.38, 0.92]})
    start = env.hand_xy
    heights = []
    for action in ([1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0], [-1.0, -1.0]):
        previous = env.hand_xy
        obs, *_ = env.step(np.array(action, dtype=np.float32))
        moved = env.hand_xy - previous
        heights.append(env.data.site_xpos[env._grip_site, 2])
        assert np.sign(moved[np.flatnonzero(action)]).tolist() == np.sign(action)[np.flatnonzero(action)].tolist()
        assert np.linalg.norm(moved) <= 0.05 * np.sqrt(2) + 1e-3
        np.testing.assert_allclose(obs["achieved_goal_state"][:2], env.hand_xy, atol=1e-6)
    assert np.linalg.norm(env.hand_xy - start) > 0.02
    np.testing.assert_allclose(heights, env.hand_height, atol=0.006)  # the puck's centre height
    assert env.hand_height == pytest.approx(env._table_top + PUCK_HALF_HEIGHT)
    # the hand target is clipped to the workspace
    for _ in range(8):
        env.step(np.array([-1.0, -1.0], dtype=np.float32))
    assert np.all(env.hand_xy >= env.workspace_low - 0.003)


def test_pushing_moves_the_puck_which_slides_upright(env):
    env.reset(seed=0, options={"start_state": [1.21, 0.75, 1.30, 0.75]})
    puck_start = env.puck_xy
    tilts = []
    for _ in range(6):
        obs, *_ = env.step(np.array([1.0, 0.0], dtype=np.float32))
        tilts.append(tilt_degrees(env))
    assert env.puck_xy[0] - puck_start[0] > 0.05  # pushed along +x
    assert abs(env.puck_xy[1] - puck_start[1]) < 0.02
    np.testing.assert_allclose(obs["achieved_goal_state"][2:], env.puck_xy, atol=1e-6)
    assert max(tilts) < 10.0  # slides, does not tip over
    for _ in range(10):
        env.step(np.array([-1.0, 0.0], dtype=np.float32))  # back off: the puck comes to rest, upright, on the table
    assert tilt_degrees(env) < 1.0
    puck_z = env.data.qpos[env.model.jnt_qposadr[env.model.joint("object0:joint").id] + 2]
    assert puck_z == pytest.approx(env.hand_height, abs=0.002)


def test_compute_reward_on_paired_states(env):
    goal = np.array([1.30, 0.70, 1.25, 0.85])
    offsets = {
        "both within": ([0.03, 0.0], [0.0, -0.04]),
        "hand off": ([0.06, 0.0], [0.0, 0.0]),
        "puck off": ([0.0, 0.0], [0.04, 0.04]),
        "both off": ([0.0, -0.07], [0.1, 0.0]),
    }
    achieved = np.stack([goal + np.concatenate(offset) for offset in offsets.values()])
    desired = np.tile(goal, (len(offsets), 1))
    rewards = env.compute_reward(achieved, desired, [{}] * len(offsets))
    np.testing.assert_array_equal(rewards, [0.0, -1.0, -1.0, -1.0])
    assert rewards.shape == (4,)
    assert env.compute_reward(achieved[0], desired[0], {}) == 0.0
    assert env.compute_reward(achieved.astype(np.float32), desired.astype(np.float32), None).shape == (4,)
    terminated = env.compute_terminated(achieved, desired, {})
    np.testing.assert_array_equal(terminated, [False] * 4)  # Fetch's convention: success does not terminate
    np.testing.assert_array_equal(env.compute_truncated(achieved, desired, {}), [False] * 4)
    assert env.compute_terminated(achieved[0], desired[0], {}) is False


def test_compute_reward_refuses_images(env):
    obs, info = env.reset(seed=0)
    with pytest.raises(TypeError, match=r"paired goal states.*achieved_goal_state.*pixels"):
        env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    batch = np.stack([obs["achieved_goal"]] * 3)
    with pytest.raises(TypeError, match="cannot be read from pixels"):
        env.compute_reward(batch, batch, [info] * 3)
    with pytest.raises(TypeError):
        env.compute_reward(np.zeros((5, 3)), np.zeros((5, 3)), {})


def test_step_reward_info_and_success(env):
    obs, info = env.reset(seed=4)
    assert set(info) == {"is_success", "hand_distance", "puck_distance", "hand_success", "puck_success"}
    rng = np.random.default_rng(1)
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        assert reward == env.compute_reward(obs["achieved_goal_state"], obs["desired_goal_state"], info)
        assert info["is_success"] == (reward == 0.0) == (info["hand_success"] and info["puck_success"])
        assert info["hand_distance"] == pytest.approx(np.linalg.norm(obs["achieved_goal_state"][:2] - env.goal[:2]), abs=1e-6)
        assert info["puck_distance"] == pytest.approx(np.linalg.norm(obs["achieved_goal_state"][2:] - env.goal[2:]), abs=1e-6)
        assert not terminated and not truncated
    # start at the goal: success, reward 0, no termination by default
    state = [1.25, 0.65, 1.32, 0.80]
    obs, info = env.reset(seed=0, options={"start_state": state, "goal_state": state})
    assert info["is_success"]
    obs, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert reward == 0.0 and info["is_success"] and not terminated
    with pytest.raises(ValueError, match="min_hand_puck_distance"):
        env.reset(options={"goal_state": [1.25, 0.65, 1.26, 0.66]})
    with pytest.raises(ValueError, match="outside the workspace"):
        env.reset(options={"start_state": [1.0, 0.65, 1.3, 0.8]})


def test_terminate_on_success_and_rgb_array_render():
    env = FetchPixelPushEnv(image_size=32, terminate_on_success=True, render_mode="rgb_array")
    try:
        state = [1.25, 0.65, 1.32, 0.80]
        env.reset(seed=0, options={"start_state": state, "goal_state": state})
        obs, reward, terminated, _, _ = env.step(np.zeros(2, dtype=np.float32))
        assert reward == 0.0 and terminated
        np.testing.assert_array_equal(env.render(), obs["observation"])
        assert obs["observation"].shape == (32, 32, 3)
    finally:
        env.close()


def test_image_size_32_passes_gymnasium_check_env():
    env = FetchPixelPushEnv(image_size=32)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no warning either (bounded spaces, right dtypes, determinism)
            gym_check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_closes_cleanly_without_errors_at_exit():
    """Closed twice, and left unclosed, in a fresh interpreter that imported mujoco first (no MUJOCO_GL)."""
    script = (
        "import gymnasium_robotics, numpy as np\n"  # mujoco first: sb3_ve cannot select EGL by MUJOCO_GL
        "from sb3_ve.envs import FetchPixelPushEnv\n"
        "env = FetchPixelPushEnv(image_size=16)\n"
        "env.reset(seed=0); env.step(np.zeros(2, dtype=np.float32))\n"
        "env.close(); env.close()\n"
        "try:\n"
        "    env.render_image()\n"
        "except RuntimeError:\n"
        "    pass\n"
        "else:\n"
        "    raise SystemExit('rendered after close')\n"
        "unclosed = FetchPixelPushEnv(image_size=16)\n"
        "unclosed.reset(seed=0)\n"
        "print('done')\n"
    )
    environ = {key: value for key, value in os.environ.items() if key not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=environ, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("done")
    for word in ("EGLError", "Traceback", "Exception ignored"):  # (GLFW's "no DISPLAY" warnings are mujoco's)
        assert word not in result.stderr, result.stderr


def test_vesac_trains_on_pixels_with_rewards_from_the_paired_states():
    """VESAC trains a few hundred steps on 32-pixel PixelPush; every relabeled reward equals compute_reward on the states."""
    from sb3_ve import VESAC
    from sb3_ve.vesac.extractors import ImageGoalExtractor

    train_env = gym.make(PUSH_ID, image_size=32)
    model = VESAC(
        "MultiInputPolicy",
        train_env,
        batch_size=16,
        learning_starts=110,
        buffer_size=1_000,
        n_subgoal_samples=2,
        seed=0,
        policy_kwargs=dict(net_arch=[32, 32], subgoal_net_arch=[32, 32]),
        replay_buffer_kwargs=dict(n_candidates=8, density_batch_size=32, density_warmup_updates=2, density_train_freq=1),
    )
    model.learn(300)
    assert isinstance(model.policy.task_extractor, ImageGoalExtractor)
    assert model._n_updates > 0
    data = model.replay_buffer.sample(128)
    obs, next_obs = data.observations, data.next_observations
    assert obs["observation"].shape == (128, 3, 32, 32)  # channel-first after SB3's VecTransposeImage
    expected = train_env.unwrapped.compute_reward(
        next_obs["achieved_goal_state"].numpy(), obs["desired_goal_state"].numpy(), [{}] * 128
    )
    np.testing.assert_array_equal(data.rewards.numpy()[:, 0], expected)
    # a relabeled row's goal image is the achieved image of the step whose achieved state is its goal state
    buffer = model.replay_buffer
    stored_states = buffer.next_observations["achieved_goal_state"][: buffer.pos, 0]
    stored_images = buffer.next_observations["achieved_goal"][: buffer.pos, 0]
    states, images = obs["desired_goal_state"].numpy(), obs["desired_goal"].numpy()
    for row in range(128 - int(buffer.her_ratio * 128), 128):  # rows after the real ones are relabeled
        match = np.flatnonzero((stored_states == states[row]).all(axis=1))
        assert len(match) > 0
        np.testing.assert_array_equal(images[row], stored_images[match[0]])
    train_env.close()
