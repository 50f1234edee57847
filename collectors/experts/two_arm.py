"""Scripted two-arm experts for robosuite's TwoArmLift and TwoArmHandover (two Pandas), DexMimicGen's sources.

Stateless, per arm, from the TensorDict alone (``eef_pose [2, 4, 4]``, ``object_poses`` (the pot),
``subtask_signals`` (each arm's handle grasp)): arm ``k`` servos its grip site onto handle ``k``
(fixed in the pot's frame, read from the env once), fingers across the handle bar, hand down;

- **approach / descend** while not grasped: to a point above the handle whose height is a funnel
  of the xy error (the hand comes down only once it is over the bar), fingers open;
- **close** once the grip site is on the bar (within ``close_tol``);
- **wait** holding the handle while the other arm has not grasped yet;
- **lift** both, once both handles are grasped: 5 cm above where the handle is, every step.

Each arm's action is built by :func:`~robozoo.collectors.mimicgen.poses.action_from_target` in
that arm's controller frame (robosuite 1.5 reads deltas in each arm's base frame; the opposed
arms' bases are turned by π from each other).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..mimicgen.poses import ControllerFrame, action_from_target

__all__ = ["TwoArmLiftExpert", "make_two_arm_lift_expert", "TwoArmHandoverExpert"]

_DOWN = np.diag([1.0, -1.0, -1.0])  # a grip site pointing down, fingers closing along world x


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _funnel(xy: float, hover: float, slope: float, dead: float = 0.0) -> float:
    """Height above the grasp point while approaching: ``slope × (xy − dead)`` up to ``hover``. The
    Handover expert's dead zone (half its closing tolerance) is why its arm 1 closes: reaching across
    to a hammer held high, it settles ~4 mm off in xy and would otherwise hover a funnel-height above
    the handle (4 of 10 failures). The lift experts have none: with one, the dexterous-hand lift got
    13/20 (seed 0; 43/50 = 86 % without) — a hook closing 6 mm off the bar misses it."""
    return min(hover, slope * max(0.0, xy - dead))


def arm_actions(eef: np.ndarray, targets, frames: list, slices: list, action_dim: int, kp: float = 1.0) -> torch.Tensor:
    """The env's action from each arm's ``(target pose, gripper command)``: the pose delta in that
    arm's controller frame (:func:`action_from_target`, times ``kp``, clipped to [-1, 1]) and the command."""
    action = np.zeros(action_dim)
    for k, ((target, g), frame, (pose, grip)) in enumerate(zip(targets, frames, slices)):
        action[pose[0]:pose[1]] = np.clip(kp * action_from_target(eef[k], target, frame), -1.0, 1.0)
        action[grip[0]:grip[1]] = g
    return torch.as_tensor(action, dtype=torch.float32)


