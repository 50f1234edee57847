"""The shared update step: the update-to-data loop, soft target updates and optimisers.

One :class:`Updater` serves every robozoo loss (:class:`robozoo.agents.RobozooLoss`, whose
module docstring lists the parts it calls). Per env step (:meth:`Updater.step`): ``G``
critic steps on ``G`` distinct minibatches, each followed by a Polyak update
``θ' ← (1 − τ) θ' + τ θ`` (one ``torch._foreach_lerp_`` over all target tensors); then one
actor step and one temperature step on the last minibatch (Ball et al. 2023, Alg. 1).
DQN's hard target update (Mnih et al. 2015: copy every ``C`` steps) is ``tau=1,
target_update_period=C``; ``on_critic_step(batch, out)`` runs after every critic step, e.g.
to write the loss's ``td_error`` back as priorities (Schaul et al. 2016).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import warnings
from typing import Callable, Literal

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn

from ..agents.loss import RobozooLoss

__all__ = ["Updater", "compiled_or_eager", "cosine_with_warmup", "make_ema", "metric_names", "soft_update_", "tune_malloc"]

AdamImpl = Literal["fused", "foreach", "single"]


def soft_update_(targets: list[Tensor], sources: list[Tensor], tau: float) -> None:
    """Polyak averaging in place: ``t ← t + τ (s − t)`` for every pair (one fused foreach call)."""
    torch._foreach_lerp_(targets, sources, tau)


def compiled_or_eager(fn: Callable[[TensorDictBase], TensorDictBase]) -> Callable[[TensorDictBase], TensorDictBase]:
    """``torch.compile(fn)``, falling back to ``fn`` itself if the first compiled call fails.

    The first call runs compiled; if that raises (no C++ compiler, an op inductor cannot
    lower, ...), the same call runs eager: if eager raises too, that error is the caller's
    (a bad batch) and propagates; if not, a warning names the compile error and every later
    call runs eager. Compiled graphs are cached on disk by torch (inductor's FX graph cache),
    so a second run of the same shapes skips most of the warm-up.
    """
    compiled = torch.compile(fn)
    state = {"fn": None}

    def call(td: TensorDictBase) -> TensorDictBase:
        if state["fn"] is not None:
            return state["fn"](td)
        try:
            out = compiled(td)
        except Exception as compile_error:  # noqa: BLE001 - any compile failure; eager decides what is real
            out = fn(td)
            warnings.warn(f"torch.compile failed on {getattr(fn, '__qualname__', fn)} ({type(compile_error).__name__}: "
                          f"{str(compile_error).splitlines()[0] if str(compile_error) else ''}); running eager instead",
                          RuntimeWarning, stacklevel=2)
            state["fn"] = fn
            return out
        state["fn"] = compiled
        return out

    return call


def metric_names(out: TensorDictBase) -> dict[str, Tensor]:
    """A loss TensorDict's scalars under robozoo's metric names: ``loss_x`` -> ``loss/x``, others -> ``train/<name>``."""
    return {(f"loss/{k[5:]}" if k.startswith("loss_") else f"train/{k}"): v
            for k, v in out.items() if isinstance(v, Tensor) and v.dim() == 0}


def tune_malloc(mmap_threshold: int = 1 << 30, trim_threshold: int = (1 << 31) - 1) -> bool:
    """Keep freed memory in the process (glibc ``mallopt``), so big tensors are not page-faulted again.

    Raises glibc's mmap and trim thresholds, as ``MALLOC_MMAP_THRESHOLD_`` /
    ``MALLOC_TRIM_THRESHOLD_`` would (why: docs/ARCHITECTURE.md, "Performance notes"). It
    affects the whole process; call it once at start-up.

    Returns:
        ``True`` if applied; ``False`` where libc has no ``mallopt`` (not glibc).
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
    return bool(mallopt(M_MMAP_THRESHOLD, int(mmap_threshold))) and bool(mallopt(M_TRIM_THRESHOLD, int(trim_threshold)))


def _adam(params: list[nn.Parameter], lr: float, impl: AdamImpl, weight_decay: float = 0.0) -> torch.optim.Optimizer:
    """Adam, or AdamW (decoupled weight decay, Loshchilov & Hutter 2019) when ``weight_decay > 0``."""
    options = {"fused": {"fused": True}, "foreach": {"foreach": True}, "single": {"foreach": False}}
    if impl not in options:
        raise ValueError(f"Updater: adam_impl must be one of {sorted(options)}, got {impl!r}")
    if weight_decay:
        return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay, **options[impl])
    return torch.optim.Adam(params, lr=lr, **options[impl])


