"""Demos as action-chunking training rows: observation histories and chunk targets, built once.

Each step ``t`` of an episode becomes one row: the history ``o[t-n_obs+1..t]`` (torchrl's
``CatFrames``, ``padding="same"``: the first frame repeats before an episode's start, as the
env-side :func:`robozoo.envs.history_transform` pads at a reset), the chunk ``a[t..t+H-1]`` and
its pad mask (torchrl's ``ActionChunkTransform``: past the episode's end the last action repeats,
flagged ``True``). Rows never mix episodes. The rows sit in a torchrl ``ReplayBuffer``
(``LazyTensorStorage`` on the training device, uniform sampling), so a minibatch is one gather.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter
from torchrl.envs import CatFrames
from torchrl.envs.transforms import ActionChunkTransform

from ..agents.chunking import CHUNK_KEY, HISTORY_KEY, PAD_KEY
from .hdf5 import read_demos

__all__ = ["chunk_episode", "make_chunk_buffer", "demo_observation_stats"]


def chunk_episode(episode: TensorDictBase, n_obs: int, horizon: int) -> TensorDict:
    """One episode ``[T]`` -> rows ``[T]``: ``observation_history [T, n_obs·D]``, ``action_chunk [T, H, A]``,
    ``action_is_pad [T, H]``.

    >>> T = 4
    >>> ep = TensorDict({"observation": torch.arange(T * 1.0)[:, None], "action": torch.arange(T * 1.0)[:, None]}, [T])
    >>> rows = chunk_episode(ep, n_obs=2, horizon=3)
    >>> rows["observation_history"].tolist()
    [[0.0, 0.0], [0.0, 1.0], [1.0, 2.0], [2.0, 3.0]]
    >>> rows["action_chunk"][..., 0].tolist(), rows["action_is_pad"][-1].tolist()
    ([[0.0, 1.0, 2.0], [1.0, 2.0, 3.0], [2.0, 3.0, 3.0], [3.0, 3.0, 3.0]], [False, True, True])
    """
    T = episode.batch_size[0]
    obs, action = episode.get("observation").float(), episode.get("action").float()
    done = torch.zeros(1, T, 1, dtype=torch.bool)
    done[0, -1] = True
    window = TensorDict({"observation": obs[None], "action": action[None],
                         ("next", "observation"): obs[None], ("next", "done"): done}, [1, T], names=[None, "time"])
    window = CatFrames(N=n_obs, dim=-1, in_keys=["observation"], out_keys=[HISTORY_KEY], padding="same")(window)
    window = ActionChunkTransform(horizon, chunk_key=CHUNK_KEY, pad_key=PAD_KEY, done_key=None)(window)
    return TensorDict({HISTORY_KEY: window.get(HISTORY_KEY)[0], CHUNK_KEY: window.get(CHUNK_KEY)[0],
                       PAD_KEY: window.get(PAD_KEY)[0]}, [T])


def demo_observation_stats(episodes: Sequence[TensorDictBase], *, min_scale: float = 1e-3) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mean [D], std [D])`` of ``observation`` over every step of the demos (the policy's input standardisation)."""
    obs = torch.cat([ep.get("observation").float() for ep in episodes])
    return obs.mean(0), obs.std(0).clamp_min(min_scale)


def make_chunk_buffer(source: str | os.PathLike | Sequence[TensorDictBase], *, n_obs: int, horizon: int,
                      batch_size: int = 256, device: torch.device | str = "cpu") -> ReplayBuffer:
    """Every step of every demo as a chunk row (:func:`chunk_episode`), in a fixed torchrl buffer.

    Args:
        source: an HDF5 demo file or a list of episodes (batch ``[T]``).
        n_obs: frames of observation history.
        horizon: ``H``, actions per chunk.
        batch_size: rows per ``sample()``.
        device: where the rows live (the training device).

    Returns:
        a ``ReplayBuffer``; ``sample()`` -> TensorDict ``[B]`` of ``observation_history``,
        ``action_chunk`` and ``action_is_pad`` on ``device``, drawn with torch's global RNG.

    Raises:
        ValueError: no episodes, ``n_obs``/``horizon`` < 1, or a horizon longer than every episode
            (every chunk would be mostly padding).
    """
    if isinstance(source, (str, os.PathLike)):
        source, _ = read_demos(Path(source))
    episodes = list(source)
    if not episodes:
        raise ValueError("make_chunk_buffer: no episodes")
    if n_obs < 1 or horizon < 1:
        raise ValueError(f"make_chunk_buffer: n_obs and horizon must be >= 1, got {n_obs} and {horizon}")
    longest = max(ep.batch_size[0] for ep in episodes)
    if horizon > longest:
        raise ValueError(f"make_chunk_buffer: the chunk horizon {horizon} is longer than every episode (the longest has "
                         f"{longest} steps); use a horizon <= {longest}")
    rows = torch.cat([chunk_episode(ep, n_obs, horizon) for ep in episodes]).to(device)
    storage = LazyTensorStorage(rows.batch_size[0], device=device)
    storage.set(torch.arange(rows.batch_size[0], device=device), rows)
    return ReplayBuffer(storage=storage, sampler=RandomSampler(), writer=ImmutableDatasetWriter(), batch_size=batch_size)
