"""
Pixel-based pushing (paper §5.1, the Sawyer push task) on gymnasium-robotics' Fetch arm.

The paper's visual pushing task (a Sawyer arm pushing a puck on a table, images as observations and
goals) is rebuilt here on the MuJoCo model of gymnasium-robotics' ``FetchPush-v4``, loaded as shipped
and edited before it is compiled (:mod:`sb3_ve.envs.pixel_push_scene`). Fetch rather than
Metaworld's Sawyer: the Fetch model ships with gymnasium-robotics, already a dependency, while
``metaworld`` pins an old mujoco (the Method page's departures from the paper say more).

Differences from the paper's Sawyer task:

* **arm**: the 7-DoF Fetch arm with its gripper pointing down and closed (``block_gripper=True``),
  moved through gymnasium-robotics' mocap weld (at most 5 cm per step), instead of the Sawyer;
* **2-D control**: the policy only moves the hand in the table plane, ``(dx, dy)``; a proportional
  controller on z holds the gripper at the puck's centre height (multiworld's Sawyer push also
  keeps the hand at a fixed height, by its own position controller);
* **camera**: a fixed, orthographic, straight top-down camera added above the workspace (robot at
  the top of the image), placed to cover this workspace (App. F.2 also uses a top-down view);
* **puck**: Fetch's 5 cm block is replaced by a cylinder of radius 4 cm (the paper's puck radius)
  and 5 cm height, the block's height, so that the fingertips, held at the puck's centre height,
  clear the table by about 6 mm.

The task is split by job: this module holds the env (resets, the hand controller, steps, rewards);
:mod:`sb3_ve.envs.pixel_push_scene` the MuJoCo model and what the images draw;
:mod:`sb3_ve.envs.pixel_push_goals` the paired goal states (sampling, checks, ``compute_reward``'s
inputs); :mod:`sb3_ve.envs.offscreen` the offscreen renderer and the headless OpenGL set-up (it sets
``MUJOCO_GL=egl`` on a headless Linux machine before mujoco is imported, and is imported first).
"""

from __future__ import annotations

# first: on headless Linux it sets MUJOCO_GL=egl before anything imports mujoco, which reads it once
from sb3_ve.envs.offscreen import OffscreenCamera, headless_gl_backend

# isort: split
from typing import Any, ClassVar, SupportsFloat

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils.ezpickle import EzPickle
from gymnasium_robotics.core import GoalEnv
from gymnasium_robotics.envs.fetch import MujocoFetchEnv
from gymnasium_robotics.envs.fetch.push import MODEL_XML_PATH

from sb3_ve.envs.pixel_push_goals import (
    as_goal_states,
    check_goal_state,
    goal_state_space,
    sample_hand_puck,
    success_info,
)
from sb3_ve.envs.pixel_push_scene import (
    CAMERA_NAME,
    CAMERA_VIEW,
    PUCK_HALF_HEIGHT,
    PUCK_RADIUS,
    WORKSPACE_CENTER,
    WORKSPACE_SIZE,
    build_push_scene,
    image_scene_option,
)

__all__ = [
    "CAMERA_VIEW",
    "GRIPPER_QUAT",
    "MAX_HAND_STEP",
    "PUCK_HALF_HEIGHT",
    "PUCK_PARKING",
    "PUCK_RADIUS",
    "WORKSPACE_CENTER",
    "WORKSPACE_SIZE",
    "FetchPixelPushEnv",
    "headless_gl_backend",
]

#: Fetch's mocap moves the hand by at most this much per step (``BaseFetchEnv._set_action``)
MAX_HAND_STEP = 0.05
#: where the puck waits while the arm is moved at reset: on the floor, beside the table, out of reach
PUCK_PARKING = (1.62, 1.35)
#: Fetch's fixed gripper orientation (``BaseFetchEnv._set_action``)
GRIPPER_QUAT = np.array([1.0, 0.0, 1.0, 0.0])


