"""Everything that produces trajectories: rollouts, evaluation, scripted experts, demos.

Retrieval (MT3, :mod:`.retrieval`) and augmentation (MimicGen and DexMimicGen, :mod:`.mimicgen`) are collectors too.
"""

from .demos import collect_demos, prior_demos
from .evaluate import evaluate, write_demo_video
from .experts import EXPERTS, make_expert
from .experts.zoo import make_ik_baseline
from .rollout import Episode, observation_stats, random_policy, run_episodes

__all__ = ["evaluate", "write_demo_video", "collect_demos", "prior_demos", "make_expert", "make_ik_baseline", "EXPERTS", "run_episodes", "random_policy", "observation_stats", "Episode"]
