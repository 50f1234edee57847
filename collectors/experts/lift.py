"""A scripted expert for robosuite's Lift (``robosuite:Lift``, one Panda, ``OSC_POSE``).

Stateless: every action is a function of the current poses, gripper opening and grasp
signal alone, so it runs on batched TensorDicts, restarts cleanly after any reset, and
would drive hardware whose poses come from a detector (it never touches the simulator).

The phase is derived, not stored:

- **hold and lift** while ``grasp`` is on: keep the fingers closed, rise to ``lift_z``;
- **close** when the grip site is at the cube's centre (within ``close_tol`` in xy and
  height): close the fingers where they are;
- **approach / descend** otherwise, fingers open: servo the grip site onto a point above
  the cube whose height is a funnel, ``grasp_z + min(hover, funnel * misalignment)``. The
  misalignment adds the xy error, the yaw error and a penalty while the fingers are not
  yet open, so the gripper comes down only once it is centred, turned and open, and
  climbs back if it drifts.

The yaw of the cube is random in ``[0, 2 pi)``; the gripper turns (the rotation part of
``OSC_POSE``) to put its finger axis (the grip site's x axis) on the cube face normal
nearest to it (the cube is square in plan, so at most 45 degrees), keeping its z axis
pointing down.

>>> import torch
>>> from tensordict import TensorDict
>>> eye = torch.eye(4)
>>> eef = eye.clone()  # gripper pointing down, 1 m high
>>> eef[:3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0])); eef[:3, 3] = torch.tensor([0.0, 0.0, 1.0])
>>> cube = eye.clone(); cube[:3, 3] = torch.tensor([0.0, 0.0, 0.82])
>>> td = TensorDict(eef_pose=eef[None, None], object_poses=cube[None, None],
...                 gripper=torch.tensor([[[0.04, -0.04]]]), subtask_signals=torch.tensor([[False]]),
...                 batch_size=[1])
>>> LiftExpert()(td)["action"]  # centred, turned and open, 18 cm above the cube: go down
tensor([[ 0.,  0., -1.,  0.,  0.,  0., -1.]])
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["LiftExpert", "rotation_to_rotvec"]

#: robosuite's default OSC_POSE scaling: an action of 1 is 5 cm / 0.5 rad per step.
OSC_POS_SCALE, OSC_ROT_SCALE = 0.05, 0.5


def rotation_to_rotvec(rotation: torch.Tensor) -> torch.Tensor:
    """Axis-angle vector ``[..., 3]`` (angle in rad times unit axis) of rotations ``[..., 3, 3]``.

    Accurate for angles below about 170 degrees, which is all the expert asks of it.
    """
    trace = rotation[..., 0, 0] + rotation[..., 1, 1] + rotation[..., 2, 2]
    angle = torch.acos(((trace - 1) / 2).clamp(-1.0, 1.0))
    skew = torch.stack(
        (
            rotation[..., 2, 1] - rotation[..., 1, 2],
            rotation[..., 0, 2] - rotation[..., 2, 0],
            rotation[..., 1, 0] - rotation[..., 0, 1],
        ),
        -1,
    )
    scale = torch.where(angle > 1e-6, angle / (2 * torch.sin(angle)).clamp_min(1e-12), torch.full_like(angle, 0.5))
    return skew * scale[..., None]


def read_inputs(check, eef_pose: torch.Tensor, object_poses: torch.Tensor, gripper: torch.Tensor, grasp: torch.Tensor,
                *, n_objects: int, obj_index: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The one-Panda experts' inputs, shape-checked by ``check(name, value, tail)``: the grip-site pose
    and the handled object's pose ``[..., 4, 4]`` (float64), the grasp signal ``[...]`` (bool) and the
    finger opening ``[...]`` (float64, the sum of the two finger joints' distances from closed)."""
    check("eef_pose", eef_pose, (1, 4, 4))
    check("object_poses", object_poses, (n_objects, 4, 4))
    check("gripper", gripper, (1, 2))
    eef = eef_pose[..., 0, :, :].to(torch.float64)
    obj = object_poses[..., obj_index, :, :].to(torch.float64)
    grasp = grasp.reshape(eef.shape[:-2]).bool()
    gap = (gripper[..., 0, 0] - gripper[..., 0, 1]).to(torch.float64)
    return eef, obj, grasp, gap


