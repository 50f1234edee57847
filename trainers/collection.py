"""Where the Trainer's env steps come from when one process is not enough: torchrl's collectors.

``--collector local`` (the default) is the Trainer's own loop: one env (or one natively batched
env) in this process, acted on after every update, and exactly resumable. ``multiprocess`` and
``ray`` hand the stepping to ``--workers`` env copies, each acting with its own copy of the
exploration policy:

- ``multiprocess``: :class:`torchrl.collectors.MultiSyncCollector`, one process per env. Its
  policy parameters live in shared memory, so the workers read each update as it is made;
  :meth:`Collection.sync` is torchrl's ``update_policy_weights_()`` for the buffers too.
- ``ray``: :class:`torchrl.collectors.distributed.RayCollector`, one Ray actor per env (``sync``
  mode: each batch holds every worker's steps), on a local ``ray.init(num_cpus=workers)`` or an
  existing cluster (``ray_address``); the weights are pushed after every batch.

Each batch is ``frames_per_batch`` transitions (``workers × steps``) collected with one version
of the policy; the Trainer then writes them in time order and runs ``G`` critic steps per
transition, so the update-to-data ratio is the local loop's. What differs from ``local``: the
policy that acted is up to one batch old (off-policy learning does not mind), and a resumed run
restarts the workers' episodes (not bit-exact; docs/ARCHITECTURE.md, "Kill, resume and
determinism").
"""

from __future__ import annotations

from typing import Callable, Iterator

from tensordict import TensorDictBase
from torch import nn

__all__ = ["COLLECTORS", "Collection"]

#: The ``--collector`` choices.
COLLECTORS = ("local", "multiprocess", "ray")


class Collection:
    """A torchrl collector over ``workers`` copies of ``make_env()``, yielding ``[workers, steps]`` batches.

    Args:
        kind: ``"multiprocess"`` or ``"ray"`` (``"local"`` needs no collector: the Trainer steps its env).
        make_env: builds one env (pickled to the workers: a module-level function or a lambda).
        policy: the exploration policy (a TensorDictModule); the workers act with copies of it.
        workers: env copies, one process / Ray actor each.
        steps: env steps per worker per batch.
        warmup_steps: uniformly random actions for the first this many transitions (the Trainer's warm-up).
        ray_address: an existing Ray cluster (``None``: a local Ray with ``workers`` CPUs).
    """

    def __init__(self, kind: str, make_env: Callable, policy, *, workers: int = 2, steps: int = 25,
                 warmup_steps: int = 0, ray_address: str | None = None) -> None:
        if kind not in COLLECTORS[1:]:
            raise ValueError(f"collector must be one of {COLLECTORS}, got {kind!r} ('local' needs no Collection)")
        if workers < 1 or steps < 1:
            raise ValueError(f"--workers and the steps per batch must be >= 1, got workers={workers}, steps={steps}")
        self.kind, self.policy, self.workers, self.frames_per_batch = kind, policy, workers, workers * steps
        self._weights = isinstance(policy, nn.Module) and any(True for _ in policy.parameters())  # none: nothing to sync
        fns = [make_env] * workers
        if kind == "multiprocess":
            from torchrl.collectors import MultiSyncCollector

            self.collector = MultiSyncCollector(fns, policy, frames_per_batch=self.frames_per_batch, total_frames=-1,
                                                init_random_frames=warmup_steps or None, device="cpu",
                                                cat_results="stack")
        else:
            from torchrl.collectors.distributed import RayCollector

            from ..common.cluster import ray_init_options

            self.collector = RayCollector(fns, policy, frames_per_batch=self.frames_per_batch, total_frames=2**62,
                                          init_random_frames=warmup_steps or -1, sync=True,
                                          ray_init_config=ray_init_options(workers, ray_address),
                                          remote_configs={"num_cpus": 1})
            self.sync()  # the remote collectors start from the learner's weights

    def __iter__(self) -> Iterator[TensorDictBase]:
        for batch in self.collector:
            yield batch.reshape(self.workers, -1) if batch.ndim == 1 else batch

    def sync(self) -> None:
        """Send the policy's current weights to the workers (after an update round)."""
        if not self._weights:
            return
        if self.kind == "ray":
            self.collector.update_policy_weights_(self.policy)
        else:
            self.collector.update_policy_weights_()

    def shutdown(self) -> None:
        self.collector.shutdown()
