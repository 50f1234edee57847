"""The Braccio's MuJoCo twin: the arm of :func:`~.braccio.braccio_fk`, a table, a red object and an RGB-D camera.

The twin is kinematic. The Braccio's hobby servos are position servos with no feedback; the
board (real, or :class:`~.fake_braccio.FakeBraccio`) reports the angles it holds, and the twin
puts its joints there (:meth:`BraccioTwin.set_angles`). What the simulator adds is what a
camera sees: the arm, the object on the table, and a fixed camera ``front`` in front of the
arm looking down at the workspace, rendered with depth for :class:`~.cameras.SimRGBDCamera`.

Joints and the zoo-arm convention (``envs/zoo_arm.py``: links along +y at zero, pitches turn
+y towards +z, the yaw turns +y towards −x), so the MBRL agents' kinematics
(:data:`BRACCIO_ARM`, an ``ArmKinematics``) read the Braccio's joints as they read
``zoo:reach-4dof``'s::

    yaw      = base − 90°        (servo 0..180 -> −90..90°)
    shoulder = shoulder          (15..165°, from the horizontal)
    elbow    = elbow − 90°       (0..180 -> −90..90°)
    wrist    = wrist − 90°
    roll, gripper: not part of the reach (held)

Links (``braccio.LINKS``): 71.5 mm base to shoulder, 125 mm, 125 mm, 195 mm wrist to the
gripper's tip (the Braccio's published dimensions; the twin's model, not a calibrated one).
"""

from __future__ import annotations

import math
import os
import tempfile

import mujoco
import numpy as np

from ..envs.zoo_arm import ArmKinematics
from .braccio import JOINTS, LINKS

__all__ = ["BraccioTwin", "BRACCIO_ARM", "REACH_JOINTS", "servo_to_q", "q_to_servo", "look_at", "BOARD_POSE"]

#: The four joints the reach uses, in the order of the agents' ``q``.
REACH_JOINTS = ("base", "shoulder", "elbow", "wrist")
_OFFSET = np.radians([90.0, 0.0, 90.0, 90.0])  # servo degrees - offset = the zoo convention

#: The Braccio as a zoo arm (``ArmKinematics``): its joints in radians and the servo limits.
BRACCIO_ARM = ArmKinematics(
    yaw=True, base_height=LINKS[0], links=LINKS[1:],
    ranges=((-math.pi / 2, math.pi / 2), (math.radians(15), math.radians(165)), (-math.pi / 2, math.pi / 2),
            (-math.pi / 2, math.pi / 2)),
)

#: Where the twin's calibration board lies on the table (base frame): OpenCV's board frame, origin
#: at the board image's top-left corner, x right, y down (the board face is up: z points down).
BOARD_POSE = np.array([[1.0, 0, 0, -0.14], [0, -1.0, 0, 0.32], [0, 0, -1.0, 0.002], [0, 0, 0, 1.0]])


def servo_to_q(angles: dict[str, float]) -> np.ndarray:
    """Servo degrees (``"<joint>"`` or ``"<joint>.pos"`` keys) -> the reach's ``q`` (rad, zoo convention)."""
    a = {k.removesuffix(".pos"): float(v) for k, v in angles.items()}
    return np.radians([a[j] for j in REACH_JOINTS]) - _OFFSET