class GraspSignalExpert(TensorDictModuleBase):
    """What the one-Panda robosuite experts share: their keys, input shape checks, option checks and
    ``forward`` (``action(eef_pose, object_poses, gripper, grasp signal)``, written by each subclass)."""

    in_keys = ["eef_pose", "object_poses", "gripper", "subtask_signals"]
    out_keys = ["action"]
    #: The task the expert is written for (named in shape errors).
    task = "robosuite:Lift"

    def require_positive(self, **options: float) -> None:
        """Raise a ValueError naming the first option that is not ``> 0``."""
        for opt, value in options.items():
            if not value > 0:
                raise ValueError(f"{type(self).__name__}: {opt} must be > 0, got {value}")

    def _check(self, name: str, value: torch.Tensor, tail: tuple[int, ...]) -> None:
        if value.dim() < len(tail) or tuple(value.shape[-len(tail) :]) != tail:
            raise ValueError(
                f"{type(self).__name__} expects {name} [..., {', '.join(map(str, tail))}] ({self.task} with one "
                f"Panda), got shape {tuple(value.shape)}: make the env with make_env('{self.task}')"
            )

    def action(self, eef_pose, object_poses, gripper, grasp) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        grasp = tensordict.get("subtask_signals")[..., :1]  # the grasp signal comes first in every task
        return tensordict.set("action", self.action(tensordict.get("eef_pose"), tensordict.get("object_poses"),
                                                    tensordict.get("gripper"), grasp))


