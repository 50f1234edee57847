"""Scripted two-arm expert for robosuite's TwoArmTransport (two opposed Pandas): DexMimicGen's Transport sources.

The task (robomimic's Transport): arm 0's table holds the start bin, its lid on top and the payload
(a hammer) inside; arm 1's table holds the target bin, with a cube of trash in it, and the trash bin.
Success: the payload in the target bin and the trash in the trash bin. What each arm does:

- **arm 0**: grasps the lid's handle, lifts the lid off and drops it on its table beside the bin;
  reaches down into the bin and grasps the hammer's handle near the head; lifts it clear of the
  walls, then carries it to the hand-over point, turning it so the handle's free end points at
  arm 1; once arm 1 holds it, lets go and backs off.
- **arm 1** (at the same time): grasps the trash, lifts it clear of the target bin's walls, drops it
  over the trash bin; waits by the hand-over point until arm 0 is there, grasps the handle's free
  end; once arm 0 has let go, carries the hammer over the target bin and drops it in.

Stateless, like the other two-arm experts: each step's targets come from the TensorDict alone
(``eef_pose``, ``object_poses`` in the env's order ``payload, trash, start_bin, target_bin,
trash_bin, lid``, and ``subtask_signals``), so a perturbed step is recovered from. The
phases are read off the signals and the objects' places (the lid is *away* once it is 10 cm from
the start bin; the trash is *dropped* once it is over the trash bin, within 12 cm of its centre). Each arm's action is
built in its own controller frame (:func:`~robozoo.collectors.mimicgen.poses.action_from_target`).
"""

from __future__ import annotations

import numpy as np
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..mimicgen.poses import ControllerFrame, rotvec_to_matrix
from .two_arm import _across, _rz, _wrap, approach, arm_actions

__all__ = ["TwoArmTransportExpert"]

PAYLOAD, TRASH, START_BIN, TARGET_BIN, TRASH_BIN, LID = range(6)
LID_GRASP, PAYLOAD_GRASP0, TRASH_GRASP, TRASH_IN, PAYLOAD_GRASP1, PAYLOAD_IN = range(6)  # (7th: arm0_lift_payload)


