"""MT3's retrieval collector pieces (Vitiello, Dreczkowski, Johns 2025): pose estimation and the
alignment transfer (:mod:`.pose`). The task family, the demo library, language and geometry
retrieval and ``MT3Policy`` are issue 14's next steps (docs/ARCHITECTURE.md, "MT3")."""

from .pose import PoseEstimate, estimate_pose, icp, kabsch, transfer_pose, voxel_downsample, yaw_transform

__all__ = ["PoseEstimate", "estimate_pose", "icp", "kabsch", "transfer_pose", "voxel_downsample", "yaw_transform"]
