"""A scripted expert for dm_control's reacher (``dmc:reacher-easy`` / ``dmc:reacher-hard``).

Closed-form inverse kinematics of the two-link planar arm followed by a joint-space PD
controller. It reads only the flat observation, so it runs on demo files and batched
TensorDicts alike.

>>> import torch
>>> from tensordict import TensorDict
>>> expert = ReacherExpert()
>>> obs = torch.tensor([[0.0, 0.0, -0.04, 0.0, 0.0, 0.0]])  # target 4 cm short of a stretched arm
>>> expert(TensorDict(observation=obs, batch_size=[1]))["action"].shape
torch.Size([1, 2])
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["ReacherExpert"]

#: Link lengths from dm_control's suite/reacher.xml: the ``hand`` body sits at x=.12 in
#: ``arm`` and the ``finger`` body at x=.12 in ``hand`` (both joints hinge about z).
L1, L2 = 0.12, 0.12
#: The wrist joint's range, ``range="-160 160"`` degrees.
WRIST_LIMIT = math.radians(160.0)


class ReacherExpert(TensorDictModuleBase):
    """IK + joint PD expert: drives the finger tip to the target and holds it there.

    The observation of the suite's reacher is ``[q (2), to_target (2), qdot (2)]``, with
    ``q = (shoulder, wrist)`` joint angles and ``to_target`` the target's xy minus the
    finger's, in the world frame. The expert

    1. recovers the target ``p* = fk(q) + to_target``,
    2. solves the IK of the two-link arm in closed form, picking the elbow branch on
       the wrist's current side and the shoulder angle nearest the current one (the
       shoulder is unlimited, so its error is wrapped into ``[-pi, pi)``),
    3. returns ``clip(kp * (q* - q) - kd * qdot, low, high)``: the motors have gear .05,
       so an action of 1 is a 0.05 N m torque.

    Args:
        kp: proportional gain on the joint error (action units per rad).
        kd: damping gain on the joint velocity (action units per rad/s).
        low, high: the action bounds (reacher's ``ctrlrange`` is ``[-1, 1]``).

    Input ``observation`` ``[..., 6]`` (any leading batch dims), output ``action``
    ``[..., 2]`` float32; deterministic.
    """

    in_keys = ["observation"]
    out_keys = ["action"]

    def __init__(self, *, kp: float = 4.0, kd: float = 0.4, low: float = -1.0, high: float = 1.0):
        super().__init__()
        if not (kp > 0 and kd >= 0 and low < high):
            raise ValueError(f"expected kp > 0, kd >= 0 and low < high, got kp={kp}, kd={kd}, low={low}, high={high}")
        self.kp, self.kd, self.low, self.high = kp, kd, low, high

    def joint_targets(self, observation: torch.Tensor) -> torch.Tensor:
        """The IK solution ``q*`` ``[..., 2]`` that puts the finger on the target.

        Args:
            observation: ``[..., 6]`` reacher observations.
        """
        obs = observation.to(torch.float64)
        q1, q2, to_target = obs[..., 0], obs[..., 1], obs[..., 2:4]
        finger = torch.stack(
            (L1 * torch.cos(q1) + L2 * torch.cos(q1 + q2), L1 * torch.sin(q1) + L2 * torch.sin(q1 + q2)), -1
        )
        x, y = (finger + to_target).unbind(-1)
        # Law of cosines for the elbow; out-of-reach targets clamp to a stretched/folded arm.
        cos_q2 = ((x * x + y * y - L1 * L1 - L2 * L2) / (2 * L1 * L2)).clamp(-1.0, 1.0)
        elbow = torch.where(q2 >= 0, 1.0, -1.0).to(obs.dtype)
        q2_star = (elbow * torch.acos(cos_q2)).clamp(-WRIST_LIMIT, WRIST_LIMIT)
        q1_star = torch.atan2(y, x) - torch.atan2(L2 * torch.sin(q2_star), L1 + L2 * torch.cos(q2_star))
        return torch.stack((q1_star, q2_star), -1)

    def action(self, observation: torch.Tensor) -> torch.Tensor:
        """The expert's action ``[..., 2]`` float32 for observations ``[..., 6]``."""
        if observation.shape[-1] != 6:
            raise ValueError(
                f"ReacherExpert expects dm_control reacher observations [..., 6] "
                f"(position 2, to_target 2, velocity 2), got shape {tuple(observation.shape)}: "
                "use it with 'dmc:reacher-easy' or 'dmc:reacher-hard'"
            )
        obs = observation.to(torch.float64)
        error = self.joint_targets(obs) - obs[..., :2]
        shoulder_error = torch.remainder(error[..., 0] + math.pi, 2 * math.pi) - math.pi
        error = torch.stack((shoulder_error, error[..., 1]), -1)
        action = self.kp * error - self.kd * obs[..., 4:6]
        return action.clamp(self.low, self.high).to(torch.float32)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set("action", self.action(tensordict.get("observation")))
        return tensordict