def _pose(R: np.ndarray, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _off_handle(eef: np.ndarray, hammer: np.ndarray) -> float:
    """The grip site's distance from the hammer's handle (a 20 cm segment along the root's z axis)."""
    d = eef[:3, 3] - hammer[:3, 3]
    return float(np.linalg.norm(d - np.clip(d @ hammer[:3, 2], -0.1, 0.1) * hammer[:3, 2]))


class TwoArmTransportExpert(TensorDictModuleBase):
    """See the module docstring.

    Args:
        frames: the env's ``controller_frames()``.
        handover: where arm 0 brings its grip site with the hammer (world, m): between the tables,
            within both arms' reach.
        ready: where arm 1 waits for the hammer (world, m).
        lid_drop: where arm 0 lets go of the lid (world, m): over its table, beside the start bin.
        clear: the height (world z, m) a carried object is lifted to before moving sideways; above the
            bins' 15 cm walls.
        grip0: where arm 0 grasps the hammer, along the handle from its centre (m; + is towards the head).
        separation: how far from arm 0's hand, along the handle, arm 1 grasps it (m): the hands' width
            apart, and no more, for both arms reach the hand-over point only just.
        place: arm 1's grip site over the target bin when it lets go of the hammer, from the bin's centre
            (m): the hammer's middle then hangs over the middle of the bin.
        hover, bin_hover: heights of the approach funnel for objects on top (the lid) and inside bins.
        home0, home1: where each arm backs off to once its part is done (world, m).
        pitch: how far arm 1's hand leans towards arm 0 for the hand-over (rad): hand-down, both
            grip sites at the hand-over point are beyond the Panda's reach (its wrist would be 0.75 m
            from the shoulder; the arm reaches ~0.72 m).
    """

    in_keys = ["eef_pose", "object_poses", "subtask_signals", "gripper"]
    out_keys = ["action"]

    def __init__(self, frames: list[dict], *, handover=(0.0, -0.05, 1.0), ready=(0.0, 0.25, 1.03),
                 lid_drop=(-0.15, -0.45, 1.05), clear: float = 1.06, grip0: float = 0.045, separation: float = 0.09,
                 place=(0.0, 0.075, 0.25), hover: float = 0.08, bin_hover: float = 0.2, funnel: float = 4.0,
                 close_tol: float = 0.012, release_tol: float = 0.025, home0=(0.0, -0.4, 1.15),
                 home1=(-0.15, 0.4, 1.15), pitch: float = 0.6):
        super().__init__()
        self.frames = [ControllerFrame.from_dict(f) for f in frames]
        self.slices = [(f["pose"], f["gripper"]) for f in frames]
        self.action_dim = max(f["gripper"][1] for f in frames)
        self.handover, self.ready = np.asarray(handover, float), np.asarray(ready, float)
        self.lid_drop, self.place = np.asarray(lid_drop, float), np.asarray(place, float)
        self.clear, self.grip0, self.separation = clear, grip0, separation
        self.hover, self.bin_hover, self.funnel = hover, bin_hover, funnel
        self.close_tol, self.release_tol = close_tol, release_tol
        self.home0, self.home1 = np.asarray(home0, float), np.asarray(home1, float)
        self.pitch = pitch

    def _approach(self, eef, point, R, hover):
        return approach(eef, point, R, hover=hover, funnel=self.funnel, close_tol=self.close_tol)

    def _carry(self, eef: np.ndarray, goal: np.ndarray, R: np.ndarray, low: bool) -> tuple[np.ndarray, bool]:
        """Carry a held object to ``goal``: straight up first while it is ``low`` (inside a bin's walls).
        Returns the target and whether the grip site is over ``goal`` (within ``release_tol``)."""
        if low:
            return _pose(eef[:3, :3], [eef[0, 3], eef[1, 3], self.clear + 0.02]), False
        return _pose(R, goal), bool(np.linalg.norm(eef[:3, 3] - goal) < self.release_tol)

    def arm0(self, eef: np.ndarray, obj: np.ndarray, sig: np.ndarray, opening: float) -> tuple[np.ndarray, float]:
        hammer = obj[PAYLOAD]
        if sig[PAYLOAD_GRASP1]:  # arm 1 holds the handle: let go; once the fingers are open, back off
            if opening < 0.07:
                return _pose(eef[:3, :3], eef[:3, 3]), -1.0
            up = _off_handle(eef, hammer) < 0.06  # straight up off the handle, then home
            return _pose(eef[:3, :3], eef[:3, 3] + [0.0, 0.0, 0.05] if up else self.home0), -1.0
        if sig[PAYLOAD_GRASP0]:  # out of the bin, then to the hand-over point, free end (-u) towards arm 1 (+y)
            if hammer[2, 3] < self.clear - 0.04:
                return self._carry(eef, self.handover, eef[:3, :3], True)[0], 1.0
            u = hammer[:3, 2]
            turn = _wrap(np.arctan2(-1.0, 0.0) - np.arctan2(u[1], u[0]))
            return _pose(_rz(turn) @ eef[:3, :3], self.handover), 1.0
        lid = obj[LID]
        if sig[LID_GRASP]:  # lift the lid off and drop it beside the bin
            target, there = self._carry(eef, self.lid_drop, eef[:3, :3], lid[2, 3] < self.clear - 0.05 and
                                        np.linalg.norm(lid[:2, 3] - obj[START_BIN][:2, 3]) < 0.05)
            return target, -1.0 if there else 1.0
        if np.linalg.norm(lid[:2, 3] - obj[START_BIN][:2, 3]) < 0.1:  # the lid is on: grasp its handle
            return self._approach(eef, lid[:3, 3] + lid[:3, 2] * 0.01, _across(lid[:3, 1], eef), self.hover)
        u = hammer[:3, 2].copy()  # the handle's axis, towards the head
        g0 = hammer[:3, 3] + self.grip0 * u
        u[2] = 0.0
        return self._approach(eef, g0, _across(u / max(np.linalg.norm(u), 1e-9), eef), self.bin_hover)

    def arm1(self, eef: np.ndarray, eef0: np.ndarray, obj: np.ndarray, sig: np.ndarray,
             opening0: float) -> tuple[np.ndarray, float]:
        hammer, trash = obj[PAYLOAD], obj[TRASH]
        if sig[PAYLOAD_IN]:  # done: open, back off up
            return _pose(eef[:3, :3], self.home1), -1.0
        if sig[PAYLOAD_GRASP1] or (not sig[PAYLOAD_GRASP0] and _off_handle(eef, hammer) < 0.025 and
                                   hammer[2, 3] > self.clear - 0.1):  # held (the pads' contact flickers)
            if sig[PAYLOAD_GRASP0] or opening0 < 0.07 or _off_handle(eef0, hammer) < 0.06:
                return _pose(eef[:3, :3], eef[:3, 3]), 1.0  # keep still until arm 0's fingers are off the handle
            goal = obj[TARGET_BIN][:3, 3] + self.place  # over the target bin, then let go
            target, there = self._carry(eef, goal, eef[:3, :3], False)
            return target, -1.0 if there else 1.0
        held = sig[TRASH_GRASP] or (np.linalg.norm(eef[:3, 3] - trash[:3, 3]) < 0.03 and
                                    trash[2, 3] > obj[TARGET_BIN][2, 3] + 0.06)  # the pads' contact flickers in the air
        if sig[TRASH_IN] or (not held and np.linalg.norm(trash[:2, 3] - obj[TRASH_BIN][:2, 3]) < 0.12):  # hand-over
            u = hammer[:3, 2]  # arm 1 grasps ``separation`` from arm 0's hand along the handle (the hammer
            s0 = (eef0[:3, 3] - hammer[:3, 3]) @ u  # slides in arm 0's grasp: a fixed point on it is out of reach)
            g1 = hammer[:3, 3] + max(s0 - self.separation, -0.085) * u
            u = u.copy()
            u[2] = 0.0
            u /= max(np.linalg.norm(u), 1e-9)
            # the hand pitched towards arm 0 (its wrist back, within reach), both while waiting and going in
            R = rotvec_to_matrix(self.pitch * np.cross(u, [0.0, 0.0, 1.0])) @ _across(u, eef)
            there = sig[PAYLOAD_GRASP0] and np.linalg.norm(eef0[:3, 3] - self.handover) < 0.05 and \
                abs(_wrap(np.arctan2(-1.0, 0.0) - np.arctan2(u[1], u[0]))) < 0.2
            if not there:
                return _pose(R, self.ready), -1.0
            fingers = R[:, 2]  # in along the fingers, once lined up with the grasp point
            off = eef[:3, 3] - g1
            if np.linalg.norm(off) < self.close_tol:
                return _pose(R, g1), 1.0
            side = float(np.linalg.norm(off - (off @ fingers) * fingers))
            return _pose(R, g1 - fingers * min(self.hover, self.funnel * max(0.0, side - 0.006))), -1.0
        if held:  # out of the target bin, over the trash bin, let go
            goal = obj[TRASH_BIN][:3, 3] + [0.0, 0.0, self.clear - obj[TRASH_BIN][2, 3]]
            target, there = self._carry(eef, goal, eef[:3, :3], trash[2, 3] < self.clear - 0.06 and
                                        np.linalg.norm(trash[:2, 3] - obj[TARGET_BIN][:2, 3]) < 0.1)
            return target, -1.0 if there else 1.0
        return self._approach(eef, trash[:3, 3], _across(trash[:3, 0], eef), self.bin_hover)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        eef = tensordict.get("eef_pose").double().numpy()
        obj = tensordict.get("object_poses").double().numpy()
        sig = tensordict.get("subtask_signals").numpy().astype(bool)
        opening0 = float(np.abs(tensordict.get("gripper")[0].numpy()).sum())  # arm 0's finger gap (m)
        targets = [self.arm0(eef[0], obj, sig, opening0), self.arm1(eef[1], eef[0], obj, sig, opening0)]
        return tensordict.set("action", arm_actions(eef, targets, self.frames, self.slices, self.action_dim))
