"""Networks of the actor-critic agents: the batched critic ensemble and the tanh-Gaussian actor.

:class:`EnsembleCritic` holds the ``E`` Q-networks of RLPD (Ball et al. 2023, Sec. 4,
design choices 2 and 3) as one module with stacked parameters: a hidden layer is ``E``
Linear layers written as one ``torch.baddbmm`` (weight ``[E, in, out]``, bias
``[E, 1, out]``), then a LayerNorm with per-member affine parameters ``[E, 1, out]``, then
ReLU, so all ``E`` members run in one forward and one backward. Why not
``tensordict.nn.EnsembleModule``: docs/ARCHITECTURE.md ("Performance notes").

:func:`make_actor` builds SAC's tanh-Gaussian policy (Haarnoja et al. 2018, App. C) as a
torchrl :class:`~torchrl.modules.ProbabilisticActor` over
:class:`~torchrl.modules.TanhNormal`, so collectors and :func:`robozoo.collectors.evaluate`
use it as any TorchRL policy; :func:`tanh_normal_sample` is the reparameterised sample and
its log-density that the losses use (computed from the pre-tanh value, so it stays exact
when the tanh saturates).
"""

from __future__ import annotations

import math
from typing import Literal, Sequence

import torch
import torch.nn.functional as F
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType
from torchrl.modules import ProbabilisticActor, TanhNormal

__all__ = ["ObservationNormalizer", "EnsembleLinear", "EnsembleLayerNorm", "EnsembleCritic", "TanhGaussianNet", "make_actor",
           "tanh_normal_sample", "actor_bounds", "ActorNetwork"]

_LOG2 = math.log(2.0)


