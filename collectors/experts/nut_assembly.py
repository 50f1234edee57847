"""A scripted expert for robosuite's square-nut assembly (``robosuite:NutAssemblySquare``, one Panda, ``OSC_POSE``).

Stateless: every action is a function of the current grip-site pose, nut pose, finger
opening and grasp signal alone (plus the peg's fixed position, given once to the
constructor), so it runs on batched TensorDicts, restarts cleanly after any reset and never
touches the simulator.

The square nut is a square frame with a handle sticking out along its local ``+x`` axis
(robosuite's ``square-nut.xml``: handle box centred at ``x = 0.054`` m, 3.2 cm wide along the
nut's ``y``; the frame's hole is 4.55 cm square, the square peg 3.2 cm). The phase is derived,
not stored, in this order of precedence:

- **release and retreat** once the nut is around the peg (within ``place_tol`` of its axis in
  xy) and its centre below ``release_z``: open the fingers where they are, then (fingers
  open) rise straight up to ``retreat_z``. robosuite's success test wants the nut centre within
  3 cm of the peg in xy, below table + 5 cm, and the grip site more than ~4.2 cm from it;
- **carry and insert** while ``grasp_SquareNut`` is on: move the nut, not the hand. The
  target is a nut pose over the peg with its handle turned towards the robot (``-x``) or
  ``-y`` (``handle_yaws``: the nut is square, so every quarter turn fits the peg, but with the
  handle at ``+x`` or ``+y`` the hand works 5.8 cm further out, where the Panda is at full
  stretch and its OSC tracking drifts sideways), at a height that is a funnel,
  ``insert_z + min(clear + peg top - insert_z, insert_funnel * xy error + insert_yaw_funnel *
  remaining turn)``: high enough to pass over the peg top while off its axis or still turning,
  sliding down the peg (no faster than ``descend_speed``) once centred and turned, climbing
  back if it drifts. The hand's target is the rigid image of that nut motion (the nut-in-hand
  offset is read from the current poses each step), so the demos are object-relative. While
  the nut is low and away from the peg, the horizontal motion is gated off: it rises first,
  then travels, so it never sweeps into the peg;
- **close** when the grip site is at the handle's grasp point (within ``close_tol`` in xy and
  height; twice that once the fingers are closing): close the fingers, still servoing onto it;
- **approach / descend** otherwise, fingers open: servo the grip site onto a point above the
  handle whose height is a funnel, as in :mod:`.lift`, with the finger axis (the grip site's
  ``x`` axis) turned across the handle (onto the nut's ``y`` axis).

Yaw choices respect the Panda's wrist joint (``q7`` in ``[-2.9, 2.9]``, 0.79 at home, turning
the hand's yaw the opposite way, so from its home yaw of about 90 degrees, finger axis along
world ``+y``, the hand turns about 120 degrees clockwise and 210 counter-clockwise). Hand yaws
are continuous angles inside ``yaw_limits``, never wrapped across them. Of the two handle
grasps (180 degrees apart) the expert takes the one that minimises the turn from
``grasp_ref_yaw`` plus the carry turn it will then need, both kept inside the limits: at most
90 degrees of turn on the approach and 135 during the carry.

Gains: OSC_POSE re-plans from the current pose every step, so under a plain proportional
command the hand settles a few mm short of its target (gravity, joint friction, the
null-space pull); ``kp_fine`` raises the gain on the last ``fine_band`` of error.

>>> import torch
>>> from tensordict import TensorDict
>>> eef = torch.eye(4)  # gripper pointing down, finger axis along world y, 1 m high
>>> eef[:3, :3] = torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
>>> eef[:3, 3] = torch.tensor([0.058, -0.1, 1.0])
>>> nut = torch.eye(4); nut[:3, 3] = torch.tensor([0.0, -0.1, 0.83])  # handle along world +x
>>> td = TensorDict(eef_pose=eef[None, None], object_poses=torch.stack((nut, torch.eye(4)))[None],
...                 gripper=torch.tensor([[[0.04, -0.04]]]), subtask_signals=torch.tensor([[False, False]]),
...                 batch_size=[1])
>>> expert = SquareNutExpert(peg_pos=(0.23, 0.1, 0.85))
>>> expert(td)["action"].round(decimals=4) + 0.0  # over the handle, turned across it, open: go down
tensor([[ 0.,  0., -1.,  0.,  0.,  0., -1.]])
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from .lift import OSC_POS_SCALE, OSC_ROT_SCALE, GraspSignalExpert, read_inputs, rotation_to_rotvec

__all__ = ["SquareNutExpert", "make_square_nut_expert", "PEG_POS", "TABLE_Z"]

_ENV = "robosuite:NutAssemblySquare"


def _wrap(angle: torch.Tensor, period: float) -> torch.Tensor:
    """``angle`` folded into ``[-period / 2, period / 2)``."""
    return torch.remainder(angle + period / 2, period) - period / 2


def _yaw(rotation: torch.Tensor) -> torch.Tensor:
    """Yaw (rad) of the ``x`` axis of rotations ``[..., 3, 3]``."""
    return torch.atan2(rotation[..., 1, 0], rotation[..., 0, 0])


def _down_rotation(yaw: torch.Tensor) -> torch.Tensor:
    """Gripper-down rotations ``[..., 3, 3]``: ``x = (cos, sin, 0)``, ``z = (0, 0, -1)``."""
    c, s, z, o = torch.cos(yaw), torch.sin(yaw), torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack((torch.stack((c, s, z), -1), torch.stack((s, -c, z), -1), torch.stack((z, z, -o), -1)), -1)


class SquareNutExpert(GraspSignalExpert):
    """Grasp the square nut by its handle, carry it over the square peg, square it, slide it down.

    Args:
        peg_pos: world position ``(x, y, z)`` of the square peg's body (robosuite's ``peg1``,
            ``(0.23, 0.1, 0.85)`` in ``PegsArena``); read it once from the simulator when
            building the expert (:func:`make_square_nut_expert` does).
        peg_yaw: the peg's yaw (rad); its faces are axis-aligned in robosuite.
        table_z: world height of the table top (m); robosuite's ``table_offset[2]`` (0.82).
        peg_height: height of the peg top above ``peg_pos`` (m; the peg box is 0.1 m half-tall).
        handle_x: grasp point on the handle, along the nut's local ``x`` axis from its
            centre (m); the handle spans 0.029-0.079, the frame's wall ends at 0.044.
        grasp_offset: grip-site height above the nut centre at the grasp (m); the finger
            pads reach 4 mm below the grip site and 1.2 cm above it, the nut is 2 cm thick.
        hover: height of the approach point above the grasp point (m).
        close_tol: grip-site distance to the grasp point (in xy and in height) at which the
            fingers close (m).
        funnel: metres of extra height per metre of xy error in the approach funnel.
        yaw_funnel: metres of extra height per radian of yaw error in the approach funnel.
        open_gap: finger opening (sum of the two finger joints, m) needed before descending
            onto the handle and before retreating; the Panda opens to about 0.08.
        closed_gap: finger opening below which closing fingers have missed the handle (3.2 cm
            wide); between ``closed_gap`` and ``open_gap`` the fingers are closing, and stay
            closing while the grip site is within twice ``close_tol`` of the grasp point.
        grasp_ref_yaw: the hand yaw (rad, of the finger axis) the grasp choice prefers: the
            Panda's home yaw (finger axis along world ``+y``).
        handle_yaws: world yaws (rad, relative to ``peg_yaw``) the carry may turn the handle to
            (any multiple of 90 degrees fits the square peg); see the module docstring.
        yaw_limits: ``(lo, hi)`` continuous hand yaws (rad) the expert keeps within: the
            Panda's wrist range seen from home, less about 15 degrees at each end.
        max_turn: largest yaw turn (rad) put into one step's rotation target, so that the
            axis-angle error turns the intended way round.
        clear: nut-centre height above the peg top while carrying (m).
        insert_funnel: metres of extra nut height per metre of nut xy error off the peg axis
            while inserting (steep: the hole leaves 6.7 mm of play per side).
        insert_yaw_funnel: metres of extra nut height per radian of nut yaw error.
        insert_tol: nut xy error (m) tolerated without raising the nut.
        insert_z: nut-centre height the carry pushes the nut down to (m; default
            ``table_z + 0.012``, the nut rests at ``table_z + 0.01``).
        release_z: nut-centre height below which the fingers open (m; default
            ``table_z + 0.04``, under robosuite's success height ``table_z + 0.05``).
        place_tol: nut xy distance to the peg axis (m) within which the nut counts as around
            the peg for the release.
        retreat_z: grip-site height the hand rises to after the release (m).
        descend_speed: largest downward position action while carrying (1 = 5 cm per step),
            so the nut slides onto the peg without the arm lagging sideways.
        kp_pos: proportional gain, in steps: the action asks for ``kp_pos * error`` metres.
        kp_fine: the gain on the first ``fine_band`` metres of each axis' error (OSC leaves a
            few mm of steady-state error under ``kp_pos`` alone); beyond it the slope is
            ``kp_pos``, so braking from full speed starts as early as with ``kp_pos``.
        fine_band: see ``kp_fine`` (m).
        kp_rot: the same for the orientation error (rad).

    Inputs (leading batch dims ``...`` arbitrary):
        ``eef_pose`` ``[..., 1, 4, 4]`` grip-site pose, world frame (the Panda's base is
        world-aligned, so world deltas are base-frame deltas);
        ``object_poses`` ``[..., 2, 4, 4]`` nut poses (``SquareNut``, ``RoundNut``; the round
        one is parked off the table in this task and ignored), world frame;
        ``gripper`` ``[..., 1, 2]`` finger joint positions;
        ``subtask_signals`` ``[..., 2]`` (``grasp_SquareNut``, ``grasp_RoundNut``); the first
        is used.

    Output:
        ``action`` ``[..., 7]`` float32 in ``[-1, 1]``: OSC_POSE delta position (3), delta
        rotation as axis-angle in the base frame (3), gripper (-1 open, +1 close).
    """

    task = _ENV

    def __init__(
        self,
        peg_pos: Sequence[float] | torch.Tensor,
        *,
        peg_yaw: float = 0.0,
        table_z: float = 0.82,
        peg_height: float = 0.1,
        handle_x: float = 0.058,
        grasp_offset: float = 0.003,
        hover: float = 0.08,
        close_tol: float = 0.008,
        funnel: float = 4.0,
        yaw_funnel: float = 0.3,
        open_gap: float = 0.07,
        closed_gap: float = 0.02,
        grasp_ref_yaw: float = 0.5 * math.pi,
        handle_yaws: Sequence[float] = (math.pi, -0.5 * math.pi),
        yaw_limits: tuple[float, float] = (-0.3, 5.0),
        max_turn: float = 0.5 * math.pi,
        clear: float = 0.035,
        insert_funnel: float = 60.0,
        insert_yaw_funnel: float = 1.0,
        insert_tol: float = 0.0025,
        insert_z: float | None = None,
        release_z: float | None = None,
        place_tol: float = 0.012,
        retreat_z: float = 1.0,
        descend_speed: float = 0.4,
        kp_pos: float = 2.0,
        kp_fine: float = 4.0,
        fine_band: float = 0.005,
        kp_rot: float = 1.0,
    ):
        super().__init__()
        peg = torch.as_tensor(peg_pos, dtype=torch.float64).reshape(-1)
        if peg.shape != (3,) or not torch.isfinite(peg).all():
            raise ValueError(f"SquareNutExpert: peg_pos must be a finite (x, y, z), got {peg_pos!r}")
        self.require_positive(hover=hover, close_tol=close_tol, clear=clear, place_tol=place_tol, descend_speed=descend_speed, kp_pos=kp_pos, kp_fine=kp_fine, fine_band=fine_band, kp_rot=kp_rot)
        self.peg_pos, self.peg_yaw, self.table_z = peg, float(peg_yaw), float(table_z)
        self.peg_top = float(peg[2]) + peg_height
        self.handle_x, self.grasp_offset, self.hover = handle_x, grasp_offset, hover
        self.close_tol, self.funnel, self.yaw_funnel, self.open_gap = close_tol, funnel, yaw_funnel, open_gap
        self.closed_gap = closed_gap
        self.grasp_ref_yaw = float(grasp_ref_yaw)
        self.handle_yaws = float(peg_yaw) + torch.as_tensor(handle_yaws, dtype=torch.float64).reshape(-1)
        if not len(self.handle_yaws):
            raise ValueError("SquareNutExpert: handle_yaws must name at least one direction")
        lo, hi = (float(v) for v in yaw_limits)
        if not 0 < hi - lo < 2 * math.pi:
            raise ValueError(f"SquareNutExpert: yaw_limits must be (lo, hi) with 0 < hi - lo < 2 pi, got {yaw_limits}")
        self.yaw_limits, self.wrist_mid_yaw, self.max_turn = (lo, hi), 0.5 * (lo + hi), float(max_turn)
        self.clear, self.insert_funnel, self.insert_yaw_funnel = clear, insert_funnel, insert_yaw_funnel
        self.insert_tol = insert_tol
        self.insert_z = self.table_z + 0.012 if insert_z is None else float(insert_z)
        self.release_z = self.table_z + 0.04 if release_z is None else float(release_z)
        if not self.insert_z < self.release_z < self.peg_top:
            raise ValueError(
                f"SquareNutExpert: need insert_z < release_z < peg top, got {self.insert_z}, {self.release_z}, "
                f"{self.peg_top}"
            )
        self.place_tol, self.retreat_z, self.descend_speed = place_tol, retreat_z, descend_speed
        self.kp_pos, self.kp_fine, self.fine_band, self.kp_rot = kp_pos, kp_fine, fine_band, kp_rot


    def _outside(self, yaw: torch.Tensor) -> torch.Tensor:
        """How far (rad) a continuous hand yaw lies outside ``yaw_limits``."""
        lo, hi = self.yaw_limits
        return (lo - yaw).clamp_min(0.0) + (yaw - hi).clamp_min(0.0)

    def _carry_options(self, nut_yaw: torch.Tensor, eef_yaw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Best nut turn and its cost ``|turn| + 10 * (final hand yaw outside the wrist window)``."""
        dirs = self.handle_yaws.to(nut_yaw.dtype)
        turns = _wrap(dirs - nut_yaw[..., None], 2 * math.pi)  # [..., K]
        turns = torch.cat((turns - 2 * math.pi, turns, turns + 2 * math.pi), -1)  # either way round
        cost = turns.abs() + 10.0 * self._outside(eef_yaw[..., None] + turns)
        best = cost.argmin(-1, keepdim=True)
        return turns.gather(-1, best)[..., 0], cost.gather(-1, best)[..., 0]

    def carry_turn(self, nut_yaw: torch.Tensor, eef_yaw: torch.Tensor) -> torch.Tensor:
        """The nut turn (rad, about the vertical) that points its handle along one of ``handle_yaws``.

        The smallest such turn (either way round) that keeps the hand's final yaw inside
        ``yaw_limits``.

        Args:
            nut_yaw: ``[...]`` the nut's yaw (its handle direction).
            eef_yaw: ``[...]`` the grip site's yaw as a continuous angle in the wrist's window.
        """
        return self._carry_options(nut_yaw, eef_yaw)[0]

    def grasp_yaw(self, nut_yaw: torch.Tensor) -> torch.Tensor:
        """Finger-axis yaw across the handle (on the nut's ``y`` axis), as a continuous angle.

        Of the grasps (180 degrees apart) inside ``yaw_limits``, the one that minimises the
        turn from ``grasp_ref_yaw`` plus the carry turn it then needs (:meth:`carry_turn`).
        """
        g0 = self.grasp_ref_yaw + _wrap(nut_yaw + math.pi / 2 - self.grasp_ref_yaw, math.pi)
        cands = torch.stack((g0 - math.pi, g0, g0 + math.pi), -1)  # [..., 3]
        _, carry_cost = self._carry_options(nut_yaw[..., None].expand_as(cands), cands)
        cost = (cands - self.grasp_ref_yaw).abs() + carry_cost + 10.0 * self._outside(cands)
        return cands.gather(-1, cost.argmin(-1, keepdim=True))[..., 0]

    def _rotation_error(self, r_eef: torch.Tensor, eef_yaw: torch.Tensor, turn: torch.Tensor) -> torch.Tensor:
        """World axis-angle ``[..., 3]`` from ``r_eef`` to gripper-down at yaw ``eef_yaw + turn``.

        The turn is clamped to ``max_turn`` first, so the shortest rotation is the intended one.
        """
        target = _down_rotation(eef_yaw + turn.clamp(-self.max_turn, self.max_turn))
        return rotation_to_rotvec(target @ r_eef.transpose(-1, -2))

    def action(
        self,
        eef_pose: torch.Tensor,
        object_poses: torch.Tensor,
        gripper: torch.Tensor,
        grasp: torch.Tensor,
    ) -> torch.Tensor:
        """The expert's OSC_POSE action ``[..., 7]`` (see the class docstring for the inputs)."""
        eef, nut, grasp, gap = read_inputs(self._check, eef_pose, object_poses, gripper, grasp, n_objects=2)
        p_eef, p_nut, r_eef = eef[..., :3, 3], nut[..., :3, 3], eef[..., :3, :3]
        yaw_eef, yaw_nut = _yaw(r_eef), _yaw(nut[..., :3, :3])
        dtype = p_eef.dtype
        peg = self.peg_pos.to(dtype)
        is_open = gap >= self.open_gap

        # yaws as continuous angles in the wrist's window (no wrap across its ends)
        yaw_eef = self.wrist_mid_yaw + _wrap(yaw_eef - self.wrist_mid_yaw, 2 * math.pi)

        # -- approach / descend onto the handle -----------------------------------------
        heading = torch.stack((torch.cos(yaw_nut), torch.sin(yaw_nut)), -1)
        grasp_point = p_nut.clone()
        grasp_point[..., :2] = p_nut[..., :2] + self.handle_x * heading
        grasp_point[..., 2] = p_nut[..., 2] + self.grasp_offset
        rot_grasp = self._rotation_error(r_eef, yaw_eef, self.grasp_yaw(yaw_nut) - yaw_eef)
        xy_err = (grasp_point[..., :2] - p_eef[..., :2]).norm(dim=-1)
        z_err = (p_eef[..., 2] - grasp_point[..., 2]).abs()
        misalignment = (
            self.funnel * (xy_err - 0.5 * self.close_tol).clamp_min(0.0)
            + self.yaw_funnel * rot_grasp.norm(dim=-1)
            + self.hover * (~is_open).to(dtype)
        )
        approach = grasp_point.clone()
        approach[..., 2] = grasp_point[..., 2] + misalignment.clamp(max=self.hover)
        # hysteresis through the fingers: while they are closing on the handle, a looser tolerance
        # (fingers shut past closed_gap missed the handle: open again, back up the funnel)
        closing = (gap < self.open_gap) & (gap > self.closed_gap)
        tol = torch.where(closing, 2.0 * self.close_tol, self.close_tol)
        at_grasp = (xy_err < tol) & (z_err < tol) & (gap > self.closed_gap)

        # -- carry and insert: a nut target, mapped rigidly onto the hand ---------------
        turn = self.carry_turn(yaw_nut, yaw_eef)
        nut_xy_err = (peg[:2] - p_nut[..., :2]).norm(dim=-1)
        rise = self.peg_top + self.clear - self.insert_z
        nut_height = (
            self.insert_funnel * (nut_xy_err - self.insert_tol).clamp_min(0.0) + self.insert_yaw_funnel * turn.abs()
        ).clamp(max=rise)
        # travel only once the nut clears the peg top (or is already over the peg)
        lo, hi = self.release_z, self.peg_top + 0.5 * self.clear
        gate = ((p_nut[..., 2] - lo) / (hi - lo)).clamp(0.0, 1.0)
        gate = torch.where(nut_xy_err < 2 * self.place_tol, torch.ones_like(gate), gate)
        nut_target = p_nut.clone()
        nut_target[..., :2] = p_nut[..., :2] + gate[..., None] * (peg[:2] - p_nut[..., :2])
        nut_target[..., 2] = self.insert_z + nut_height
        turn = gate * turn  # and turn it only once it is off the table
        step_turn = turn.clamp(-self.max_turn, self.max_turn)  # turn this step's target at most this far
        c, s = torch.cos(step_turn), torch.sin(step_turn)
        arm = p_nut - p_eef  # hand -> nut, turned with the hand about the vertical
        arm_turned = torch.stack(
            (c * arm[..., 0] - s * arm[..., 1], s * arm[..., 0] + c * arm[..., 1], arm[..., 2]), -1
        )
        carry = nut_target - arm_turned
        rot_carry = self._rotation_error(r_eef, yaw_eef, turn)

        # -- release and retreat --------------------------------------------------------
        placed = (nut_xy_err < self.place_tol) & (p_nut[..., 2] < self.release_z)
        retreat = p_eef.clone()
        retreat[..., 2] = torch.where(is_open, torch.full_like(gap, self.retreat_z), p_eef[..., 2])

        close = ~placed & (grasp | at_grasp)
        target = torch.where(
            placed[..., None],
            retreat,
            torch.where(grasp[..., None], carry, torch.where(at_grasp[..., None], grasp_point, approach)),
        )
        rot_err = torch.where(grasp[..., None], rot_carry, rot_grasp)
        # hold the orientation while closing and once released
        rot_err = torch.where((placed | (at_grasp & ~grasp))[..., None], torch.zeros_like(rot_err), rot_err)

        err = target - p_eef
        band = self.fine_band
        dpos = (self.kp_pos * err + (self.kp_fine - self.kp_pos) * err.clamp(-band, band)) / OSC_POS_SCALE
        low = torch.ones_like(dpos)
        low[..., 2] = torch.where(grasp & ~placed, self.descend_speed, 1.0).to(dtype)  # lower the nut gently
        dpos = torch.maximum(dpos.clamp(max=1.0), -low)
        drot = (self.kp_rot * rot_err / OSC_ROT_SCALE).clamp(-1.0, 1.0)
        grip = torch.where(close, 1.0, -1.0).to(dtype)[..., None]
        return torch.cat((dpos, drot, grip), -1).to(torch.float32)


