"""Analytic-IK expert for the ``zoo:reach-<N>dof`` arms.

It reads only the observation ``[q (N), eef (3), target (3)]``, so the same expert
drives the simulated arm and a real one whose target comes from a detector.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from ...envs.zoo_arm import ARMS, ArmKinematics

__all__ = ["ZooReachExpert", "make_ik_baseline"]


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


def make_ik_baseline(env: EnvBase) -> ZooReachExpert:
    """The analytic-IK controller of a ``zoo:reach-<N>dof`` env (the model-free baseline of the MBRL study).

    Steps towards :meth:`ArmKinematics.ik`'s joint solution, ``a = clip((q* − q)/max_delta, −1, 1)``
    (:class:`ZooReachExpert`).

    >>> from robozoo.envs import make_env
    >>> make_ik_baseline(make_env("zoo:reach-4dof")).arm.dof
    4
    """
    arm = getattr(env, "arm", None)
    if arm is None:
        raise ValueError(f"make_ik_baseline: {getattr(env, 'spec', type(env).__name__)!r} is not a zoo arm; the IK "
                         "baseline needs a zoo:reach-<N>dof env (it reads env.arm and env.max_delta)")
    return ZooReachExpert(arm, env.max_delta)