class TwoArmLiftExpert(TensorDictModuleBase):
    """See the module docstring. ``handles``: ``[2, 3]`` handle centres in the pot's frame;
    ``frames``: the env's ``controller_frames()``.

    ``hand="parallel"`` (Panda gripper): fingers close across the bar. ``hand="dex"`` (the
    Inspire hands of PandaDexRH/LH): a hook grasp — the hand hangs down outside the bar, palm
    facing the pot, the bar at ``wrap`` in the grip-site frame (12.5 cm down the fingers, 2.5 cm
    in front of the palm: inside the closed fingers' hook, measured on the model),
    every finger commanded together (the generator replays them from the source unchanged).
    ``bar_axes``: ``[2, 3]`` each bar's direction in the pot's frame (dex only). ``rest_z``: the
    pot's height on the table; an arm that holds while the other has not grasped holds the
    handle there (a closing hook raises the bar a little, and a hold that followed it would lift
    one side of the pot alone).
    """

    in_keys = ["eef_pose", "object_poses", "subtask_signals"]
    out_keys = ["action"]

    def __init__(self, handles: np.ndarray, frames: list[dict], *, hover: float = 0.08, funnel: float = 4.0,
                 close_tol: float = 0.012, lift: float = 0.05, kp: float = 1.0, hand: str = "parallel",
                 bar_axes: np.ndarray | None = None, wrap=(0.0, -0.125, 0.025), rest_z: float | None = None):
        super().__init__()
        if hand not in ("parallel", "dex"):
            raise ValueError(f"hand must be 'parallel' or 'dex', got {hand!r}")
        if hand == "dex" and bar_axes is None:
            raise ValueError("hand='dex' needs bar_axes (each handle bar's direction in the pot's frame)")
        self.handles = np.asarray(handles, dtype=np.float64)
        self.frames = [ControllerFrame.from_dict(f) for f in frames]
        self.slices = [(f["pose"], f["gripper"]) for f in frames]
        self.action_dim = max(f["gripper"][1] for f in frames)
        self.hover, self.funnel, self.close_tol, self.lift, self.kp = hover, funnel, close_tol, lift, kp
        self.hand, self.wrap = hand, np.asarray(wrap, dtype=np.float64)
        self.bar_axes = None if bar_axes is None else np.asarray(bar_axes, dtype=np.float64)
        self.rest_z = rest_z

    def _hand_rotation(self, k: int, eef: np.ndarray, pot: np.ndarray, handle: np.ndarray) -> np.ndarray:
        if self.hand == "parallel":
            # fingers across the bar: the closing axis (grip-site x) along the pot's y; of the two
            # such hands (turned by pi), the one nearer the current orientation
            yaw = np.arctan2(pot[1, 0], pot[0, 0]) + np.pi / 2
            R = _rz(yaw) @ _DOWN
            flipped = _rz(yaw + np.pi) @ _DOWN
            return R if np.trace(R.T @ eef[:3, :3]) >= np.trace(flipped.T @ eef[:3, :3]) else flipped
        # a hook grasp: the hand hangs down outside the bar (fingers, -y, down), palm (z) facing the
        # pot across the bar, so the closing fingers curl under it; near the hands' start pose
        bar = pot[:3, :3] @ self.bar_axes[k]
        inward = np.cross([0.0, 0.0, 1.0], bar)
        inward /= max(np.linalg.norm(inward), 1e-9)
        if inward @ (pot[:3, 3] - handle) < 0:
            inward = -inward
        up = np.array([0.0, 0.0, 1.0])
        return np.stack([np.cross(up, inward), up, inward], axis=1)

    def arm_target(self, k: int, eef: np.ndarray, pot: np.ndarray, grasped: np.ndarray) -> tuple[np.ndarray, float]:
        handle = pot[:3, :3] @ self.handles[k] + pot[:3, 3]
        R = self._hand_rotation(k, eef, pot, handle)
        grip = handle if self.hand == "parallel" else handle - R @ self.wrap  # where the grip site goes
        target = np.eye(4)
        target[:3, :3] = R
        if grasped.all():  # lift together
            target[:3, 3] = grip + [0.0, 0.0, self.lift]
            return target, 1.0
        if grasped[k]:  # hold and wait for the other arm
            target[:3, 3] = grip
            if self.rest_z is not None:  # where the pot rests: a hold that follows a rising pot would lift it alone
                target[2, 3] -= pot[2, 3] - self.rest_z
            return target, 1.0
        xy = float(np.linalg.norm(eef[:2, 3] - grip[:2]))
        dz = eef[2, 3] - grip[2]
        if xy < self.close_tol and abs(dz) < self.close_tol:
            target[:3, 3] = grip
            return target, 1.0
        target[:3, 3] = grip + [0.0, 0.0, _funnel(xy, self.hover, self.funnel)]
        if self.hand == "dex" and self.funnel * xy >= self.hover and dz < self.hover - 0.03:
            target[:2, 3] = eef[:2, 3]  # the long fingers hang to the pot's rim at the start: up first, then over
        return target, -1.0

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        eef = tensordict.get("eef_pose").double().numpy()
        pot = tensordict.get("object_poses")[0].double().numpy()
        grasped = tensordict.get("subtask_signals").numpy().astype(bool)
        targets = [self.arm_target(k, eef[k], pot, grasped) for k in range(len(self.frames))]
        return tensordict.set("action", arm_actions(eef, targets, self.frames, self.slices, self.action_dim, self.kp))


