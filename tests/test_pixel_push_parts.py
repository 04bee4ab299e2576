"""The parts of the pixel pushing task on their own: the paired goal states, the scene and the offscreen camera."""

from __future__ import annotations

import os

import mujoco
import numpy as np
import pytest
from conftest import NO_OFFSCREEN_GL, can_render
from gymnasium_robotics.envs import robot_env
from gymnasium_robotics.envs.fetch.push import MODEL_XML_PATH

from sb3_ve.envs.offscreen import OffscreenCamera
from sb3_ve.envs.pixel_push_goals import (
    as_goal_states,
    check_goal_state,
    goal_state_space,
    sample_hand_puck,
    success_info,
)
from sb3_ve.envs.pixel_push_scene import CAMERA_NAME, PUCK_RADIUS, WORKSPACE_CENTER, build_push_scene, image_scene_option

LOW, HIGH = np.array([1.2, 0.55]), np.array([1.4, 0.95])


def test_sample_hand_puck_draws_apart_pairs_in_the_workspace_in_rng_order():
    rng = np.random.default_rng(3)
    pairs = np.array([sample_hand_puck(rng, LOW, HIGH, 0.08, 1000) for _ in range(200)])
    xy = pairs.reshape(-1, 2, 2)
    assert np.all(xy >= LOW) and np.all(xy <= HIGH)
    assert np.all(np.linalg.norm(xy[:, 0] - xy[:, 1], axis=-1) >= 0.08)
    # rejection sampling: the first draw far enough apart, the hand before the puck
    reference = np.random.default_rng(3)
    while True:
        hand, puck = reference.uniform(LOW, HIGH, size=(2, 2))
        if np.linalg.norm(hand - puck) >= 0.08:
            break
    np.testing.assert_array_equal(pairs[0], np.concatenate([hand, puck]))


def test_sample_hand_puck_gives_up_after_max_tries():
    with pytest.raises(RuntimeError, match="in 5 tries"):
        sample_hand_puck(np.random.default_rng(0), LOW, HIGH, 1.0, 5)  # farther than the workspace's diagonal


def test_check_goal_state_names_what_is_wrong():
    state = check_goal_state([1.25, 0.6, 1.35, 0.9], "goal_state", LOW, HIGH, 0.08)
    assert state.dtype == np.float64
    with pytest.raises(ValueError, match=r"goal_state must be \[hand_x, hand_y, puck_x, puck_y\]"):
        check_goal_state([1.25, 0.6], "goal_state", LOW, HIGH, 0.08)
    with pytest.raises(ValueError, match=r"start_state .* outside the workspace"):
        check_goal_state([1.25, 0.6, 1.5, 0.9], "start_state", LOW, HIGH, 0.08)
    with pytest.raises(ValueError, match=r"closer than min_hand_puck_distance=0\.08"):
        check_goal_state([1.25, 0.6, 1.27, 0.62], "start_state", LOW, HIGH, 0.08)


def test_as_goal_states_accepts_states_and_refuses_images():
    achieved, desired = as_goal_states(np.zeros((3, 4), dtype=np.float32), np.ones(4, dtype=np.float32))
    assert achieved.dtype == desired.dtype == np.float64 and achieved.shape == (3, 4)
    for bad in (np.zeros((8, 8, 3), dtype=np.uint8), np.float64(1.0), np.zeros(3)):
        with pytest.raises(TypeError, match="goal_state_keys"):
            as_goal_states(bad, np.zeros(4))


def test_success_info_needs_the_hand_and_the_puck_within_the_radius():
    desired = np.array([1.3, 0.7, 1.3, 0.8], dtype=np.float32)
    info = success_info(desired + np.array([0.03, 0.04, 0, 0], dtype=np.float32), desired, 0.05)
    assert info["hand_distance"] == pytest.approx(0.05, abs=1e-6) and info["puck_distance"] == 0.0
    assert info["puck_success"]
    info = success_info(desired + np.array([0.0, 0.0, 0.06, 0.0], dtype=np.float32), desired, 0.05)
    assert info["hand_success"] and not info["puck_success"] and not info["is_success"]
    assert success_info(desired, desired, 0.05)["is_success"]


def test_goal_state_space_bounds_the_hand_by_the_workspace_and_the_puck_by_the_table():
    table = (np.array([1.0, 0.4]), np.array([1.6, 1.1]))
    space = goal_state_space(LOW, HIGH, table)
    np.testing.assert_allclose(space.low, [1.19, 0.54, 1.0, 0.4], rtol=1e-6)
    np.testing.assert_allclose(space.high, [1.41, 0.96, 1.6, 1.1], rtol=1e-6)
    assert space.dtype == np.float32


@pytest.mark.skipif(not can_render(), reason=NO_OFFSCREEN_GL)
def test_scene_and_camera_show_the_puck_and_close():
    push_xml = os.path.join(os.path.dirname(robot_env.__file__), "assets", MODEL_XML_PATH)  # as MujocoRobotEnv
    scene = build_push_scene(push_xml, 32, 16, 16)
    model = scene.model
    assert model.geom("object0").type == mujoco.mjtGeom.mjGEOM_CYLINDER
    assert model.geom("object0").size[0] == PUCK_RADIUS
    assert model.vis.global_.offwidth == 32 and model.vis.quality.offsamples == 0
    table_low, table_high = scene.table_xy_range
    assert np.all(table_low < WORKSPACE_CENTER) and np.all(WORKSPACE_CENTER < table_high)
    data = mujoco.MjData(model)
    puck = model.jnt_qposadr[model.joint("object0:joint").id]
    data.qpos[puck : puck + 3] = [*WORKSPACE_CENTER, scene.table_top + 0.025]
    mujoco.mj_forward(model, data)
    camera = OffscreenCamera(model, model.camera(CAMERA_NAME).id, 32, image_scene_option(False), "test")
    image = camera.render(data)
    assert image.shape == (32, 32, 3) and image.dtype == np.uint8
    centre = image[15:17, 15:17].reshape(-1, 3).astype(int)  # the puck, blue, at the workspace's centre
    assert np.all(centre[:, 2] > centre[:, 0] + 50)
    camera.close()
    camera.close()
    assert camera.closed
    with pytest.raises(RuntimeError, match="closed"):
        camera.render(data)
