"""
The MuJoCo scene of the pixel pushing task: Fetch's push model with a puck and a top-down camera.

:func:`build_push_scene` loads gymnasium-robotics' ``FetchPush-v4`` model
(``gymnasium_robotics/envs/assets/fetch/push.xml``, as shipped) and edits it through
:class:`mujoco.MjSpec` before it is compiled:

* Fetch's 5 cm block becomes a blue cylinder of radius 4 cm (the paper's puck) and the block's 5 cm
  height;
* the fingers are red, and a red, massless, collision-free disc (a site) between the fingertips
  marks the hand in small images;
* a fixed, orthographic, straight top-down camera sees a :data:`CAMERA_VIEW` square centred on the
  workspace, the robot at the top of the image and world +y to the right;
* the arm's links above the fingers are put in :data:`ARM_GROUP` and the mocap's axis geoms in
  :data:`HIDDEN_GROUP`, so that :func:`image_scene_option` can leave them out of the images.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

#: radius of the puck (metres): the paper's 4 cm puck
PUCK_RADIUS = 0.04
#: half height of the puck (metres): 5 cm tall, as Fetch's block
PUCK_HALF_HEIGHT = 0.025
#: centre of the workspace rectangle on the table (world x, y), in front of the robot
WORKSPACE_CENTER = (1.30, 0.75)
#: size of the workspace (world x, y): 20 cm along the reach direction x, 40 cm across it along y
WORKSPACE_SIZE = (0.20, 0.40)
#: side of the square area the camera sees, centred on the workspace (metres)
CAMERA_VIEW = 0.60
CAMERA_NAME = "pixel_push:top"
#: geom group of the mocap's axis geoms, hidden in the images (and in gymnasium's viewer)
HIDDEN_GROUP = 5
#: geom group of the arm's links above the fingers, hidden in the images unless ``show_arm``
ARM_GROUP = 2
#: the fingers, the part of the hand that touches the puck and the hand seen in the images
FINGER_GEOMS = ("robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")
#: a massless, collision-free disc (a site) at the hand between the fingertips, so the hand reads clearly in
#: small images: radius (metres; the fingers cover 3 cm x 3 cm), half height, and the only site group drawn
HAND_MARKER_RADIUS = 0.02
HAND_MARKER_HALF_HEIGHT = 0.005
HAND_MARKER_GROUP = 4
PUCK_RGBA = (0.15, 0.35, 0.85, 1.0)
FINGER_RGBA = (0.85, 0.2, 0.15, 1.0)


class PushScene(NamedTuple):
    """
    The compiled scene and the table geometry read from it.

    :param model: the edited, compiled Fetch push model
    :param table_top: height (world z) of the table's top surface
    :param table_xy_range: lower and upper corners (world x, y) of the table top
    """

    model: mujoco.MjModel
    table_top: float
    table_xy_range: tuple[np.ndarray, np.ndarray]


def build_push_scene(xml_path: str, image_size: int, viewer_width: int, viewer_height: int) -> PushScene:
    """
    Fetch's push model with the block made a puck and a top-down camera added (:data:`CAMERA_NAME`).

    Rendering is set up for speed and contrast: no shadow map and no multisampling, and the
    directional light from above (``light0``) alone, without the headlight, with which the white
    table saturates.

    :param xml_path: path of gymnasium-robotics' ``fetch/push.xml``
    :param image_size: side of the observation images (the offscreen buffer is at least this large)
    :param viewer_width: width of gymnasium's human viewer (the offscreen buffer is at least this wide)
    :param viewer_height: height of gymnasium's human viewer
    :return: the compiled model, the table top's height and xy range
    """
    spec = mujoco.MjSpec.from_file(xml_path)
    puck = spec.geom("object0")
    puck.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    puck.size = [PUCK_RADIUS, PUCK_HALF_HEIGHT, 0.0]
    puck.material = ""
    puck.rgba = PUCK_RGBA
    # the mocap's translucent 1 m axis geoms would cross the images
    for geom in spec.body("robot0:mocap").geoms:
        geom.group = HIDDEN_GROUP
    for geom in spec.geoms:
        if geom.name in FINGER_GEOMS:
            geom.rgba = FINGER_RGBA
        elif geom.parent.name.startswith("robot0:") and geom.parent.name != "robot0:mocap":
            geom.group = ARM_GROUP
    grip = spec.site("robot0:grip")
    grip.parent.add_site(
        name="pixel_push:hand",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[HAND_MARKER_RADIUS, HAND_MARKER_HALF_HEIGHT, 0.0],
        pos=grip.pos,
        quat=[np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0],  # site z along the gripper link's x, pointing down
        rgba=FINGER_RGBA,
        group=HAND_MARKER_GROUP,
    )
    table = spec.body("table0")
    table_top = float(table.pos[2] + table.geoms[0].size[2])
    table_half = np.asarray(table.geoms[0].size[:2])
    table_xy_range = (table.pos[:2] - table_half, table.pos[:2] + table_half)
    camera = spec.worldbody.add_camera()
    camera.name = CAMERA_NAME
    camera.pos = [*WORKSPACE_CENTER, table_top + 1.0]
    # camera x (image right) = world +y, camera y (image up) = world -x: the robot at the top
    camera.quat = [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)]
    camera.proj = mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC
    camera.fovy = CAMERA_VIEW  # orthographic cameras: the vertical extent, in metres
    model = spec.compile()
    model.vis.quality.shadowsize = 0
    model.vis.quality.offsamples = 0
    model.vis.headlight.active = 0
    model.vis.global_.offwidth = max(viewer_width, image_size)
    model.vis.global_.offheight = max(viewer_height, image_size)
    return PushScene(model, table_top, table_xy_range)


def image_scene_option(show_arm: bool) -> mujoco.MjvOption:
    """
    What the observation images draw: every geom but the mocap's axes, the arm's links only with
    ``show_arm``, and of the sites only the hand marker.

    :param show_arm: also draw the arm's links above the fingers (seen from above they cover the puck)
    :return: the scene option for :class:`~sb3_ve.envs.offscreen.OffscreenCamera`
    """
    option = mujoco.MjvOption()
    option.geomgroup[HIDDEN_GROUP] = 0
    option.geomgroup[ARM_GROUP] = int(show_arm)
    option.sitegroup[:] = 0
    option.sitegroup[HAND_MARKER_GROUP] = 1
    return option
