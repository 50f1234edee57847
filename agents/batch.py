"""Batch reading shared by the losses: one clear error for a missing key or a wrong shape."""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.utils import NestedKey
import torch
from torch import Tensor

__all__ = ["read_key", "check_finite", "TRANSITIONS_HINT"]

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
