"""MT3's retrieval collector pieces (Vitiello, Dreczkowski, Johns 2025): the template parser and
language filter (:mod:`.language`), the demo record and its two phases (:mod:`.demo`), geometric retrieval (:mod:`.encoder`: D2 descriptor, PointNet
autoencoder, cosine retrieval), pose estimation and the alignment transfer (:mod:`.pose`). The task family, the demo library, language and geometry
retrieval and ``MT3Policy`` are issue 14's next steps (docs/ARCHITECTURE.md, "MT3")."""

from .demo import MT3Demo, alignment_waypoints, interaction_deltas, replay_interaction
from .encoder import PointNetEncoder, distance_histogram, prepare_cloud, retrieve, train_autoencoder
from .language import TEMPLATES, TaskName, candidates, parse_task
from .pose import PoseEstimate, estimate_pose, icp, kabsch, transfer_pose, voxel_downsample, yaw_transform

__all__ = ["MT3Demo", "alignment_waypoints", "interaction_deltas", "replay_interaction", "PointNetEncoder", "distance_histogram", "prepare_cloud", "retrieve", "train_autoencoder", "TEMPLATES", "TaskName", "candidates", "parse_task", "PoseEstimate", "estimate_pose", "icp", "kabsch", "transfer_pose", "voxel_downsample", "yaw_transform"]
