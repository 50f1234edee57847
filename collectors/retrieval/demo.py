"""MT3's demo record: what one demonstration keeps for reuse, and the two phases it splits into.

A demo is cut at its *bottleneck* (the end-effector pose ``T_WE*`` where interaction with the
object starts). The **alignment** phase is reproduced by reaching ``Δ · T_WE*`` on the live
object (:func:`~.pose.transfer_pose`); the **interaction** phase is kept as end-effector-frame
deltas ``D_t = T_t⁻¹ · T_{t+1}`` from the bottleneck on, with the gripper commands, and
replayed open-loop from the live bottleneck: ``T'_{t+1} = T'_t · D_t``. Deltas in the end
effector's own frame make the replay follow the object wherever alignment put the hand.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..mimicgen.poses import interpolate_poses

__all__ = ["MT3Demo", "PlanFollower", "alignment_waypoints", "interaction_deltas", "replay_interaction",
           "flip_gripper"]

#: A parallel gripper turned by π about its own z is the same grasp: ``T · FLIP``.
FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.zeros_like(T)
    R = T[..., :3, :3]
    out[..., :3, :3] = np.swapaxes(R, -1, -2)
    out[..., :3, 3] = -np.einsum("...ji,...j->...i", R, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def interaction_deltas(eef_poses: np.ndarray) -> np.ndarray:
    """``[T, 4, 4]`` end-effector poses (world) -> ``[T − 1, 4, 4]`` deltas ``T_t⁻¹ T_{t+1}`` in the end effector's frame."""
    eef_poses = np.asarray(eef_poses, dtype=np.float64)
    if eef_poses.ndim != 3 or eef_poses.shape[1:] != (4, 4) or len(eef_poses) < 2:
        raise ValueError(f"interaction_deltas: need [T >= 2, 4, 4] poses, got {eef_poses.shape}")
    return _inv(eef_poses[:-1]) @ eef_poses[1:]


def replay_interaction(start: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """The poses ``[T, 4, 4]`` of the deltas replayed from ``start`` (``T'_0 = start``, ``T'_{t+1} = T'_t D_t``)."""
    poses = [np.asarray(start, dtype=np.float64)]
    for D in np.asarray(deltas, dtype=np.float64):
        poses.append(poses[-1] @ D)
    return np.stack(poses)


def alignment_waypoints(start: np.ndarray, bottleneck: np.ndarray, *, approach_height: float = 0.08,
                        max_step: float = 0.02, max_turn: float = 0.2) -> np.ndarray:
    """MT3's alignment path ``[K, 4, 4]``: to a pre-approach pose ``approach_height`` above the bottleneck
    (world z, the bottleneck's orientation), then straight down onto it; position steps ≤ ``max_step``
    (m) and turns ≤ ``max_turn`` (rad), orientation slerped on the first leg. The last waypoint is
    the bottleneck itself."""
    if approach_height < 0 or max_step <= 0:
        raise ValueError(f"alignment_waypoints: need approach_height >= 0 and max_step > 0, got {approach_height}, "
                         f"{max_step}")
    pre = np.array(bottleneck, dtype=np.float64)
    pre[2, 3] += approach_height
    legs = []
    for a, b in ((np.asarray(start, dtype=np.float64), pre), (pre, np.asarray(bottleneck, dtype=np.float64))):
        turn = np.arccos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1.0, 1.0))
        n = max(1, int(np.ceil(np.linalg.norm(b[:3, 3] - a[:3, 3]) / max_step)), int(np.ceil(turn / max_turn)))
        legs.append(interpolate_poses(a, b, n))
    return np.concatenate(legs)


@dataclass
class MT3Demo:
    """One demo as MT3 reuses it.

    Attributes:
        task: the templated task name (:func:`~.language.parse_task`).
        cloud: ``[N, 3]`` the object's segmented point cloud at the start, world frame.
        bottleneck: ``[4, 4]`` ``T_WE*``, the end-effector pose where interaction starts.
        deltas: ``[T, 4, 4]`` the interaction as end-effector-frame deltas.
        gripper: ``[T + 1]`` the gripper command at each interaction pose (from the bottleneck on).
    """

    task: str
    cloud: np.ndarray
    bottleneck: np.ndarray
    deltas: np.ndarray
    gripper: np.ndarray
    meta: dict = field(default_factory=dict)

    @classmethod
    def from_trajectory(cls, task: str, cloud: np.ndarray, eef_poses: np.ndarray, gripper: np.ndarray,
                        bottleneck_index: int, **meta) -> "MT3Demo":
        """Cut a recorded trajectory (``eef_poses`` ``[T, 4, 4]``, ``gripper`` ``[T]``) at its bottleneck step."""
        eef_poses, gripper = np.asarray(eef_poses, dtype=np.float64), np.asarray(gripper, dtype=np.float64).reshape(-1)
        if len(gripper) != len(eef_poses):
            raise ValueError(f"MT3Demo: {len(eef_poses)} poses but {len(gripper)} gripper commands")
        if not 0 <= bottleneck_index < len(eef_poses) - 1:
            raise ValueError(f"MT3Demo: bottleneck_index {bottleneck_index} must leave at least one interaction step "
                             f"in a {len(eef_poses)}-step trajectory")
        interaction = eef_poses[bottleneck_index:]
        return cls(task, np.asarray(cloud, dtype=np.float64), interaction[0], interaction_deltas(interaction),
                   gripper[bottleneck_index:], dict(meta, bottleneck_index=bottleneck_index))

    def interaction_targets(self, live_bottleneck: np.ndarray) -> np.ndarray:
        """The interaction's end-effector targets ``[T + 1, 4, 4]`` from the live bottleneck pose."""
        return replay_interaction(live_bottleneck, self.deltas)


def flip_gripper(poses: np.ndarray) -> np.ndarray:
    """``poses · FLIP`` when the first pose's yaw is more than π/2 from the hand's yaw 0, so the wrist
    turns the short way (joint limits); a parallel gripper turned by π is the same grasp, and
    right-multiplying every pose keeps the end-effector-frame deltas between them the same motion."""
    from ...envs.tabletop import pose_yaw

    poses = np.asarray(poses, dtype=np.float64)
    return poses @ FLIP if abs(pose_yaw(poses[0])) > np.pi / 2 else poses


class PlanFollower(TensorDictModuleBase):
    """A TorchRL policy that follows a plan of grip-site poses with gripper commands, one per step.

    ``plan(td)`` (subclasses) is called at the first step of each episode (the observation's
    ``t`` is 0) and returns ``(poses [K, 4, 4], close [K] bool)``; each step then emits
    :func:`~robozoo.envs.tabletop.action_towards` the next pose from the commanded one (read
    from the observation), and holds the last pose once the plan is spent. Unbatched.
    """

    in_keys, out_keys = ["observation"], ["action"]

    def __init__(self) -> None:
        super().__init__()
        self._poses, self._close, self._k = None, None, 0

    def plan(self, td: TensorDictBase) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        from ...envs.tabletop import action_towards

        if td.batch_dims:
            raise ValueError(f"{type(self).__name__} runs one env at a time (batch_size []), got {tuple(td.batch_size)}")
        obs = td.get("observation").detach().cpu().numpy().astype(np.float64)
        if obs[-1] == 0.0 or self._poses is None:
            self._poses, self._close = self.plan(td)
            self._k = 0
        k = min(self._k, len(self._poses) - 1)
        self._k += 1
        action = action_towards(obs[6:9], float(obs[9]), self._poses[k], bool(self._close[k]))
        return td.set("action", torch.from_numpy(action))