#: robosuite's ``PegsArena``: the square peg's body ``peg1`` (fixed, not randomised) and the
#: table-top height of NutAssembly (``table_offset[2]``), for envs without simulator access.
PEG_POS, TABLE_Z = (0.23, 0.1, 0.85), 0.82


def make_square_nut_expert(env, **kwargs) -> SquareNutExpert:
    """The :class:`SquareNutExpert` for ``env``, the square peg's position read once from its simulator.

    Args:
        env: a ``robosuite:NutAssemblySquare`` env (``make_env('robosuite:NutAssemblySquare')``);
            one without ``robosuite_env`` (e.g. a batched ``SerialEnv``) gets robosuite's fixed
            arena values :data:`PEG_POS` and :data:`TABLE_Z`.
        **kwargs: further :class:`SquareNutExpert` options.

    Raises:
        ValueError: ``env`` is another task.
    """
    spec = getattr(env, "spec", None)
    if spec is not None and spec != _ENV:
        raise ValueError(f"make_square_nut_expert: expected a {_ENV} env, got {spec!r}")
    rs = getattr(env, "robosuite_env", None)
    if rs is None:
        return SquareNutExpert(PEG_POS, table_z=TABLE_Z, **kwargs)
    peg = rs.sim.data.body_xpos[rs.sim.model.body_name2id("peg1")]  # NutAssembly: peg1 takes the square nut
    return SquareNutExpert(tuple(float(v) for v in peg), table_z=float(rs.table_offset[2]), **kwargs)
