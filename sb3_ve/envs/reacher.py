"""
Reacher (paper App. F.1): a 7-DoF torque-controlled arm reaching random 3-D targets.

Built on the MuJoCo model of gymnasium's ``Pusher-v5`` (``gymnasium/envs/mujoco/assets/pusher_v5.xml``,
loaded as shipped, not copied): a 7-DoF arm without gravity above a table, with motor actuators
(torques in [-2, 2]). Pusher's object and goal bodies are taken out of the task when the env is built:
the object's geom collides with nothing and is invisible, and the goal body is turned into a
collision-free sphere of radius ``distance_threshold`` drawn at the target.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.utils.ezpickle import EzPickle
from gymnasium_robotics.core import GoalEnv

#: Pusher's arm joints, in qpos/qvel order
ARM_JOINTS = (
    "r_shoulder_pan_joint",
    "r_shoulder_lift_joint",
    "r_upper_arm_roll_joint",
    "r_elbow_flex_joint",
    "r_forearm_roll_joint",
    "r_wrist_flex_joint",
    "r_wrist_roll_joint",
)
DEFAULT_CAMERA_CONFIG = {"trackbodyid": -1, "distance": 4.0}


class Reacher7DoFEnv(MujocoEnv, GoalEnv, EzPickle):
    """
    Goal-conditioned 7-DoF reacher on gymnasium's Pusher arm (paper App. F.1).

    * **Observation** (17-d, float64): the 7 arm joint positions, the 7 joint velocities and the
      fingertip position. The *fingertip* is the centre of Pusher's ``tips_arm`` body (``data.xipos``:
      the midpoint of its two fingertip spheres, 0.1 in front of the wrist; Pusher's own observation
      reports that body's frame origin, the wrist, instead).
    * **Goals** (3-d): ``achieved_goal`` is the fingertip position, ``desired_goal`` the target.
    * **Action** (7-d): joint torques in [-2, 2] (Pusher's actuators), applied for ``frame_skip`` = 5
      MuJoCo steps of 0.01 s.
    * **Resets**: a random start and a random target every episode. The start is a joint configuration
      drawn uniformly within the joint limits, at rest; the target is the fingertip position of
      another such configuration (``target_qpos``), so every target is reachable. Configurations that
      touch the table are redrawn, and so are targets within ``distance_threshold`` of the start.
    * **Reward**: -1 per step until the goal, 0 when the fingertip is within ``distance_threshold``
      (default 0.05, i.e. 5 cm, as Fetch) of the target (paper §3.1), from a vectorised
      :meth:`compute_reward`; ``info["is_success"]`` tells the same. Episodes last 100 steps
      (registered id ``sb3_ve/Reacher7DoF-v0``).

    :param distance_threshold: success radius around the target (metres)
    :param terminate_on_success: end the episode (``terminated=True``) when the target is reached
    :param frame_skip: MuJoCo steps per env step
    :param render_mode: gymnasium render mode
    :param kwargs: passed to :class:`gymnasium.envs.mujoco.mujoco_env.MujocoEnv` (``width``, ``height``, ``camera_id``, ...)
    """

    metadata: dict[str, Any] = {  # noqa: RUF012  (gymnasium's Env.metadata is an instance-overridable attribute)
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
        "render_fps": 20,
    }

    #: number of tries to draw a configuration that does not touch the table
    max_sampling_tries = 1000

    def __init__(
        self,
        distance_threshold: float = 0.05,
        terminate_on_success: bool = False,
        frame_skip: int = 5,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        if not distance_threshold > 0:
            raise ValueError(f"distance_threshold must be positive, got {distance_threshold}.")
        if not (isinstance(frame_skip, (int, np.integer)) and frame_skip >= 1):
            raise ValueError(f"frame_skip must be a positive integer, got {frame_skip}.")
        self.distance_threshold = float(distance_threshold)
        self.terminate_on_success = bool(terminate_on_success)
        self.metadata = {**self.metadata, "render_fps": int(np.round(1.0 / (0.01 * frame_skip)))}
        MujocoEnv.__init__(
            self,
            "pusher_v5.xml",
            frame_skip,
            observation_space=None,
            default_camera_config=kwargs.pop("default_camera_config", DEFAULT_CAMERA_CONFIG),
            render_mode=render_mode,
            **kwargs,
        )
        model = self.model
        self._arm_qpos = np.array([model.jnt_qposadr[model.joint(name).id] for name in ARM_JOINTS])
        self._arm_qvel = np.array([model.jnt_dofadr[model.joint(name).id] for name in ARM_JOINTS])
        self._arm_range = model.jnt_range[[model.joint(name).id for name in ARM_JOINTS]].copy()
        self._tip_id = model.body("tips_arm").id
        # take Pusher's object and goal out of the task: no contacts, object hidden, goal = target marker
        object_geoms = np.flatnonzero(model.geom_bodyid == model.body("object").id)
        goal_geoms = np.flatnonzero(model.geom_bodyid == model.body("goal").id)
        model.geom_contype[object_geoms] = model.geom_conaffinity[object_geoms] = 0
        model.geom_rgba[object_geoms, 3] = 0.0
        model.geom_contype[goal_geoms] = model.geom_conaffinity[goal_geoms] = 0
        model.geom_type[goal_geoms] = mujoco.mjtGeom.mjGEOM_SPHERE
        model.geom_size[goal_geoms] = [self.distance_threshold, 0.0, 0.0]
        model.geom_rbound[goal_geoms] = self.distance_threshold
        model.geom_rgba[goal_geoms] = [1.0, 0.0, 0.0, 0.5]
        self._goal_body = model.body("goal").id  # a child of the world, its slide joints stay at 0

        goal_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float64)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-np.inf, np.inf, shape=(17,), dtype=np.float64),
                "achieved_goal": goal_space,
                "desired_goal": goal_space,
            }
        )
        self.goal = np.zeros(3)
        #: joint configuration whose fingertip position is the current target
        self.target_qpos = np.zeros(len(ARM_JOINTS))
        EzPickle.__init__(
            self,
            distance_threshold=distance_threshold,
            terminate_on_success=terminate_on_success,
            frame_skip=frame_skip,
            render_mode=render_mode,
            **kwargs,
        )

    # ------------------------------------------------------------------ helpers
    @property
    def fingertip(self) -> np.ndarray:
        """World position of the fingertip (centre of the ``tips_arm`` body)."""
        return self.data.xipos[self._tip_id].copy()

    def _sample_configuration(self) -> tuple[np.ndarray, np.ndarray]:
        """A joint configuration uniform in the limits that does not touch the table, and its fingertip position."""
        for _ in range(self.max_sampling_tries):
            q = self.np_random.uniform(self._arm_range[:, 0], self._arm_range[:, 1])
            self.data.qpos[:] = 0.0
            self.data.qpos[self._arm_qpos] = q
            mujoco.mj_forward(self.model, self.data)
            if self.data.ncon == 0:
                return q, self.fingertip
        raise RuntimeError(f"No contact-free arm configuration in {self.max_sampling_tries} tries.")

    def _get_obs(self) -> dict[str, np.ndarray]:
        tip = self.fingertip
        observation = np.concatenate([self.data.qpos[self._arm_qpos], self.data.qvel[self._arm_qvel], tip])
        return {"observation": observation, "achieved_goal": tip, "desired_goal": self.goal.copy()}

    # ------------------------------------------------------------------ gymnasium API
    def reset_model(self) -> dict[str, np.ndarray]:  # type: ignore[override]
        """Draw the target and the start (MujocoEnv's reset hook)."""
        for _ in range(self.max_sampling_tries):
            self.target_qpos, goal = self._sample_configuration()
            start, start_tip = self._sample_configuration()
            if np.linalg.norm(start_tip - goal) > self.distance_threshold:
                break
        self.goal = goal
        self.model.body_pos[self._goal_body] = goal
        qpos = np.zeros(self.model.nq)
        qpos[self._arm_qpos] = start
        self.set_state(qpos, np.zeros(self.model.nv))
        return self._get_obs()

    def _get_reset_info(self) -> dict[str, Any]:
        return {"is_success": False}

    def step(  # type: ignore[override]
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], SupportsFloat, bool, bool, dict[str, Any]]:
        self.do_simulation(action, self.frame_skip)
        obs = self._get_obs()
        reward = float(self.compute_reward(obs["achieved_goal"], self.goal, {}))
        success = reward == 0.0
        if self.render_mode == "human":
            self.render()
        return obs, reward, self.terminate_on_success and success, False, {"is_success": success}

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """
        -1 where the fingertip is farther than ``distance_threshold`` from the target, 0 within it.

        :param achieved_goal: fingertip positions, shape (..., 3)
        :param desired_goal: targets, shape (..., 3)
        :param info: ignored
        :return: rewards, shape (...), float64
        """
        distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return (distance <= self.distance_threshold).astype(np.float64) - 1.0

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        """Success ends the episode only with ``terminate_on_success``."""
        return bool(self.terminate_on_success and np.all(self.compute_reward(achieved_goal, desired_goal, info) == 0.0))

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        """Never: the time limit (100 steps for the registered id) truncates."""
        return False