def cosine_with_warmup(total_steps: int, warmup_steps: int = 0) -> Callable[[int], float]:
    """The learning-rate factor of step ``n``: linear warm-up ``n / W`` for ``W`` steps, then a cosine from 1 to 0
    at ``total_steps`` (Diffusion Policy's and ACT's schedule; ``torch.optim.lr_scheduler.LambdaLR`` applies it).

    >>> f = cosine_with_warmup(110, 10)
    >>> [round(f(n), 3) for n in (0, 5, 10, 60, 110)]
    [0.0, 0.5, 1.0, 0.5, 0.0]
    """
    if total_steps < 1 or not 0 <= warmup_steps < total_steps:
        raise ValueError(f"cosine_with_warmup: need total_steps >= 1 and 0 <= warmup_steps < total_steps, got "
                         f"{total_steps} and {warmup_steps}")

    def factor(n: int) -> float:
        if n < warmup_steps:
            return n / warmup_steps
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (n - warmup_steps) / (total_steps - warmup_steps))))

    return factor


def make_ema(module: nn.Module, decay: float) -> torch.optim.swa_utils.AveragedModel:
    """An exponential moving average of ``module``'s parameters (torch's ``AveragedModel``), with the usual
    warm-up: step ``n`` averages with ``min(decay, (1 + n) / (10 + n))``, so early weights fade fast."""
    if not 0.0 < decay < 1.0:
        raise ValueError(f"make_ema: decay must be in (0, 1), got {decay}")

    def avg(averaged: Tensor, current: Tensor, num_averaged: Tensor) -> Tensor:
        d = min(decay, (1.0 + float(num_averaged)) / (10.0 + float(num_averaged)))
        return averaged + (1.0 - d) * (current - averaged)  # θ̄ ← d θ̄ + (1 − d) θ

    return torch.optim.swa_utils.AveragedModel(module, avg_fn=avg)


