"""Analytic-IK expert for the ``zoo:reach-<N>dof`` arms.

It reads only the observation ``[q (N), eef (3), target (3)]``, so the same expert
drives the simulated arm and a real one whose target comes from a detector.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ...envs.zoo_arm import ARMS, ArmKinematics

__all__ = ["ZooReachExpert"]


class ZooReachExpert(TensorDictModuleBase):
    """Joint-delta action towards the IK solution: ``a = clip((q* - q) / max_delta, -1, 1)``.

    Args:
        arm: the arm's kinematics (an entry of :data:`robozoo.envs.zoo_arm.ARMS`) or its name.
        max_delta: the env's joint step for an action of 1 (rad).

    >>> from robozoo.envs import make_env
    >>> env = make_env("zoo:reach-2dof")
    >>> expert = ZooReachExpert(env.arm, env.max_delta)
    >>> expert(env.reset())["action"].shape
    torch.Size([2])
    """

    in_keys = ["observation"]
    out_keys = ["action"]

    def __init__(self, arm: ArmKinematics | str, max_delta: float):
        super().__init__()
        self.arm = ARMS[arm] if isinstance(arm, str) else arm
        self.max_delta = max_delta

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        n = self.arm.dof
        x = obs.detach().cpu().numpy().astype(np.float64)
        q, target = x[..., :n], x[..., n + 3 : n + 6]
        q_star = self.arm.ik(target, q)
        action = np.clip((q_star - q) / self.max_delta, -1.0, 1.0)
        tensordict.set("action", torch.from_numpy(action).to(obs.device, torch.float32))
        return tensordict