class LiftExpert(GraspSignalExpert):
    """Approach, turn, descend, close, lift: a stateless pose-servo expert for Lift.

    Args:
        hover: height of the approach point above the grasp point (m).
        grasp_offset: grip-site height above the cube centre at the grasp (m); the Panda's
            finger tips reach 1.1 cm below the grip site, the cube is 4 cm tall.
        lift_z: world height the grip site rises to once the cube is grasped (m); Lift's
            table top is at 0.8 m and success needs the cube 4 cm above it.
        close_tol: grip-site distance to the grasp point (in xy and in height) at which
            the fingers close (m).
        funnel: metres of extra height per metre of xy error in the approach funnel.
        yaw_funnel: metres of extra height per radian of yaw error.
        open_gap: finger opening (sum of the two finger joints, m) needed before descending;
            the Panda opens to about 0.08, the cube is 4.0-4.4 cm wide.
        kp_pos: proportional gain, in steps: the action asks for ``kp_pos * error`` metres.
        kp_rot: the same for the orientation error (rad).

    Inputs (leading batch dims ``...`` arbitrary):
        ``eef_pose`` ``[..., 1, 4, 4]`` grip-site pose, world frame (the Panda's base is
        world-aligned in Lift, so world deltas are base-frame deltas);
        ``object_poses`` ``[..., 1, 4, 4]`` the cube's pose, world frame;
        ``gripper`` ``[..., 1, 2]`` finger joint positions;
        ``subtask_signals`` ``[..., 1]`` the ``grasp`` signal.

    Output:
        ``action`` ``[..., 7]`` float32 in ``[-1, 1]``: OSC_POSE delta position (3), delta
        rotation as axis-angle in the base frame (3), gripper (-1 open, +1 close).
    """

    #: Yaw symmetry of the grasped object (rad): the fingers may close across it at any
    #: multiple of this (a cube: a quarter turn); ``None`` for any yaw (a cylinder).
    yaw_period: float | None = math.pi / 2

    def __init__(
        self,
        *,
        hover: float = 0.08,
        grasp_offset: float = 0.0,
        lift_z: float = 1.0,
        close_tol: float = 0.01,
        funnel: float = 4.0,
        yaw_funnel: float = 0.3,
        open_gap: float = 0.07,
        kp_pos: float = 1.0,
        kp_rot: float = 1.0,
    ):
        super().__init__()
        self.require_positive(hover=hover, close_tol=close_tol, kp_pos=kp_pos, kp_rot=kp_rot)
        self.hover, self.grasp_offset, self.lift_z = hover, grasp_offset, lift_z
        self.close_tol, self.funnel, self.yaw_funnel, self.open_gap = close_tol, funnel, yaw_funnel, open_gap
        self.kp_pos, self.kp_rot = kp_pos, kp_rot

    def target_rotation(self, eef_rot: torch.Tensor, cube_rot: torch.Tensor) -> torch.Tensor:
        """Gripper-down orientation ``[..., 3, 3]`` whose finger axis is on the nearest cube face normal.

        With ``yaw_period`` ``None`` it keeps the gripper's own yaw (only levels it).

        Args:
            eef_rot: ``[..., 3, 3]`` grip-site rotation, world frame (x axis = finger axis).
            cube_rot: ``[..., 3, 3]`` cube rotation, world frame.
        """
        yaw_eef = torch.atan2(eef_rot[..., 1, 0], eef_rot[..., 0, 0])
        yaw = yaw_eef
        if self.yaw_period is not None:  # else: any yaw grasps it, keep the gripper's
            yaw_cube = torch.atan2(cube_rot[..., 1, 0], cube_rot[..., 0, 0])
            period = self.yaw_period
            yaw = yaw_eef + torch.remainder(yaw_cube - yaw_eef + period / 2, period) - period / 2
        c, s, z, o = torch.cos(yaw), torch.sin(yaw), torch.zeros_like(yaw), torch.ones_like(yaw)
        # columns: x = (c, s, 0), y = (s, -c, 0), z = (0, 0, -1)
        return torch.stack((torch.stack((c, s, z), -1), torch.stack((s, -c, z), -1), torch.stack((z, z, -o), -1)), -1)

    def action(
        self,
        eef_pose: torch.Tensor,
        object_poses: torch.Tensor,
        gripper: torch.Tensor,
        grasp: torch.Tensor,
    ) -> torch.Tensor:
        """The expert's OSC_POSE action ``[..., 7]`` (see the class docstring for the inputs)."""
        eef, cube, grasp, gap = read_inputs(self._check, eef_pose, object_poses, gripper, grasp, n_objects=1)
        p_eef = eef[..., :3, 3]

        approach, rot_err, at_grasp = self.grasp_funnel(eef, cube, gap)
        # hold and lift: stay over the cube, rise to lift_z
        lift = p_eef.clone()
        lift[..., 2] = self.lift_z

        close = grasp | at_grasp
        target = torch.where(grasp[..., None], lift, torch.where(at_grasp[..., None], p_eef, approach))
        # keep turning only while approaching: once closing, hold the orientation
        rot_err = torch.where(close[..., None], torch.zeros_like(rot_err), rot_err)
        return self.to_action(target - p_eef, rot_err, close)

    def grasp_funnel(
        self, eef: torch.Tensor, obj: torch.Tensor, gap: torch.Tensor, r_target: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The approach / turn / descend funnel onto an object, and whether to close.

        Args:
            eef: ``[..., 4, 4]`` grip-site pose, world frame (float64).
            obj: ``[..., 4, 4]`` the object's pose, world frame (float64).
            gap: ``[...]`` finger opening (sum of the two finger joints, m).
            r_target: ``[..., 3, 3]`` grasp orientation; default :meth:`target_rotation`.

        Returns:
            ``(approach [..., 3], rot_err [..., 3], at_grasp [...])``: the point to servo the
            grip site to (on the funnel above the grasp point), the world-frame axis-angle
            from the grip site's orientation to the grasp orientation, and whether the grip
            site is at the grasp point (within ``close_tol`` in xy and height).
        """
        p_eef, p_obj, r_eef = eef[..., :3, 3], obj[..., :3, 3], eef[..., :3, :3]
        if r_target is None:
            r_target = self.target_rotation(r_eef, obj[..., :3, :3])
        rot_err = rotation_to_rotvec(r_target @ r_eef.transpose(-1, -2))  # world frame
        grasp_point = p_obj + torch.tensor([0.0, 0.0, self.grasp_offset], dtype=p_obj.dtype)
        xy_err = (grasp_point[..., :2] - p_eef[..., :2]).norm(dim=-1)
        z_err = (p_eef[..., 2] - grasp_point[..., 2]).abs()

        # approach / descend: servo to the top of the funnel above the grasp point
        not_open = (gap < self.open_gap).to(p_eef.dtype)
        misalignment = (
            self.funnel * (xy_err - 0.5 * self.close_tol).clamp_min(0.0)
            + self.yaw_funnel * rot_err.norm(dim=-1)
            + self.hover * not_open
        )
        approach = grasp_point.clone()
        approach[..., 2] = approach[..., 2] + misalignment.clamp(max=self.hover)
        at_grasp = (xy_err < self.close_tol) & (z_err < self.close_tol)
        return approach, rot_err, at_grasp

    def to_action(self, dpos: torch.Tensor, rot_err: torch.Tensor, close: torch.Tensor) -> torch.Tensor:
        """OSC_POSE action ``[..., 7]`` float32 from a position error ``[..., 3]`` (m), a rotation
        error ``[..., 3]`` (axis-angle, rad, world frame) and a close flag ``[...]``."""
        dpos = (self.kp_pos * dpos / OSC_POS_SCALE).clamp(-1.0, 1.0)
        drot = (self.kp_rot * rot_err / OSC_ROT_SCALE).clamp(-1.0, 1.0)
        grip = torch.where(close, 1.0, -1.0).to(dpos.dtype)[..., None]
        return torch.cat((dpos, drot, grip), -1).to(torch.float32)

