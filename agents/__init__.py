"""Losses, networks and update rules.

- :mod:`robozoo.agents.networks`: :class:`EnsembleCritic` (E stacked LayerNorm Q-networks,
  one batched module), :func:`make_actor` (SAC's tanh-Gaussian ProbabilisticActor),
  :func:`tanh_normal_sample`.
- :mod:`robozoo.agents.rlpd`: :class:`RLPDLoss` (Ball et al. 2023) and the REDQ
  :func:`subset_min` / :func:`random_subset`.
- :mod:`robozoo.agents.update`: :class:`Updater` (UTD loop, Polyak targets, Adam), shared
  by the actor-critic agents; :func:`tune_malloc` (CPU allocator setting).
"""

from .networks import EnsembleCritic, EnsembleLayerNorm, EnsembleLinear, TanhGaussianNet, make_actor, tanh_normal_sample
from .rlpd import RLPDLoss, random_subset, subset_min
from .update import Updater, soft_update_, tune_malloc

__all__ = [
    "EnsembleCritic",
    "EnsembleLinear",
    "EnsembleLayerNorm",
    "TanhGaussianNet",
    "make_actor",
    "tanh_normal_sample",
    "RLPDLoss",
    "random_subset",
    "subset_min",
    "Updater",
    "soft_update_",
    "tune_malloc",
]
