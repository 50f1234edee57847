"""DQN / ADQN: the Q-network, greedy and ε-greedy policies, the ADQN loss, the BC ("ANN") baseline, pre-training.

ADQN (Q-learning + ANN from demonstrations, Kinova Gen3 study, 2025) is DQN pre-trained
offline on demos, then trained online on TD + a large-margin loss on demo samples, the
demos kept in replay. Its loss is DQfD's (Hester et al. 2018, Sec. 3)::

    J(Q) = J_DQ(Q) + λ_1 J_n(Q) + λ J_E(Q) + λ_L2 J_L2(Q)

- ``J_DQ``: the double-DQN TD loss (van Hasselt et al. 2016): the online network picks the
  next action, the target network evaluates it,
  ``y = r + γ^k (1 − d) Q'(s', argmax_a Q(s', a))``, squared error (or Huber) per sample,
  weighted by the prioritised sampler's importance weights ``w`` (Schaul et al. 2016:
  ``mean_b w_b δ_b²``). ``k = 1`` unless the batch carries n-step transitions (below).
- ``J_E``: the large-margin loss on demo rows only (:func:`large_margin_loss`),
  ``max_a [Q(s, a) + l(a_E, a)] − Q(s, a_E)`` with ``l = 0`` for ``a = a_E`` and
  ``margin`` (0.8, DQfD) otherwise, masked by the batch's ``is_demo`` flag.
- ``J_n``: the same TD error against DQfD's n-step target
  ``y_n = c R^(n) + γ^k (1 − d_k) Q'(s_{t+k}, argmax_a Q(s_{t+k}, a))`` from the batch's
  ``nstep`` entries (:mod:`robozoo.replay.nstep`: ``k = n`` = 10 in DQfD, fewer at the
  episode's end), weighted by ``lambda_nstep`` (λ_1; 0, the default, leaves it out). It
  carries the goal reward back ``n`` steps per target copy instead of one.
- ``J_L2``: L2 regularisation of the online network, written as the explicit term
  ``(λ_L2 / 2) Σ θ²`` (DQfD: λ_L2 = 1e-5). Its gradient ``λ_L2 θ`` is exactly what
  ``torch.optim.Adam(weight_decay=λ_L2)`` adds, but the shared
  :class:`~robozoo.trainers.Updater` builds its optimisers without weight decay, so the
  term lives in the loss.

The loss is a *per-sample* DQfD loss averaged over the whole batch:
``mean_b [w_b ℓ(δ_b) + λ 1[demo_b] J_E,b]``; with 50/50 symmetric batches the margin term's
effective weight is therefore ``λ/2``. ``λ = 0`` (or a batch without demo rows) is plain
double DQN; ``double_dqn=False`` is DQN's ``max_a Q'(s', a)`` target.

Priorities: :meth:`ADQNLoss.critic_loss` returns the per-sample ``|δ|`` as ``td_error`` ``[B]``
(also written into the batch, as torchrl's losses do) for ``buffer.update_priority``. The
target network is a hard copy every ``C`` critic steps (``Updater(tau=1, target_update_period=C)``)
or Polyak-averaged. Why not torchrl's ``DQNLoss``, and how torchrl's n-step windows read:
docs/ARCHITECTURE.md ("Losses").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.data import OneHot, TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import MLP, EGreedyModule, QValueModule
from torchrl.objectives.utils import distance_loss

from .batch import read_bootstrap
from .loss import DemoTransitionKeys, RobozooLoss
from .networks import ObservationNormalizer

__all__ = ["make_qnet", "GreedyQValueModule", "AnnealedEGreedyModule", "make_dqn_policy", "large_margin_loss",
           "ADQNLoss", "DiscreteBCLoss"]


def make_qnet(observation_dim: int, num_actions: int, *, hidden: Sequence[int] = (128, 128),
              obs_stats: tuple[Tensor, Tensor] | None = None) -> nn.Module:
    """The Q-network: a ReLU MLP from the flat observation to one value per discrete action.

    Args:
        observation_dim: ``|S|``.
        num_actions: ``|A|``, the number of discrete actions.
        hidden: hidden widths (ADQN: two layers of 128).
        obs_stats: optional ``(loc, scale)`` standardising the input first
            (:class:`~robozoo.agents.networks.ObservationNormalizer`, saved with the network).

    Returns:
        a torchrl :class:`~torchrl.modules.MLP` mapping ``[B, |S|]`` to ``[B, |A|]`` (behind
        the normaliser in an ``nn.Sequential`` when ``obs_stats`` is given).

    >>> make_qnet(3, 4)(torch.zeros(5, 3)).shape
    torch.Size([5, 4])
    """
    if observation_dim < 1 or num_actions < 2:
        raise ValueError(f"make_qnet: observation_dim must be >= 1 and num_actions >= 2, got {observation_dim} "
                         f"and {num_actions}")
    mlp = MLP(in_features=observation_dim, out_features=num_actions, num_cells=list(hidden), activation_class=nn.ReLU)
    return mlp if obs_stats is None else nn.Sequential(ObservationNormalizer(*obs_stats), mlp)


def _num_actions(action_spec: TensorSpec | int) -> int:
    if isinstance(action_spec, int):
        return action_spec
    if not isinstance(action_spec, OneHot):
        raise TypeError(f"expected a OneHot action spec (a discrete robozoo env's env.action_spec) or the number of "
                        f"actions, got {type(action_spec).__name__}; DQN needs discrete one-hot actions")
    return int(action_spec.shape[-1])


class GreedyQValueModule(QValueModule):
    """torchrl's :class:`~torchrl.modules.QValueModule` whose one-hot action is ONE argmax.

    torchrl's one-hot greedy action is ``(Q == max Q)``, which sets several entries when
    values tie (e.g. a freshly zeroed network) — not a valid one-hot action for the env.
    This one takes ``argmax`` (the first maximum), as ``torch.argmax`` does.

    >>> from tensordict import TensorDict
    >>> m = GreedyQValueModule(spec=OneHot(3, dtype=torch.int64))
    >>> m(TensorDict({"action_value": torch.tensor([[1.0, 1.0, 0.0]])}, [1]))["action"].tolist()
    [[1, 0, 0]]
    """

    @staticmethod
    def _one_hot(value: Tensor) -> Tensor:
        return F.one_hot(value.argmax(-1), value.shape[-1]).to(torch.long)


class AnnealedEGreedyModule(EGreedyModule):
    """torchrl's :class:`~torchrl.modules.EGreedyModule` that anneals ``ε`` itself, once per acting call.

    torchrl leaves the call to ``step(frames)`` to the training loop; the shared
    :class:`~robozoo.trainers.Trainer` has no hook for exploration schedules, so this
    module steps ``ε`` by the number of env slots in the TensorDict every time it explores
    (``ExplorationType.RANDOM``, as the Trainer acts). Under ``DETERMINISTIC`` (evaluation)
    it neither explores nor anneals. ``ε`` falls linearly from ``eps_init`` to ``eps_end``
    over ``annealing_num_steps`` env steps; the schedule starts after the Trainer's random
    warm-up steps, which never call the policy.
    """

    def step(self, frames: int = 1) -> None:
        """``ε ← max(ε_end, ε − frames (ε_init − ε_end) / annealing_num_steps)`` (torchrl's loop, in one op)."""
        delta = (self.eps_init - self.eps_end) / self.annealing_num_steps
        self.eps.copy_(torch.maximum(self.eps_end, self.eps - frames * delta))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = super().forward(tensordict)
        if exploration_type() in (ExplorationType.RANDOM, None):
            self.step(max(1, tensordict.batch_size.numel()))
        return tensordict


def make_dqn_policy(qnet: nn.Module, action_spec: TensorSpec | int, *, eps_init: float = 1.0, eps_end: float = 0.05,
                    annealing_num_steps: int = 10_000, observation_key: NestedKey = "observation",
                    action_key: NestedKey = "action") -> TensorDictSequential:
    """The greedy policy with ε-greedy exploration, as one TensorDict module over ``qnet``.

    Args:
        qnet: the Q-network (``[B, |S|] -> [B, |A|]``, e.g. :func:`make_qnet`), shared with the loss.
        action_spec: the env's ``OneHot`` action spec (batched or not) or ``|A|``.
        eps_init, eps_end, annealing_num_steps: the linear ε schedule over env steps
            (:class:`AnnealedEGreedyModule`); ``eps_init == eps_end`` keeps ε constant.
        observation_key, action_key: keys read and written.

    Returns:
        ``TensorDictSequential(greedy, ε-greedy)``; ``policy[0]`` is the greedy part. It writes
        ``action`` (int64 one-hot, as robozoo's discrete envs take), ``action_value`` and
        ``chosen_action_value``. Under ``ExplorationType.DETERMINISTIC`` (evaluation,
        :func:`robozoo.collectors.run_episodes`) it is greedy; under ``RANDOM`` (the Trainer)
        it takes a uniformly random action with probability ``ε``.

    >>> from tensordict import TensorDict
    >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
    >>> policy = make_dqn_policy(make_qnet(3, 4), 4, eps_init=0.5, eps_end=0.1, annealing_num_steps=8)
    >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
    ...     td = policy(TensorDict({"observation": torch.zeros(2, 3)}, [2]))
    >>> td["action"].dtype, td["action"].sum(-1).tolist(), policy[1].eps.item()
    (torch.int64, [1, 1], 0.5)
    >>> with set_exploration_type(ExplorationType.RANDOM):
    ...     _ = policy(TensorDict({"observation": torch.zeros(2, 3)}, [2]))  # 2 env steps
    >>> round(policy[1].eps.item(), 4)
    0.4
    """
    n = _num_actions(action_spec)
    if not 0.0 <= eps_end <= eps_init <= 1.0 or annealing_num_steps < 1:
        raise ValueError(f"make_dqn_policy: need 0 <= eps_end <= eps_init <= 1 and annealing_num_steps >= 1, got "
                         f"eps_init={eps_init}, eps_end={eps_end}, annealing_num_steps={annealing_num_steps}")
    spec = OneHot(n, dtype=torch.int64)  # one env's spec; EGreedyModule expands it over batch dims
    values = TensorDictModule(qnet, in_keys=[observation_key], out_keys=["action_value"])
    greedy = TensorDictSequential(values, GreedyQValueModule(spec=spec, out_keys=[action_key, "action_value",
                                                                                 "chosen_action_value"]))
    explore = AnnealedEGreedyModule(spec, eps_init=float(eps_init), eps_end=float(eps_end),
                                    annealing_num_steps=annealing_num_steps, action_key=action_key)
    return TensorDictSequential(greedy, explore)


def large_margin_loss(q: Tensor, expert_action: Tensor, margin: float = 0.8) -> Tensor:
    """DQfD's supervised large-margin loss, per sample: ``max_a [Q(s, a) + l(a_E, a)] − Q(s, a_E)``.

    ``l(a_E, a) = 0`` for ``a = a_E`` and ``margin`` otherwise (Hester et al. 2018, Sec. 3), so
    the loss is 0 exactly when the demo action beats every other action by at least
    ``margin``, and ``margin − gap`` when it leads by a smaller ``gap`` (or trails).

    Args:
        q: ``[B, |A|]``, ``Q(s, ·)``.
        expert_action: ``[B]`` int64, the demo action's index ``a_E``.
        margin: ``l`` for ``a ≠ a_E`` (DQfD: 0.8).

    Returns:
        ``[B]``, ``>= 0``; unmasked (mask it with the demo flag).

    >>> q = torch.tensor([[1.0, 2.0, 0.0], [2.0, 1.5, 0.0], [2.0, 1.0, 0.0]])
    >>> [round(x, 4) for x in large_margin_loss(q, torch.tensor([0, 0, 0]), 0.8).tolist()]  # trails by 1; leads by 0.5; by 1
    [1.8, 0.3, 0.0]
    """
    idx = expert_action.unsqueeze(-1)
    loss_margin = torch.full_like(q, float(margin)).scatter(-1, idx, 0.0)  # l(a_E, a)
    return (q + loss_margin).max(-1).values - q.gather(-1, idx).squeeze(-1)  # max_a [Q(s,a) + l(a_E,a)] − Q(s,a_E)


class _DiscreteLossBase(RobozooLoss):
    """The Q-network reads shared by :class:`ADQNLoss` and :class:`DiscreteBCLoss`."""

    value_network: nn.Module
    networks = {"critic": "value_network"}
    missing_key_hint = "rename with loss.set_keys(...)"
    networks_hint = "the Q-network's parameters or outputs"

    def _q_values(self, network: nn.Module, observation: Tensor) -> Tensor:
        q = network(observation)
        if q.dim() != 2 or q.shape[0] != observation.shape[0]:
            raise ValueError(f"{type(self).__name__}: the Q-network must map [B, |S|] to [B, |A|], got "
                             f"{list(observation.shape)} -> {list(q.shape)}")
        return q

    def _action_index(self, td: TensorDictBase, num_actions: int) -> Tensor:
        """The one-hot ``[B, |A|]`` action as indices ``[B]`` (checked: exactly one 1 per row)."""
        B = td.batch_size[0]
        action = self._read(td, self.tensor_keys.action)
        if tuple(action.shape) != (B, num_actions):
            raise ValueError(f"{type(self).__name__}: {self.tensor_keys.action!r} must be one-hot [B, |A|] = "
                             f"{[B, num_actions]}, got {list(action.shape)}; discrete robozoo envs emit int64 one-hot "
                             "actions (convert indices with torch.nn.functional.one_hot(a, |A|))")
        if not bool(((action == 0) | (action == 1)).all() & (action.sum(-1) == 1).all()):
            raise ValueError(f"{type(self).__name__}: {self.tensor_keys.action!r} must be one-hot (exactly one 1 per "
                             "row, zeros elsewhere); got rows that are not, e.g. multi-hot or NaN")
        return action.argmax(-1)


class ADQNLoss(_DiscreteLossBase):
    """ADQN / DQfD loss: double-DQN TD + λ · large margin on demo rows + L2 (see the module docstring).

    Args:
        value_network: the Q-network, ``[B, |S|] -> [B, |A|]`` (:func:`make_qnet`); its target
            copy (``target_value_network``) is made here.

    Keyword Args:
        gamma: discount ``γ`` (0.99).
        double_dqn: online argmax, target evaluation (``True``); ``False``: ``max_a Q'(s', a)``.
        lambda_margin: ``λ``, the weight of the large-margin term (DQfD: 1.0); 0 is plain (double) DQN.
        margin: ``l(a_E, a)`` for ``a ≠ a_E`` (DQfD: 0.8).
        reward_scale: the TD target uses ``reward_scale · r``: the margin is in Q units, so it
            only separates the demo action when Q's scale is a few units (DQN clips rewards to
            ±1; the Kinova task's +100/−10/−1 needs 0.01 to get there).
        lambda_l2: ``λ_L2`` of ``(λ_L2/2) Σ θ²`` over the online network (DQfD: 1e-5; 0 turns it off).
        lambda_nstep: ``λ_1``, weight of DQfD's n-step TD term ``J_n`` against the ``nstep``
            targets of :mod:`robozoo.replay.nstep` (DQfD: 1.0 with n = 10); 0 (default) leaves it out.
        loss_function: the TD error's loss, ``"l2"`` (``δ²``) or ``"smooth_l1"`` (Huber, DQN's
            error clipping), as torchrl's ``distance_loss``.
        margin_over: how ``J_E`` is averaged: ``"batch"`` (default; DQfD's per-sample loss over the
            whole batch, non-demo rows counted as 0, so its weight is ``λ × demo share``) or
            ``"demos"`` (the mean over the batch's demo rows: the weight stays ``λ`` however far
            the demo share falls; issue 18's lead, measured in docs/RESULTS.md, "ADQN").
        check_finite: raise a ValueError naming the non-finite batch entries when the loss is
            NaN/inf (one host sync per call).

    Batch keys (``_AcceptedKeys``, renamed with :meth:`set_keys`): ``observation`` ``[B, |S|]``,
    ``action`` one-hot ``[B, |A|]``, under ``next``: ``observation``, ``reward`` ``[B, 1]``,
    ``terminated`` ``[B, 1]``; ``is_demo`` ``[B, 1]`` bool (required when ``lambda_margin > 0``);
    optional ``priority_weight`` ``[B]`` (importance weights, torchrl 0.14's name; older
    torchrl wrote ``_weight``: ``set_keys(priority_weight="_weight")``) and
    ``steps_to_next_obs`` ``[B]``/``[B, 1]`` (n-step windows).

    >>> loss = ADQNLoss(make_qnet(3, 2, hidden=(8,)))
    >>> a = torch.nn.functional.one_hot(torch.tensor([0, 1, 1, 0]), 2)
    >>> batch = TensorDict({"observation": torch.randn(4, 3), "action": a, "is_demo": torch.tensor([[True], [True], [False], [False]]),
    ...     "next": {"observation": torch.randn(4, 3), "reward": torch.ones(4, 1), "terminated": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
    >>> out = loss.critic_loss(batch)
    >>> out["loss_critic"].shape, out["td_error"].shape, sorted(k for k in out.keys() if k.endswith("_loss"))
    (torch.Size([]), torch.Size([4]), ['l2_loss', 'margin_loss', 'nstep_loss', 'td_loss'])
    """

    @dataclass
    class _AcceptedKeys(DemoTransitionKeys):
        """:class:`~robozoo.agents.loss.DemoTransitionKeys` plus torchrl's optional n-step window length
        ``k`` (``steps_to_next_obs``, default ``"steps_to_next_obs"``)."""

        steps_to_next_obs: NestedKey = "steps_to_next_obs"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_critic", "td_loss", "nstep_loss", "margin_loss", "l2_loss", "q_mean", "target_mean", "demo_fraction", "td_error"]

    def __init__(self, value_network: nn.Module, *, gamma: float = 0.99, double_dqn: bool = True,
                 lambda_margin: float = 1.0, margin: float = 0.8, lambda_l2: float = 1e-5, lambda_nstep: float = 0.0,
                 reward_scale: float = 1.0, loss_function: str = "l2", margin_over: str = "batch",
                 check_finite: bool = True) -> None:
        super().__init__()
        if isinstance(value_network, TensorDictModuleBase):
            raise TypeError("ADQNLoss: pass the plain Q-network (an nn.Module [B, |S|] -> [B, |A|], e.g. make_qnet), "
                            "not the TensorDict policy built around it")
        if not 0.0 <= gamma <= 1.0 or min(lambda_margin, margin, lambda_l2, lambda_nstep) < 0:
            raise ValueError(f"ADQNLoss: need 0 <= gamma <= 1 and lambda_margin, margin, lambda_l2, lambda_nstep >= 0, "
                             f"got gamma={gamma}, lambda_margin={lambda_margin}, margin={margin}, lambda_l2={lambda_l2}, "
                             f"lambda_nstep={lambda_nstep}")
        if loss_function not in ("l2", "smooth_l1"):
            raise ValueError(f"ADQNLoss: loss_function must be 'l2' or 'smooth_l1', got {loss_function!r}")
        if margin_over not in ("batch", "demos"):
            raise ValueError(f"ADQNLoss: margin_over must be 'batch' or 'demos', got {margin_over!r}")
        self.value_network = value_network
        self._make_targets("value_network")
        self.gamma, self.double_dqn, self.loss_function = float(gamma), double_dqn, loss_function
        self.lambda_margin, self.margin, self.lambda_l2 = float(lambda_margin), float(margin), float(lambda_l2)
        self.lambda_nstep, self.margin_over = float(lambda_nstep), margin_over
        self.check_finite, self.reward_scale = check_finite, float(reward_scale)

    def td_target(self, td: TensorDictBase, *, nstep: bool = False) -> Tensor:
        """``y = c r + γ^k (1 − d) Q'(s', argmax_a Q(s', a))`` ``[B]`` (no gradient).

        One-step (``k = 1``, or ``steps_to_next_obs`` where the batch has it) from the ``next``
        entries; ``nstep=True``: DQfD's n-step target from the ``nstep`` entries
        (:mod:`robozoo.replay.nstep`), ``y_n = c R^(n) + γ^k (1 − d_k) Q'(s_{t+k}, ·)``.
        """
        k = self.tensor_keys
        B = td.batch_size[0]
        reward, terminated, next_obs, steps = read_bootstrap(
            td, self._read, nstep=nstep, reward=k.reward, terminated=k.terminated, observation=k.observation,
            one_step_steps=k.steps_to_next_obs)
        reward, not_done = reward.reshape(B), ~terminated.reshape(B)
        discount = self.gamma if steps is None else self.gamma ** steps.reshape(B).to(reward.dtype)
        with torch.no_grad():
            q_next_target = self._q_values(self.target_value_network, next_obs)  # Q'(s', ·)
            if self.double_dqn:
                a_next = self._q_values(self.value_network, next_obs).argmax(-1, keepdim=True)  # argmax_a Q(s', a): online
                next_v = q_next_target.gather(-1, a_next).squeeze(-1)  # Q'(s', a*): target (van Hasselt et al. 2016)
            else:
                next_v = q_next_target.max(-1).values  # max_a Q'(s', a) (Mnih et al. 2015)
            return self.reward_scale * reward + discount * not_done * next_v  # y = c·r + γ^k (1 − d) Q'(s', a*)

    @staticmethod
    def _weighted(per_sample: Tensor, weight: Tensor | None) -> Tensor:
        """``mean_b w_b ℓ_b`` (Schaul et al. 2016; no normalisation by Σ w), or the plain mean without weights."""
        return per_sample.mean() if weight is None else (weight * per_sample).mean()

    def l2_loss(self) -> Tensor:
        """``(λ_L2 / 2) Σ θ²`` over the online network (gradient ``λ_L2 θ``, = Adam's ``weight_decay``)."""
        return 0.5 * self.lambda_l2 * torch.stack([p.square().sum() for p in self.value_network.parameters()]).sum()

    def critic_loss(self, td: TensorDictBase) -> TensorDictBase:
        """``J = mean_b [w_b ℓ(Q(s_b, a_b) − y_b) + λ 1[demo_b] J_E(s_b)] + (λ_L2/2) Σ θ²``.

        Returns:
            a TensorDict with ``loss_critic`` (the total, with gradient to the Q-network), the
            detached parts ``td_loss``, ``margin_loss`` (already times λ), ``l2_loss``,
            ``q_mean``, ``target_mean``, ``demo_fraction``, and ``td_error`` ``[B]`` = ``|δ|``
            (also written into ``td`` under ``tensor_keys.priority``).
        """
        k = self.tensor_keys
        obs = self._read(td, k.observation)
        q_all = self._q_values(self.value_network, obs)  # Q(s, ·)  [B, |A|]
        a = self._action_index(td, q_all.shape[-1])
        q = q_all.gather(-1, a.unsqueeze(-1)).squeeze(-1)  # Q(s, a)
        y = self.td_target(td)
        weight = self._weight(td, k.priority_weight, q.dtype)
        td_loss = self._weighted(distance_loss(q, y, self.loss_function), weight)  # J_DQ = mean_b w_b ℓ(Q(s, a) − y)
        loss = td_loss
        nstep_loss = torch.zeros((), dtype=q.dtype)
        if self.lambda_nstep > 0:  # DQfD's λ_1 J_n: the same error against the n-step target y_n
            nstep_loss = self.lambda_nstep * self._weighted(distance_loss(q, self.td_target(td, nstep=True),
                                                                          self.loss_function), weight)
            loss = loss + nstep_loss
        margin_loss = torch.zeros((), dtype=q.dtype)
        demo_fraction = torch.zeros((), dtype=q.dtype)
        if self.lambda_margin > 0:
            is_demo = self._flag(td, k.is_demo, "the large-margin term needs each row's demo flag (or set lambda_margin=0)")
            j_e = torch.where(is_demo, large_margin_loss(q_all, a, self.margin), 0.0)  # J_E on demo rows only
            if self.margin_over == "demos":  # λ (1/N_D) Σ_{demo rows} J_E: the weight does not fall with the demo share
                margin_loss = self.lambda_margin * j_e.sum() / is_demo.sum().clamp(min=1)
            else:
                margin_loss = self.lambda_margin * j_e.mean()  # λ mean_b 1[demo_b] J_E,b (DQfD's per-sample form)
            loss = loss + margin_loss
            demo_fraction = is_demo.float().mean()
        l2 = self.l2_loss() if self.lambda_l2 > 0 else torch.zeros((), dtype=q.dtype)
        loss = loss + l2
        if self.check_finite:
            self._check_finite(loss, td)
        td_error = (q - y).detach().abs()
        td.set(k.priority, td_error)
        return TensorDict({"loss_critic": loss, "td_loss": td_loss.detach(), "nstep_loss": nstep_loss.detach(),
                           "margin_loss": margin_loss.detach(),
                           "l2_loss": l2.detach(), "q_mean": q.detach().mean(), "target_mean": y.mean(),
                           "demo_fraction": demo_fraction, "td_error": td_error}, [])


class DiscreteBCLoss(_DiscreteLossBase):
    """The behaviour-cloning baseline (the ADQN paper's "ANN"): cross-entropy of ``Q(s, ·)`` as logits on demo actions.

    ``L = −(1/N_D) Σ_{demo rows} log softmax(Q(s, ·))[a_E]``, non-demo rows masked out. It
    exposes ``critic_loss``/``critic_parameters``/``target_pairs`` (no target) so the same
    :class:`~robozoo.trainers.Updater` and :func:`pretrain` drive it; the Q-network it
    trains is the one :func:`make_dqn_policy` acts with (the greedy action is the argmax logit).

    Args:
        value_network: the Q-network / logits network, ``[B, |S|] -> [B, |A|]``.

    Keyword Args:
        check_finite: as for :class:`ADQNLoss`.

    Batch keys: ``observation``, one-hot ``action``, ``is_demo`` (as :class:`ADQNLoss`).

    >>> loss = DiscreteBCLoss(make_qnet(3, 2, hidden=(8,)))
    >>> batch = TensorDict({"observation": torch.randn(4, 3), "action": torch.eye(2, dtype=torch.int64).repeat(2, 1),
    ...     "is_demo": torch.ones(4, 1, dtype=torch.bool)}, [4])
    >>> sorted(loss.critic_loss(batch).keys())
    ['accuracy', 'loss_critic']
    """

    _AcceptedKeys = DemoTransitionKeys  # reads observation, action and is_demo
    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_critic", "accuracy"]

    def __init__(self, value_network: nn.Module, *, check_finite: bool = True) -> None:
        super().__init__()
        if isinstance(value_network, TensorDictModuleBase):
            raise TypeError("DiscreteBCLoss: pass the plain Q-network (an nn.Module [B, |S|] -> [B, |A|]), not a policy")
        self.value_network = value_network
        self.check_finite = check_finite

    def critic_loss(self, td: TensorDictBase) -> TensorDictBase:
        """Cross-entropy on the demo rows; returns ``loss_critic`` and the detached greedy ``accuracy`` on them."""
        k = self.tensor_keys
        logits = self._q_values(self.value_network, self._read(td, k.observation))
        a = self._action_index(td, logits.shape[-1])
        is_demo = self._flag(td, k.is_demo, "behaviour cloning needs each row's demo flag")
        n_demo = is_demo.sum().clamp_min(1)
        ce = F.cross_entropy(logits, a, reduction="none")  # −log softmax(Q(s, ·))[a_E]
        loss = torch.where(is_demo, ce, 0.0).sum() / n_demo
        if self.check_finite:
            self._check_finite(loss, td)
        accuracy = ((logits.detach().argmax(-1) == a) & is_demo).sum() / n_demo
        return TensorDict({"loss_critic": loss, "accuracy": accuracy.float()}, [])
