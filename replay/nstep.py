"""n-step returns for replay (DQfD, Hester et al. 2018, Sec. 3: ``J_n``).

Each transition ``t`` gets, beside its one-step ``next`` entries, the window of the next
``k ≤ n`` steps of its own episode under ``nstep``::

    nstep/reward      R_t^(n) = Σ_{i<k} γ^i r_{t+i}           [T, 1]
    nstep/observation s_{t+k}  (the window's last next/observation)
    nstep/terminated  terminated_{t+k−1}  (the window ended in a termination: no bootstrap)
    nstep/steps       k  (n, or fewer where the episode ends first)   [T, 1] int64

so the loss bootstraps ``y_n = c R_t^(n) + γ^k (1 − d) Q'(s_{t+k}, ·)``. A window stops at the
episode's end, truncation included (then ``terminated`` is False and it bootstraps from the
last observation, as a one-step target does on truncation).

One function, :func:`add_nstep`, computes the windows of a contiguous stream (demos, whose
episodes are delimited by ``next/done``); :class:`NStepWriter` feeds it the env's stream one
step at a time and returns the rows whose window is complete, for the Trainer to write.

Why not torchrl's ``MultiStepTransform`` (0.14.1): it replaces the one-step ``next`` entries
(DQfD needs both losses) and leaves the done keys of step ``t``, not of the window's end, so a
window crossing a termination bootstraps from a terminal state (docs/ARCHITECTURE.md).

>>> import torch
>>> from tensordict import TensorDict
>>> f = torch.zeros(3, 1, dtype=torch.bool)
>>> traj = TensorDict({"observation": torch.arange(3.).unsqueeze(-1), "next": {
...     "observation": torch.arange(1., 4.).unsqueeze(-1), "reward": torch.ones(3, 1),
...     "terminated": torch.tensor([[False], [False], [True]]), "done": torch.tensor([[False], [False], [True]])}}, [3])
>>> out = add_nstep(traj, n=2, gamma=0.5)
>>> out["nstep", "reward"].squeeze(-1).tolist(), out["nstep", "steps"].squeeze(-1).tolist()
([1.5, 1.5, 1.0], [2, 2, 1])
>>> out["nstep", "observation"].squeeze(-1).tolist(), out["nstep", "terminated"].squeeze(-1).tolist()
([2.0, 3.0, 3.0], [False, True, True])
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

__all__ = ["NSTEP_KEYS", "add_nstep", "NStepWriter"]

#: The keys :func:`add_nstep` writes (nested, as tuples).
NSTEP_KEYS = (("nstep", "reward"), ("nstep", "observation"), ("nstep", "terminated"), ("nstep", "steps"))


def _check(n: int, gamma: float) -> None:
    if int(n) != n or n < 1:
        raise ValueError(f"n-step returns: n must be an integer >= 1, got {n!r}")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"n-step returns: gamma must be in [0, 1], got {gamma!r}")


def add_nstep(traj: TensorDictBase, n: int, gamma: float) -> TensorDictBase:
    """Write the ``nstep`` entries (module docstring) into ``traj`` ``[T]``, a time-ordered stream of one env.

    Episodes inside the stream are delimited by ``next/done``; the stream's last row ends its
    window wherever it is (the caller passes only rows whose window it has seen, or whole episodes).

    Raises:
        ValueError: a batch that is not ``[T]``, a missing key, or a bad ``n``/``gamma``.
    """
    _check(n, gamma)
    if traj.batch_dims != 1:
        raise ValueError(f"add_nstep: expected a time-ordered [T] TensorDict, got batch size {list(traj.batch_size)}")
    for key in (("next", "reward"), ("next", "done"), ("next", "terminated"), ("next", "observation")):
        if key not in traj.keys(True):
            raise ValueError(f"add_nstep: the transitions lack {'/'.join(key)}; write them with the env's step output")
    T = traj.batch_size[0]
    reward = traj.get(("next", "reward")).reshape(T)
    done = traj.get(("next", "done")).reshape(T).bool()
    t = torch.arange(T)
    ret = torch.zeros(T, dtype=reward.dtype)
    steps = torch.zeros(T, dtype=torch.int64)
    last = t.clone()
    alive = torch.ones(T, dtype=torch.bool)
    for i in range(int(n)):  # vectorised over t: step i of every window at once
        idx = (t + i).clamp(max=T - 1)
        alive = alive & (t + i < T)
        ret = ret + torch.where(alive, gamma ** i * reward[idx], 0.0)  # R += γ^i r_{t+i}
        steps = steps + alive
        last = torch.where(alive, idx, last)
        alive = alive & ~done[idx]  # the window stops after the episode's last step
    traj.set(("nstep", "reward"), ret.unsqueeze(-1))
    traj.set(("nstep", "observation"), traj.get(("next", "observation"))[last])
    traj.set(("nstep", "terminated"), traj.get(("next", "terminated")).reshape(T, 1)[last].bool())
    traj.set(("nstep", "steps"), steps.unsqueeze(-1))
    return traj


class NStepWriter:
    """Turns an env's step outputs (``[B]`` transitions, one per env) into rows with ``nstep`` entries.

    Row ``t`` of env ``b`` is released once ``n`` steps of its episode have followed it, or at the
    episode's end (then every pending row of that env is released). The pending rows are
    part of :meth:`state_dict`, so a resumed run loses none.

    >>> w = NStepWriter(n=3, gamma=0.9)
    >>> step = lambda r, d: TensorDict({"observation": torch.zeros(1, 2), "next": {"observation": torch.zeros(1, 2),
    ...     "reward": torch.full((1, 1), r), "done": torch.full((1, 1), d), "terminated": torch.full((1, 1), d)}}, [1])
    >>> [w(step(1.0, False)).batch_size[0] for _ in range(3)], w(step(1.0, True)).batch_size[0]
    ([0, 0, 1], 3)
    """

    def __init__(self, n: int, gamma: float) -> None:
        _check(n, gamma)
        self.n, self.gamma = int(n), float(gamma)
        self.pending: list[list[TensorDictBase]] = []  # per env: rows whose window is still open

    def __call__(self, step: TensorDictBase) -> TensorDictBase:
        """Take one step of every env (``[B]``); return the completed rows ``[M]`` (M may be 0)."""
        if step.batch_dims != 1:
            raise ValueError(f"NStepWriter: expected one row per env, batch size [B], got {list(step.batch_size)}")
        B = step.batch_size[0]
        if not self.pending:
            self.pending = [[] for _ in range(B)]
        elif len(self.pending) != B:
            raise ValueError(f"NStepWriter: got {B} envs after {len(self.pending)}; use one writer per env batch")
        done = step.get(("next", "done")).reshape(B).bool()
        out = []
        for b in range(B):
            rows = self.pending[b]
            rows.append(step[b])
            if done[b]:
                out.append(add_nstep(torch.stack(rows), self.n, self.gamma))
                rows.clear()
            elif len(rows) == self.n:  # row 0's window is complete (no done in it)
                out.append(add_nstep(torch.stack(rows), self.n, self.gamma)[:1])
                rows.pop(0)
        if not out:
            return add_nstep(step[:0].clone(), self.n, self.gamma)
        return torch.cat(out)

    def state_dict(self) -> dict:
        # plain dicts of tensors, so the checkpoint loads with torch.load(weights_only=True)
        return {"n": self.n, "gamma": self.gamma,
                "pending": [torch.stack(rows).to_dict() if rows else None for rows in self.pending]}

    def load_state_dict(self, state: dict) -> None:
        if (state["n"], state["gamma"]) != (self.n, self.gamma):
            raise ValueError(f"NStepWriter: the checkpoint's n={state['n']}, gamma={state['gamma']} differ from this "
                             f"run's n={self.n}, gamma={self.gamma}; resume with the same --n-step and --gamma")
        self.pending = [list(TensorDict.from_dict(rows, batch_dims=1).unbind(0)) if rows is not None else []
                        for rows in state["pending"]]