class FetchPixelPushEnv(MujocoFetchEnv, EzPickle):
    """
    Goal-conditioned pixel-based pushing with gymnasium-robotics' Fetch arm (paper §5.1, Sawyer push).

    The hand and a puck move in a 40 cm x 20 cm rectangle on the table in front of the robot
    (:attr:`workspace_low` to :attr:`workspace_high`: world y, across the robot, 40 cm; world x, the
    reach direction, 20 cm; centred on :data:`WORKSPACE_CENTER`). A task is to bring both the hand
    and the puck to goal positions, shown as a goal image.

    * **Action** (2-d, in [-1, 1]): the hand's displacement ``(dx, dy)`` in units of 5 cm, Fetch's
      mocap step. The hand target is clipped to the workspace. Internally it is Fetch's 4-d action
      ``[dx, dy, dz, 0]`` where ``dz = z_gain * (puck centre height - hand height) / 5 cm`` (clipped
      to [-1, 1]) holds the gripper at the puck's centre height; the gripper stays closed.
    * **Observation** (dict): ``observation``, the RGB image (``image_size``, ``image_size``, 3)
      uint8 of a fixed orthographic top-down camera over a :data:`CAMERA_VIEW` (60 cm) square centred
      on the workspace, showing the table, the blue puck and the hand (red fingers and a red disc);
      the arm's links above the fingers are hidden unless ``show_arm``
      (:mod:`~sb3_ve.envs.pixel_push_scene`). ``achieved_goal``, a copy of that image; ``desired_goal``,
      the image of the goal configuration, rendered at reset; ``achieved_goal_state`` and
      ``desired_goal_state``, the paired low-dimensional goals, float32 ``[hand_x, hand_y, puck_x,
      puck_y]`` (world xy, metres; the hand is the ``robot0:grip`` site between the fingertips).
    * **Resets**: the hand start, the puck start, the goal hand and the goal puck are uniform in the
      workspace; the puck is at least ``min_hand_puck_distance`` from the hand at the start, and the
      goal puck at least that far from the goal hand. The arm is moved to the start through the mocap
      while the puck waits out of reach (the puck is then placed at rest). The goal image is
      rendered by moving the arm to the goal hand the same way, placing the puck at the goal
      puck, rendering, and restoring the full simulation state (:meth:`render_goal_image`).
      ``reset(options={"start_state": s, "goal_state": g})`` sets either 4-d state instead of sampling it.
    * **Reward**: -1 per step until success, 0 at success (paper §3.1), from the vectorised
      :meth:`compute_reward` on the paired goal *states*: success is the hand **and** the puck each
      within ``distance_threshold`` (xy distance) of their goal positions. ``info`` has ``is_success``,
      ``hand_distance``, ``puck_distance``, ``hand_success`` and ``puck_success``. Episodes last 50
      steps (registered id ``sb3_ve/PixelPush-v0``); success does not end them unless
      ``terminate_on_success``.

    Replay buffers that relabel goals read :attr:`goal_image_keys` and :attr:`goal_state_keys`
    (``env.unwrapped.goal_state_keys``) and call :meth:`compute_reward` on the states: positions
    cannot be read from pixels, so :meth:`compute_reward` refuses images.

    :meth:`close` frees the renderer's OpenGL context (:class:`~sb3_ve.envs.offscreen.OffscreenCamera`).

    :param image_size: side of the square images, in pixels (the paper's 84; 32 or 48 for cheap runs)
    :param distance_threshold: success radius (metres, xy) for the hand and for the puck
    :param terminate_on_success: end the episode (``terminated=True``) on success
    :param z_gain: gain of the proportional height controller, the fraction of the height error
        corrected per step (1: the mocap target is the puck's centre height every step)
    :param min_hand_puck_distance: least xy distance (metres) between the hand and the puck at the
        start, and between the goal hand and the goal puck (puck radius 4 cm + gripper half width
        about 2.2 cm + margin)
    :param settle_steps: MuJoCo steps (of 2 ms) given the arm to reach a start or goal hand position
    :param show_arm: also draw the arm's links above the fingers in the images (they occlude the puck)
    :param render_mode: ``"rgb_array"`` (:meth:`render` returns the current observation image) or
        ``"human"`` (gymnasium's viewer)
    :param kwargs: passed to :class:`gymnasium_robotics.envs.fetch.MujocoFetchEnv` (``width`` and
        ``height`` of the human viewer, ``default_camera_config``, ...)
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 25}

    #: observation keys of the goal images (read by replay buffers through ``env.unwrapped``)
    goal_image_keys: ClassVar[tuple[str, str]] = ("achieved_goal", "desired_goal")
    #: observation keys of the paired low-dimensional goal states, ``compute_reward``'s inputs
    goal_state_keys: ClassVar[tuple[str, str]] = ("achieved_goal_state", "desired_goal_state")
    #: number of tries to draw non-overlapping hand and puck positions
    max_sampling_tries = 1000

    def __init__(
        self,
        image_size: int = 84,
        distance_threshold: float = 0.05,
        terminate_on_success: bool = False,
        z_gain: float = 1.0,
        min_hand_puck_distance: float = 0.08,
        settle_steps: int = 400,
        show_arm: bool = False,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        if not (isinstance(image_size, (int, np.integer)) and image_size >= 1):
            raise ValueError(f"image_size must be a positive integer, got {image_size}.")
        if not distance_threshold > 0:
            raise ValueError(f"distance_threshold must be positive, got {distance_threshold}.")
        if not 0 < z_gain <= 2:
            raise ValueError(f"z_gain must be in (0, 2] (larger gains oscillate), got {z_gain}.")
        if not 0 <= min_hand_puck_distance < min(WORKSPACE_SIZE):
            raise ValueError(f"min_hand_puck_distance must be in [0, {min(WORKSPACE_SIZE)}), got {min_hand_puck_distance}.")
        if not (isinstance(settle_steps, (int, np.integer)) and settle_steps >= 1):
            raise ValueError(f"settle_steps must be a positive integer, got {settle_steps}.")
        self.image_size = int(image_size)
        self.terminate_on_success = bool(terminate_on_success)
        self.z_gain = float(z_gain)
        self.min_hand_puck_distance = float(min_hand_puck_distance)
        self.settle_steps = int(settle_steps)
        self.show_arm = bool(show_arm)
        center, size = np.asarray(WORKSPACE_CENTER), np.asarray(WORKSPACE_SIZE)
        #: lower corner of the workspace (world x, y)
        self.workspace_low = center - size / 2
        #: upper corner of the workspace (world x, y)
        self.workspace_high = center + size / 2
        self._renderer: OffscreenCamera | None = None
        self._goal_image = np.zeros((self.image_size, self.image_size, 3), dtype=np.uint8)
        initial_qpos = {
            "robot0:slide0": 0.405,
            "robot0:slide1": 0.48,
            "robot0:slide2": 0.0,
            "object0:joint": [*PUCK_PARKING, PUCK_HALF_HEIGHT, 1.0, 0.0, 0.0, 0.0],
        }
        MujocoFetchEnv.__init__(
            self,
            model_path=MODEL_XML_PATH,
            has_object=True,
            block_gripper=True,
            n_substeps=20,
            gripper_extra_height=0.0,
            target_in_the_air=False,
            target_offset=0.0,
            obj_range=0.0,
            target_range=0.0,
            distance_threshold=float(distance_threshold),
            initial_qpos=initial_qpos,
            reward_type="sparse",
            render_mode=render_mode,
            **kwargs,
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        image_space = spaces.Box(0, 255, shape=(self.image_size, self.image_size, 3), dtype=np.uint8)
        state_space = goal_state_space(self.workspace_low, self.workspace_high, self._table_xy_range)
        image_keys, state_keys = ("observation", *self.goal_image_keys), self.goal_state_keys
        self.observation_space = spaces.Dict(
            {**dict.fromkeys(image_keys, image_space), **dict.fromkeys(state_keys, state_space)}
        )
        self.goal = np.zeros(4)
        EzPickle.__init__(
            self,
            image_size=image_size,
            distance_threshold=distance_threshold,
            terminate_on_success=terminate_on_success,
            z_gain=z_gain,
            min_hand_puck_distance=min_hand_puck_distance,
            settle_steps=settle_steps,
            show_arm=show_arm,
            render_mode=render_mode,
            **kwargs,
        )

    # ------------------------------------------------------------------ model
    def _initialize_simulation(self) -> None:
        """MujocoRobotEnv's set-up on the edited model (see ``MujocoRobotEnv._initialize_simulation``)."""
        scene = build_push_scene(self.fullpath, self.image_size, self.width, self.height)
        self.model, self._table_top, self._table_xy_range = scene
        self.data = self._mujoco.MjData(self.model)
        self._model_names = self._utils.MujocoModelNames(self.model)
        self._puck_qpos = self.model.jnt_qposadr[self.model.joint("object0:joint").id]
        self._puck_qvel = self.model.jnt_dofadr[self.model.joint("object0:joint").id]
        self._grip_site = self.model.site("robot0:grip").id
        self._gripper_body = self.model.body("robot0:gripper_link").id
        self._camera = self.model.camera(CAMERA_NAME).id
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        # self.initial_qpos: the dict given to Fetch here, the qpos array from here on (as in MujocoRobotEnv)
        self._env_setup(initial_qpos=self.initial_qpos)  # type: ignore[has-type]
        self.initial_time = self.data.time
        self.initial_qpos = np.copy(self.data.qpos)
        self.initial_qvel = np.copy(self.data.qvel)
        #: height (world z) at which the controller holds the hand: the puck's centre height
        self.hand_height = self._table_top + PUCK_HALF_HEIGHT
        scene_option = image_scene_option(self.show_arm)
        self._renderer = OffscreenCamera(self.model, self._camera, self.image_size, scene_option, "FetchPixelPushEnv")

    # ------------------------------------------------------------------ state
    @property
    def hand_xy(self) -> np.ndarray:
        """World xy of the hand (the ``robot0:grip`` site between the fingertips)."""
        return self.data.site_xpos[self._grip_site, :2].copy()

    @property
    def puck_xy(self) -> np.ndarray:
        """World xy of the puck's centre."""
        return self.data.qpos[self._puck_qpos : self._puck_qpos + 2].copy()

    @property
    def goal_state(self) -> np.ndarray:
        """The current goal, ``[hand_x, hand_y, puck_x, puck_y]``."""
        return self.goal.copy()

    def _state(self) -> np.ndarray:
        return np.concatenate([self.hand_xy, self.puck_xy])

    def _place_puck(self, xy: np.ndarray, on_table: bool = True) -> None:
        """Put the puck upright and at rest on its base at ``xy``, on the table (or the floor)."""
        z = (self._table_top if on_table else 0.0) + PUCK_HALF_HEIGHT
        self.data.qpos[self._puck_qpos : self._puck_qpos + 7] = [*xy, z, 1.0, 0.0, 0.0, 0.0]
        self.data.qvel[self._puck_qvel : self._puck_qvel + 6] = 0.0

    def _move_hand(self, xy: np.ndarray) -> None:
        """Move the hand to ``xy`` at the controller's height through the mocap, puck parked; end at rest."""
        self._place_puck(np.asarray(PUCK_PARKING), on_table=False)
        mujoco.mj_forward(self.model, self.data)
        target = np.array([*xy, self.hand_height])
        offset = self.data.xpos[self._gripper_body] - self.data.site_xpos[self._grip_site]
        self.data.mocap_pos[0] = target + offset
        self.data.mocap_quat[0] = GRIPPER_QUAT
        for _ in range(self.settle_steps // self.n_substeps):
            mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
            self._step_callback()
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _set_configuration(self, state: np.ndarray) -> None:
        """Hand at ``state[:2]`` (moved there), puck at rest at ``state[2:]``."""
        self._move_hand(state[:2])
        self._place_puck(state[2:])
        mujoco.mj_forward(self.model, self.data)

    def get_sim_state(self) -> np.ndarray:
        """The full simulation state (``mjSTATE_INTEGRATION``: time, qpos, qvel, act, mocap, warm start, controls, ...)."""
        state = np.empty(mujoco.mj_stateSize(self.model, self._state_spec))
        mujoco.mj_getState(self.model, self.data, state, self._state_spec)
        return state

    def set_sim_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_sim_state` (and recompute the derived quantities)."""
        mujoco.mj_setState(self.model, self.data, np.asarray(state, dtype=np.float64), self._state_spec)
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ images
    def render_image(self) -> np.ndarray:
        """Image (H, W, 3) uint8 of the current configuration from the top-down camera."""
        if self._renderer is None:
            raise RuntimeError("The env is closed.")
        return self._renderer.render(self.data)

    def render_goal_image(self, goal_state: np.ndarray) -> np.ndarray:
        """
        Image of a goal configuration; the simulation state is restored afterwards.

        The arm is moved to the goal hand through the mocap (puck parked out of reach), the puck is
        placed at the goal puck, the scene rendered, and the full state (qpos, qvel, mocap pose, act,
        time, warm start, ...) restored, so the episode goes on as if nothing had happened.

        :param goal_state: ``[hand_x, hand_y, puck_x, puck_y]``
        :return: image (H, W, 3) uint8
        """
        saved = self.get_sim_state()
        try:
            self._set_configuration(np.asarray(goal_state, dtype=np.float64))
            return self.render_image()
        finally:
            self.set_sim_state(saved)

    # ------------------------------------------------------------------ sampling
    def _start_or_goal(self, options: dict[str, Any], key: str) -> np.ndarray:
        """``options[key]`` checked, else a hand and puck drawn uniform in the workspace, apart."""
        low, high, apart = self.workspace_low, self.workspace_high, self.min_hand_puck_distance
        if key in options:
            return check_goal_state(options[key], key, low, high, apart)
        return sample_hand_puck(self.np_random, low, high, apart, self.max_sampling_tries)

    # ------------------------------------------------------------------ gymnasium API
    def _get_obs(self) -> dict[str, np.ndarray]:
        image = self.render_image()
        goal = self.goal if self.goal.shape == (4,) else np.zeros(4)  # BaseRobotEnv.__init__: goal not set yet
        return {
            "observation": image,
            "achieved_goal": image.copy(),
            "desired_goal": self._goal_image.copy(),
            "achieved_goal_state": self._state().astype(np.float32),
            "desired_goal_state": goal.astype(np.float32),
        }

    def _get_info(self, obs: dict[str, np.ndarray]) -> dict[str, Any]:
        # from the float32 states of the observation, as compute_reward sees them (same success at the boundary)
        achieved, desired = (obs[key] for key in self.goal_state_keys)
        return success_info(achieved, desired, self.distance_threshold)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """
        Draw the start and the goal, move the arm to the start, render the goal image.

        :param seed: seed of ``np_random``
        :param options: optional ``"start_state"`` and ``"goal_state"``, 4-d ``[hand_x, hand_y,
            puck_x, puck_y]`` in the workspace (hand and puck at least ``min_hand_puck_distance``
            apart), used instead of sampled ones
        :return: observation and info (as :meth:`step`'s)
        """
        GoalEnv.reset(self, seed=seed)  # seeding and observation-space checks (not Fetch's reset)
        options = options or {}
        start = self._start_or_goal(options, "start_state")
        goal = self._start_or_goal(options, "goal_state")
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = self.initial_time
        self.data.qpos[:] = self.initial_qpos
        self.data.qvel[:] = self.initial_qvel
        self._set_configuration(start)
        self.goal = goal
        self._goal_image = self.render_goal_image(goal)
        obs = self._get_obs()
        if self.render_mode == "human":
            self.render()
        return obs, self._get_info(obs)

    def _set_action(self, action: np.ndarray) -> None:
        """Map the 2-d hand action to Fetch's ``[dx, dy, dz, 0]`` (workspace clip, height controller) and apply it."""
        grip = self.data.site_xpos[self._grip_site]
        target_xy = np.clip(grip[:2] + MAX_HAND_STEP * action, self.workspace_low, self.workspace_high)
        dz = np.clip(self.z_gain * (self.hand_height - grip[2]) / MAX_HAND_STEP, -1.0, 1.0)
        fetch_action = np.array([*((target_xy - grip[:2]) / MAX_HAND_STEP), dz, 0.0])
        super()._set_action(fetch_action)

    def step(  # type: ignore[override]
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], SupportsFloat, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"Expected an action of shape {self.action_space.shape}, got {action.shape}.")
        self._set_action(np.clip(action, -1.0, 1.0))
        self._mujoco_step(action)
        self._step_callback()
        if self.render_mode == "human":
            self.render()
        obs = self._get_obs()
        info = self._get_info(obs)
        achieved, desired = obs["achieved_goal_state"], obs["desired_goal_state"]
        reward = float(self.compute_reward(achieved, desired, info))
        terminated = bool(self.compute_terminated(achieved, desired, info))
        truncated = bool(self.compute_truncated(achieved, desired, info))
        return obs, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """
        -1 unless both the hand and the puck are within ``distance_threshold`` (xy) of their goals, 0 then.

        :param achieved_goal: achieved goal states ``[hand_x, hand_y, puck_x, puck_y]``, shape (4,) or (n, 4)
        :param desired_goal: desired goal states, same shape
        :param info: ignored
        :return: rewards, shape () or (n,), float64
        :raises TypeError: for goal images (or anything whose last dimension is not 4)
        """
        achieved, desired = as_goal_states(achieved_goal, desired_goal)
        hand = np.linalg.norm(achieved[..., :2] - desired[..., :2], axis=-1) <= self.distance_threshold
        puck = np.linalg.norm(achieved[..., 2:] - desired[..., 2:], axis=-1) <= self.distance_threshold
        return (hand & puck).astype(np.float64) - 1.0

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool | np.ndarray:
        """
        Success ends the episode only with ``terminate_on_success`` (Fetch's envs never terminate).

        :param achieved_goal: achieved goal states, shape (4,) or (n, 4)
        :param desired_goal: desired goal states, same shape
        :param info: ignored
        :return: a bool, or a bool array of shape (n,) for batches
        """
        success = self.compute_reward(achieved_goal, desired_goal, info) == 0.0
        terminated = success & self.terminate_on_success
        return bool(terminated) if terminated.ndim == 0 else terminated

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool | np.ndarray:
        """
        Never: the time limit (50 steps for the registered id) truncates.

        :param achieved_goal: achieved goal states, shape (4,) or (n, 4)
        :param desired_goal: desired goal states, same shape
        :param info: ignored
        :return: False, or a False array of shape (n,) for batches
        """
        achieved, _ = as_goal_states(achieved_goal, desired_goal)
        return False if achieved.ndim == 1 else np.zeros(achieved.shape[0], dtype=bool)

    def _render_callback(self) -> None:
        """Show the goal puck position (Fetch's ``target0`` site) in gymnasium's human viewer."""
        site = self.model.site("target0").id
        offset = self.data.site_xpos[0] - self.model.site_pos[0]
        self.model.site_pos[site] = np.array([*self.goal[2:], self.hand_height]) - offset
        mujoco.mj_forward(self.model, self.data)

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """``"rgb_array"``: the current observation image (``image_size``); ``"human"``: gymnasium's viewer."""
        if self.render_mode == "rgb_array":
            return self.render_image()
        return super().render()

    def close(self) -> None:
        """Free the renderer's OpenGL context and close gymnasium's viewer (idempotent)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
