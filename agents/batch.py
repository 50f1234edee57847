"""Batch reading shared by the losses: one clear error for a missing key or a wrong shape."""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.utils import NestedKey
import torch
from torch import Tensor

__all__ = ["read_key", "read_bootstrap", "check_finite", "TRANSITIONS_HINT", "NSTEP_HINT"]

#: the fix for a transition batch missing a key (actor-critic losses)
TRANSITIONS_HINT = ("sample transitions with observation, action and next/{observation, reward, terminated}, "
                    "or rename with loss.set_keys(...)")


def read_key(td: TensorDictBase, key: NestedKey, shape: tuple[int, ...] | None = None, *, who: str, hint: str) -> Tensor:
    """``td[key]``, checked: a missing key names what the batch has and ``hint``; a wrong shape names both shapes."""
    value = td.get(key, None)
    if value is None:
        raise KeyError(f"{who}: the batch lacks {key!r} (it has {sorted(map(str, td.keys(True, True)))}); {hint}")
    if shape is not None and tuple(value.shape) != shape:
        raise ValueError(f"{who}: {key!r} must have shape {list(shape)}, got {list(value.shape)}")
    return value


#: the fix for a batch without n-step windows
NSTEP_HINT = "n-step targets need replay.nstep's entries: write them with add_nstep (demos) / NStepWriter (the Trainer)"


def read_bootstrap(td: TensorDictBase, read, *, nstep: bool, reward: NestedKey, terminated: NestedKey,
                   observation: NestedKey, one_step_steps: NestedKey | None = None):
    """What a TD target bootstraps from: ``(reward [B, 1], terminated [B, 1] bool, next observation, k)``.

    One-step (``nstep=False``): the ``next`` entries, ``k`` from the optional ``one_step_steps``
    key (torchrl's ``steps_to_next_obs``) or ``None`` (k = 1). n-step: the ``nstep`` window of
    :mod:`robozoo.replay.nstep` (``R^(n)``, the window's termination, ``s_{t+k}``, ``k [B, 1]``).
    ``read(td, key, shape, hint=...)`` is the loss's checked reader.
    """
    B = td.batch_size[0]
    group, hint = ("nstep", NSTEP_HINT) if nstep else ("next", "")
    r = read(td, (group, reward), (B, 1), hint=hint)
    done = read(td, (group, terminated), (B, 1), hint=hint).bool()
    next_obs = read(td, (group, observation), hint=hint)
    if nstep:
        steps = read(td, ("nstep", "steps"), (B, 1), hint=hint)
    else:
        steps = td.get(one_step_steps, None) if one_step_steps is not None else None
    return r, done, next_obs, steps


def check_finite(loss: Tensor, td: TensorDictBase, *, who: str, what: str = "the loss",
                 networks: str = "the networks") -> None:
    """Raise a ValueError naming the batch's non-finite entries (or blaming the networks) when ``loss`` is NaN/inf."""
    if bool(torch.isfinite(loss)):
        return
    bad = [str(k) for k, v in td.items(True, True) if isinstance(v, Tensor) and v.is_floating_point()
           and not bool(torch.isfinite(v).all())]
    where = (f"the batch has non-finite values in {bad}" if bad else
             f"the batch is finite, so {networks} are not (diverged? lower the learning rates)")
    raise ValueError(f"{who}: {what} is {loss.item()}; {where}")