class EnsembleLinear(nn.Module):
    """``E`` independent ``nn.Linear`` layers as one batched matmul.

    Args:
        num_members: ``E``.
        in_features, out_features: as for ``nn.Linear``.
        init: ``"torch"`` draws every member like ``nn.Linear`` (weight and bias uniform in
            ``±1/sqrt(in)``); ``"xavier"`` uses Xavier-uniform weights and zero biases, as
            the RLPD reference code (flax ``Dense`` with ``xavier_uniform``) does. Members
            are drawn independently either way.

    Shapes: ``weight [E, in, out]``, ``bias [E, 1, out]``; input ``[B, in]`` (shared by all
    members) or ``[E', B, in]`` (one slice per selected member); output ``[E', B, out]``.
    """

    def __init__(self, num_members: int, in_features: int, out_features: int, *,
                 init: Literal["torch", "xavier"] = "torch") -> None:
        super().__init__()
        self.num_members, self.in_features, self.out_features, self.init = num_members, in_features, out_features, init
        self.weight = nn.Parameter(torch.empty(num_members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(num_members, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Redraw every member's weight and bias independently."""
        with torch.no_grad():
            if self.init == "torch":
                bound = 1.0 / math.sqrt(self.in_features)  # nn.Linear: kaiming_uniform(a=sqrt(5))
                self.weight.uniform_(-bound, bound)
                self.bias.uniform_(-bound, bound)
            elif self.init == "xavier":
                bound = math.sqrt(6.0 / (self.in_features + self.out_features))
                self.weight.uniform_(-bound, bound)
                self.bias.zero_()
            else:
                raise ValueError(f"EnsembleLinear: init must be 'torch' or 'xavier', got {self.init!r}")

    def forward(self, x: Tensor, weight: Tensor | None = None, bias: Tensor | None = None) -> Tensor:
        """``x @ W_e + b_e`` for every member ``e`` (or for the given stacked ``weight``/``bias``)."""
        w = self.weight if weight is None else weight
        b = self.bias if bias is None else bias
        if x.dim() == 2:
            x = x.expand(w.shape[0], *x.shape)
        if torch.compiler.is_compiling():
            return torch.bmm(x, w) + b  # inductor fuses the bias into the next kernel (baddbmm copies it first)
        return torch.baddbmm(b, x, w)

    def extra_repr(self) -> str:
        return f"num_members={self.num_members}, in_features={self.in_features}, out_features={self.out_features}"


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over the feature dim with per-member affine parameters ``[E, 1, out]``.

    ``eps`` defaults to 1e-6, flax's ``nn.LayerNorm`` default (the RLPD reference code).
    """

    def __init__(self, num_members: int, features: int, *, eps: float = 1e-6) -> None:
        super().__init__()
        self.features, self.eps = features, eps
        self.weight = nn.Parameter(torch.ones(num_members, 1, features))
        self.bias = nn.Parameter(torch.zeros(num_members, 1, features))

    def forward(self, x: Tensor, weight: Tensor | None = None, bias: Tensor | None = None) -> Tensor:
        w = self.weight if weight is None else weight
        b = self.bias if bias is None else bias
        return torch.addcmul(b, F.layer_norm(x, (self.features,), eps=self.eps), w)


class ObservationNormalizer(nn.Module):
    """Fixed input standardisation ``(s - loc) / scale`` (buffers: saved with the network, never trained).

    Raw robot observations mix radians (~1) with metres (~0.1) and need centimetre
    precision (why it matters: docs/ARCHITECTURE.md, "RLPD's default task"). The stats come from
    random-policy rollouts (:func:`robozoo.collectors.observation_stats`), as TorchRL's
    ``ObservationNorm.init_stats`` computes them.

    >>> norm = ObservationNormalizer(torch.tensor([1.0, 0.0]), torch.tensor([2.0, 0.5]))
    >>> norm(torch.tensor([[3.0, 1.0]]))
    tensor([[1., 2.]])
    """

    def __init__(self, loc: Tensor, scale: Tensor, *, min_scale: float = 1e-3) -> None:
        super().__init__()
        loc, scale = torch.as_tensor(loc, dtype=torch.float32), torch.as_tensor(scale, dtype=torch.float32)
        if loc.shape != scale.shape or loc.dim() != 1:
            raise ValueError(f"ObservationNormalizer: loc and scale must be [|S|] vectors of one shape, got "
                             f"{list(loc.shape)} and {list(scale.shape)}")
        if not (torch.isfinite(loc).all() and torch.isfinite(scale).all()):
            raise ValueError("ObservationNormalizer: loc/scale contain NaN or inf; recompute the stats from finite data")
        self.register_buffer("loc", loc)
        self.register_buffer("inv_scale", 1.0 / scale.clamp_min(min_scale))  # constant dims: scale 1e-3, not 0

    def forward(self, observation: Tensor) -> Tensor:
        return (observation - self.loc) * self.inv_scale


def _normalizer(obs_stats: tuple[Tensor, Tensor] | None) -> ObservationNormalizer | None:
    return None if obs_stats is None else ObservationNormalizer(*obs_stats)


class EnsembleCritic(nn.Module):
    """``E`` Q-networks ``Q_i(s, a)`` with stacked parameters, run as one batched module.

    Each of the ``depth`` hidden layers is Linear -> LayerNorm -> ReLU (the last hidden
    layer too), then a Linear head to one value with no LayerNorm (Ball et al. 2023,
    Sec. 4, design choice 2: LayerNorm mitigates catastrophic overestimation).
    ``layernorm=False`` drops every LayerNorm (the paper's ablation).

    Args:
        observation_dim: ``|S|``, the flat observation size.
        action_dim: ``|A|``.
        num_qs: ``E``, the ensemble size (RLPD: 10).
        hidden: width of every hidden layer (256).
        depth: number of hidden layers (2 or 3; any ``>= 1`` works).
        layernorm: LayerNorm after every hidden Linear.
        init: per-member initialisation, see :class:`EnsembleLinear`.
        obs_stats: optional ``(loc, scale)`` of the observation: inputs are standardised
            first (:class:`ObservationNormalizer`); the action, already in ``[-1, 1]``, is not.

    Shapes (``forward``): ``observation [B, |S|]`` and ``action [B, |A|]`` are shared by all
    members; ``[E', B, ·]`` inputs give member ``i`` its own slice. Output ``[E', B, 1]``
    with ``E' = E``, or ``len(members)`` when ``members`` is given.

    >>> critic = EnsembleCritic(3, 2, num_qs=4, hidden=8)
    >>> critic(torch.randn(5, 3), torch.randn(5, 2)).shape
    torch.Size([4, 5, 1])
    >>> critic(torch.randn(5, 3), torch.randn(5, 2), members=torch.tensor([0, 2])).shape
    torch.Size([2, 5, 1])
    """

    def __init__(self, observation_dim: int, action_dim: int, *, num_qs: int = 10, hidden: int = 256, depth: int = 2,
                 layernorm: bool = True, init: Literal["torch", "xavier"] = "torch",
                 obs_stats: tuple[Tensor, Tensor] | None = None) -> None:
        super().__init__()
        if num_qs < 1 or depth < 1 or hidden < 1:
            raise ValueError(f"EnsembleCritic: num_qs, depth and hidden must be >= 1, got num_qs={num_qs}, "
                             f"depth={depth}, hidden={hidden}")
        self.observation_dim, self.action_dim = observation_dim, action_dim
        self.num_qs, self.hidden, self.depth, self.layernorm = num_qs, hidden, depth, layernorm
        dims = [observation_dim + action_dim] + [hidden] * depth
        self.linears = nn.ModuleList(EnsembleLinear(num_qs, i, o, init=init) for i, o in zip(dims[:-1], dims[1:]))
        self.norms = nn.ModuleList(EnsembleLayerNorm(num_qs, hidden) for _ in range(depth)) if layernorm else None
        self.head = EnsembleLinear(num_qs, hidden, 1, init=init)
        self.normalizer = _normalizer(obs_stats)

    def _check(self, name: str, x: Tensor, dim: int, members: int) -> None:
        if x.dim() not in (2, 3) or x.shape[-1] != dim or (x.dim() == 3 and x.shape[0] != members):
            raise ValueError(f"EnsembleCritic: {name} must be [B, {dim}] (shared by all members) or "
                             f"[{members}, B, {dim}] (one slice per member), got {list(x.shape)}; flatten extra "
                             "batch dims first")

    def forward(self, observation: Tensor, action: Tensor, *, members: Tensor | None = None,
                detach_params: bool = False) -> Tensor:
        """Every member's (or the selected members') ``Q_i(s, a)``.

        Args:
            observation: ``[B, |S|]`` or ``[E', B, |S|]``.
            action: ``[B, |A|]`` or ``[E', B, |A|]``.
            members: optional int64 ``[E']`` indices: evaluate only those members (their
                parameters are gathered, so a target over ``Z`` of ``E`` members costs ``Z/E``
                of a full forward).
            detach_params: use detached parameters, so a backward reaches the inputs (the
                actor's action) but computes no parameter gradients (SAC's actor step).

        Returns:
            ``[E', B, 1]``.
        """
        n = self.num_qs if members is None else members.shape[0]
        self._check("observation", observation, self.observation_dim, n)
        self._check("action", action, self.action_dim, n)
        if self.normalizer is not None:
            observation = self.normalizer(observation)
        if observation.dim() != action.dim():
            observation = observation.expand(n, *observation.shape[-2:]) if observation.dim() == 2 else observation
            action = action.expand(n, *action.shape[-2:]) if action.dim() == 2 else action
        h = torch.cat([observation, action], -1)
        layers = [*zip(self.linears, self.norms if self.norms is not None else [None] * self.depth), (self.head, None)]
        for linear, norm in layers:
            h = linear(h, *self._params(linear, members, detach_params))
            if norm is not None:
                h = norm(h, *self._params(norm, members, detach_params))
            if linear is not self.head:
                h = h.relu_()
        return h

    @staticmethod
    def _params(module: nn.Module, members: Tensor | None, detach: bool) -> tuple[Tensor, Tensor]:
        w, b = module.weight, module.bias
        if detach:
            w, b = w.detach(), b.detach()
        if members is not None:
            w, b = w.index_select(0, members), b.index_select(0, members)
        return w, b

    def extra_repr(self) -> str:
        return f"num_qs={self.num_qs}, hidden={self.hidden}, depth={self.depth}, layernorm={self.layernorm}"


class TanhGaussianNet(nn.Module):
    """SAC's policy trunk: MLP -> (loc, scale) of the pre-tanh Gaussian.

    ReLU MLP (no LayerNorm), then two Linear heads for the mean and the log std; the log
    std is clipped to ``[log_std_min, log_std_max]`` (-20, 2 as in the RLPD reference code).

    >>> net = TanhGaussianNet(3, 2, hidden=(8, 8))
    >>> [t.shape for t in net(torch.randn(5, 3))]
    [torch.Size([5, 2]), torch.Size([5, 2])]
    """

    def __init__(self, observation_dim: int, action_dim: int, *, hidden: Sequence[int] = (256, 256),
                 log_std_min: float = -20.0, log_std_max: float = 2.0,
                 obs_stats: tuple[Tensor, Tensor] | None = None) -> None:
        super().__init__()
        self.normalizer = _normalizer(obs_stats)
        layers: list[nn.Module] = []
        d = observation_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        self.trunk = nn.Sequential(*layers)
        self.head = nn.Linear(d, 2 * action_dim)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(self, observation: Tensor) -> tuple[Tensor, Tensor]:
        if self.normalizer is not None:
            observation = self.normalizer(observation)
        loc, log_std = self.head(self.trunk(observation)).chunk(2, -1)
        return loc, log_std.clamp(self.log_std_min, self.log_std_max).exp()


def tanh_normal_sample(loc: Tensor, scale: Tensor, *, low: Tensor | None = None, high: Tensor | None = None,
                       generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
    """Reparameterised draw from a tanh-squashed Gaussian and its log-density.

    ``u = loc + scale * eps``, ``a = c + h * tanh(u)`` with ``c = (high + low) / 2``,
    ``h = (high - low) / 2``, and (Haarnoja et al. 2018, App. C, eq. 21)
    ``log pi(a|s) = sum_j [log N(u_j; loc_j, scale_j) - log(1 - tanh(u_j)^2) - log h_j]``,
    with ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`` (exact, no clamping).

    Args:
        loc, scale: ``[..., |A|]``.
        low, high: the action bounds ``[|A|]``; ``None`` for ``[-1, 1]``.
        generator: optional RNG for ``eps``.

    Returns:
        ``(action [..., |A|], log_prob [..., 1])``; the action carries gradients to ``loc``
        and ``scale``.

    >>> a, logp = tanh_normal_sample(torch.zeros(4, 2), torch.ones(4, 2))
    >>> a.shape, logp.shape, bool((a.abs() < 1).all())
    (torch.Size([4, 2]), torch.Size([4, 1]), True)
    """
    eps = torch.randn(loc.shape, generator=generator, dtype=loc.dtype, device=loc.device)
    u = torch.addcmul(loc, scale, eps)
    action = torch.tanh(u)
    log_n = -0.5 * eps.square() - scale.log() - 0.5 * math.log(2 * math.pi)  # log N(u; loc, scale), u - loc = scale*eps
    log_det = 2.0 * (_LOG2 - u - F.softplus(-2.0 * u))  # log(1 - tanh(u)^2)
    log_prob = (log_n - log_det).sum(-1, keepdim=True)
    if low is not None or high is not None:
        low = torch.as_tensor(-1.0 if low is None else low, dtype=loc.dtype)
        high = torch.as_tensor(1.0 if high is None else high, dtype=loc.dtype)
        half = (high - low) / 2
        action = action * half + (high + low) / 2
        log_prob = log_prob - half.log().expand(loc.shape[-1:]).sum()
    return action, log_prob


def make_actor(observation_dim: int, action_spec: Bounded | int, *, hidden: Sequence[int] = (256, 256),
               log_std_min: float = -20.0, log_std_max: float = 2.0, observation_key: str = "observation",
               action_key: str = "action", obs_stats: tuple[Tensor, Tensor] | None = None) -> ProbabilisticActor:
    """SAC's tanh-Gaussian policy as a torchrl :class:`~torchrl.modules.ProbabilisticActor`.

    Args:
        observation_dim: ``|S|``.
        action_spec: the env's (bounded) action spec, or ``|A|`` for actions in ``[-1, 1]``.
        hidden: hidden widths of the MLP (RLPD: 256, 256).
        log_std_min, log_std_max: clip of the log std.
        observation_key, action_key: tensordict keys read and written.
        obs_stats: optional ``(loc, scale)``: standardise the observation first
            (:class:`ObservationNormalizer`).

    Returns:
        a ProbabilisticActor reading ``observation`` and writing ``loc``, ``scale`` and
        ``action``: a random draw under ``ExplorationType.RANDOM`` (its default), the squashed
        mean ``tanh(loc)`` under ``DETERMINISTIC`` (evaluation).

    >>> from tensordict import TensorDict
    >>> actor = make_actor(3, 2, hidden=(8,))
    >>> actor(TensorDict({"observation": torch.randn(5, 3)}, [5]))["action"].shape
    torch.Size([5, 2])
    """
    if isinstance(action_spec, int):
        action_spec = Bounded(-torch.ones(action_spec), torch.ones(action_spec), (action_spec,))
    if not isinstance(action_spec, Bounded):
        raise TypeError(f"make_actor: action_spec must be a Bounded spec (or an int |A|), got "
                        f"{type(action_spec).__name__}; the tanh-Gaussian policy needs finite action bounds")
    action_dim = action_spec.shape[-1]
    net = TanhGaussianNet(observation_dim, action_dim, hidden=hidden, log_std_min=log_std_min, log_std_max=log_std_max,
                          obs_stats=obs_stats)
    module = TensorDictModule(net, in_keys=[observation_key], out_keys=["loc", "scale"])
    low, high = (b.reshape(-1, action_dim) for b in (action_spec.space.low, action_spec.space.high))
    if not (bool((low == low[0]).all()) and bool((high == high[0]).all())):
        raise ValueError(f"make_actor: the action bounds differ across the spec's batch dims {list(action_spec.shape[:-1])}; "
                         "pass the spec of one env (e.g. env.action_spec[0])")
    low, high = low[0].clone(), high[0].clone()  # [|A|]: a batched env's spec repeats them per env
    return ProbabilisticActor(module, in_keys=["loc", "scale"], out_keys=[action_key], spec=action_spec,
                              distribution_class=TanhNormal, distribution_kwargs={"low": low, "high": high},
                              default_interaction_type=ExplorationType.RANDOM)


def actor_bounds(actor: ProbabilisticActor) -> tuple[Tensor | None, Tensor | None]:
    """The ``(low, high)`` action bounds of a ProbabilisticActor over ``TanhNormal``.

    Returns:
        ``(low, high)`` as ``[|A|]`` tensors, or ``(None, None)`` for ``[-1, 1]`` (the
        form :func:`tanh_normal_sample` takes).

    Raises:
        TypeError: the actor's distribution is not ``TanhNormal`` (the losses need a
            tanh-Gaussian parameterised by ``loc`` and ``scale``; build it with
            :func:`make_actor`).
    """
    prob = actor.module[-1] if hasattr(actor, "module") else None
    dist_class = getattr(prob, "distribution_class", None)
    if dist_class is not TanhNormal:
        raise TypeError(f"expected a ProbabilisticActor over torchrl's TanhNormal (loc, scale), got distribution "
                        f"{getattr(dist_class, '__name__', dist_class)!r}; build the actor with make_actor()")
    kwargs = prob.distribution_kwargs
    low = torch.as_tensor(kwargs.get("low", -1.0), dtype=torch.float32)
    high = torch.as_tensor(kwargs.get("high", 1.0), dtype=torch.float32)
    if bool((low == -1).all()) and bool((high == 1).all()):
        return None, None
    return low, high


class ActorNetwork(nn.Module):
    """MLP actor ``a = mid + half · tanh(f((s − μ_s)/σ_s))`` bounded to ``[low, high]``.

    Args:
        observation_dim, action_dim: sizes.
        hidden: hidden layer sizes (ReLU).
        low, high: the action box (scalars or ``[A]``).
        obs_mean, obs_std: input standardisation (default 0, 1; :func:`distill_actor` sets them
            from the data, so the module is self-contained).
    """

    def __init__(self, observation_dim: int, action_dim: int, *, hidden: Sequence[int] = (256, 256),
                 low: float | Tensor = -1.0, high: float | Tensor = 1.0, obs_mean: Tensor | None = None,
                 obs_std: Tensor | None = None) -> None:
        super().__init__()
        sizes = [observation_dim, *hidden]
        layers: list[nn.Module] = []
        for i, o in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(i, o), nn.ReLU()]
        self.net = nn.Sequential(*layers, nn.Linear(sizes[-1], action_dim))
        low_t = torch.as_tensor(low, dtype=torch.float32).expand(action_dim)
        high_t = torch.as_tensor(high, dtype=torch.float32).expand(action_dim)
        self.register_buffer("action_mid", (high_t + low_t) / 2)
        self.register_buffer("action_half", (high_t - low_t) / 2)
        self.register_buffer("obs_mean", torch.zeros(observation_dim) if obs_mean is None else obs_mean.float().clone())
        self.register_buffer("obs_std", torch.ones(observation_dim) if obs_std is None else obs_std.float().clone())
        self.observation_dim = observation_dim

    def forward(self, observation: Tensor) -> Tensor:
        if observation.shape[-1] != self.observation_dim:
            raise ValueError(f"ActorNetwork: expected observation [..., {self.observation_dim}], got {list(observation.shape)}")
        z = self.net((observation.float() - self.obs_mean) / self.obs_std)
        return self.action_mid + self.action_half * torch.tanh(z)
