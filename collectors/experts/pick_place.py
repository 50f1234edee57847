"""Scripted pick-and-place experts: robosuite's Stack and PickPlaceCan (one Panda, ``OSC_POSE``).

:class:`PickPlaceExpert` picks one object of ``object_poses`` and puts it down at a place
point: above another object (Stack: the red ``cubeA`` onto the green ``cubeB``) or a fixed
world point (PickPlaceCan: inside the can's quarter of the target bin, read once from the
env by :func:`make_pick_place_can_expert`). Like :class:`~robozoo.collectors.experts.lift.LiftExpert`,
whose grasp funnel it reuses, it is stateless: every action is a function of the current
poses, gripper opening and grasp signal, so it runs on batched TensorDicts, restarts
cleanly after a reset or a dropped object, and never touches the simulator.

The phase is derived, not stored, in this order:

- **carry** while the grasp signal is on: keep the fingers closed and move the *object*
  (not the grip site: the in-hand offset is kept) onto a point above the place point whose
  height is a funnel, ``place_z + min(carry_height, place_funnel * xy error)``. Sideways
  motion is scaled by ``1 - (height still to climb) / rise_band`` (clamped to ``[0, 1]``),
  so the object first rises (out of a bin, over the other cube) and then swings over;
- **release** when the object is at the place point (within ``place_tol`` in xy and
  height): open the fingers where they are;
- **retreat** when the object is not grasped and lies at the place point (within
  ``placed_radius`` in xy, at most ``place_tol`` above it): fingers open, rise to
  ``retreat_height`` above the object (PickPlace only counts the can once the gripper has
  left it);
- **grasp** otherwise: LiftExpert's approach / turn / descend / close funnel onto the object
  (a cube's fingers turn to its nearest face pair, or to the other pair when the nearest
  would put a finger on an object to avoid, Stack's cube B; a can needs no turning).

The grasp signal therefore turns on before the object can reach the place point, which is
where MimicGen splits the demos into subtasks. All targets are relative to the object and
the place point, so the motion re-targets to other object poses.

>>> import torch
>>> from tensordict import TensorDict
>>> def step(eef_xyz, cube_a_xyz, grasp, cube_b_xyz=(0.1, 0.0, 0.825)):
...     poses = torch.eye(4).repeat(3, 1, 1)  # grip site (pointing down), cube A, cube B
...     poses[0, :3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0]))
...     for pose, xyz in zip(poses, (eef_xyz, cube_a_xyz, cube_b_xyz)):
...         pose[:3, 3] = torch.tensor(xyz)
...     td = TensorDict(eef_pose=poses[None, :1], object_poses=poses[None, 1:],
...                     gripper=torch.tensor([[[0.02, -0.02]]]), subtask_signals=torch.tensor([[grasp]]),
...                     batch_size=[1])
...     return StackExpert()(td)["action"]
>>> step((0.0, 0.0, 0.84), (0.0, 0.0, 0.84), True)  # just grasped, 6 cm below the carry height: rise first
tensor([[0., 0., 1., 0., 0., 0., 1.]])
>>> step((0.1, 0.0, 0.875), (0.1, 0.0, 0.875), True)  # cube A 5 mm over cube B: open
tensor([[ 0.,  0.,  0.,  0.,  0.,  0., -1.]])
>>> step((0.1, 0.0, 0.88), (0.1, 0.0, 0.87), False)  # released on cube B: rise, fingers open
tensor([[ 0.,  0.,  1.,  0.,  0.,  0., -1.]])
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from tensordict import TensorDictBase

from .lift import OSC_POS_SCALE, LiftExpert, read_inputs, rotation_to_rotvec

__all__ = [
    "PickPlaceExpert",
    "StackExpert",
    "make_stack_expert",
    "make_pick_place_can_expert",
    "gripper_down",
    "PICK_PLACE_BINS",
]

#: robosuite 1.5.2 PickPlace defaults: ``bin2_pos`` (the target bin's centre) and
#: ``bin_size``; the target bin has four quarters, one per object (Milk, Bread, Cereal, Can).
PICK_PLACE_BINS = {"bin2_pos": (0.1, 0.28, 0.8), "bin_size": (0.39, 0.49, 0.82)}
#: ``object_names`` of a PickPlace env: the visual-only target markers, then the objects
#: (in PickPlaceCan only the can is on the table, the others are parked far away).
PICK_PLACE_OBJECTS = ("VisualMilk", "VisualBread", "VisualCereal", "VisualCan", "Milk", "Bread", "Cereal", "Can")
#: robosuite's ``CanObject().bottom_offset[2]``: it places the can's centre this far above a bin's ``z``.
CAN_BOTTOM_OFFSET = -0.06


def gripper_down(yaw: torch.Tensor) -> torch.Tensor:
    """Grip-site rotation ``[..., 3, 3]`` pointing down (z axis = -world z) with finger axis at ``yaw``."""
    c, s, z, o = torch.cos(yaw), torch.sin(yaw), torch.zeros_like(yaw), torch.ones_like(yaw)
    # columns: x = (c, s, 0), y = (s, -c, 0), z = (0, 0, -1)
    return torch.stack((torch.stack((c, s, z), -1), torch.stack((s, -c, z), -1), torch.stack((z, z, -o), -1)), -1)


class PickPlaceExpert(LiftExpert):
    """Grasp (LiftExpert's funnel), carry, release, retreat: a stateless pick-and-place expert.

    Args:
        task: the env spec the expert is written for, named in shape errors.
        n_objects: entries of ``object_poses`` the env gives (``len(env.object_names)``).
        obj_index: which of them to pick.
        n_signals: entries of ``subtask_signals`` (``len(env.subtask_names)``).
        signal_index: which of them is the grasp signal of the picked object.
        target_index: place relative to this object's position (Stack: cube B); or
        target_point: place relative to this fixed world point ``(x, y, z)`` (m). Exactly
            one of the two.
        place_offset: world-frame offset ``(dx, dy, dz)`` (m) from the target to the place
            point, the picked object's centre at release.
        carry_height: height of the carry point above the place point (m).
        place_funnel: metres of extra height per metre of the object's xy error to the
            place point while carrying.
        rise_band: sideways motion is scaled by ``1 - (carry z - grip-site z) / rise_band``
            (clamped to ``[0, 1]``) while carrying, so the object clears obstacles first (m).
        place_tol: object distance to the place point (in xy and in height) at which the
            fingers open (m).
        placed_radius: xy distance of a released object to the place point below which it
            counts as placed, and the gripper retreats (m).
        retreat_height: height above a placed object the grip site rises to (m).
        yaw_period: yaw symmetry of the picked object (rad): ``pi / 2`` for a cube, whose
            nearest face the fingers turn to; ``None`` for a cylinder (no turning).
        max_step: the largest norm of the position action (1 = 5 cm per step); the step is
            scaled as a whole, so moves are straight lines.
        avoid_index: an object the open fingers must not land on (Stack: cube B). When it is
            within ``avoid_radius`` (m, xy) of the picked object and the finger axis would
            point within 45 degrees of it, the gripper grasps across the other pair of faces
            (a quarter turn away).
        **funnel: LiftExpert's grasp options: ``hover``, ``grasp_offset``, ``close_tol``,
            ``funnel``, ``yaw_funnel``, ``open_gap``, ``kp_pos``, ``kp_rot``.

    Inputs (leading batch dims ``...`` arbitrary):
        ``eef_pose`` ``[..., 1, 4, 4]`` grip-site pose, world frame (the Panda's base is
        world-aligned in these tasks, so world deltas are base-frame deltas);
        ``object_poses`` ``[..., n_objects, 4, 4]`` object poses, world frame;
        ``gripper`` ``[..., 1, 2]`` finger joint positions;
        ``subtask_signals`` ``[..., n_signals]`` with the grasp signal at ``signal_index``.

    Output:
        ``action`` ``[..., 7]`` float32 in ``[-1, 1]``: OSC_POSE delta position (3), delta
        rotation as axis-angle in the base frame (3), gripper (-1 open, +1 close).
    """

    def __init__(
        self,
        *,
        task: str,
        n_objects: int,
        obj_index: int,
        n_signals: int,
        signal_index: int,
        target_index: int | None = None,
        target_point: Sequence[float] | None = None,
        place_offset: Sequence[float] = (0.0, 0.0, 0.0),
        carry_height: float = 0.06,
        place_funnel: float = 3.0,
        rise_band: float = 0.04,
        place_tol: float = 0.01,
        placed_radius: float = 0.03,
        retreat_height: float = 0.1,
        yaw_period: float | None = math.pi / 2,
        avoid_index: int | None = None,
        avoid_radius: float = 0.1,
        max_step: float = 1.0,
        **funnel,
    ):
        super().__init__(**funnel)
        self.task = task
        if not 0 <= obj_index < n_objects:
            raise ValueError(f"PickPlaceExpert: obj_index {obj_index} is not one of the {n_objects} objects")
        if not 0 <= signal_index < n_signals:
            raise ValueError(f"PickPlaceExpert: signal_index {signal_index} is not one of the {n_signals} signals")
        if (target_index is None) == (target_point is None):
            raise ValueError("PickPlaceExpert: give exactly one of target_index (an object) and target_point")
        if target_index is not None and not (0 <= target_index < n_objects and target_index != obj_index):
            raise ValueError(
                f"PickPlaceExpert: target_index {target_index} must be another of the {n_objects} objects "
                f"than obj_index {obj_index}"
            )
        self.require_positive(carry_height=carry_height, rise_band=rise_band, place_tol=place_tol, placed_radius=placed_radius, retreat_height=retreat_height)
        if avoid_index is not None and not (0 <= avoid_index < n_objects and avoid_index != obj_index):
            raise ValueError(
                f"PickPlaceExpert: avoid_index {avoid_index} must be another of the {n_objects} objects "
                f"than obj_index {obj_index}"
            )
        if avoid_index is not None and yaw_period is None:
            raise ValueError("PickPlaceExpert: avoid_index needs a yaw_period (the grasp yaw to turn away from)")
        if yaw_period is not None and not yaw_period > 0:
            raise ValueError(f"PickPlaceExpert: yaw_period must be > 0 or None, got {yaw_period}")
        self.n_objects, self.obj_index = n_objects, obj_index
        self.n_signals, self.signal_index = n_signals, signal_index
        self.target_index = target_index
        point = torch.tensor((0.0, 0.0, 0.0) if target_point is None else target_point, dtype=torch.float64)
        offset = torch.tensor(place_offset, dtype=torch.float64)
        if point.shape != (3,) or offset.shape != (3,):
            raise ValueError(
                f"PickPlaceExpert: target_point and place_offset must be 3 numbers, got {target_point}, {place_offset}"
            )
        self.target_point, self.place_offset = point, offset
        self.carry_height, self.place_funnel, self.rise_band = carry_height, place_funnel, rise_band
        self.place_tol, self.placed_radius, self.retreat_height = place_tol, placed_radius, retreat_height
        self.yaw_period, self.avoid_index, self.avoid_radius = yaw_period, avoid_index, avoid_radius
        if not 0 < max_step <= 1:
            raise ValueError(f"PickPlaceExpert: max_step must be in (0, 1], got {max_step}")
        self.max_step = max_step

    def place_point(self, object_poses: torch.Tensor) -> torch.Tensor:
        """World position ``[..., 3]`` (float64) the picked object's centre is released at."""
        if self.target_index is None:
            base = self.target_point.to(object_poses.device).expand(*object_poses.shape[:-3], 3)
        else:
            base = object_poses[..., self.target_index, :3, 3].to(torch.float64)
        return base + self.place_offset.to(object_poses.device)

    def action(
        self,
        eef_pose: torch.Tensor,
        object_poses: torch.Tensor,
        gripper: torch.Tensor,
        grasp: torch.Tensor,
    ) -> torch.Tensor:
        """The expert's OSC_POSE action ``[..., 7]`` (see the class docstring for the inputs;
        ``grasp`` is the grasp signal alone, ``[...]`` or ``[..., 1]``)."""
        eef, obj, grasp, gap = read_inputs(self._check, eef_pose, object_poses, gripper, grasp,
                                           n_objects=self.n_objects, obj_index=self.obj_index)
        p_eef, p_obj, r_eef = eef[..., :3, 3], obj[..., :3, 3], eef[..., :3, :3]
        place = self.place_point(object_poses)

        # grasp: LiftExpert's funnel onto the object
        r_grasp = self.grasp_rotation(r_eef, obj, object_poses)
        approach, grasp_rot_err, at_grasp = self.grasp_funnel(eef, obj, gap, r_grasp)

        # carry: move the object onto the funnel above the place point, rising first
        to_place = place - p_obj
        xy_err = to_place[..., :2].norm(dim=-1)
        height = (self.place_funnel * (xy_err - 0.5 * self.place_tol).clamp_min(0.0)).clamp(max=self.carry_height)
        carry_step = to_place.clone()  # the grip site moves as the object should
        carry_step[..., 2] = carry_step[..., 2] + height
        sideways = (1.0 - carry_step[..., 2] / self.rise_band).clamp(0.0, 1.0)  # still far below: rise first
        carry_step[..., :2] = carry_step[..., :2] * sideways[..., None]
        at_place = (xy_err < self.place_tol) & (to_place[..., 2].abs() < self.place_tol)

        # retreat: released at the place point, rise above it with the fingers open
        placed = ~grasp & (xy_err < self.placed_radius) & (p_obj[..., 2] < place[..., 2] + self.place_tol)
        retreat_step = torch.zeros_like(p_eef)
        retreat_step[..., 2] = p_obj[..., 2] + self.retreat_height - p_eef[..., 2]

        # carrying or retreating: keep the gripper level (and its yaw)
        level_err = rotation_to_rotvec(self._level(r_eef) @ r_eef.transpose(-1, -2))

        release = grasp & at_place  # open where it is, hold the orientation
        carrying = grasp & ~at_place
        retreat = ~grasp & placed
        closing = ~grasp & ~placed & at_grasp  # close where it is, hold the orientation
        approaching = ~grasp & ~placed & ~at_grasp
        zero = torch.zeros_like(p_eef)
        step = torch.where(
            carrying[..., None],
            carry_step,
            torch.where(retreat[..., None], retreat_step, torch.where(approaching[..., None], approach - p_eef, zero)),
        )
        rot_err = torch.where(
            approaching[..., None], grasp_rot_err, torch.where((release | closing)[..., None], zero, level_err)
        )
        close = carrying | closing
        return self.to_action(step, rot_err, close)

    def to_action(self, dpos: torch.Tensor, rot_err: torch.Tensor, close: torch.Tensor) -> torch.Tensor:
        """LiftExpert's action, with the position part scaled down as a whole (it keeps its
        direction: straight-line moves) to a norm of at most ``max_step``."""
        dpos = self.kp_pos * dpos / OSC_POS_SCALE
        dpos = dpos * (self.max_step / dpos.norm(dim=-1, keepdim=True).clamp_min(self.max_step))
        return super().to_action(dpos * (OSC_POS_SCALE / self.kp_pos), rot_err, close)

    def grasp_rotation(self, r_eef: torch.Tensor, obj: torch.Tensor, object_poses: torch.Tensor) -> torch.Tensor:
        """Grasp orientation ``[..., 3, 3]``: :meth:`target_rotation`, turned a quarter away from
        the ``avoid_index`` object when the fingers would land on it.

        Args:
            r_eef: ``[..., 3, 3]`` grip-site rotation, world frame.
            obj: ``[..., 4, 4]`` the picked object's pose, world frame.
            object_poses: ``[..., n_objects, 4, 4]`` all object poses.
        """
        r = self.target_rotation(r_eef, obj[..., :3, :3])
        if self.avoid_index is None:
            return r
        away = object_poses[..., self.avoid_index, :2, 3].to(r.dtype) - obj[..., :2, 3]
        dist = away.norm(dim=-1)
        toward = (r[..., :2, 0] * away).sum(-1).abs() / dist.clamp_min(1e-9)  # |cos| of finger axis, obstacle
        yaw_eef = torch.atan2(r_eef[..., 1, 0], r_eef[..., 0, 0])
        yaw = torch.atan2(r[..., 1, 0], r[..., 0, 0])
        turn = torch.remainder(yaw - yaw_eef + math.pi, 2 * math.pi) - math.pi  # within [-pi/4, pi/4]
        other = yaw - torch.where(turn >= 0, math.pi / 2, -math.pi / 2)  # the other face pair, the short way
        swap = (dist < self.avoid_radius) & (toward > math.sqrt(0.5))
        return torch.where(swap[..., None, None], gripper_down(other), r)

    @staticmethod
    def _level(r_eef: torch.Tensor) -> torch.Tensor:
        """Gripper-down rotation ``[..., 3, 3]`` with the grip site's own yaw."""
        return gripper_down(torch.atan2(r_eef[..., 1, 0], r_eef[..., 0, 0]))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        signals = tensordict.get("subtask_signals")
        if signals.shape[-1:] != (self.n_signals,):
            raise ValueError(
                f"{type(self).__name__} expects subtask_signals [..., {self.n_signals}] ({self.task}), got shape "
                f"{tuple(signals.shape)}: make the env with make_env('{self.task}')"
            )
        tensordict.set(
            "action",
            self.action(
                tensordict.get("eef_pose"),
                tensordict.get("object_poses"),
                tensordict.get("gripper"),
                signals[..., self.signal_index],
            ),
        )
        return tensordict


#: robosuite Stack: cube A is 4 cm, cube B 5 cm on a side (half sizes 0.02, 0.025).
STACK_HALF_A, STACK_HALF_B = 0.02, 0.025


class StackExpert(PickPlaceExpert):
    """Pick the red ``cubeA`` and stack it on the green ``cubeB`` (``robosuite:Stack``).

    Args:
        drop: gap between cube A's bottom and cube B's top at release (m).
        **options: :class:`PickPlaceExpert` options (carry height, tolerances, funnel...).
    """

    def __init__(self, *, drop: float = 0.005, **options):
        options = {"carry_height": 0.06, "funnel": 8.0, **options}
        super().__init__(
            task="robosuite:Stack",
            n_objects=2,
            obj_index=0,
            n_signals=1,
            signal_index=0,
            target_index=1,
            avoid_index=1,
            place_offset=(0.0, 0.0, STACK_HALF_A + STACK_HALF_B + drop),
            **options,
        )


def make_stack_expert(env=None, **options) -> StackExpert:
    """The Stack expert; checks that ``env`` (when given) has ``cubeA``, ``cubeB`` and ``grasp`` in that order.

    Args:
        env: a ``robosuite:Stack`` env (or anything with ``object_names`` / ``subtask_names``).
        **options: :class:`StackExpert` options.
    """
    names, signals = getattr(env, "object_names", None), getattr(env, "subtask_names", None)
    if names is not None and tuple(names) != ("cubeA", "cubeB"):
        raise ValueError(f"StackExpert needs the objects ('cubeA', 'cubeB') of robosuite:Stack, the env has {names}")
    if signals is not None and tuple(signals) != ("grasp",):
        raise ValueError(f"StackExpert needs the subtask signal ('grasp',) of robosuite:Stack, the env has {signals}")
    return StackExpert(**options)


def make_pick_place_can_expert(
    env=None, *, inset: Sequence[float] = (0.055, 0.07), drop: float = 0.01, **options
) -> PickPlaceExpert:
    """The PickPlaceCan expert: the can into its quarter of the target bin.

    The place point is read once here, from ``env.robosuite_env`` when there is one (else
    from robosuite's default layout, :data:`PICK_PLACE_BINS`): the can's quarter of bin 2 is
    ``[x, x + sx / 2] x [y, y + sy / 2]`` with ``(x, y) = bin2_pos`` (where the dividers cross)
    and ``(sx, sy) = bin_size``, and its centre (``target_bin_placements``) is at the edge of
    the Panda's reach with the gripper pointing down. So the can goes ``inset`` from the
    quarter's corner at ``bin2_pos``, the corner nearest the robot, at the height robosuite
    places the can's centre in a bin (``-bottom_offset`` above ``bin2_pos``) plus ``drop``.

    Args:
        env: a ``robosuite:PickPlaceCan`` env; object and signal indices come from its
            ``object_names`` (which include the visual-only target markers) and
            ``subtask_names``.
        inset: ``(dx, dy)`` of the can's centre from the quarter's corner (m): clear of the
            dividers by 2 cm (can radius 2.5 cm, wall 1 cm), more along the finger axis (y).
        drop: height above its resting height at which the can is released (m).
        **options: :class:`PickPlaceExpert` options.
    """
    names = tuple(getattr(env, "object_names", None) or PICK_PLACE_OBJECTS)
    signals = tuple(getattr(env, "subtask_names", None) or tuple(f"grasp_{n}" for n in PICK_PLACE_OBJECTS[4:]))
    if "Can" not in names or "grasp_Can" not in signals:
        raise ValueError(
            f"the PickPlaceCan expert needs the object 'Can' and the signal 'grasp_Can' of robosuite:PickPlaceCan, "
            f"the env has objects {names} and signals {signals}"
        )
    rs = getattr(env, "robosuite_env", None)
    if rs is not None:
        (x, y, z), (sx, sy) = (float(v) for v in rs.bin2_pos), (float(v) for v in rs.bin_size[:2])
        z -= float(rs.objects[rs.object_id].bottom_offset[2])
    else:
        (x, y, z), (sx, sy, _) = PICK_PLACE_BINS["bin2_pos"], PICK_PLACE_BINS["bin_size"]
        z -= CAN_BOTTOM_OFFSET
    dx, dy = (float(v) for v in inset)
    if not (0 < dx < sx / 2 and 0 < dy < sy / 2):
        raise ValueError(
            f"make_pick_place_can_expert: inset {tuple(inset)} must lie inside the quarter ({sx / 2}, {sy / 2})"
        )
    defaults = {
        "carry_height": 0.14,
        "place_funnel": 5.0,
        "rise_band": 0.05,
        "placed_radius": 0.05,
        "close_tol": 0.015,
        "yaw_period": None,
    }
    return PickPlaceExpert(
        task="robosuite:PickPlaceCan",
        n_objects=len(names),
        obj_index=names.index("Can"),
        n_signals=len(signals),
        signal_index=signals.index("grasp_Can"),
        target_point=(x + dx, y + dy, z + drop),
        **{**defaults, **options},
    )
