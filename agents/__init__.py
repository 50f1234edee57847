"""Losses, networks and update rules.

- :mod:`robozoo.agents.networks`: :class:`EnsembleCritic` (E stacked LayerNorm Q-networks,
  one batched module), :func:`make_actor` (SAC's tanh-Gaussian ProbabilisticActor),
  :func:`tanh_normal_sample`.
- :mod:`robozoo.agents.rlpd`: :class:`RLPDLoss` (Ball et al. 2023) and the REDQ
  :func:`subset_min` / :func:`random_subset`.
- :mod:`robozoo.agents.dqn`: :class:`ADQNLoss` (double DQN + DQfD large-margin loss on
  demo rows + L2), :class:`DiscreteBCLoss` (the ADQN paper's "ANN"), ε-greedy policy.
- :mod:`robozoo.agents.ddpg`: :class:`DDPGLoss` (Lillicrap et al.; BC term with a Q-filter,
  Nair et al. 2018), Gaussian / OU exploration.
- :mod:`robozoo.agents.dynamics`, :mod:`~robozoo.agents.planners`: MBRL: learned dynamics
  (GP, NN, SVR) and a batched CMA-ES planner behind torchrl's ``MPCPlannerBase``.
- :mod:`robozoo.agents.loss`: :class:`RobozooLoss`, the contract every loss keeps with
  :class:`robozoo.trainers.Updater`.

No loops live here (they are in :mod:`robozoo.trainers`), and nothing here imports
collectors, replay, common or trainers: a loss sees a TensorDict batch, nothing else.
"""

from .loss import RobozooLoss
from .networks import ActorNetwork, ObservationNormalizer, EnsembleCritic, EnsembleLayerNorm, EnsembleLinear, TanhGaussianNet, make_actor, tanh_normal_sample
from .rlpd import RLPDLoss, random_subset, subset_min
from .bc import BCActor, BCLoss, BCPolicy, BCRNNActor, GMMHead
from .dqn import (ADQNLoss, AnnealedEGreedyModule, DiscreteBCLoss, GreedyQValueModule, large_margin_loss,
                  make_dqn_policy, make_qnet)
from .ddpg import DDPGLoss, make_ddpg_actor, make_ddpg_exploration
from .dynamics import (DYNAMICS_MODELS, ArmKinematicsDynamics, DynamicsModel, GPDynamics, LearnedDynamics, NNDynamics,
                       SVRDynamics,
                       arm_transitions, make_dynamics, random_transitions)
from .planners import (ArmReward, ArmSearch, BatchedCMAES, CMAESPlanner, DynamicsModelEnv, HeldActionPolicy,
                       arm_observation_slices, cmaes_minimize, make_arm_planner)

__all__ = [
    "BCActor", "BCLoss", "BCPolicy", "BCRNNActor", "GMMHead",
    "RobozooLoss",
    "HeldActionPolicy",
    "make_arm_planner",
    "ArmSearch",
    "EnsembleCritic",
    "ObservationNormalizer",
    "EnsembleLinear",
    "EnsembleLayerNorm",
    "TanhGaussianNet",
    "make_actor",
    "tanh_normal_sample",
    "RLPDLoss",
    "random_subset",
    "subset_min",
    "make_qnet",
    "GreedyQValueModule",
    "AnnealedEGreedyModule",
    "make_dqn_policy",
    "large_margin_loss",
    "ADQNLoss",
    "DiscreteBCLoss",
    "make_ddpg_actor",
    "make_ddpg_exploration",
    "DDPGLoss",
    "DYNAMICS_MODELS",
    "ArmKinematicsDynamics",
    "DynamicsModel",
    "LearnedDynamics",
    "GPDynamics",
    "NNDynamics",
    "SVRDynamics",
    "arm_transitions",
    "make_dynamics",
    "random_transitions",
    "ArmReward",
    "BatchedCMAES",
    "CMAESPlanner",
    "DynamicsModelEnv",
    "arm_observation_slices",
    "cmaes_minimize",
    "ActorNetwork",
]
