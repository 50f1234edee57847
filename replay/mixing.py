"""RLPD's symmetric sampling: every minibatch mixes offline and online transitions in a fixed ratio.

Ball et al. 2023 (Sec. 4, design choice 1, "symmetric sampling"): each batch of ``B``
holds ``⌊B·r⌋`` transitions drawn from the fixed offline buffer and ``B − ⌊B·r⌋`` from
the growing online buffer (``r = 0.5``). ``r = 0`` is plain SAC (online data only), ``r = 1`` trains on the
prior data alone. :func:`seed_online_buffer` is the other way to use prior data: copy it
into the online buffer and sample uniformly (SACfD / "seeded buffer"), so its share
shrinks as online data arrives.

:func:`symmetric_split` is the one place the split is computed. Each half is drawn
uniformly *with replacement* from its buffer (``buffer[idx]``, so the buffer's transforms
apply, its sampler does not), so an online buffer that holds fewer transitions than its
share still fills it exactly.
"""

from __future__ import annotations

import warnings

import math
from typing import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.data.replay_buffers.writers import RoundRobinWriter

from .offline import TRANSITION_KEYS

__all__ = ["symmetric_split", "SymmetricSampler", "make_online_buffer", "seed_online_buffer"]


def symmetric_split(batch_size: int, offline_ratio: float) -> tuple[int, int]:
    """How many of a batch's transitions come from each buffer.

    Args:
        batch_size: ``B >= 1``.
        offline_ratio: ``r`` in ``[0, 1]``.

    Returns:
        ``(n_offline, n_online) = (⌊B·r⌋, B − ⌊B·r⌋)``; ``B·r`` is rounded to 9 decimals
        first, so a decimal ratio such as 0.29 gives ``⌊29.0⌋`` and not ``⌊28.999…⌋``.

    >>> symmetric_split(256, 0.5), symmetric_split(255, 0.5), symmetric_split(100, 0.29)
    ((128, 128), (127, 128), (29, 71))
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"symmetric_split: batch_size must be an int >= 1, got {batch_size!r}")
    if not 0.0 <= offline_ratio <= 1.0:
        raise ValueError(f"symmetric_split: offline_ratio must be in [0, 1], got {offline_ratio!r} "
                         "(0 = online only / SAC, 0.5 = RLPD, 1 = offline only)")
    n_offline = math.floor(round(batch_size * offline_ratio, 9))
    return n_offline, batch_size - n_offline


class SymmetricSampler:
    """Exact ``⌊B·r⌋`` offline + ``B − ⌊B·r⌋`` online minibatches from two torchrl buffers.

    Args:
        offline: the fixed offline ReplayBuffer (e.g. from
            :func:`robozoo.replay.make_offline_buffer`); may be ``None`` when ``offline_ratio == 0``.
        online: the growing online ReplayBuffer (e.g. :func:`make_online_buffer`); may be
            ``None`` when ``offline_ratio == 1``.

    Keyword Args:
        batch_size: ``B`` (256).
        offline_ratio: ``r`` (0.5).
        keys: the keys of each batch (nested keys as tuples). Default: the keys both halves
            have (all keys of the one buffer in use when ``r`` is 0 or 1).
        flag_key: the bool ``[B, 1]`` entry marking offline rows (offline rows come first).
        generator: optional RNG for the indices.
        online_relabel: optional ``(rows, index) -> rows`` applied to the online rows (e.g.
            :class:`robozoo.replay.her.HindsightRelabel`: HER on the agent's own data).

    Calling the sampler (or :meth:`sample`) returns ONE flat TensorDict of batch ``[B]``;
    :meth:`sample_many` returns ``G`` of them as one ``[G, B]`` TensorDict, drawn with one index draw
    and one gather per buffer (what :class:`robozoo.trainers.Updater` asks for per env step: the
    ``G`` small draws cost a quarter of an RLPD critic step on a CPU).

    >>> from tensordict import TensorDict
    >>> offline = make_online_buffer(100)
    >>> _ = offline.extend(TensorDict({"observation": torch.ones(10, 2)}, [10]))
    >>> online = make_online_buffer(100)
    >>> _ = online.extend(TensorDict({"observation": torch.zeros(3, 2)}, [3]))
    >>> batch = SymmetricSampler(offline, online, batch_size=8)()
    >>> batch.batch_size, batch["is_demo"].squeeze(-1).tolist()
    (torch.Size([8]), [True, True, True, True, False, False, False, False])
    """

    def __init__(self, offline: ReplayBuffer | None, online: ReplayBuffer | None, *, batch_size: int = 256,
                 offline_ratio: float = 0.5, keys: Sequence[NestedKey] | None = None, flag_key: NestedKey = "is_demo",
                 generator: torch.Generator | None = None,
                 online_relabel: Callable[[TensorDictBase, torch.Tensor], TensorDictBase] | None = None) -> None:
        self.online_relabel = online_relabel
        self.n_offline, self.n_online = symmetric_split(batch_size, offline_ratio)
        for name, buffer, n in (("offline", offline, self.n_offline), ("online", online, self.n_online)):
            if n > 0 and buffer is None:
                raise ValueError(f"SymmetricSampler: offline_ratio={offline_ratio} asks for {n} {name} transitions per "
                                 f"batch but no {name} buffer was given; pass one or set offline_ratio="
                                 f"{'0' if name == 'offline' else '1'}")
        self.offline, self.online = offline, online
        self.batch_size, self.offline_ratio, self.flag_key, self.generator = batch_size, offline_ratio, flag_key, generator
        self.keys = None if keys is None else [(k,) if isinstance(k, str) else tuple(k) for k in keys]
        flag = torch.zeros(batch_size, 1, dtype=torch.bool)
        flag[: self.n_offline] = True
        self._flag = flag

    def _draw(self, name: str, buffer: ReplayBuffer, n: int, groups: int = 1) -> TensorDictBase:
        """``groups · n`` rows drawn uniformly with replacement (one draw, one gather); the online relabel
        sees each group of ``n`` apart, as it would one batch's rows."""
        size = len(buffer)
        if size == 0:
            other = "1 (offline only)" if name == "online" else "0 (online only)"
            hint = ("collect some env steps first (e.g. random warm-up steps written to the online buffer)"
                    if name == "online" else "load the prior data into it (make_offline_buffer(demos))")
            raise RuntimeError(f"SymmetricSampler: the {name} buffer is empty but each batch needs {n} of its "
                               f"{self.batch_size} transitions from it (offline_ratio={self.offline_ratio}); "
                               f"{hint}, or set offline_ratio={other}")
        idx = torch.randint(size, (groups * n,), generator=self.generator)
        rows = buffer[idx]
        if name == "online" and self.online_relabel is not None:
            return torch.cat([self.online_relabel(rows[g * n:(g + 1) * n], idx[g * n:(g + 1) * n]) for g in range(groups)])
        return rows

    def sample(self) -> TensorDictBase:
        """One batch: ``n_offline`` offline rows, then ``n_online`` online rows, and the ``flag_key`` column."""
        return self.sample_many(1)[0]

    def sample_many(self, num_batches: int) -> TensorDictBase:
        """``G = num_batches`` batches as one ``[G, B]`` TensorDict; batch ``g`` is ``out[g]``, split as :meth:`sample`.

        One index draw per buffer (``G·n_offline`` offline, then ``G·n_online`` online, with the sampler's
        generator) and one gather each; batch ``g`` holds rows ``g·n .. (g+1)·n − 1`` of each draw. ``G = 1``
        is :meth:`sample` (the same draws from the same RNG state); for ``G > 1`` the rows differ from ``G``
        calls of :meth:`sample` (all offline indices are drawn before the online ones), a seeded run repeats.
        """
        if num_batches < 1:
            raise ValueError(f"SymmetricSampler.sample_many: num_batches must be >= 1, got {num_batches}")
        G = num_batches
        parts = [self._draw(name, buffer, n, G) for name, buffer, n in
                 (("offline", self.offline, self.n_offline), ("online", self.online, self.n_online)) if n > 0]
        if self.keys is None:
            common = set(parts[0].keys(True, True))
            for p in parts[1:]:
                common &= set(p.keys(True, True))
            if not common:
                raise ValueError("SymmetricSampler: the offline and online transitions share no key; write the same "
                                 f"keys to both (e.g. {['/'.join(k) for k in TRANSITION_KEYS]})")
            self.keys = sorted((k,) if isinstance(k, str) else tuple(k) for k in common)
            dropped = sorted({"/".join((k,) if isinstance(k, str) else k) for p in parts for k in p.keys(True, True)}
                             - {"/".join(k) for k in self.keys} - _BOOKKEEPING
                             - {self.flag_key if isinstance(self.flag_key, str) else "/".join(self.flag_key)})
            if dropped:  # said once, when the keys are settled: a key only one buffer has cannot be in a batch
                warnings.warn(f"SymmetricSampler: {dropped} are in only one of the offline / online buffers and are "
                              "left out of every batch; write them to both, or pass keys= to choose", stacklevel=2)
        parts = [p.select(*self.keys).reshape(G, -1) for p in parts]  # [G·n] -> [G, n]: batch g's rows of this buffer
        batch = torch.cat(parts, dim=1) if len(parts) > 1 else parts[0]
        batch.set(self.flag_key, self._flag.expand(G, -1, -1).clone())
        return batch

    __call__ = sample

    def state_dict(self) -> dict:
        """The index generator's state (None: the sampler draws from torch's global RNG, checkpointed with the run)."""
        return {"generator": None if self.generator is None else self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        if (state.get("generator") is None) != (self.generator is None):
            raise ValueError("SymmetricSampler.load_state_dict: the checkpoint's sampler and this one differ in having "
                             "their own generator; build the sampler as the checkpointed run did")
        if self.generator is not None:
            self.generator.set_state(state["generator"])

    def __repr__(self) -> str:
        return (f"SymmetricSampler(batch_size={self.batch_size}, offline_ratio={self.offline_ratio}, "
                f"n_offline={self.n_offline}, n_online={self.n_online})")


#: the demo transitions' own bookkeeping (replay.offline), never expected in the online data
_BOOKKEEPING = {"episode", "is_demo"}


def make_online_buffer(capacity: int, *, batch_size: int | None = None, device: str | torch.device = "cpu") -> ReplayBuffer:
    """A growing FIFO replay buffer (``LazyTensorStorage`` of ``capacity``, uniform ``RandomSampler``).

    >>> len(make_online_buffer(1000))
    0
    """
    if capacity < 1:
        raise ValueError(f"make_online_buffer: capacity must be >= 1, got {capacity}")
    return ReplayBuffer(storage=LazyTensorStorage(capacity, device=device), sampler=RandomSampler(), batch_size=batch_size)


def grow_loaded_buffer(buffer: ReplayBuffer) -> ReplayBuffer:
    """After ``load_state_dict`` of a smaller buffer's state (a resume to a larger ``--total-env-steps``):
    grow the storage to the buffer's own capacity, rows oldest first, the writer's cursor after them.

    ``load_state_dict`` keeps the checkpoint's storage tensor (its old capacity) and writer cursor, so
    the next write would index past the end (or overwrite the oldest rows of a buffer that had wrapped).

    >>> from tensordict import TensorDict
    >>> small = make_online_buffer(3)
    >>> _ = small.extend(TensorDict({"x": torch.arange(4.0)}, [4]))  # wrapped: [3, 1, 2]
    >>> big = make_online_buffer(6)
    >>> big.load_state_dict(small.state_dict())
    >>> _ = grow_loaded_buffer(big).extend(TensorDict({"x": torch.tensor([4.0])}, [1]))
    >>> big[torch.arange(len(big))]["x"].tolist()
    [1.0, 2.0, 3.0, 4.0]
    """
    storage, writer = buffer.storage, buffer._writer
    held = getattr(storage, "_storage", None)
    if held is None or held.batch_size[0] >= storage.max_size:
        return buffer
    if not isinstance(storage, LazyTensorStorage) or not isinstance(writer, RoundRobinWriter):
        raise ValueError(f"the checkpoint's replay buffer holds {held.batch_size[0]} rows and this run's "
                         f"{storage.max_size}: resume with the run's own --total-env-steps (this buffer type cannot grow)")
    n, cursor, count = len(storage), writer._cursor, writer._write_count
    rows = held[:n]
    if count > n:  # it had wrapped: the oldest row sits at the cursor
        rows = torch.cat([rows[cursor:], rows[:cursor]])
    grown = rows.apply(lambda t: torch.cat([t, t.new_zeros((storage.max_size - n, *t.shape[1:]))]),
                       batch_size=[storage.max_size])
    storage._storage = grown  # torchrl keeps no public way to resize a loaded storage
    writer.load_state_dict({"_cursor": n, "_write_count": count})
    return buffer


def seed_online_buffer(online: ReplayBuffer, prior: ReplayBuffer | TensorDictBase, *,
                       keys: Sequence[NestedKey] | None = None) -> ReplayBuffer:
    """Copy prior transitions into the online buffer ("seeded buffer", SACfD); sample it uniformly afterwards.

    Args:
        online: the (empty or not) online buffer; its capacity must hold the prior data plus
            the online steps to come, or the FIFO writer will push the prior data out.
        prior: an offline buffer or a transitions TensorDict (batch ``[N]``).
        keys: the keys to copy. Default: :data:`~robozoo.replay.offline.TRANSITION_KEYS` (the
            keys the online env data has too, so later writes match the storage).

    Returns:
        ``online``, now holding the ``N`` prior transitions. Sample it with
        ``SymmetricSampler(None, online, offline_ratio=0.0)`` or ``online.sample()``.
    """
    data = prior[:] if isinstance(prior, ReplayBuffer) else prior
    if not isinstance(data, TensorDictBase) or data.batch_dims != 1:
        raise ValueError(f"seed_online_buffer: prior must be a ReplayBuffer or a [N] transitions TensorDict, got "
                         f"{type(data).__name__}")
    keys = list(TRANSITION_KEYS) if keys is None else [(k,) if isinstance(k, str) else tuple(k) for k in keys]
    missing = [k for k in keys if k not in data.keys(True, True)]
    if missing:
        raise KeyError(f"seed_online_buffer: the prior data lacks {['/'.join(k) for k in missing]}; pass keys= "
                       "to copy only what both the prior and the online data have")
    capacity = online.storage.max_size
    if len(online) + data.batch_size[0] > capacity:
        raise ValueError(f"seed_online_buffer: the online buffer (capacity {capacity}, holding {len(online)}) cannot "
                         f"take the {data.batch_size[0]} prior transitions; build it with a larger capacity")
    online.extend(data.select(*keys).clone())
    return online
