"""RLPD's loss: SAC with a LayerNorm critic ensemble and REDQ-style subset-min targets.

Ball, Smith, Kostrikov, Levine, "Efficient Online Reinforcement Learning with Offline
Data", ICML 2023 (Algorithm 1), on top of SAC (Haarnoja et al. 2018, "Soft Actor-Critic
Algorithms and Applications"). It follows the reference implementation
(ikostrikov/rlpd, ``sac_learner.py``) where the paper leaves a choice open:

- critic loss ``mean_{i,b} (Q_i(s_b, a_b) - y_b)^2`` (no 1/2 factor: the mean over the
  E members of each member's MSE);
- the entropy term of the target sits inside the discount: ``y = r + γ(1-d)(min Q' - α log π)``;
- temperature loss ``α (H - H̄)`` with ``H = -mean log π`` taken from the actor step;
- no target actor: ``ã' ~ π(·|s')`` from the current policy.

:class:`RLPDLoss` exposes the three parts separately (:meth:`~RLPDLoss.critic_loss`,
:meth:`~RLPDLoss.actor_loss`, :meth:`~RLPDLoss.alpha_loss`) so the update step
(:class:`robozoo.trainers.Updater`) can take ``G`` critic steps and then one actor
and one temperature step. torchrl's ``REDQLoss`` does not fit as is: it always backs up
the entropy, clamps α, uses smooth-L1 and computes all parts in one forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor, nn
from .loss import RobozooLoss, TransitionKeys
from .networks import EnsembleCritic, actor_bounds, tanh_normal_sample

__all__ = ["RLPDLoss", "random_subset", "subset_min"]


def random_subset(num_qs: int, num_min_qs: int, generator: torch.Generator | None = None) -> Tensor:
    """``Z`` distinct member indices drawn uniformly from ``{0, ..., E-1}`` (a fresh draw per call).

    >>> random_subset(10, 2, torch.Generator().manual_seed(0)).shape
    torch.Size([2])
    """
    if not 1 <= num_min_qs <= num_qs:
        raise ValueError(f"num_min_qs (Z) must be in [1, num_qs={num_qs}], got {num_min_qs}")
    return torch.randperm(num_qs, generator=generator)[:num_min_qs]


def subset_min(q: Tensor, num_min_qs: int, generator: torch.Generator | None = None) -> Tensor:
    """REDQ's in-target minimisation: the min over a fresh random subset of ``Z`` of the ``E`` members.

    Args:
        q: ``[E, B, 1]``, every member's value.
        num_min_qs: ``Z`` (RLPD: 2; 1 gives a single random critic).
        generator: optional RNG; the subset is ``random_subset(E, Z, generator)``, so the same
            generator state picks the same members in :class:`RLPDLoss`, which evaluates only
            those members instead of all ``E``.

    Returns:
        ``[B, 1]``: ``min_{i ∈ Z} q_i`` (Ball et al. 2023, Alg. 1; Chen et al. 2021, REDQ).

    >>> q = torch.tensor([[[3.0]], [[1.0]], [[2.0]]])  # E=3, B=1
    >>> subset_min(q, 3).item()
    1.0
    """
    if q.dim() != 3:
        raise ValueError(f"subset_min: q must be [E, B, 1], got {list(q.shape)}")
    return q.index_select(0, random_subset(q.shape[0], num_min_qs, generator)).min(0).values


class RLPDLoss(RobozooLoss):
    """RLPD / SAC losses over a batched critic ensemble.

    Args:
        actor_network: the tanh-Gaussian policy, a ProbabilisticActor over ``TanhNormal``
            that writes ``loc`` and ``scale`` (:func:`robozoo.agents.networks.make_actor`).
        critic_network: the ``E``-member :class:`~robozoo.agents.networks.EnsembleCritic`; its
            target copy (``target_critic_network``) is made here.

    Keyword Args:
        num_min_qs: ``Z``, the target subset size (RLPD: 2; REDQ's ``M``).
        gamma: discount ``γ`` (0.99).
        backup_entropy: subtract ``α log π(ã'|s')`` in the target (SAC's soft backup).
        target_entropy: ``H̄``; default ``-|A|/2`` (the RLPD reference code).
        alpha_init: initial temperature ``α`` (1.0); ``log_alpha`` is the learned parameter.
        reward_scale, reward_bias: the target uses ``scale·r + bias`` (1, 0: the raw reward).
            Sparse 0/1 tasks give Q gaps of ``γ^k − γ^{k+1} ≈ 0.01`` between a k- and a
            (k+1)-step path, which the entropy term drowns; a bias of −1 (reward −1 per
            step, 0 on success) makes that gap ≈ 1. The reference setups do the same for
            antmaze (IQL/RLPD ``reward − 1``; WSRL's RLPD runs ``scale 10, bias −5``).
        generator: optional RNG for the target subsets and the policy noise (default: torch's
            global RNG, seeded by :func:`robozoo.common.seed_everything`).

    Batch keys (``_AcceptedKeys``, renamed with :meth:`set_keys`): ``observation``,
    ``action`` ``[B, |A|]``, and under ``next``: ``observation``, ``reward`` ``[B, 1]``,
    ``terminated`` ``[B, 1]`` (``done`` is not used: truncation still bootstraps).

    >>> from robozoo.agents.networks import EnsembleCritic, make_actor
    >>> loss = RLPDLoss(make_actor(3, 2, hidden=(8,)), EnsembleCritic(3, 2, num_qs=4, hidden=8))
    >>> batch = TensorDict({"observation": torch.randn(5, 3), "action": torch.rand(5, 2) * 2 - 1, "next": {
    ...     "observation": torch.randn(5, 3), "reward": torch.randn(5, 1),
    ...     "terminated": torch.zeros(5, 1, dtype=torch.bool)}}, [5])
    >>> out = loss(batch)
    >>> sorted(k for k in out.keys() if k.startswith("loss_"))
    ['loss_actor', 'loss_alpha', 'loss_critic']
    """

    @dataclass
    class _AcceptedKeys(TransitionKeys):
        """:class:`~robozoo.agents.loss.TransitionKeys` plus where :meth:`RLPDLoss.actor_loss` writes
        ``log π(ã|s)`` for :meth:`RLPDLoss.alpha_loss` (``sample_log_prob``, default ``"action_log_prob"``)."""

        sample_log_prob: NestedKey = "action_log_prob"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_critic", "loss_actor", "loss_alpha", "alpha", "entropy", "q_mean", "target_mean"]
    networks = {"critic": "critic_network", "actor": "actor_network"}

    def __init__(self, actor_network: ProbabilisticTensorDictSequential, critic_network: EnsembleCritic, *,
                 num_min_qs: int = 2, gamma: float = 0.99, backup_entropy: bool = True,
                 target_entropy: float | None = None, alpha_init: float = 1.0,
                 reward_scale: float = 1.0, reward_bias: float = 0.0,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        if not isinstance(critic_network, EnsembleCritic):
            raise TypeError(f"RLPDLoss: critic_network must be an EnsembleCritic, got {type(critic_network).__name__}")
        if not 1 <= num_min_qs <= critic_network.num_qs:
            raise ValueError(f"RLPDLoss: num_min_qs (Z) must be in [1, num_qs={critic_network.num_qs}], got {num_min_qs}")
        if alpha_init <= 0:
            raise ValueError(f"RLPDLoss: alpha_init must be > 0, got {alpha_init}")
        self.actor_network = actor_network
        self.critic_network = critic_network
        self._make_targets("critic_network")
        low, high = actor_bounds(actor_network)
        self.register_buffer("action_low", low)
        self.register_buffer("action_high", high)
        self.num_qs, self.num_min_qs, self.gamma, self.backup_entropy = critic_network.num_qs, num_min_qs, gamma, backup_entropy
        self.target_entropy = -critic_network.action_dim / 2 if target_entropy is None else float(target_entropy)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(alpha_init)))
        self.reward_scale, self.reward_bias = float(reward_scale), float(reward_bias)
        self.generator = generator
        self._actor_in_key = actor_network.in_keys[0]
        first = actor_network.module[0]
        direct = (isinstance(first, TensorDictModule) and list(first.in_keys) == [self._actor_in_key]
                  and list(first.out_keys) == ["loc", "scale"])
        self._actor_net = (first.module,) if direct else ()  # a tuple: not registered twice as a submodule

    @property
    def alpha(self) -> Tensor:
        """The temperature ``α = exp(log_alpha)``, detached."""
        return self.log_alpha.detach().exp()

    # -- the policy ------------------------------------------------------------------------------
    def _policy(self, observation: Tensor) -> tuple[Tensor, Tensor]:
        """``ã ~ π(·|s)`` (reparameterised) and ``log π(ã|s)`` ``[B, 1]``."""
        if self._actor_net:  # skip the TensorDict round trip (~0.15 ms per call)
            loc, scale = self._actor_net[0](observation)
        else:
            params = self.actor_network.get_dist_params(TensorDict({self._actor_in_key: observation}, observation.shape[:-1]))
            loc, scale = params.get("loc"), params.get("scale")
        return tanh_normal_sample(loc, scale, low=self.action_low, high=self.action_high, generator=self.generator)

    # -- the three losses ------------------------------------------------------------------------
    def td_target(self, td: TensorDictBase) -> Tensor:
        """The soft TD target ``y`` ``[B, 1]`` (no gradient); a fresh subset and ``ã'`` per call."""
        k = self.tensor_keys
        B = td.batch_size[0]
        reward = self._read(td, ("next", k.reward), (B, 1))
        if self.reward_scale != 1.0 or self.reward_bias != 0.0:
            reward = self.reward_scale * reward + self.reward_bias  # r ← scale·r + bias (a shaping of the task, not of the data)
        terminated = self._read(td, ("next", k.terminated), (B, 1))
        next_obs = self._read(td, ("next", k.observation), (B, self.critic_network.observation_dim))
        with torch.no_grad():
            next_action, next_log_prob = self._policy(next_obs)  # ã' ~ π(·|s')
            members = random_subset(self.num_qs, self.num_min_qs, self.generator)  # Z ⊂ {1..E}, |Z| = Z
            next_q = self.target_critic_network(next_obs, next_action, members=members).min(0).values  # min_{i∈Z} Q'_i(s', ã')
            if self.backup_entropy:
                next_q = next_q - self.alpha * next_log_prob  # soft value: − α log π(ã'|s')  (Haarnoja et al. 2018, eq. 3)
            # y = r + γ (1 − d) (min_{i∈Z} Q'_i(s', ã') − α log π(ã'|s'))   (Ball et al. 2023, Alg. 1)
            return reward + self.gamma * (~terminated.bool()) * next_q

    def critic_loss(self, td: TensorDictBase) -> TensorDictBase:
        """``L(θ) = (1/E) Σ_i mean_b (Q_θi(s_b, a_b) − y_b)²`` (Ball et al. 2023, Alg. 1, critic update).

        Returns:
            a TensorDict with ``loss_critic`` (scalar, with gradient to the critic), and
            detached ``q_mean`` and ``target_mean``.
        """
        k = self.tensor_keys
        y = self.td_target(td)
        B, critic = td.batch_size[0], self.critic_network
        obs, action = self._read(td, k.observation, (B, critic.observation_dim)), self._read(td, k.action, (B, critic.action_dim))
        q = critic(obs, action)  # [E, B, 1]
        loss = (q - y).square().mean()  # mean over the E members and the batch, as ikostrikov/rlpd
        return TensorDict({"loss_critic": loss, "q_mean": q.detach().mean(), "target_mean": y.mean()}, [])

    def actor_loss(self, td: TensorDictBase) -> TensorDictBase:
        """``J(φ) = mean_b [α log π(ã|s) − (1/E) Σ_i Q_θi(s, ã)]``, ``ã ~ π(·|s)``.

        Ball et al. 2023, Alg. 1 (actor update over the mean of all E critics); Haarnoja et
        al. 2018, eq. 7.

        The critic runs with detached parameters (gradients reach only the actor). Writes the
        detached ``log π(ã|s)`` into ``td`` under ``sample_log_prob`` for :meth:`alpha_loss`.

        Returns:
            a TensorDict with ``loss_actor`` and the detached ``entropy`` ``H = −mean log π``.
        """
        obs = self._read(td, self.tensor_keys.observation, (td.batch_size[0], self.critic_network.observation_dim))
        action, log_prob = self._policy(obs)  # ã ~ π(·|s), reparameterised
        q = self.critic_network(obs, action, detach_params=True).mean(0)  # (1/E) Σ_i Q_θi(s, ã): the mean of ALL E critics
        loss = (self.alpha * log_prob - q).mean()  # α log π(ã|s) − Q̄(s, ã)
        td.set(self.tensor_keys.sample_log_prob, log_prob.detach())
        return TensorDict({"loss_actor": loss, "entropy": -log_prob.detach().mean()}, [])

    def alpha_loss(self, td: TensorDictBase) -> TensorDictBase:
        """``J(α) = α (H − H̄)`` with ``H = −mean log π(ã|s)`` (Haarnoja et al. 2018, eq. 18, as ikostrikov/rlpd writes it).

        Reads ``log π`` from ``td[sample_log_prob]`` (written by :meth:`actor_loss`), or draws
        fresh actions from the policy when it is absent.

        Returns:
            a TensorDict with ``loss_alpha`` (gradient to ``log_alpha``) and the detached ``alpha``.
        """
        log_prob = td.get(self.tensor_keys.sample_log_prob, None)
        if log_prob is None:
            with torch.no_grad():
                _, log_prob = self._policy(self._read(td, self.tensor_keys.observation))
        entropy = -log_prob.detach().mean()
        loss = self.log_alpha.exp() * (entropy - self.target_entropy)  # α (H − H̄)
        return TensorDict({"loss_alpha": loss, "alpha": self.alpha}, [])
