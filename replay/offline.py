"""Demos as flat transitions, and the fixed offline replay buffer built from them.

An episode (batch ``[T]``, docs/ARCHITECTURE.md) already pairs every state with its own
``next``; :func:`episodes_to_transitions` concatenates those pairs, so the next
observation of an episode's last step is that episode's own ``next/observation``, never
the following episode's first observation. :func:`make_offline_buffer` puts the
transitions in a torchrl :class:`~torchrl.data.ReplayBuffer` (``LazyTensorStorage`` of
exactly ``N`` slots, ``RandomSampler``, an immutable writer: the offline half of RLPD's
batches and ADQN's demo set never change).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter

from .hdf5 import read_demos

__all__ = ["TRANSITION_KEYS", "episodes_to_transitions", "make_offline_buffer", "load_demo_buffer"]

#: The keys of a transition, besides ``is_demo`` and ``episode``.
TRANSITION_KEYS: tuple[tuple[str, ...], ...] = (
    ("observation",), ("action",), ("next", "observation"), ("next", "reward"), ("next", "done"),
    ("next", "terminated"), ("next", "truncated"), ("next", "success"),
)
_OPTIONAL_KEYS = (("pixels",), ("next", "pixels"))


def _key(k: str | tuple[str, ...]) -> tuple[str, ...]:
    return (k,) if isinstance(k, str) else tuple(k)


def episodes_to_transitions(episodes: Sequence[TensorDictBase], *, keys: Sequence[str | tuple[str, ...]] | None = None) -> TensorDict:
    """Concatenate episodes into one flat batch of transitions.

    Args:
        episodes: ``E`` episodes in the in-memory format, batch sizes ``[T_e]``.
        keys: the keys to keep (nested keys as tuples). Default: :data:`TRANSITION_KEYS`,
            plus ``pixels`` and ``next/pixels`` when every episode has them.

    Returns:
        a TensorDict with batch size ``[N]``, ``N = sum(T_e)``: the chosen keys
        (``observation [N, D]``, ``action [N, A]``, ``next/observation [N, D]``,
        ``next/reward [N, 1]``, ``next/done``, ``next/terminated``, ``next/truncated``,
        ``next/success [N, 1]`` bool, ...), ``is_demo [N, 1]`` bool (all True) and
        ``episode [N]`` int64 (the episode's index in ``episodes``).

    Raises:
        ValueError: no episodes, a non-``[T]`` batch size, a missing key, or per-step shapes
            that differ between episodes (the message names the episode and key).

    >>> import torch
    >>> from tensordict import TensorDict
    >>> def episode(T):
    ...     flag = torch.zeros(T, 1, dtype=torch.bool)
    ...     return TensorDict({"observation": torch.randn(T, 3), "action": torch.randn(T, 2), "next": {
    ...         "observation": torch.randn(T, 3), "reward": torch.zeros(T, 1), "done": flag,
    ...         "terminated": flag, "truncated": flag, "success": flag}}, [T])
    >>> tr = episodes_to_transitions([episode(4), episode(2)])
    >>> tr.batch_size, tr["episode"].tolist()
    (torch.Size([6]), [0, 0, 0, 0, 1, 1])
    """
    episodes = list(episodes)
    if not episodes:
        raise ValueError("episodes_to_transitions: got no episodes; pass a non-empty list of episode TensorDicts")
    if keys is None:
        keys = list(TRANSITION_KEYS) + [k for k in _OPTIONAL_KEYS if all(k in ep.keys(True) for ep in episodes)]
    keys = [_key(k) for k in keys]
    for i, ep in enumerate(episodes):
        if not isinstance(ep, TensorDictBase) or ep.batch_dims != 1:
            got = list(ep.batch_size) if isinstance(ep, TensorDictBase) else type(ep).__name__
            raise ValueError(f"episode {i}: expected a TensorDict with batch size [T], got {got}; "
                             "pass one unbatched rollout per episode")
        missing = [k for k in keys if k not in ep.keys(True)]
        if missing:
            raise ValueError(f"episode {i} lacks key(s) {['/'.join(k) for k in missing]}: episodes must follow the "
                             "in-memory format of docs/ARCHITECTURE.md (or pass `keys=`)")
    out = {}
    for k in keys:
        parts = [ep.get(k) for ep in episodes]
        for i, p in enumerate(parts):
            if p.shape[1:] != parts[0].shape[1:] or p.dtype != parts[0].dtype:
                raise ValueError(f"key {'/'.join(k)!r}: episode 0 has per-step shape {list(parts[0].shape[1:])} "
                                 f"{parts[0].dtype}, episode {i} has {list(p.shape[1:])} {p.dtype}; "
                                 "mix only episodes of one env configuration")
        out[k] = torch.cat(parts)
    n = sum(ep.batch_size[0] for ep in episodes)
    td = TensorDict({}, batch_size=[n])
    for k, v in out.items():
        td.set(k, v)
    td.set("is_demo", torch.ones(n, 1, dtype=torch.bool))
    td.set("episode", torch.cat([torch.full((ep.batch_size[0],), i, dtype=torch.int64) for i, ep in enumerate(episodes)]))
    return td


def make_offline_buffer(source: str | os.PathLike | Sequence[TensorDictBase] | TensorDictBase, *, batch_size: int = 256,
                        device: str | torch.device = "cpu", keys: Sequence[str | tuple[str, ...]] | None = None) -> ReplayBuffer:
    """A fixed replay buffer over demo transitions, sampled uniformly with replacement.

    Args:
        source: an HDF5 demo file (read with :func:`~robozoo.replay.hdf5.read_demos`), a list
            of episodes, or a transitions TensorDict (batch ``[N]``, as
            :func:`episodes_to_transitions` returns).
        batch_size: transitions per ``buffer.sample()``.
        device: where the storage (and so each sample) lives.
        keys: keys to keep (default: all of :func:`episodes_to_transitions`'s, or all of
            the given TensorDict's).

    Returns:
        a :class:`torchrl.data.ReplayBuffer` with ``len(buffer) == N``; writing to it raises.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> tr = TensorDict({"observation": torch.randn(10, 3), "is_demo": torch.ones(10, 1, dtype=torch.bool)}, [10])
    >>> buffer = make_offline_buffer(tr, batch_size=4)
    >>> len(buffer), buffer.sample()["observation"].shape
    (10, torch.Size([4, 3]))
    """
    if isinstance(source, (str, os.PathLike)):
        source, _ = read_demos(Path(source))
    if isinstance(source, TensorDictBase):
        if source.batch_dims != 1 or source.batch_size[0] == 0:
            raise ValueError(f"expected a transitions TensorDict with batch size [N], N >= 1, got {list(source.batch_size)}; "
                             "build one with episodes_to_transitions(episodes)")
        data = source
        if keys is not None:
            missing = [_key(k) for k in keys if _key(k) not in source.keys(True)]
            if missing:
                raise ValueError(f"transitions lack key(s) {missing}; they have {sorted(map(str, source.keys(True, True)))}")
            data = source.select(*[_key(k) for k in keys])
    else:
        added = {("is_demo",), ("episode",)}
        data = episodes_to_transitions(source, keys=None if keys is None else [_key(k) for k in keys if _key(k) not in added])
        if keys is not None:
            data = data.select(*[_key(k) for k in keys])
    n = data.batch_size[0]
    storage = LazyTensorStorage(n, device=device)
    storage.set(torch.arange(n), data)
    return ReplayBuffer(storage=storage, sampler=RandomSampler(), writer=ImmutableDatasetWriter(), batch_size=batch_size)


def load_demo_buffer(path: str | os.PathLike, *, demos: Sequence[str] | None = None, filter_key: str | None = None,
                     obs_keys: Sequence[str] | None = None, **buffer_kwargs: Any) -> ReplayBuffer:
    """Read an HDF5 demo file and return its fixed offline buffer.

    Args:
        path: the demo file.
        demos, filter_key, obs_keys: passed to :func:`~robozoo.replay.hdf5.read_demos`.
        **buffer_kwargs: ``batch_size``, ``device``, ``keys`` for :func:`make_offline_buffer`.

    Returns:
        the :class:`torchrl.data.ReplayBuffer`.
    """
    episodes, _ = read_demos(path, demos=demos, filter_key=filter_key, obs_keys=obs_keys)
    return make_offline_buffer(episodes, **buffer_kwargs)


def make_sequence_buffer(source: str | os.PathLike | Sequence[TensorDictBase], seq_len: int, *, batch_size: int = 100,
                         keys: Sequence[str | tuple[str, ...]] = ("observation", "action"), pad: bool = True) -> Any:
    """Windows of ``seq_len`` consecutive steps of the demos, for recurrent policies (BC-RNN).

    With ``pad`` (robomimic's ``pad_seq_length``, its default), a window starts at any step of
    any episode, uniformly over all steps, and runs past the episode's end on copies of its last
    step, flagged ``mask = False`` (the loss skips them): every step is in up to ``seq_len``
    windows, the last ones too. Without it, torchrl's ``SliceSampler`` draws windows that fit
    inside an episode, so its last step is in one window where a middle step is in ``seq_len``:
    an episode's final steps (Square's 6-9 steps from the nut's release to success) are
    ~``seq_len`` times rarer in the loss than the rest. Windows never cross an episode boundary.

    Args:
        source: an HDF5 demo file or a list of episodes.
        seq_len: ``L``, steps per window (robomimic's BC-RNN: 10).
        batch_size: ``B``, windows per sample.
        keys: transition keys to keep.
        pad: start windows at every step and pad them at the episode's end (see above).

    Returns:
        ``sample()`` -> TensorDict ``[B, L]`` (with a bool ``mask [B, L]`` when ``pad``), drawn
        with torch's global RNG.
    """
    from torchrl.data.replay_buffers.samplers import SliceSampler

    if isinstance(source, (str, os.PathLike)):
        source, _ = read_demos(Path(source))
    lengths = [ep.batch_size[0] for ep in source]
    if max(lengths, default=0) < (1 if pad else seq_len):
        raise ValueError(f"make_sequence_buffer: every episode is shorter than seq_len={seq_len} (longest "
                         f"{max(lengths, default=0)}); lower seq_len, or pad windows (pad=True)")
    data = episodes_to_transitions(source, keys=[_key(k) for k in keys])
    n = data.batch_size[0]
    if pad:
        ends = torch.cat([torch.full((T,), int(o) + T - 1) for o, T in
                          zip(torch.tensor([0, *lengths]).cumsum(0)[:-1], lengths)])  # each step's episode end
        offsets = torch.arange(seq_len)

        def sample() -> TensorDictBase:
            start = torch.randint(n, (batch_size,))
            idx = start[:, None] + offsets  # [B, L]
            window = data[torch.minimum(idx, ends[start][:, None]).reshape(-1)].reshape(batch_size, seq_len)
            return window.set("mask", idx <= ends[start][:, None])

        return sample
    storage = LazyTensorStorage(n)
    storage.set(torch.arange(n), data)
    sampler = SliceSampler(slice_len=seq_len, traj_key="episode", strict_length=True)
    buffer = ReplayBuffer(storage=storage, sampler=sampler, writer=ImmutableDatasetWriter(),
                          batch_size=batch_size * seq_len)

    def sample() -> TensorDictBase:
        return buffer.sample().reshape(batch_size, seq_len)

    return sample
