"""Prioritised replay with demonstrations kept for good (ADQN / DQfD).

Proportional prioritised experience replay (Schaul, Quan, Antonoglou, Silver, ICLR 2016,
Sec. 3.3–3.4) samples transition ``i`` with probability

    P(i) = p_i^α / Σ_k p_k^α                                    (Schaul et al., Eq. 1)

and corrects the bias with importance weights normalised by their largest value,

    w_i = (N · P(i))^−β / max_j w_j                            (Schaul et al., Sec. 3.4)

with β annealed linearly from β0 to 1 over training. DQfD (Hester et al., AAAI 2018,
Sec. 3) keeps the demonstrations in the buffer for good and gives them a priority bonus:

    p_i = |δ_i| + ε_a + ε_d · 1[i is a demo]                   (Hester et al., Sec. 3)

with ``ε_a = 0.001`` (agent) and ``ε_d = 1.0`` (demo bonus); robozoo takes DQfD's two ε
values as defaults (:data:`DQFD_AGENT_EPS`, :data:`DQFD_DEMO_BONUS`) and Schaul et al.'s
proportional-variant exponents α = 0.6, β0 = 0.4. New transitions enter with the
largest priority assigned so far (Schaul et al., Algorithm 1, line 6), 1 at the start.

Why it is written here: torchrl's own :class:`~torchrl.data.PrioritizedSampler` needs
torchrl's compiled segment trees, which were built for torch 2.14 and do not load
against torch 2.13 (docs/ARCHITECTURE.md, "Pins"). :class:`SumMinTree` is a numpy
sum-tree plus min-tree; every operation is vectorised over a batch and walks the
``⌈log2 N⌉`` levels once (level by level, never a Python loop per sample).

The pieces are ordinary torchrl components:

- :class:`DemoPrioritizedSampler` (a torchrl ``Sampler``): ``sample`` returns the
  indices and ``{"priority_weight": w}`` (the key torchrl 0.14's samplers and losses,
  e.g. ``DQNLoss``, use); ``buffer.update_priority(index, |δ|)`` re-prioritises.
- :class:`DemoKeepingWriter` (a torchrl ``Writer``): the first ``n_demo`` transitions
  ever written go to slots ``[0, n_demo)`` and are never overwritten; agent data goes
  round robin over ``[n_demo, capacity)``. It sets ``is_demo`` on every row it writes.
- :func:`make_prioritized_buffer` puts them on a ``LazyTensorStorage`` and preloads the
  demos (:func:`seed_demos`).

>>> from tensordict import TensorDict
>>> demos = TensorDict({"observation": torch.ones(4, 2)}, [4])
>>> buffer = make_prioritized_buffer(10, demos, batch_size=8, keys=["observation"])
>>> _ = buffer.extend(TensorDict({"observation": torch.zeros(30, 2)}, [30]))  # wraps 4 times
>>> len(buffer), buffer[:4]["observation"].sum().item(), buffer[:]["is_demo"].squeeze(-1).tolist()
(10, 8.0, [True, True, True, True, False, False, False, False, False, False])
>>> batch = buffer.sample()
>>> sorted(k for k in batch.keys() if k in ("index", "priority_weight"))
['index', 'priority_weight']
>>> buffer.update_priority(batch["index"], torch.rand(8))  # |δ| of the batch
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase, is_tensor_collection
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage
from torchrl.data.replay_buffers.writers import Writer

from .offline import TRANSITION_KEYS, episodes_to_transitions
from .nstep import NSTEP_KEYS

__all__ = [
    "DQFD_AGENT_EPS",
    "DQFD_DEMO_BONUS",
    "SumMinTree",
    "annealed_beta",
    "DemoPrioritizedSampler",
    "DemoKeepingWriter",
    "DemoPrioritizedReplayBuffer",
    "seed_demos",
    "make_prioritized_buffer",
]

#: ``ε_a``: the small constant every priority gets, so no transition is starved (DQfD, Sec. 3).
DQFD_AGENT_EPS = 1e-3
#: ``ε_d``: the priority bonus of demonstration transitions (DQfD, Sec. 3).
DQFD_DEMO_BONUS = 1.0

_WEIGHT_KEY = "priority_weight"
_PIXEL_KEYS = (("pixels",), ("next", "pixels"))


def _key(k: NestedKey) -> tuple[str, ...]:
    return (k,) if isinstance(k, str) else tuple(k)


# ----------------------------------------------------------------------------- the tree


class SumMinTree:
    """A complete binary tree over ``capacity`` leaves holding subtree sums and minima.

    Leaves live at ``[L, 2L)`` of two float64 arrays (``L`` = the next power of two
    ``>= capacity``, node ``n``'s children are ``2n`` and ``2n+1``, the root is node 1).
    The sum array gives ``Σ_k v_k`` at the root and prefix-sum search; the min array
    gives the smallest *positive* leaf (zero leaves, i.e. empty or never-sampled
    slots, count as ``+inf`` there), which is what the largest importance weight needs.

    Costs: :meth:`set` of ``k`` leaves and :meth:`find_prefix` of ``k`` masses are
    ``O(k log N)`` work in ``⌈log2 N⌉`` vectorised numpy steps; :meth:`rebuild` is ``O(N)``.

    >>> tree = SumMinTree(5)
    >>> tree.set(np.array([0, 2, 4]), np.array([1.0, 2.0, 3.0]))
    >>> tree.total, tree.min
    (6.0, 1.0)
    >>> tree.find_prefix(np.array([0.0, 0.99, 1.0, 2.99, 3.0, 5.99])).tolist()  # cumsum 1, 3, 6
    [0, 0, 2, 2, 4, 4]
    """

    def __init__(self, capacity: int) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, (int, np.integer)) or capacity < 1:
            raise ValueError(f"SumMinTree: capacity must be an int >= 1, got {capacity!r}")
        self.capacity = int(capacity)
        self.depth = max(0, (self.capacity - 1).bit_length())  # ⌈log2 capacity⌉
        self.n_leaves = 1 << self.depth
        self._sum = np.zeros(2 * self.n_leaves, dtype=np.float64)
        self._min = np.full(2 * self.n_leaves, np.inf, dtype=np.float64)

    @property
    def total(self) -> float:
        """``Σ_k v_k`` over all leaves."""
        return float(self._sum[1])

    @property
    def min(self) -> float:
        """The smallest positive leaf (``inf`` when no leaf is positive)."""
        return float(self._min[1])

    @property
    def leaves(self) -> np.ndarray:
        """The ``capacity`` leaf values (a read-only view)."""
        view = self._sum[self.n_leaves: self.n_leaves + self.capacity]
        view.flags.writeable = False
        return view

    def __getitem__(self, index: np.ndarray | int) -> np.ndarray | float:
        return self._sum[self.n_leaves + np.asarray(index, dtype=np.int64)]

    def _check_index(self, index: np.ndarray) -> None:
        if index.size and (index.min() < 0 or index.max() >= self.capacity):
            bad = index[(index < 0) | (index >= self.capacity)]
            raise IndexError(f"SumMinTree: {bad.size} index(es) outside [0, {self.capacity}), e.g. {bad[:5].tolist()}")

    def set(self, index: np.ndarray, value: np.ndarray) -> None:
        """Set leaves ``index`` to ``value`` (non-negative, finite), then fix their ancestors.

        A repeated index keeps its last value, as a sequence of single writes would.
        """
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        value = np.broadcast_to(np.asarray(value, dtype=np.float64), index.shape)
        self._check_index(index)
        index, value = _last_unique(index, value)
        self._set_unique(index, value)

    def _set_unique(self, index: np.ndarray, value: np.ndarray) -> None:
        node = index + self.n_leaves
        self._sum[node] = value
        self._min[node] = np.where(value > 0, value, np.inf)
        for level in range(self.depth - 1, -1, -1):  # the parents' level, bottom-up: one vectorised step each
            a = 1 << level
            if a <= node.size:  # a level no wider than the batch: recomputing all of it is as cheap (and stays so above)
                self._sum[a: 2 * a] = self._sum[2 * a: 4 * a: 2] + self._sum[2 * a + 1: 4 * a: 2]
                self._min[a: 2 * a] = np.minimum(self._min[2 * a: 4 * a: 2], self._min[2 * a + 1: 4 * a: 2])
                continue
            node = node >> 1  # a parent shared by two updated leaves is written twice, with the same value
            left = 2 * node
            self._sum[node] = self._sum[left] + self._sum[left + 1]
            self._min[node] = np.minimum(self._min[left], self._min[left + 1])

    def rebuild(self, values: np.ndarray) -> None:
        """Replace every leaf by ``values`` (shape ``[capacity]``) and rebuild the tree bottom-up in ``O(N)``."""
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.shape != (self.capacity,):
            raise ValueError(f"SumMinTree.rebuild: expected {self.capacity} values, got {values.shape[0]}")
        self._sum[:] = 0.0
        self._min[:] = np.inf
        L = self.n_leaves
        self._sum[L: L + self.capacity] = values
        self._min[L: L + self.capacity] = np.where(values > 0, values, np.inf)
        for level in range(self.depth - 1, -1, -1):
            a, b = 1 << level, 2 << level
            self._sum[a:b] = self._sum[2 * a: 2 * b: 2] + self._sum[2 * a + 1: 2 * b: 2]
            self._min[a:b] = np.minimum(self._min[2 * a: 2 * b: 2], self._min[2 * a + 1: 2 * b: 2])

    def reset(self) -> None:
        """Set every leaf to 0."""
        self._sum[:] = 0.0
        self._min[:] = np.inf

    def range_query(self, start: int, stop: int) -> tuple[float, float]:
        """``(Σ v_k, smallest positive v_k)`` over the leaves ``[start, stop)``, in ``O(log N)``.

        The usual bottom-up segment-tree walk: at each level take the boundary node that is
        a right child on the left end (or a left child on the right end), then go up.

        >>> tree = SumMinTree(5)
        >>> tree.set(np.array([0, 2, 3]), np.array([1.0, 0.5, 2.0]))
        >>> tree.range_query(1, 4), tree.range_query(4, 5)
        ((2.5, 0.5), (0.0, inf))
        """
        if not 0 <= start <= stop <= self.capacity:
            raise IndexError(f"SumMinTree.range_query: [{start}, {stop}) is not inside [0, {self.capacity})")
        total, smallest = 0.0, np.inf
        lo, hi = int(start) + self.n_leaves, int(stop) + self.n_leaves
        while lo < hi:
            if lo & 1:
                total, smallest, lo = total + self._sum[lo], min(smallest, self._min[lo]), lo + 1
            if hi & 1:
                hi -= 1
                total, smallest = total + self._sum[hi], min(smallest, self._min[hi])
            lo, hi = lo >> 1, hi >> 1
        return float(total), float(smallest)

    def find_prefix(self, mass: np.ndarray) -> np.ndarray:
        """For each ``m`` in ``[0, total)``, the leaf ``i`` with ``Σ_{k<i} v_k <= m < Σ_{k<=i} v_k``.

        A descent from the root, one vectorised step per level: go right, subtracting the
        left sum, when ``m >= left sum``. It never goes into a zero-sum subtree, so a
        rounding error at a boundary cannot return an empty (zero) leaf.
        """
        mass = np.array(mass, dtype=np.float64).reshape(-1)
        node = np.ones(mass.shape, dtype=np.int64)
        for _ in range(self.depth):
            left = 2 * node
            left_sum = self._sum[left]
            go_right = (mass >= left_sum) & (self._sum[left + 1] > 0)
            mass -= np.where(go_right, left_sum, 0.0)
            node = left + go_right
        return node - self.n_leaves


def _last_unique(index: np.ndarray, value: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop repeated indices, keeping each one's last value (numpy leaves repeated fancy writes unspecified)."""
    unique, first_from_end = np.unique(index[::-1], return_index=True)
    if unique.size == index.size:
        return index, value
    keep = index.size - 1 - first_from_end
    return index[keep], value[keep]


def annealed_beta(step: int, beta0: float, beta_steps: int | None) -> float:
    """β after ``step`` steps: linear from ``β0`` to 1 over ``beta_steps``, then 1 (Schaul et al., Sec. 3.4).

    ``beta_steps=None`` keeps ``β = β0`` for good.

    >>> annealed_beta(0, 0.4, 100), annealed_beta(50, 0.4, 100), annealed_beta(100, 0.4, 100), annealed_beta(10**6, 0.4, 100)
    (0.4, 0.7, 1.0, 1.0)
    """
    if beta_steps is None:
        return float(beta0)
    if beta_steps <= 0:
        return 1.0
    return float(beta0 + (1.0 - beta0) * min(1.0, step / beta_steps))  # β_t = β0 + (1 − β0)·min(1, t/T)


# ----------------------------------------------------------------------------- sampler


class DemoPrioritizedSampler(Sampler):
    """Proportional prioritised sampling with DQfD's demo bonus, as a torchrl ``Sampler``.

    Args:
        capacity: the storage's capacity (number of slots).

    Keyword Args:
        alpha: α >= 0, how much prioritisation is used (0 = uniform). Default 0.6 (Schaul et al.).
        beta0: β at step 0, in ``[0, 1]``. Default 0.4 (Schaul et al.).
        beta_steps: the number of :meth:`sample` calls (or of whatever :attr:`steps`
            is set to count, e.g. env steps) over which β rises linearly to 1;
            ``None`` keeps ``β = β0``.
        eps: ``ε_a`` >= 0, added to every priority. Default :data:`DQFD_AGENT_EPS` (DQfD).
        demo_bonus: ``ε_d`` >= 0, added to the priority of demo slots. Default
            :data:`DQFD_DEMO_BONUS` (DQfD).
        n_demo: slots ``[0, n_demo)`` hold demonstrations (:class:`DemoKeepingWriter`'s
            layout; :func:`seed_demos` sets it).
        demo_share: ``None`` (DQfD): one proportional draw over all slots, so the demos' share of
            a batch is their share of the priority mass and falls as agent data grows. ``ρ`` in
            ``[0, 1]``: ``round(ρ·B)`` rows drawn by priority among the demo slots and the rest
            among the agent slots (Ape-X DQfD's fixed demo ratio; RLPD's symmetric split with
            priorities), with weights from that draw's ``P(i) = ρ_g · p_i^α / Σ_{k∈g} p_k^α``
            (all rows from demos while no agent row is stored).

    ``sample(storage, B)`` returns ``(index [B] int64, {"priority_weight": w [B] float32})``
    and then advances :attr:`steps` by one. ``update_priority(index, priority)`` takes
    the TD errors' magnitudes ``|δ|`` and stores ``p = |δ| + ε_a + ε_d·1[demo]``. Every
    newly written slot gets the largest ``p`` assigned so far (:attr:`max_priority`, 1
    at first), through the ``add``/``extend``/``mark_update`` hooks a ``ReplayBuffer``
    calls on every write. Only 1-D storages are supported.

    >>> sampler = DemoPrioritizedSampler(4, alpha=1.0, eps=0.0, demo_bonus=0.0)
    >>> sampler.extend(torch.arange(4))
    >>> sampler.update_priority(torch.arange(4), torch.tensor([1.0, 1.0, 2.0, 4.0]))
    >>> sampler.probabilities().tolist()
    [0.125, 0.125, 0.25, 0.5]
    """

    def __init__(self, capacity: int, *, alpha: float = 0.6, beta0: float = 0.4, beta_steps: int | None = None,
                 eps: float = DQFD_AGENT_EPS, demo_bonus: float = DQFD_DEMO_BONUS, n_demo: int = 0,
                 demo_share: float | None = None) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, (int, np.integer)) or capacity < 1:
            raise ValueError(f"DemoPrioritizedSampler: capacity must be an int >= 1 (the storage's size), got {capacity!r}")
        _check_hyper(alpha=alpha, beta0=beta0, beta_steps=beta_steps, eps=eps, demo_bonus=demo_bonus)
        self.capacity = int(capacity)
        self.alpha, self.beta0, self.beta_steps = float(alpha), float(beta0), beta_steps
        self.eps, self.demo_bonus = float(eps), float(demo_bonus)
        if demo_share is not None and not 0.0 <= demo_share <= 1.0:
            raise ValueError(f"DemoPrioritizedSampler: demo_share must be None (proportional) or in [0, 1], got {demo_share!r}")
        self.demo_share = None if demo_share is None else float(demo_share)
        self.n_demo = n_demo
        #: progress of the β schedule: sample() calls so far, unless set explicitly.
        self.steps = 0
        self._tree = SumMinTree(self.capacity)
        self._priority = np.zeros(self.capacity, dtype=np.float64)  # raw p_i
        self._written = np.zeros(self.capacity, dtype=bool)
        self._max_priority = 1.0

    # -- properties

    @property
    def n_demo(self) -> int:
        """How many leading slots hold demonstrations."""
        return self._n_demo

    @n_demo.setter
    def n_demo(self, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value < self.capacity:
            raise ValueError(f"DemoPrioritizedSampler: n_demo must be an int in [0, capacity={self.capacity}) so that "
                             f"agent data has room, got {value!r}; build the buffer with a larger capacity")
        self._n_demo = int(value)

    @property
    def beta(self) -> float:
        """The current β (:func:`annealed_beta` of :attr:`steps`)."""
        return annealed_beta(self.steps, self.beta0, self.beta_steps)

    @property
    def max_priority(self) -> float:
        """The largest priority ``p`` assigned so far; new transitions get it."""
        return self._max_priority

    @property
    def default_priority(self) -> float:
        return self._max_priority

    @property
    def priorities(self) -> np.ndarray:
        """Raw priorities ``p_i`` of every slot (0 where nothing was written); a copy."""
        return self._priority.copy()

    @property
    def tree(self) -> SumMinTree:
        """The sum/min tree over ``p_i^α``."""
        return self._tree

    def probabilities(self, n: int | None = None) -> np.ndarray:
        """``P(i) = p_i^α / Σ_k p_k^α`` for slots ``[0, n)`` (default: every slot)."""
        total = self._tree.total
        if total <= 0:
            raise RuntimeError("DemoPrioritizedSampler.probabilities: no slot has a positive priority yet")
        return np.array(self._tree.leaves[: self.capacity if n is None else n]) / total  # Schaul et al., Eq. 1

    def set_progress(self, steps: int) -> None:
        """Set the β schedule's progress (e.g. to the env step count) instead of counting sample() calls."""
        if steps < 0:
            raise ValueError(f"DemoPrioritizedSampler.set_progress: steps must be >= 0, got {steps}")
        self.steps = int(steps)

    # -- index / priority validation

    def _as_index(self, index: Any, *, bound: int, what: str) -> np.ndarray:
        if isinstance(index, tuple):
            raise ValueError(f"DemoPrioritizedSampler.{what}: got a tuple index (a multi-dimensional storage); "
                             "only 1-D storages (LazyTensorStorage(capacity)) are supported")
        if isinstance(index, torch.Tensor):
            if index.is_floating_point() or index.dtype == torch.bool:
                raise TypeError(f"DemoPrioritizedSampler.{what}: index must hold integers, got {index.dtype}")
            index = index.detach().cpu().numpy()
        index = np.asarray(index)
        if index.dtype.kind not in "iu":
            raise TypeError(f"DemoPrioritizedSampler.{what}: index must hold integers, got {index.dtype}")
        index = index.astype(np.int64).reshape(-1)
        if index.size and (index.min() < 0 or index.max() >= bound):
            bad = index[(index < 0) | (index >= bound)]
            raise IndexError(f"DemoPrioritizedSampler.{what}: {bad.size} of {index.size} indices lie outside the "
                             f"{bound} written slots [0, {bound}), e.g. {bad[:5].tolist()}; pass the 'index' entry "
                             "of a batch sampled from this buffer")
        return index

    def _assign(self, index: np.ndarray, priority: np.ndarray) -> None:
        index, priority = _last_unique(index, priority)
        self._priority[index] = priority
        self._written[index] = True
        self._tree._set_unique(index, priority ** self.alpha)  # the tree holds p_i^α (Schaul et al., Eq. 1)

    # -- torchrl Sampler API

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        if getattr(storage, "ndim", 1) > 1:
            raise ValueError(f"DemoPrioritizedSampler: the storage has {storage.ndim} dims; only 1-D storages "
                             "(LazyTensorStorage(capacity)) are supported")
        n = len(storage)
        if n == 0:
            raise RuntimeError("DemoPrioritizedSampler: cannot sample from an empty buffer; write transitions first "
                               "(buffer.extend(...)), or preload demos with make_prioritized_buffer(capacity, demos=...)")
        if n > self.capacity:
            raise RuntimeError(f"DemoPrioritizedSampler: the storage holds {n} transitions but the sampler was built for "
                               f"capacity {self.capacity}; build it with the storage's capacity")
        total = self._tree.total
        if total <= 0:
            if not self._written[:n].any():
                raise RuntimeError(f"DemoPrioritizedSampler: the storage holds {n} transitions but none has a priority: "
                                   "they were written around the buffer (storage.set); write them with buffer.extend(...), "
                                   f"or call sampler.extend(torch.arange({n}))")
            raise RuntimeError("DemoPrioritizedSampler: every stored transition has priority 0 (zero TD errors with "
                               "eps=0); build the sampler with eps > 0")
        g = self._rng if isinstance(self._rng, torch.Generator) and self._rng.device.type == "cpu" else None
        u = torch.rand(batch_size, dtype=torch.float64, generator=g).numpy()
        beta, d = self.beta, self._n_demo
        if self.demo_share is None or d == 0 or n <= d:
            index = self._tree.find_prefix(u * total)  # P(i) = p_i^α / Σ_k p_k^α (Schaul et al., Eq. 1)
            # w_i = (N·P(i))^−β / max_j w_j = (p_i^α / min_j p_j^α)^−β: N and Σ cancel (Schaul et al., Sec. 3.4)
            weight = (self._tree[index] / self._tree.min) ** (-beta)
        else:  # a fixed share: round(ρ·B) rows by priority within the demo slots, the rest within the agent slots
            (mass_d, min_d), (mass_a, min_a) = self._tree.range_query(0, d), self._tree.range_query(d, n)
            mass, smallest = (mass_d, mass_a), (min_d, min_a)  # per group: Σ p^α and the smallest positive p^α
            k = int(round(self.demo_share * batch_size))
            if mass[0] <= 0 or mass[1] <= 0:  # a group with no priority mass (ε = 0 and zero TD errors) gives none
                k = 0 if mass[0] <= 0 else batch_size
            share = (k / batch_size, 1.0 - k / batch_size)  # the draw's group probabilities, as rounded
            lo = np.r_[np.zeros(k), np.full(batch_size - k, mass[0])]
            width = np.r_[np.full(k, mass[0]), np.full(batch_size - k, mass[1])]
            index = self._tree.find_prefix(np.minimum(lo + u * width, np.nextafter(lo + width, lo)))
            index[:k], index[k:] = np.minimum(index[:k], d - 1), np.maximum(index[k:], d)  # (the tree's rounding)
            prob = np.r_[np.full(k, share[0]), np.full(batch_size - k, share[1])] * self._tree[index] / width
            # P(i) = ρ_g · p_i^α / Σ_{k∈g} p_k^α; its minimum over the slots that can be drawn (positive p)
            p_min = min(sh * p / m for sh, p, m in zip(share, smallest, mass) if sh > 0 and m > 0)
            weight = (prob / p_min) ** (-beta)  # w_i = (N·P(i))^−β / max_j w_j
        self.steps += 1
        return torch.from_numpy(index), {_WEIGHT_KEY: torch.from_numpy(weight.astype(np.float32))}

    @torch.no_grad()
    def update_priority(self, index: int | torch.Tensor, priority: float | torch.Tensor, *,
                        storage: Storage | None = None) -> None:
        """Store ``p_i = |δ_i| + ε_a + ε_d·1[i < n_demo]`` for each index.

        Args:
            index: slot indices (``batch["index"]``), ``[k]`` or any shape with ``k`` elements.
            priority: ``|δ|``, one per index (any shape with ``k`` elements) or one number for all.
            storage: when given (``ReplayBuffer.update_priority`` passes it), indices must be
                below ``len(storage)``.

        Raises:
            ValueError: a NaN, infinite or negative priority (the message counts them and says
                the fix), or a priority count that differs from the index count.
            IndexError: an index outside the written slots.
        """
        bound = len(storage) if storage is not None else self.capacity
        index = self._as_index(index, bound=bound, what="update_priority")
        if isinstance(priority, torch.Tensor):
            priority = priority.detach().to("cpu", torch.float64).numpy()
        priority = np.asarray(priority, dtype=np.float64).reshape(-1)
        if priority.size == 1:
            priority = np.broadcast_to(priority, index.shape)
        elif priority.size != index.size:
            raise ValueError(f"DemoPrioritizedSampler.update_priority: got {priority.size} priorities for {index.size} "
                             "indices; pass one |δ| per sampled index (or one number for all)")
        nan, inf = np.isnan(priority), np.isinf(priority)
        if nan.any() or inf.any():
            what = f"{int(nan.sum())} NaN" if nan.any() else f"{int(inf.sum())} infinite"
            if nan.any() and inf.any():
                what += f" and {int(inf.sum())} infinite"
            raise ValueError(f"DemoPrioritizedSampler.update_priority: {what} of {index.size} priorities (at slots "
                             f"{index[nan | inf][:5].tolist()}); the TD errors diverged: check the loss, targets and "
                             "rewards for NaN/inf before updating priorities (the priorities were left unchanged)")
        negative = priority < 0
        if negative.any():
            raise ValueError(f"DemoPrioritizedSampler.update_priority: {int(negative.sum())} of {index.size} priorities "
                             f"are negative (smallest {priority.min():.4g}); pass the TD errors' magnitude |δ| "
                             "(td_error.abs()), not the signed errors (the priorities were left unchanged)")
        p = priority + self.eps + self.demo_bonus * (index < self._n_demo)  # p_i = |δ_i| + ε_a + ε_d·1[demo] (DQfD)
        if p.size:
            self._max_priority = max(self._max_priority, float(p.max()))
            self._assign(index, p)

    def mark_update(self, index: int | torch.Tensor, *, storage: Storage | None = None) -> None:
        """New data was written at ``index``: give it the largest priority so far (Schaul et al., Alg. 1, line 6)."""
        index = self._as_index(index, bound=self.capacity, what="mark_update")
        self._assign(index, np.full(index.shape, self._max_priority))

    def add(self, index: int) -> None:
        self.mark_update(index)

    def extend(self, index: torch.Tensor) -> None:
        self.mark_update(index)

    def _empty(self) -> None:
        self._tree.reset()
        self._priority[:] = 0.0
        self._written[:] = False
        self._max_priority = 1.0

    def state_dict(self) -> dict[str, Any]:
        return {
            "capacity": self.capacity, "alpha": self.alpha, "beta0": self.beta0, "beta_steps": self.beta_steps,
            "eps": self.eps, "demo_bonus": self.demo_bonus, "n_demo": self._n_demo, "steps": self.steps,
            "demo_share": self.demo_share,
            "max_priority": self._max_priority,
            "priority": torch.from_numpy(self._priority.copy()), "written": torch.from_numpy(self._written.copy()),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if int(state_dict["capacity"]) != self.capacity:
            raise ValueError(f"DemoPrioritizedSampler.load_state_dict: the state is for capacity {state_dict['capacity']}, "
                             f"this sampler has {self.capacity}; build the sampler (buffer) with the same capacity")
        self.alpha, self.beta0 = float(state_dict["alpha"]), float(state_dict["beta0"])
        self.beta_steps = state_dict["beta_steps"]
        self.eps, self.demo_bonus = float(state_dict["eps"]), float(state_dict["demo_bonus"])
        self.n_demo, self.steps = int(state_dict["n_demo"]), int(state_dict["steps"])
        self.demo_share = state_dict.get("demo_share")  # (absent from checkpoints before it: proportional)
        self._max_priority = float(state_dict["max_priority"])
        self._priority = torch.as_tensor(state_dict["priority"]).to(torch.float64).numpy().copy()
        self._written = torch.as_tensor(state_dict["written"]).to(torch.bool).numpy().copy()
        self._tree.rebuild(np.where(self._written, self._priority ** self.alpha, 0.0))

    def dumps(self, path) -> None:
        path = Path(path).absolute()
        path.mkdir(parents=True, exist_ok=True)
        state = self.state_dict()
        np.savez(path / "priorities.npz", priority=self._priority, written=self._written)
        meta = {k: v for k, v in state.items() if k not in ("priority", "written")}
        (path / "sampler_metadata.json").write_text(json.dumps(meta))

    def loads(self, path) -> None:
        path = Path(path).absolute()
        state = json.loads((path / "sampler_metadata.json").read_text())
        with np.load(path / "priorities.npz") as arrays:
            state["priority"], state["written"] = torch.from_numpy(arrays["priority"]), torch.from_numpy(arrays["written"])
        self.load_state_dict(state)

    def __repr__(self) -> str:
        return (f"DemoPrioritizedSampler(capacity={self.capacity}, alpha={self.alpha}, beta={self.beta:.3g}, "
                f"eps={self.eps}, demo_bonus={self.demo_bonus}, n_demo={self._n_demo}, written={int(self._written.sum())})")


def _check_hyper(*, alpha: float, beta0: float, beta_steps: int | None, eps: float, demo_bonus: float) -> None:
    if not np.isfinite(alpha) or alpha < 0:
        raise ValueError(f"alpha must be a finite number >= 0 (0 = uniform sampling, 0.6 = Schaul et al.), got {alpha!r}")
    if not 0.0 <= beta0 <= 1.0:
        raise ValueError(f"beta0 must be in [0, 1] (0.4 = Schaul et al.; β rises to 1 over beta_steps), got {beta0!r}")
    if beta_steps is not None and (isinstance(beta_steps, bool) or not isinstance(beta_steps, (int, np.integer))
                                   or beta_steps < 0):
        raise ValueError(f"beta_steps must be None (constant β) or an int >= 0, got {beta_steps!r}")
    if not np.isfinite(eps) or eps < 0:
        raise ValueError(f"eps (ε_a) must be a finite number >= 0 (DQfD: {DQFD_AGENT_EPS}), got {eps!r}")
    if not np.isfinite(demo_bonus) or demo_bonus < 0:
        raise ValueError(f"demo_bonus (ε_d) must be a finite number >= 0 (DQfD: {DQFD_DEMO_BONUS}), got {demo_bonus!r}")


# ----------------------------------------------------------------------------- writer


class DemoKeepingWriter(Writer):
    """Keep the first ``n_demo`` transitions ever written; write the rest round robin after them.

    Write number ``w`` (counting from 0 over the buffer's life) goes to slot

        w                                        if w < n_demo     (a demonstration, kept for good)
        n_demo + (w − n_demo) mod (C − n_demo)   otherwise         (agent data, FIFO)

    so demonstrations are never evicted (DQfD, Sec. 3, keeps its demonstration data in the
    buffer permanently). On TensorDict data it sets ``is_demo`` (bool ``[B, 1]``, from the slot,
    whatever the data said) and ``index`` (int64 ``[B]``, as torchrl's
    ``TensorDictRoundRobinWriter`` does) on a shallow copy, and it refuses a write that
    lacks a key the buffer stores (``LazyTensorStorage`` would leave those slots
    uninitialised).

    Args:
        n_demo: how many leading writes are demonstrations (:func:`seed_demos` sets it).

    Keyword Args:
        demo_key: the flag's key (``"is_demo"``).
    """

    def __init__(self, n_demo: int = 0, *, demo_key: NestedKey = "is_demo") -> None:
        super().__init__()
        if isinstance(n_demo, bool) or not isinstance(n_demo, (int, np.integer)) or n_demo < 0:
            raise ValueError(f"DemoKeepingWriter: n_demo must be an int >= 0, got {n_demo!r}")
        self._n_demo = int(n_demo)
        self.demo_key = _key(demo_key)
        self._write_count = 0
        self._keys: set[tuple[str, ...]] | None = None

    @property
    def n_demo(self) -> int:
        return self._n_demo

    @n_demo.setter
    def n_demo(self, value: int) -> None:
        if self._write_count:
            raise RuntimeError(f"DemoKeepingWriter: n_demo cannot change after {self._write_count} writes; set it "
                               "(seed_demos) before any data is written")
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"DemoKeepingWriter: n_demo must be an int >= 0, got {value!r}")
        self._n_demo = int(value)

    def _capacity(self, data: Any) -> int:
        if self._storage is None:
            raise RuntimeError("DemoKeepingWriter: no storage registered; use it inside a torchrl ReplayBuffer")
        if getattr(self._storage, "ndim", 1) > 1:
            raise ValueError("DemoKeepingWriter: only 1-D storages (LazyTensorStorage(capacity)) are supported")
        capacity = self._storage._max_size_along_dim0(batched_data=data)
        if capacity <= self._n_demo:
            raise ValueError(f"DemoKeepingWriter: capacity {capacity} must exceed the {self._n_demo} demonstrations kept "
                             "in it, leaving room for agent data; build the buffer with a larger capacity")
        return capacity

    def slots(self, start: int, count: int, capacity: int) -> torch.Tensor:
        """The slots of writes ``start, …, start + count − 1`` (the formula in the class docstring)."""
        w = torch.arange(start, start + count, dtype=torch.long)
        n = self._n_demo
        return torch.where(w < n, w, n + (w - n).remainder(capacity - n))

    def _prepare(self, data: Any, index: torch.Tensor, batched: bool) -> Any:
        if not is_tensor_collection(data):
            return data
        demo = index < self._n_demo
        agent_rows = ~demo
        if self.demo_key in data.keys(True, True):
            flag = data.get(self.demo_key)
            claimed = flag.reshape(flag.shape[0], -1).any(-1) if batched else flag.reshape(1, -1).any(-1)
            wrong = claimed.to(agent_rows.device) & agent_rows
            if wrong.any():
                raise ValueError(f"DemoKeepingWriter: {int(wrong.sum())} row(s) flagged {'/'.join(self.demo_key)}=True "
                                 "would be written as agent data (evictable): demonstrations are only the first "
                                 f"n_demo={self._n_demo} writes; load them with seed_demos(buffer, demos) / "
                                 "make_prioritized_buffer(capacity, demos) before any agent data")
        data = data.copy()
        device = data.device if data.device is not None else torch.device("cpu")
        data.set(self.demo_key, (demo.reshape(-1, 1) if batched else demo.reshape(1)).to(device))
        data.set("index", (index if batched else index[0]).to(device))
        keys = {_key(k) for k in data.keys(True, True)}
        if self._keys is None:
            self._keys = keys
        else:
            missing = self._keys - keys
            if missing:
                raise KeyError(f"DemoKeepingWriter: the data lacks {sorted('/'.join(k) for k in missing)}, which the "
                               "buffer stores (the first write had them); write the same keys every time, or seed the "
                               "demos with only the keys agent data has (seed_demos(..., keys=...))")
        return data

    def add(self, data: Any) -> int:
        capacity = self._capacity(data)
        index = self.slots(self._write_count, 1, capacity)
        data = self._prepare(data, index, batched=False)
        slot = int(index[0])
        self._storage.set(slot, data)
        self._write_count += 1
        self._notify(slot)
        return slot

    def extend(self, data: Sequence) -> torch.Tensor:
        n = len(data)
        if n == 0:
            raise RuntimeError("DemoKeepingWriter: extend got no data; pass at least one transition")
        capacity = self._capacity(data)
        index = self.slots(self._write_count, n, capacity)
        data = self._prepare(data, index, batched=True)
        keep = _keep_last_write(index)
        if keep is None:
            self._storage.set(index, data)
        else:  # one extend wrapped the agent region: only each slot's last row survives, as with row-by-row writes
            self._storage.set(index[keep], data[keep])
        self._write_count += n
        self._notify(index)
        return index

    def _notify(self, index: int | torch.Tensor) -> None:
        # torchrl writers tell every buffer attached to the storage about the write (its sampler's mark_update)
        for entity in getattr(self._storage, "_attached_entities_iter", lambda: ())():
            entity.mark_update(index)

    def _empty(self, empty_write_count: bool = True) -> None:
        # emptying the buffer drops the demonstrations too: seed them again with seed_demos
        self._write_count = 0
        self._n_demo = 0
        self._keys = None

    def state_dict(self) -> dict[str, Any]:
        return {"n_demo": self._n_demo, "write_count": self._write_count,
                "keys": None if self._keys is None else sorted(self._keys)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._n_demo, self._write_count = int(state_dict["n_demo"]), int(state_dict["write_count"])
        keys = state_dict.get("keys")
        self._keys = None if keys is None else {tuple(k) for k in keys}

    def dumps(self, path) -> None:
        path = Path(path).absolute()
        path.mkdir(parents=True, exist_ok=True)
        (path / "metadata.json").write_text(json.dumps(self.state_dict()))

    def loads(self, path) -> None:
        self.load_state_dict(json.loads((Path(path).absolute() / "metadata.json").read_text()))

    def __repr__(self) -> str:
        return f"DemoKeepingWriter(n_demo={self._n_demo}, write_count={self._write_count})"


def _keep_last_write(index: torch.Tensor) -> torch.Tensor | None:
    """Rows to write when ``index`` repeats a slot (each slot's last row), or ``None`` when it does not."""
    unique = torch.unique(index)
    if unique.numel() == index.numel():
        return None
    last = torch.full((int(index.max()) + 1,), -1, dtype=torch.long)
    last.scatter_reduce_(0, index, torch.arange(index.numel()), reduce="amax")
    return last[unique]


# ----------------------------------------------------------------------------- buffer


class DemoPrioritizedReplayBuffer(TensorDictReplayBuffer):
    """A ``TensorDictReplayBuffer`` whose ``update_tensordict_priority`` works with :class:`DemoPrioritizedSampler`.

    torchrl's version returns silently unless the sampler is torchrl's own
    ``PrioritizedSampler`` (which does not load here); this one reads ``batch["index"]``
    and ``batch[priority_key]`` (``td_error``, the ``|δ|`` to store) and calls
    :meth:`update_priority`. Like torchrl's, it leaves the priorities alone when the
    batch has no ``priority_key`` entry (``add`` calls it on every new transition, which
    has already been given the largest priority). Everything else is
    ``TensorDictReplayBuffer``: samples carry ``index`` and ``priority_weight``.
    """

    def update_tensordict_priority(self, data: TensorDictBase) -> None:
        if self.priority_key in data.keys(True, True):
            self.update_priority(data.get("index"), data.get(self.priority_key))

    def on_critic_step(self, batch: TensorDictBase, out: TensorDictBase) -> None:
        """The Updater's hook: the loss's ``|δ|`` (``out[priority_key]``) becomes the sampled rows' priority
        (DQfD adds ``ε_a``, and ``ε_d`` on demos, in the sampler)."""
        self.update_priority(batch.get("index"), out.get(self.priority_key))


def seed_demos(buffer: ReplayBuffer, demos: TensorDictBase | Sequence[TensorDictBase] | ReplayBuffer, *,
               keys: Sequence[NestedKey] | None = None) -> ReplayBuffer:
    """Write the demonstrations into an empty buffer's kept slots ``[0, N)``, flagged ``is_demo``.

    Args:
        buffer: an empty ReplayBuffer with a :class:`DemoKeepingWriter` (and, usually, a
            :class:`DemoPrioritizedSampler`, whose ``n_demo`` is set too so the demos get
            the ``ε_d`` bonus).
        demos: a transitions TensorDict ``[N]``, a list of episodes
            (:func:`~robozoo.replay.offline.episodes_to_transitions`), or an offline buffer.
        keys: the keys to keep. Default: :data:`~robozoo.replay.offline.TRANSITION_KEYS`, plus
            ``pixels``/``next/pixels`` and the ``nstep`` entries (:mod:`robozoo.replay.nstep`) when
            the demos have them: the keys agent data has too, since every later write must carry
            the buffer's keys.

    Returns:
        ``buffer``, now holding the ``N`` demonstrations in slots ``[0, N)``.
    """
    writer = buffer.writer
    if not isinstance(writer, DemoKeepingWriter):
        raise TypeError(f"seed_demos: the buffer's writer is {type(writer).__name__}, which may overwrite demos; build the "
                        "buffer with writer=DemoKeepingWriter() (make_prioritized_buffer does)")
    if len(buffer) or writer._write_count:
        raise RuntimeError(f"seed_demos: the buffer already holds {len(buffer)} transitions ({writer._write_count} writes); "
                           "demonstrations must be the first writes: seed them into a new buffer")
    if isinstance(demos, ReplayBuffer):
        data = demos[:]
    elif isinstance(demos, TensorDictBase):
        data = demos
    else:
        data = episodes_to_transitions(list(demos))
    if not isinstance(data, TensorDictBase) or data.batch_dims != 1 or data.batch_size[0] == 0:
        got = list(data.batch_size) if isinstance(data, TensorDictBase) else type(data).__name__
        raise ValueError(f"seed_demos: expected a transitions TensorDict with batch size [N], N >= 1, got {got}; build one "
                         "with episodes_to_transitions(episodes)")
    present = {_key(k) for k in data.keys(True, True)}
    if keys is None:
        keys = [k for k in (*TRANSITION_KEYS, *_PIXEL_KEYS, *NSTEP_KEYS) if k in present]
        if not keys:
            raise KeyError(f"seed_demos: the demos have none of {['/'.join(k) for k in TRANSITION_KEYS]}; pass keys= "
                           "to name the keys to keep")
    keys = [_key(k) for k in keys]
    missing = [k for k in keys if k not in present]
    if missing:
        raise KeyError(f"seed_demos: the demos lack {['/'.join(k) for k in missing]}; pass keys= with the keys both the "
                       "demos and the agent data have")
    n, capacity = data.batch_size[0], buffer.storage.max_size
    if n >= capacity:
        raise ValueError(f"seed_demos: capacity {capacity} must exceed the {n} demonstrations (they are kept for good, "
                         f"the other capacity - {n} slots take agent data); build the buffer with capacity > {n}")
    data = data.select(*keys)
    if buffer.storage.device is not None and buffer.storage.device != "auto":
        data = data.to(buffer.storage.device)
    writer.n_demo = n
    if isinstance(buffer.sampler, DemoPrioritizedSampler):
        buffer.sampler.n_demo = n
    buffer.extend(data)
    return buffer


def make_prioritized_buffer(capacity: int, demos: TensorDictBase | Sequence[TensorDictBase] | ReplayBuffer | None = None,
                            *, alpha: float = 0.6, beta0: float = 0.4, beta_steps: int | None = None,
                            eps: float = DQFD_AGENT_EPS, demo_bonus: float = DQFD_DEMO_BONUS, batch_size: int | None = None,
                            keys: Sequence[NestedKey] | None = None, device: str | torch.device = "cpu",
                            generator: torch.Generator | None = None,
                            demo_share: float | None = None) -> DemoPrioritizedReplayBuffer:
    """ADQN / DQfD's replay buffer: demos kept and prioritised with a bonus, agent data FIFO.

    Args:
        capacity: slots in all; must exceed the number of demonstrations.
        demos: demonstrations to preload in slots ``[0, N)`` (see :func:`seed_demos`), or ``None``.

    Keyword Args:
        alpha, beta0, beta_steps, eps, demo_bonus, demo_share: :class:`DemoPrioritizedSampler`'s
            (α = 0.6, β0 = 0.4 from Schaul et al.; ε_a = 0.001, ε_d = 1.0 from DQfD; proportional demos).
        batch_size: transitions per ``buffer.sample()``.
        keys: the demo keys to keep (:func:`seed_demos`).
        device: where the storage lives.
        generator: a torch RNG for the sampling (default: torch's global RNG).

    Returns:
        a :class:`DemoPrioritizedReplayBuffer` (a ``TensorDictReplayBuffer`` on a
        ``LazyTensorStorage``). Its samples carry ``index`` and ``priority_weight``
        (``w_i``); after the update, ``buffer.update_priority(batch["index"], td_error.abs())``.
        Set the β schedule's progress with ``buffer.sampler.set_progress(step)`` if it
        should count something other than ``sample()`` calls.
    """
    if isinstance(capacity, bool) or not isinstance(capacity, (int, np.integer)) or capacity < 1:
        raise ValueError(f"make_prioritized_buffer: capacity must be an int >= 1, got {capacity!r}")
    sampler = DemoPrioritizedSampler(capacity, alpha=alpha, beta0=beta0, beta_steps=beta_steps, eps=eps,
                                     demo_bonus=demo_bonus, demo_share=demo_share)
    buffer = DemoPrioritizedReplayBuffer(storage=LazyTensorStorage(capacity, device=device), sampler=sampler,
                                         writer=DemoKeepingWriter(), batch_size=batch_size, generator=generator)
    if demos is not None:
        seed_demos(buffer, demos, keys=keys)
    return buffer
