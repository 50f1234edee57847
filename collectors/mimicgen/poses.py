"""Pose algebra of MimicGen: commanded targets <-> OSC_POSE delta actions, the object-frame
transform, the stitching bridge and the pose distance used to pick a source demo.

All poses are homogeneous ``[..., 4, 4]`` float64 arrays in the world frame.

**Frames.** robosuite 1.5's OSC_POSE controller (``input_ref_frame="base"``) reads a delta
action ``a = (a_pos, a_rot)`` in the arm's *base* frame, clips it to ``[-1, 1]`` and scales it
by ``output_max`` (``s_pos = 0.05`` m, ``s_rot = 0.5`` rad by default). With the grip site at
``(p, R)`` when the step starts and the base rotated by ``R_b`` in the world, the goal it
servoes to is, in the world frame,

    p* = p + R_b (s_pos a_pos)                     (MimicGen's "target pose", position)
    R* = exp([R_b s_rot a_rot]_x) R                (orientation; exp = axis-angle -> matrix)

(robosuite 1.4 read the same delta in the world frame: ``R_b = I``.) :func:`target_from_action`
is that map; :func:`action_from_target` its inverse, which the generator uses to execute a
transformed target. ``tests/test_mimicgen.py`` checks both against the controller's own
``goal_pos``/``goal_ori`` after ``set_goal``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

__all__ = [
    "ControllerFrame",
    "target_from_action",
    "action_from_target",
    "transform_poses",
    "interpolate_poses",
    "pose_distance",
    "pose_inv",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
]


@dataclasses.dataclass(frozen=True)
class ControllerFrame:
    """How one arm's delta-pose controller reads its action.

    Attributes:
        base_rotation: ``[3, 3]`` world rotation of the frame the deltas are expressed in
            (robosuite 1.5: the arm's base; the identity for a world-frame controller).
        pos_scale: metres per unit of ``a_pos`` (robosuite's ``output_max`` for position).
        rot_scale: radians per unit of ``a_rot``.
    """

    base_rotation: tuple[tuple[float, ...], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    pos_scale: float = 0.05
    rot_scale: float = 0.5

    def __post_init__(self):
        R = np.asarray(self.base_rotation, dtype=np.float64)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-5):
            raise ValueError(f"ControllerFrame.base_rotation must be a 3x3 rotation matrix, got {R.tolist()}")
        if not (self.pos_scale > 0 and self.rot_scale > 0):
            raise ValueError(f"ControllerFrame scales must be > 0, got pos {self.pos_scale}, rot {self.rot_scale}")

    @property
    def R(self) -> np.ndarray:
        return np.asarray(self.base_rotation, dtype=np.float64)

    def to_dict(self) -> dict:
        return {"base_rotation": np.asarray(self.base_rotation).tolist(), "pos_scale": self.pos_scale,
                "rot_scale": self.rot_scale}

    @classmethod
    def from_dict(cls, d: dict) -> "ControllerFrame":
        return cls(tuple(map(tuple, d["base_rotation"])), float(d["pos_scale"]), float(d["rot_scale"]))


def rotvec_to_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation vectors ``[..., 3]`` (axis × angle, rad) to rotation matrices ``[..., 3, 3]`` (the exponential map)."""
    return Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix().reshape(*v.shape[:-1], 3, 3)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[..., 3, 3]`` to rotation vectors ``[..., 3]`` (the inverse of :func:`rotvec_to_matrix`)."""
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(*R.shape[:-2], 3)


def pose_inv(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``[..., 4, 4]``: ``[R^T | -R^T p]``."""
    T = np.asarray(T, dtype=np.float64)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def target_from_action(eef_pose: np.ndarray, delta: np.ndarray, frame: ControllerFrame) -> np.ndarray:
    """The world-frame goal pose ``[..., 4, 4]`` a delta action ``[..., 6]`` commands from ``eef_pose``.

    The action is clipped to ``[-1, 1]`` first, as the controller does.
    """
    eef = np.asarray(eef_pose, dtype=np.float64)
    a = np.clip(np.asarray(delta, dtype=np.float64), -1.0, 1.0)
    R_b = frame.R
    target = np.array(eef, copy=True)
    target[..., :3, 3] = eef[..., :3, 3] + (a[..., :3] * frame.pos_scale) @ R_b.T  # p + R_b (s a_pos)
    w = (a[..., 3:6] * frame.rot_scale) @ R_b.T  # the rotation vector in the world frame
    target[..., :3, :3] = rotvec_to_matrix(w) @ eef[..., :3, :3]  # exp([R_b s a_rot]x) R
    return target


def action_from_target(eef_pose: np.ndarray, target: np.ndarray, frame: ControllerFrame) -> np.ndarray:
    """The unclipped delta action ``[..., 6]`` whose goal from ``eef_pose`` is ``target``.

    a_pos = R_b^T (p* - p) / s_pos,   a_rot = R_b^T log(R* R^T) / s_rot (axis-angle).
    """
    eef, tgt = np.asarray(eef_pose, dtype=np.float64), np.asarray(target, dtype=np.float64)
    R_b = frame.R
    a_pos = ((tgt[..., :3, 3] - eef[..., :3, 3]) @ R_b) / frame.pos_scale  # row-vector form of R_b^T d
    w = matrix_to_rotvec(tgt[..., :3, :3] @ np.swapaxes(eef[..., :3, :3], -1, -2))
    a_rot = (w @ R_b) / frame.rot_scale
    return np.concatenate([a_pos, a_rot], -1)


def transform_poses(poses: np.ndarray, obj_src: np.ndarray, obj_now: np.ndarray) -> np.ndarray:
    """MimicGen's object-centric re-targeting: ``T'_t = T_obj,now · T_obj,src⁻¹ · T_t``.

    Every pose of a source segment keeps its pose relative to the object, which is now at
    ``obj_now`` instead of ``obj_src`` (both ``[4, 4]``).
    """
    delta = np.asarray(obj_now, dtype=np.float64) @ pose_inv(obj_src)
    return delta @ np.asarray(poses, dtype=np.float64)


def interpolate_poses(start: np.ndarray, end: np.ndarray, num_steps: int) -> np.ndarray:
    """``num_steps`` poses ``[num_steps, 4, 4]`` strictly between ``start`` and ``end``... and ``end``.

    Position is linear and rotation spherical-linear (slerp) in ``k / num_steps`` for
    ``k = 1..num_steps``, so the last waypoint is ``end``; ``num_steps = 0`` gives none.
    """
    if num_steps < 0:
        raise ValueError(f"num_steps must be >= 0, got {num_steps}")
    if num_steps == 0:
        return np.zeros((0, 4, 4))
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    s = np.arange(1, num_steps + 1) / num_steps
    out = np.zeros((num_steps, 4, 4))
    out[:, :3, 3] = start[:3, 3] + s[:, None] * (end[:3, 3] - start[:3, 3])
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([start[:3, :3], end[:3, :3]])))
    out[:, :3, :3] = slerp(s).as_matrix()
    out[:, 3, 3] = 1.0
    return out


def pose_distance(a: np.ndarray, b: np.ndarray, pos_weight: float = 1.0, rot_weight: float = 1.0) -> np.ndarray:
    """``w_p ||p_a - p_b|| + w_r angle(R_a, R_b)`` (rad) over the leading dims."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    dp = np.linalg.norm(a[..., :3, 3] - b[..., :3, 3], axis=-1)
    rel = a[..., :3, :3] @ np.swapaxes(b[..., :3, :3], -1, -2)
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return pos_weight * dp + rot_weight * np.arccos(np.clip(cos, -1.0, 1.0))
