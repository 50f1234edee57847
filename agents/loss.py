"""The contract between robozoo's losses and the update step that drives them.

Every loss is a torchrl ``LossModule`` split into parts, so the shared update step
(:class:`robozoo.trainers.Updater`) can take ``G`` critic steps and then one actor step:

=========================  ==============================================================
``critic_loss(td)``        TensorDict with ``loss_critic`` (every loss)
``actor_loss(td)``         TensorDict with ``loss_actor`` (actor-critic losses)
``alpha_loss(td)``         TensorDict with ``loss_alpha`` (SAC / RLPD)
``parameter_groups()``     ``{"critic": [...], "actor": [...], "alpha": [...]}``; a part
                           whose group is empty is not stepped
``target_pairs()``         ``[(target, online), ...]`` modules Polyak-averaged after critic steps
=========================  ==============================================================

:class:`RobozooLoss` holds what the losses share: target copies, the checked batch reads
(a missing key names what the batch has; a wrong shape names both), the demo flag and
importance-weight reads, and the NaN check.
"""

from __future__ import annotations

from copy import deepcopy
from dataclasses import dataclass
from typing import ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.objectives import LossModule

from .batch import TRANSITIONS_HINT, check_finite, read_key

__all__ = ["RobozooLoss", "PARTS", "TransitionKeys", "DemoTransitionKeys"]

#: the parts of a loss, in the order an update takes them
PARTS = ("critic", "actor", "alpha")


@dataclass
class TransitionKeys:
    """The batch keys of a TD loss, renamed with ``loss.set_keys(...)`` (torchrl's ``_AcceptedKeys``).

    Attributes:
        observation: the flat observation. Defaults to ``"observation"``.
        action: the action taken. Defaults to ``"action"``.
        reward: read as ``("next", reward)``. Defaults to ``"reward"``.
        terminated: true termination (no bootstrap; a truncation still bootstraps), read as
            ``("next", terminated)``. Defaults to ``"terminated"``.
    """

    observation: NestedKey = "observation"
    action: NestedKey = "action"
    reward: NestedKey = "reward"
    terminated: NestedKey = "terminated"


@dataclass
class DemoTransitionKeys(TransitionKeys):
    """:class:`TransitionKeys` plus the demo flag and prioritised replay's entries.

    Attributes:
        is_demo: the bool demo flag of each row ``[B, 1]`` (written by ``replay.offline`` and
            :class:`~robozoo.replay.mixing.SymmetricSampler`). Defaults to ``"is_demo"``.
        priority_weight: optional importance weights ``[B]``. Defaults to ``"priority_weight"``.
        priority: where the per-row ``|δ|`` is written into the batch. Defaults to ``"td_error"``.
    """

    is_demo: NestedKey = "is_demo"
    priority_weight: NestedKey = "priority_weight"
    priority: NestedKey = "td_error"


class RobozooLoss(LossModule):
    """Base class of robozoo's losses (a torchrl ``LossModule``); see the module docstring.

    Subclasses set :attr:`networks` (part -> attribute of the online network), call
    :meth:`_make_targets` for the networks that have target copies, and write
    ``critic_loss`` (and ``actor_loss`` / ``alpha_loss`` where they have those parts).
    """

    #: part -> attribute holding the module whose parameters that part's optimiser steps
    networks: ClassVar[dict[str, str]] = {}
    #: what to say when a batch lacks a key
    missing_key_hint: ClassVar[str] = TRANSITIONS_HINT
    #: what to blame when a finite batch gives a non-finite loss
    networks_hint: ClassVar[str] = "the networks"

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        """No value estimator: the TD targets are computed in the losses."""

    def _make_targets(self, *names: str) -> None:
        """Register ``target_<name>`` = a frozen copy of ``self.<name>`` for each name."""
        self._target_names = names
        for name in names:
            setattr(self, f"target_{name}", deepcopy(getattr(self, name)).requires_grad_(False))

    def target_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        """``(target, online)`` module pairs, soft-updated by the Updater."""
        return [(getattr(self, f"target_{n}"), getattr(self, n)) for n in getattr(self, "_target_names", ())]

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """Each part's trainable parameters (``alpha``: a loss's ``log_alpha`` when it has one)."""
        groups = {part: [p for p in getattr(self, attr).parameters() if p.requires_grad]
                  for part, attr in self.networks.items()}
        if isinstance(getattr(self, "log_alpha", None), nn.Parameter):
            groups["alpha"] = [self.log_alpha]
        return {part: groups.get(part, []) for part in PARTS}

    def critic_parameters(self) -> list[nn.Parameter]:
        """The critic part's parameters."""
        return self.parameter_groups()["critic"]

    # -- checked batch reads ------------------------------------------------------------------
    def _read(self, td: TensorDictBase, key: NestedKey, shape: tuple[int, ...] | None = None, *,
              hint: str = "") -> Tensor:
        return read_key(td, key, shape, who=type(self).__name__, hint=hint or self.missing_key_hint)

    def _flag(self, td: TensorDictBase, key: NestedKey, why: str) -> Tensor:
        """The bool demo flag ``[B]`` (stored ``[B]`` or ``[B, 1]``)."""
        B = td.batch_size[0]
        flag = self._read(td, key, hint=f"{why}; rename with loss.set_keys(is_demo=...)")
        if flag.numel() != B:
            raise ValueError(f"{type(self).__name__}: {key!r} must be [B] or [B, 1] = [{B}, 1], got {list(flag.shape)}")
        return flag.reshape(B).bool()

    def _weight(self, td: TensorDictBase, key: NestedKey, dtype: torch.dtype) -> Tensor | None:
        """Optional importance weights ``[B]`` (a prioritised sampler's), or ``None`` when the batch has none."""
        weight = td.get(key, None)
        if weight is None:
            return None
        B = td.batch_size[0]
        if weight.numel() != B:
            raise ValueError(f"{type(self).__name__}: {key!r} must be [B] = [{B}], got {list(weight.shape)}")
        return weight.reshape(B).to(dtype)

    def _check_finite(self, loss: Tensor, td: TensorDictBase, what: str = "the loss") -> None:
        check_finite(loss, td, who=type(self).__name__, what=what, networks=self.networks_hint)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Every part on one batch. The parts touch disjoint parameters (targets have no gradient; an
        actor part uses detached critic parameters), so the sum of the ``loss_*`` entries is a valid joint objective."""
        out = TensorDict({}, [])
        groups = self.parameter_groups()
        for part in PARTS:
            if part == "critic" or groups[part]:
                out.update(getattr(self, f"{part}_loss")(tensordict))
        return out