class Updater:
    """Optimisers, target networks and the update-to-data loop of an actor-critic LossModule.

    Args:
        loss_module: a :class:`~robozoo.agents.RobozooLoss` (e.g. :class:`robozoo.agents.RLPDLoss`).

    Keyword Args:
        utd_ratio: ``G``, critic steps per :meth:`step` (RLPD: 20; SAC: 1).
        tau: Polyak rate ``τ`` of the target networks (0.005).
        lr: Adam learning rate of every part (3e-4), unless overridden by
            ``critic_lr``/``actor_lr``/``alpha_lr``.
        adam_impl: ``"fused"`` (one fused kernel per optimiser; default), ``"foreach"``
            (multi-tensor) or ``"single"`` (per-tensor loop).
        actor_every: take the actor and temperature steps every this many :meth:`step` calls
            (1 for SAC/RLPD; DDPG/TD3-style delays use more).
        compile: run the critic loss and the actor loss (forward and backward) through
            ``torch.compile`` (:func:`compiled_or_eager`: where compiling fails, e.g. without a
            C++ toolchain, it warns once and runs eager).
        target_update_period: update the targets after every this many critic steps (1:
            Polyak after each, as SAC/RLPD/DDPG; DQN's hard copy every ``C`` steps is
            ``tau=1, target_update_period=C``).
        check_finite: refuse a NaN/inf loss before any optimiser step, with a ValueError naming
            the batch's non-finite entries (one host sync per step: ~10 µs against a ~20 ms
            RLPD critic step).
        on_critic_step: ``f(batch, out)`` called after every critic step with the minibatch
            and the detached loss TensorDict (e.g. a prioritised buffer's priority update from
            ``out["td_error"]``); also an attribute, so a recipe can swap it between phases.
        weight_decay: AdamW's decoupled weight decay (0: plain Adam).
        lr_schedule: ``f(n) -> factor`` of the learning rate after ``n`` steps of each optimiser
            (e.g. :func:`cosine_with_warmup`), through ``LambdaLR``.
        ema_decay: keep :attr:`ema`, an exponential moving average of the critic part's network
            (:func:`make_ema`; Diffusion Policy evaluates its EMA weights), updated after every critic step.
        device: move the loss module (its networks and targets) there first, so the optimisers and
            the Polyak step hold that device's tensors (None: leave it where it is).

    :meth:`step` returns detached 0-d tensors keyed ``loss/critic``, ``loss/actor``,
    ``loss/alpha`` and ``train/<other scalar>`` (e.g. ``train/alpha``, ``train/entropy``,
    ``train/q_mean``); call ``float()`` on them only when logging.

    >>> from tensordict import TensorDict
    >>> from robozoo.agents import EnsembleCritic, RLPDLoss, make_actor
    >>> loss = RLPDLoss(make_actor(3, 2, hidden=(8,)), EnsembleCritic(3, 2, num_qs=4, hidden=8))
    >>> updater = Updater(loss, utd_ratio=2)
    >>> def sample():
    ...     return TensorDict({"observation": torch.randn(5, 3), "action": torch.rand(5, 2) * 2 - 1, "next": {
    ...         "observation": torch.randn(5, 3), "reward": torch.randn(5, 1),
    ...         "terminated": torch.zeros(5, 1, dtype=torch.bool)}}, [5])
    >>> sorted(updater.step(sample))
    ['loss/actor', 'loss/alpha', 'loss/critic', 'train/alpha', 'train/entropy', 'train/q_mean', 'train/target_mean']
    """

    def __init__(self, loss_module: RobozooLoss, *, utd_ratio: int = 20, tau: float = 0.005, lr: float = 3e-4,
                 critic_lr: float | None = None, actor_lr: float | None = None, alpha_lr: float | None = None,
                 adam_impl: AdamImpl = "fused", actor_every: int = 1, compile: bool = False,
                 target_update_period: int = 1, check_finite: bool = True,
                 on_critic_step: Callable[[TensorDictBase, TensorDictBase], None] | None = None,
                 weight_decay: float = 0.0, lr_schedule: Callable[[int], float] | None = None,
                 ema_decay: float | None = None, device: torch.device | str | None = None) -> None:
        if not isinstance(loss_module, RobozooLoss):
            raise TypeError(f"Updater: {type(loss_module).__name__} is not a robozoo.agents.RobozooLoss; subclass it and "
                            "define critic_loss (and actor_loss / alpha_loss), see robozoo.agents.loss")
        if utd_ratio < 1 or actor_every < 1 or target_update_period < 1:
            raise ValueError(f"Updater: utd_ratio, actor_every and target_update_period must be >= 1, got {utd_ratio}, "
                             f"{actor_every} and {target_update_period}")
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"Updater: tau must be in (0, 1], got {tau}")
        self.loss_module, self.utd_ratio, self.tau, self.actor_every = loss_module, utd_ratio, tau, actor_every
        self.target_update_period, self.on_critic_step = target_update_period, on_critic_step
        self.check_finite = check_finite
        self.num_steps, self.num_critic_steps = 0, 0
        if device is not None:
            loss_module.to(device)
        groups = loss_module.parameter_groups()
        if not groups["critic"]:
            raise ValueError(f"Updater: {type(loss_module).__name__} has no trainable critic parameters")
        self.critic_optimizer = _adam(groups["critic"], critic_lr or lr, adam_impl, weight_decay)
        self.actor_optimizer = _adam(groups["actor"], actor_lr or lr, adam_impl, weight_decay) if groups["actor"] else None
        alpha_impl = "foreach" if adam_impl == "fused" else adam_impl  # one scalar: nothing to fuse
        self.alpha_optimizer = _adam(groups["alpha"], alpha_lr or lr, alpha_impl) if groups["alpha"] else None
        self.schedulers = {} if lr_schedule is None else {
            name: torch.optim.lr_scheduler.LambdaLR(opt, lr_schedule)
            for name, opt in (("critic", self.critic_optimizer), ("actor", self.actor_optimizer)) if opt is not None}
        self.ema = None if ema_decay is None else make_ema(getattr(loss_module, loss_module.networks["critic"]), ema_decay)
        self._targets, self._sources = self._target_tensors(loss_module)
        self._critic_loss = loss_module.critic_loss
        self._actor_loss = loss_module.actor_loss if self.actor_optimizer is not None else None
        if compile:
            self._critic_loss = compiled_or_eager(self._critic_loss)
            self._actor_loss = compiled_or_eager(self._actor_loss) if self._actor_loss is not None else None

    @staticmethod
    def _target_tensors(loss_module: RobozooLoss) -> tuple[list[Tensor], list[Tensor]]:
        targets: list[Tensor] = []
        sources: list[Tensor] = []
        for target, online in loss_module.target_pairs():
            t = [p for _, p in sorted(target.named_parameters())]
            s = [p for _, p in sorted(online.named_parameters())]
            if [x.shape for x in t] != [x.shape for x in s]:
                raise ValueError(f"Updater: target {type(target).__name__} and online {type(online).__name__} "
                                 f"parameters differ: {[list(x.shape) for x in t]} vs {[list(x.shape) for x in s]}")
            targets += [x.data for x in t]
            sources += [x.data for x in s]
        return targets, sources

    def _finite(self, loss: Tensor, td: TensorDictBase, what: str) -> None:
        """Refuse a NaN/inf loss before any optimiser step (so the networks stay as they were), naming the
        batch's non-finite entries; one host sync, outside the compiled losses. Every loss gets it here."""
        if self.check_finite:
            self.loss_module._check_finite(loss, td, what)

    def critic_step(self, td: TensorDictBase) -> TensorDictBase:
        """One critic gradient step on ``td``, the target update when due and the hook; returns the loss TensorDict (detached)."""
        out = self._critic_loss(td)
        self._finite(out.get("loss_critic"), td, "the critic loss")
        self.critic_optimizer.zero_grad(set_to_none=True)
        out.get("loss_critic").backward()
        self.critic_optimizer.step()
        if "critic" in self.schedulers:
            self.schedulers["critic"].step()
        if self.ema is not None:
            self.ema.update_parameters(getattr(self.loss_module, self.loss_module.networks["critic"]))
        self.num_critic_steps += 1
        if self._targets and self.num_critic_steps % self.target_update_period == 0:
            soft_update_(self._targets, self._sources, self.tau)  # θ' ← (1 − τ) θ' + τ θ (τ = 1: copy)
        out = out.detach()
        if self.on_critic_step is not None:
            self.on_critic_step(td, out)
        return out

    def actor_step(self, td: TensorDictBase) -> TensorDictBase:
        """One actor step, then one temperature step, on ``td``; returns the merged loss TensorDict (detached)."""
        out = self._actor_loss(td)
        self._finite(out.get("loss_actor"), td, "the actor loss")
        self.actor_optimizer.zero_grad(set_to_none=True)
        out.get("loss_actor").backward()
        self.actor_optimizer.step()
        if "actor" in self.schedulers:
            self.schedulers["actor"].step()
        out = out.detach()
        if self.alpha_optimizer is not None:
            alpha_out = self.loss_module.alpha_loss(td)
            self.alpha_optimizer.zero_grad(set_to_none=True)
            alpha_out.get("loss_alpha").backward()
            self.alpha_optimizer.step()
            out.update(alpha_out.detach())
        return out

    def step(self, sample: Callable[[], TensorDictBase]) -> dict[str, Tensor]:
        """The update for one env step: ``G`` critic steps on ``G`` fresh minibatches, then the actor and α.

        Args:
            sample: returns a fresh minibatch TensorDict per call; one with ``sample_many(G)`` (a
                :class:`robozoo.replay.mixing.SymmetricSampler`) is asked once for all ``G`` minibatches
                of the env step, as a ``[G, B]`` TensorDict (one index draw and gather per buffer).

        Returns:
            ``{"loss/critic": ..., "loss/actor": ..., "loss/alpha": ..., "train/...": ...}``, detached
            0-d tensors from the last critic step and the actor/temperature step.
        """
        many = getattr(sample, "sample_many", None)
        batches = many(self.utd_ratio).unbind(0) if many is not None else None
        for g in range(self.utd_ratio):
            td = batches[g] if batches is not None else sample()
            out = self.critic_step(td)
        self.num_steps += 1
        if self.actor_optimizer is not None and self.num_steps % self.actor_every == 0:
            out.update(self.actor_step(td))
        return metric_names(out)

    def state_dict(self) -> dict:
        """Optimiser states and the step count (the networks live in the loss module's own state_dict)."""
        state = {"num_steps": self.num_steps, "num_critic_steps": self.num_critic_steps, "critic_optimizer": self.critic_optimizer.state_dict(),
                 "actor_optimizer": None if self.actor_optimizer is None else self.actor_optimizer.state_dict(),
                 "alpha_optimizer": None if self.alpha_optimizer is None else self.alpha_optimizer.state_dict()}
        if self.schedulers:
            state["schedulers"] = {name: s.state_dict() for name, s in self.schedulers.items()}
        if self.ema is not None:
            state["ema"] = self.ema.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`'s output."""
        self.num_steps = int(state["num_steps"])
        self.num_critic_steps = int(state["num_critic_steps"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        for name in ("actor_optimizer", "alpha_optimizer"):
            opt = getattr(self, name)
            if (opt is None) != (state.get(name) is None):
                raise ValueError(f"Updater.load_state_dict: {name} is {'absent' if opt is None else 'present'} here "
                                 "but not in the checkpoint; build the Updater with the same loss module")
            if opt is not None:
                opt.load_state_dict(state[name])
        for name, what in (("schedulers", self.schedulers), ("ema", self.ema)):
            if bool(what) != (name in state):
                raise ValueError(f"Updater.load_state_dict: the {name} are {'absent' if not what else 'present'} here but "
                                 "not in the checkpoint; build the Updater with the same lr_schedule / ema_decay")
        for name, sched in self.schedulers.items():
            sched.load_state_dict(state["schedulers"][name])
        if self.ema is not None:
            self.ema.load_state_dict(state["ema"])