#: Where the bar sits in the grip-site frame for a hook grasp, per hand (found on the models: inside
#: the closed fingers' hook, clear of the open fingers on the way down; the Fourier hand a little
#: off-centre so its thumb misses the handle's side arm). Inspire: PandaDexRH/LH; Fourier: GR1.
_HOOK = {"Inspire": (0.0, -0.125, 0.025), "Fourier": (-0.015, -0.105, 0.042)}


def make_two_arm_lift_expert(env, **kwargs) -> TwoArmLiftExpert:
    """The expert for ``env`` (``robosuite:TwoArmLift``): handle centres (and bar directions) read
    from the pot model once; the dex wrap grasp when the arms carry dexterous hands (PandaDexRH/LH)."""
    rs = env.robosuite_env
    sim = rs.sim
    env.reset()
    pot = np.eye(4)
    bid = sim.model.body_name2id(rs.pot.root_body)
    pot[:3, :3], pot[:3, 3] = sim.data.body_xmat[bid].reshape(3, 3), sim.data.body_xpos[bid]
    handles, axes = [], []
    for geoms in (rs.pot.handle0_geoms, rs.pot.handle1_geoms):
        gid = sim.model.geom_name2id(geoms[0])  # the bar's centre geom, a box long along its x
        handles.append(np.linalg.inv(pot) @ np.r_[sim.data.geom_xpos[gid], 1.0])
        axes.append(pot[:3, :3].T @ sim.data.geom_xmat[gid].reshape(3, 3)[:, 0])
    hands = [type(r.gripper[arm]).__name__ for r in rs.robots for arm in r.arms]
    dex = any(r.gripper[arm].dof > 1 for r in rs.robots for arm in r.arms)
    if dex:
        kwargs.setdefault("hand", "dex")
        kwargs.setdefault("wrap", _HOOK["Fourier" if all(h.startswith("Fourier") for h in hands) else "Inspire"])
        kwargs.setdefault("hover", 0.12)
        kwargs.setdefault("close_tol", 0.015)
        kwargs.setdefault("rest_z", float(pot[2, 3]))
    return TwoArmLiftExpert(np.array(handles)[:, :3], env.controller_frames(), bar_axes=np.array(axes), **kwargs)


def approach(eef: np.ndarray, point: np.ndarray, R: np.ndarray, *, hover: float, funnel: float,
             close_tol: float) -> tuple[np.ndarray, float]:
    """Funnel onto ``point`` from above with the hand at ``R`` (fingers open); close once there
    (within ``close_tol`` in xy and z). The funnel's dead zone is half the tolerance (:func:`_funnel`)."""
    T = np.eye(4)
    T[:3, :3] = R
    xy = float(np.linalg.norm(eef[:2, 3] - point[:2]))
    if xy < close_tol and abs(eef[2, 3] - point[2]) < close_tol:
        T[:3, 3] = point
        return T, 1.0
    T[:3, 3] = point + [0.0, 0.0, _funnel(xy, hover, funnel, 0.5 * close_tol)]
    return T, -1.0


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _across(axis: np.ndarray, eef: np.ndarray) -> np.ndarray:
    """A hand-down rotation whose fingers close across the horizontal ``axis``, the one of the two
    (turned by π) nearer the hand's current orientation."""
    yaw = np.arctan2(axis[1], axis[0]) + np.pi / 2
    a, b = _rz(yaw) @ _DOWN, _rz(yaw + np.pi) @ _DOWN
    return a if np.trace(a.T @ eef[:3, :3]) >= np.trace(b.T @ eef[:3, :3]) else b


