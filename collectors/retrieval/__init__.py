"""MT3's retrieval collector pieces (Vitiello, Dreczkowski, Johns 2025): the template parser and
language filter (:mod:`.language`), pose estimation and the alignment transfer (:mod:`.pose`). The task family, the demo library, language and geometry
retrieval and ``MT3Policy`` are issue 14's next steps (docs/ARCHITECTURE.md, "MT3")."""

from .language import TEMPLATES, TaskName, candidates, parse_task
from .pose import PoseEstimate, estimate_pose, icp, kabsch, transfer_pose, voxel_downsample, yaw_transform

__all__ = ["TEMPLATES", "TaskName", "candidates", "parse_task", "PoseEstimate", "estimate_pose", "icp", "kabsch", "transfer_pose", "voxel_downsample", "yaw_transform"]
