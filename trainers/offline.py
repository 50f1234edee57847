"""The offline phase: gradient steps of an agent's own loss on demo batches, before any env step.

ADQN / DQfD pre-train the Q-network on the demos alone (with the same loss and target
updates as online), then keep training online; the same call pre-trains DDPG + BC.
"""

from __future__ import annotations

from typing import Callable

from tensordict import TensorDictBase
from torch import Tensor

from .update import Updater, metric_names

__all__ = ["pretrain"]


def pretrain(updater: Updater, sample: Callable[[], TensorDictBase], num_steps: int, *, demo_only: bool = True,
             on_critic_step: Callable[[TensorDictBase, TensorDictBase], None] | None = None) -> dict[str, Tensor]:
    """``num_steps`` critic steps (each with its target update) and, for actor-critic losses, an actor
    step every ``updater.actor_every`` steps. The Updater's optimiser state carries on into online training.

    Args:
        updater: the :class:`~robozoo.trainers.Updater` around the loss.
        sample: returns one demo minibatch per call (e.g. a demo buffer's ``sample``).
        num_steps: gradient steps (>= 1).
        demo_only: check that every row's demo flag (the loss's ``tensor_keys.is_demo``) is set.
        on_critic_step: the updater's hook during this phase (e.g. the demo buffer's priority
            update); the updater's own hook is restored afterwards.

    Returns:
        the last step's metrics, keyed as :meth:`Updater.step` keys them (``loss/critic``, ...).
    """
    if num_steps < 1:
        raise ValueError(f"pretrain: num_steps must be >= 1, got {num_steps}")
    flag_key = getattr(updater.loss_module.tensor_keys, "is_demo", None)
    hook, updater.on_critic_step = updater.on_critic_step, on_critic_step
    try:
        for i in range(num_steps):
            td = sample()
            if demo_only and flag_key is not None:
                flag = td.get(flag_key, None)
                if flag is None or not bool(flag.all()):
                    got = "no such key" if flag is None else f"{int((~flag.bool()).sum())} of {flag.numel()} rows are not demos"
                    raise ValueError(f"pretrain: expected demo-only batches flagged by {flag_key!r}, got {got}; sample "
                                     "the demo buffer alone (or pass demo_only=False)")
            out = updater.critic_step(td)
            if updater.actor_optimizer is not None and (i + 1) % updater.actor_every == 0:
                out.update(updater.actor_step(td))
    finally:
        updater.on_critic_step = hook
    return metric_names(out)