class TwoArmHandoverExpert(TensorDictModuleBase):
    """TwoArmHandover: arm 0 picks the hammer up by its handle near the head, carries it to a hand-over
    point turning it so the handle's free end points at arm 1; arm 1 then grasps that end; arm 0
    lets go and backs off. Stateless, from the hammer's pose (``object_poses``: the handle, its z
    axis towards the head) and the two grasp signals.

    Args:
        frames: the env's ``controller_frames()``.
        handover: where arm 0 brings its grip site (world, m).
        ready: where arm 1 waits (world, m).
        grip0, grip1: where each arm grasps, along the handle from its centre (m; + is towards the head).
    """

    in_keys = ["eef_pose", "object_poses", "subtask_signals"]
    out_keys = ["action"]

    def __init__(self, frames: list[dict], *, handover=(0.0, -0.05, 0.97), ready=(0.0, 0.25, 1.05), grip0: float = 0.045,
                 grip1: float = -0.05, hover: float = 0.08, funnel: float = 4.0, close_tol: float = 0.012):
        super().__init__()
        self.frames = [ControllerFrame.from_dict(f) for f in frames]
        self.slices = [(f["pose"], f["gripper"]) for f in frames]
        self.action_dim = max(f["gripper"][1] for f in frames)
        self.handover, self.ready = np.asarray(handover, float), np.asarray(ready, float)
        self.grip0, self.grip1, self.hover, self.funnel, self.close_tol = grip0, grip1, hover, funnel, close_tol

    def _approach(self, eef: np.ndarray, point: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, float]:
        return approach(eef, point, R, hover=self.hover, funnel=self.funnel, close_tol=self.close_tol)

    def targets(self, eef: np.ndarray, hammer: np.ndarray, grasp: np.ndarray) -> list[tuple[np.ndarray, float]]:
        u = hammer[:3, 2].copy()  # the handle's axis, towards the head
        u[2] = 0.0
        u /= max(np.linalg.norm(u), 1e-9)
        g0 = hammer[:3, 3] + self.grip0 * hammer[:3, 2]
        g1 = hammer[:3, 3] + self.grip1 * hammer[:3, 2]
        hold1 = np.eye(4)
        hold1[:3, :3], hold1[:3, 3] = eef[1][:3, :3], self.ready
        if grasp[1]:  # arm 1 has the handle: arm 0 lets go and backs off, arm 1 lifts a little
            back = eef[0].copy()
            back[:3, 3] = eef[0][:3, 3] + ([0.0, 0.0, 0.0] if grasp[0] else [0.0, -0.05, 0.05])
            up = eef[1].copy()
            up[2, 3] += 0.0 if grasp[0] else 0.03
            return [(back, -1.0), (up, 1.0)]
        if not grasp[0]:  # arm 0 picks the hammer up; arm 1 waits
            return [self._approach(eef[0], g0, _across(u, eef[0])), (hold1, -1.0)]
        # arm 0 carries it to the hand-over point, turning it so the handle's free end (-u) points at arm 1 (+y)
        turn = _wrap(np.arctan2(-1.0, 0.0) - np.arctan2(u[1], u[0]))
        carry = np.eye(4)
        carry[:3, :3] = _rz(turn) @ eef[0][:3, :3]
        carry[:3, 3] = self.handover
        there = np.linalg.norm(eef[0][:3, 3] - self.handover) < 0.03 and abs(turn) < 0.15
        arm1 = self._approach(eef[1], g1, _across(u, eef[1])) if there else (hold1, -1.0)
        return [(carry, 1.0), arm1]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        eef = tensordict.get("eef_pose").double().numpy()
        hammer = tensordict.get("object_poses")[0].double().numpy()
        grasp = tensordict.get("subtask_signals").numpy().astype(bool)
        targets = self.targets(eef, hammer, grasp)
        return tensordict.set("action", arm_actions(eef, targets, self.frames, self.slices, self.action_dim))
