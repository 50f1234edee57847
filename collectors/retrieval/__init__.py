"""MT3 (Vitiello, Dreczkowski, Johns 2025) as a collector: retrieval policies over a one-demo-per-task library.

- :mod:`.language`: the template parser and the language filter (:func:`candidates`).
- :mod:`.demo`: the demo record (:class:`MT3Demo`: bottleneck + end-effector-frame interaction),
  MT3's alignment path, :class:`PlanFollower` (the pose-plan policy experts and MT3 share).
- :mod:`.encoder`: the D2 descriptor, the PointNet autoencoder trained here, cosine retrieval.
- :mod:`.pose`: yaw-hypothesis + 4-DoF ICP pose estimation and the transfer Δ · T_WE*.
- :mod:`.library`: recording demos on ``zoo:tabletop`` and the HDF5 library file.
- :mod:`.policy`: :class:`MT3Policy` (Ret/BC alignment × Ret/BC interaction), :class:`MonoBCPolicy`,
  :func:`make_policy`.
- :mod:`.evaluation`: episodes with MT3's failure breakdown and pose error against the simulator.
"""

from .demo import MT3Demo, PlanFollower, alignment_waypoints, flip_gripper, interaction_deltas, replay_interaction
from .encoder import PointNetEncoder, distance_histogram, prepare_cloud, retrieve, train_autoencoder
from .language import TEMPLATES, TaskName, candidates, parse_task
from .library import build_library, read_library, record_demo, write_library
from .policy import CloudEncoder, MonoBCPolicy, MT3Policy, make_policy, train_bc_heads
from .pose import PoseEstimate, estimate_pose, icp, kabsch, transfer_pose, voxel_downsample, yaw_transform

__all__ = [
    "MT3Demo", "PlanFollower", "alignment_waypoints", "flip_gripper", "interaction_deltas", "replay_interaction",
    "PointNetEncoder", "distance_histogram", "prepare_cloud", "retrieve", "train_autoencoder",
    "TEMPLATES", "TaskName", "candidates", "parse_task",
    "build_library", "read_library", "record_demo", "write_library",
    "CloudEncoder", "MonoBCPolicy", "MT3Policy", "make_policy", "train_bc_heads",
    "PoseEstimate", "estimate_pose", "icp", "kabsch", "transfer_pose", "voxel_downsample", "yaw_transform",
]
