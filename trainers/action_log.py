"""Exact resume by replay: a training env's actions in order, and the replay that restores the env from them.

An env's internal state (a batched arm's joints, robosuite's MuJoCo state, the noise RNG) is not a
tensor a checkpoint can hold for every env family, but an identically seeded env stepped through
the same actions lands in the same state. The off-policy :class:`~robozoo.trainers.Trainer` and
:func:`~robozoo.trainers.model_based_online` both checkpoint an :class:`ActionLog` and resume with
:func:`replay_actions`.
"""

from __future__ import annotations

import warnings

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

__all__ = ["ActionLog", "replay_actions"]


class ActionLog:
    """The training env's actions in order, ``[T, *action_shape]``, in a tensor that doubles as it fills
    (one copy per action; ``tensor()`` is a copy of the filled part, not a stack of ``T`` tensors)."""

    def __init__(self) -> None:
        self._buf: torch.Tensor | None = None
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def append(self, action: torch.Tensor) -> None:
        if self._buf is None:
            self._buf = torch.empty((1024, *action.shape), dtype=action.dtype)
        elif self._n == self._buf.shape[0]:
            self._buf = torch.cat([self._buf, torch.empty_like(self._buf)])
        self._buf[self._n] = action
        self._n += 1

    def tensor(self) -> torch.Tensor | None:
        return None if self._buf is None else self._buf[: self._n].clone()


def replay_actions(env: EnvBase, actions: torch.Tensor | None, log: ActionLog,
                   expected_observation: torch.Tensor | None) -> tuple[TensorDictBase, bool]:
    """Reset the (identically seeded) ``env``, step it through ``actions`` (each also appended to ``log``),
    and return ``(the step's tensordict to act on next, as step_and_maybe_reset leaves it, True)``.

    Where the replay does not end on ``expected_observation`` (the checkpoint's), the env is not
    deterministic: a warning says so and the run continues from the replayed state. An env with
    ``replayable = False`` (a real robot: it must not be driven through its past) is only reset,
    with a warning, and ``False`` is returned: the resumed run starts new episodes.
    """
    td = env.reset()
    if not getattr(env, "replayable", True):
        warnings.warn(f"resume: {getattr(env, 'spec', type(env).__name__)} cannot be replayed (a real robot); the "
                      "resumed run starts new episodes, so it is not the uninterrupted run", stacklevel=3)
        return td, False
    for a in ([] if actions is None else actions):
        td.set("action", a)
        _, td = env.step_and_maybe_reset(td)
        log.append(a)
    got = td.get("observation")
    if expected_observation is not None and not torch.equal(expected_observation, got):
        diff = float((expected_observation.double() - got.double()).abs().max())
        warnings.warn(f"resume: replaying the env's {len(log)} logged actions ended {diff:.3g} away from the "
                      f"checkpoint's observation, so {type(env).__name__} is not deterministic; the run continues "
                      "from the replayed state and will differ from an uninterrupted one", stacklevel=3)
    return td, True
