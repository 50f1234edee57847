"""A scripted two-arm expert for robosuite's TwoArmLift (two Pandas), DexMimicGen's source demos.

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

__all__ = ["TwoArmLiftExpert", "make_two_arm_lift_expert"]

_DOWN = np.diag([1.0, -1.0, -1.0])  # a grip site pointing down, fingers closing along world x


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class TwoArmLiftExpert(TensorDictModuleBase):
    """See the module docstring. ``handles``: ``[2, 3]`` handle centres in the pot's frame;
    ``frames``: the env's ``controller_frames()``."""

    in_keys = ["eef_pose", "object_poses", "subtask_signals"]
    out_keys = ["action"]

    def __init__(self, handles: np.ndarray, frames: list[dict], *, hover: float = 0.08, funnel: float = 4.0,
                 close_tol: float = 0.012, lift: float = 0.05, kp: float = 1.0):
        super().__init__()
        self.handles = np.asarray(handles, dtype=np.float64)
        self.frames = [ControllerFrame.from_dict(f) for f in frames]
        self.slices = [(f["pose"], f["gripper"]) for f in frames]
        self.action_dim = max(f["gripper"][1] for f in frames)
        self.hover, self.funnel, self.close_tol, self.lift, self.kp = hover, funnel, close_tol, lift, kp

    def arm_target(self, k: int, eef: np.ndarray, pot: np.ndarray, grasped: np.ndarray) -> tuple[np.ndarray, float]:
        handle = pot[:3, :3] @ self.handles[k] + pot[:3, 3]
        # fingers across the bar: the closing axis (grip-site x) along the pot's y; of the two
        # such hands (turned by pi), the one nearer the current orientation
        yaw = np.arctan2(pot[1, 0], pot[0, 0]) + np.pi / 2
        R = _rz(yaw) @ _DOWN
        if np.trace(R.T @ eef[:3, :3]) < np.trace((_rz(yaw + np.pi) @ _DOWN).T @ eef[:3, :3]):
            R = _rz(yaw + np.pi) @ _DOWN
        target = np.eye(4)
        target[:3, :3] = R
        if grasped.all():  # lift together
            target[:3, 3] = handle + [0.0, 0.0, self.lift]
            return target, 1.0
        if grasped[k]:  # hold and wait for the other arm
            target[:3, 3] = handle
            return target, 1.0
        xy = float(np.linalg.norm(eef[:2, 3] - handle[:2]))
        dz = eef[2, 3] - handle[2]
        if xy < self.close_tol and abs(dz) < self.close_tol:
            target[:3, 3] = handle
            return target, 1.0
        target[:3, 3] = handle + [0.0, 0.0, min(self.hover, self.funnel * xy)]
        return target, -1.0

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        eef = tensordict.get("eef_pose").double().numpy()
        pot = tensordict.get("object_poses")[0].double().numpy()
        grasped = tensordict.get("subtask_signals").numpy().astype(bool)
        action = np.zeros(self.action_dim)
        for k, (frame, (pose, grip)) in enumerate(zip(self.frames, self.slices)):
            target, g = self.arm_target(k, eef[k], pot, grasped)
            action[pose[0]:pose[1]] = np.clip(self.kp * action_from_target(eef[k], target, frame), -1.0, 1.0)
            action[grip[0]:grip[1]] = g
        return tensordict.set("action", torch.as_tensor(action, dtype=torch.float32))


def make_two_arm_lift_expert(env) -> TwoArmLiftExpert:
    """The expert for ``env`` (``robosuite:TwoArmLift``): handle centres read from the pot model once."""
    rs = env.robosuite_env
    sim = rs.sim
    env.reset()
    pot = np.eye(4)
    bid = sim.model.body_name2id(rs.pot.root_body)
    pot[:3, :3], pot[:3, 3] = sim.data.body_xmat[bid].reshape(3, 3), sim.data.body_xpos[bid]
    handles = []
    for geoms in (rs.pot.handle0_geoms, rs.pot.handle1_geoms):
        p = sim.data.geom_xpos[sim.model.geom_name2id(geoms[0])]  # the bar's centre geom
        handles.append(np.linalg.inv(pot) @ np.r_[p, 1.0])
    return TwoArmLiftExpert(np.array(handles)[:, :3], env.controller_frames())