def q_to_servo(q: np.ndarray) -> dict[str, float]:
    """The reach's ``q`` -> servo degrees (not rounded)."""
    return dict(zip(REACH_JOINTS, np.degrees(np.asarray(q, dtype=np.float64) + _OFFSET).tolist()))


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """MuJoCo ``xyaxes`` for a camera at ``eye`` looking at ``target`` (it looks down its −z)."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = eye - target
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    return np.r_[x, np.cross(z, x)]


class BraccioTwin:
    """The twin scene (see the module docstring).

    Args:
        camera_eye, camera_target: the ``front`` camera's place and aim (base frame, m).
        fovy: its vertical field of view (degrees).
        object_size: the red box's half side (m).
        board: a ChArUco board (:func:`~.calibration.charuco_board`) to lay on the table at
            :data:`BOARD_POSE` for calibrating the camera, or ``None``.
    """

    def __init__(self, *, camera_eye=(0.0, 0.68, 0.42), camera_target=(0.0, 0.2, 0.0), fovy: float = 55.0,
                 object_size: float = 0.02, board=None):
        spec = mujoco.MjSpec()
        spec.worldbody.add_light(pos=[0.3, 0.5, 1.5], dir=[-0.2, -0.3, -1.0], diffuse=[0.8, 0.8, 0.8])
        spec.worldbody.add_light(pos=[-0.4, 0.6, 1.2], dir=[0.3, -0.4, -1.0], diffuse=[0.4, 0.4, 0.4])
        spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.8, 0.8, 0.01],
                                rgba=[0.75, 0.75, 0.72, 1])
        grey, dark = [0.35, 0.38, 0.42, 1], [0.15, 0.15, 0.18, 1]
        h0, l1, l2, l3 = LINKS
        base = spec.worldbody.add_body(name="base")
        base.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.05, h0 / 2], pos=[0, 0, h0 / 2], rgba=dark)
        base.add_joint(name="yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
        # each pitch link runs along +y at zero and turns towards +z about +x (the zoo convention)
        parent = base
        for name, length, pos in (("shoulder", l1, [0, 0, h0]), ("elbow", l2, [0, l1, 0]), ("wrist", l3, [0, l2, 0])):
            body = parent.add_body(name=name, pos=pos)
            body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[1, 0, 0])
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0.0, 0, 0, length, 0], size=[0.012],
                          rgba=grey)
            parent = body
        parent.add_site(name="tip", pos=[0, l3, 0], size=[0.006], rgba=[1, 1, 0, 1])
        obj = spec.worldbody.add_body(name="object", mocap=True, pos=[0, 0.25, object_size])
        obj.add_geom(name="object", type=mujoco.mjtGeom.mjGEOM_BOX, size=[object_size] * 3, rgba=[0.85, 0.05, 0.05, 1])
        self._tmp = None
        if board is not None:  # the board image as a texture on a thin box on the table
            import cv2

            self._tmp = tempfile.mkdtemp(prefix="braccio_twin_")
            png = os.path.join(self._tmp, "board.png")
            sq = board.getSquareLength()
            cols, rows = board.getChessboardSize()
            cv2.imwrite(png, board.generateImage((150 * cols, 150 * rows), marginSize=0))
            spec.add_texture(name="board", type=mujoco.mjtTexture.mjTEXTURE_2D, file=png)
            spec.add_material(name="board").textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "board"
            w, h = cols * sq / 2, rows * sq / 2  # MuJoCo maps the image's top row to the face's +y edge
            centre = BOARD_POSE[:3, 3] + [w, -h, -0.001]
            spec.worldbody.add_geom(name="board", type=mujoco.mjtGeom.mjGEOM_BOX, size=[w, h, 0.001], pos=centre,
                                    material="board")
        spec.worldbody.add_camera(name="front", pos=list(camera_eye), xyaxes=look_at(camera_eye, camera_target).tolist(),
                                  fovy=fovy)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.object_size = float(object_size)
        self._qadr = [self.model.jnt_qposadr[self.model.joint(j).id] for j in ("yaw", "shoulder", "elbow", "wrist")]
        self._tip = self.model.site("tip").id
        self._mocap = self.model.body("object").mocapid[0]
        mujoco.mj_forward(self.model, self.data)
        self.set_angles({j: 90.0 for j in REACH_JOINTS})  # upright, as the board starts

    def set_angles(self, angles: dict[str, float]) -> None:
        """Put the joints where the board says the servos are (degrees)."""
        self.data.qpos[self._qadr] = servo_to_q(angles)
        mujoco.mj_kinematics(self.model, self.data)

    def place_object(self, xyz) -> None:
        self.data.mocap_pos[self._mocap] = np.asarray(xyz, dtype=np.float64)
        mujoco.mj_kinematics(self.model, self.data)

    @property
    def object_position(self) -> np.ndarray:
        return self.data.mocap_pos[self._mocap].copy()

    @property
    def tip(self) -> np.ndarray:
        return self.data.site_xpos[self._tip].copy()

    def close(self) -> None:
        if self._tmp is not None:
            import shutil

            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


assert tuple(JOINTS[:4]) == REACH_JOINTS  # the board's first four servos are the reach's joints
