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

from ..mimicgen.poses import interpolate_poses

__all__ = ["MT3Demo", "alignment_waypoints", "interaction_deltas", "replay_interaction"]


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
                        max_step: float = 0.02) -> np.ndarray:
    """MT3's alignment path ``[K, 4, 4]``: to a pre-approach pose ``approach_height`` above the bottleneck
    (world z, the bottleneck's orientation), then straight down onto it; position steps ≤ ``max_step``
    (m), orientation slerped on the first leg. The last waypoint is the bottleneck itself."""
    if approach_height < 0 or max_step <= 0:
        raise ValueError(f"alignment_waypoints: need approach_height >= 0 and max_step > 0, got {approach_height}, "
                         f"{max_step}")
    pre = np.array(bottleneck, dtype=np.float64)
    pre[2, 3] += approach_height
    legs = []
    for a, b in ((np.asarray(start, dtype=np.float64), pre), (pre, np.asarray(bottleneck, dtype=np.float64))):
        n = max(1, int(np.ceil(np.linalg.norm(b[:3, 3] - a[:3, 3]) / max_step)))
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
                   gripper[bottleneck_index:], dict(meta))

    def interaction_targets(self, live_bottleneck: np.ndarray) -> np.ndarray:
        """The interaction's end-effector targets ``[T + 1, 4, 4]`` from the live bottleneck pose."""
        return replay_interaction(live_bottleneck, self.deltas)
