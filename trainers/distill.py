"""Actor distillation (the thesis' MBRL + actor network): regress a planner's actions, then act alone.

A planner (:class:`~robozoo.agents.planners.CMAESPlanner` on a learned model) is accurate but
searches at every step; an MLP actor trained by regression on ``(state → planner action)``
pairs answers in one forward pass. The steps, one function each:

1. :func:`collect_planner_dataset`: run the planner in the env (its own state distribution,
   via :func:`robozoo.collectors.run_episodes`) and keep ``(observation, action)``; optionally
   add states drawn by env resets (coverage).
2. :func:`planner_labels`: label any further states with the planner.
3. :func:`distill_actor`: fit the MLP (:class:`~robozoo.agents.ActorNetwork`: input standardisation, tanh
   squashed to the action box) by mean-squared error; returns a ``TensorDictModule`` policy
   (``observation -> action``) that :func:`robozoo.collectors.evaluate` runs like any other.

>>> obs = torch.randn(256, 3)
>>> act = torch.tanh(obs[:, :2])
>>> result = distill_actor(TensorDict({"observation": obs, "action": act}, [256]), hidden=(32,), steps=300, seed=0)
>>> result.actor(TensorDict({"observation": obs[:4]}, [4]))["action"].shape
torch.Size([4, 2])
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import Tensor
from torchrl.envs import EnvBase

from ..agents.networks import ActorNetwork
from ..collectors.rollout import run_episodes

__all__ = ["DistillResult", "planner_labels", "collect_planner_dataset", "distill_actor"]


@dataclass
class DistillResult:
    """What :func:`distill_actor` returns.

    Attributes:
        actor: the policy, ``TensorDictModule(ActorNetwork, in_keys=["observation"], out_keys=["action"])``.
        train_mse, val_mse: final mean-squared action error on the training and held-out split
            (``val_mse`` is ``None`` without a split).
        losses: the training loss per step.
    """

    actor: TensorDictModule
    train_mse: float
    val_mse: float | None
    losses: list[float] = field(default_factory=list)


def planner_labels(planner: Callable[[TensorDictBase], TensorDictBase], observation: Tensor, *,
                   batch_size: int = 1024) -> Tensor:
    """The planner's action ``[N, A]`` for each observation ``[N, D]`` (batched planning calls of ``batch_size``)."""
    if observation.dim() != 2:
        raise ValueError(f"planner_labels: observation must be [N, D], got {list(observation.shape)}")
    out = []
    with torch.no_grad():
        for chunk in observation.split(batch_size):
            out.append(planner(TensorDict({"observation": chunk}, [len(chunk)])).get("action").clone())
    return torch.cat(out)


def collect_planner_dataset(env: EnvBase, planner: Callable[[TensorDictBase], TensorDictBase], episodes: int, *,
                            reset_states: int = 0, max_env_steps: int | None = 1_000_000,
                            acting: Callable[[TensorDictBase], TensorDictBase] | None = None) -> TensorDict:
    """``(observation, action)`` pairs from the planner acting in ``env``, plus ``reset_states`` labelled resets.

    Args:
        env: the real env (batched envs run their slots in parallel).
        planner: the teacher policy (writes ``action``).
        episodes: planner episodes to run (:func:`robozoo.collectors.run_episodes`).
        reset_states: additionally label this many states drawn by ``env.reset()`` (the start
            distribution covers the state space, which on-policy data only visits near its path).
        acting: the policy that runs the episodes, if not ``planner`` itself (e.g. a
            :class:`~robozoo.agents.planners.HeldActionPolicy` around it: its actions are the
            planner's plans, acted on for several steps); the reset states are labelled by ``planner``.

    Returns:
        batch ``[N]`` with ``observation [N, D]`` and ``action [N, A]``.
    """
    steps = [ep.steps.select("observation", "action") for ep in run_episodes(env, acting or planner, episodes, keep_steps=True,
                                                                              max_env_steps=max_env_steps)]
    data = torch.cat(steps) if steps else None
    if reset_states > 0:
        obs = []
        while sum(len(o) for o in obs) < reset_states:
            obs.append(env.reset().get("observation").reshape(-1, env.observation_spec["observation"].shape[-1]))
        obs = torch.cat(obs)[:reset_states]
        extra = TensorDict({"observation": obs, "action": planner_labels(planner, obs)}, [len(obs)])
        data = extra if data is None else torch.cat([data, extra])
    if data is None:
        raise ValueError("collect_planner_dataset: episodes=0 and reset_states=0 give no data; ask for at least one")
    return data


def distill_actor(dataset: TensorDictBase, *, hidden: Sequence[int] = (256, 256), steps: int = 3000,
                  batch_size: int = 256, lr: float = 1e-3, weight_decay: float = 0.0, val_fraction: float = 0.1,
                  low: float | Tensor = -1.0, high: float | Tensor = 1.0, seed: int = 0,
                  device: str | torch.device = "cpu") -> DistillResult:
    """Fit an :class:`ActorNetwork` to ``(observation, action)`` pairs by MSE (Adam, minibatches).

    Args:
        dataset: batch ``[N]`` with ``observation [N, D]`` and ``action [N, A]`` (finite).
        hidden: the MLP's hidden sizes.
        steps, batch_size, lr, weight_decay: Adam's budget and settings.
        val_fraction: share of the pairs held out for ``val_mse`` (0: none).
        low, high: the action box.
        seed: initialisation, split and minibatches (drawn on the CPU: the same split on every device).
        device: where the regression runs; the returned actor is on the CPU, beside the env it acts in.
    """
    obs, act = dataset.get("observation", None), dataset.get("action", None)
    if obs is None or act is None:
        raise KeyError(f"distill_actor: the dataset needs 'observation' and 'action' (it has "
                       f"{sorted(map(str, dataset.keys(True, True)))}); build it with collect_planner_dataset")
    if obs.dim() != 2 or act.dim() != 2 or len(obs) != len(act):
        raise ValueError(f"distill_actor: expected observation [N, D] and action [N, A], got {list(obs.shape)} and {list(act.shape)}")
    if not (torch.isfinite(obs).all() and torch.isfinite(act).all()):
        raise ValueError("distill_actor: the dataset has NaN/inf observations or actions; drop those pairs first")
    obs, act = obs.float(), act.float()
    g = torch.Generator().manual_seed(seed)
    perm = torch.randperm(len(obs), generator=g)
    n_val = int(len(obs) * val_fraction)
    val, train = perm[:n_val], perm[n_val:]
    if len(train) == 0:
        raise ValueError(f"distill_actor: no training pairs left (N={len(obs)}, val_fraction={val_fraction})")
    std = obs[train].std(0) if len(train) > 1 else torch.ones(obs.shape[-1])
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        net = ActorNetwork(obs.shape[-1], act.shape[-1], hidden=hidden, low=low, high=high, obs_mean=obs[train].mean(0),
                           obs_std=torch.where(std > 1e-6, std, torch.ones_like(std)))
    device = torch.device(device)
    net, obs, act, train, val = net.to(device), obs.to(device), act.to(device), train.to(device), val.to(device)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    losses = []
    for _ in range(steps):
        idx = train[torch.randint(len(train), (min(batch_size, len(train)),), generator=g).to(device)]
        loss = (net(obs[idx]) - act[idx]).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.detach())
    losses = torch.stack(losses).tolist() if losses else []  # one device sync, not one per step
    with torch.no_grad():
        train_mse = float((net(obs[train]) - act[train]).square().mean())
        val_mse = float((net(obs[val]) - act[val]).square().mean()) if n_val else None
    net = net.cpu().eval()
    return DistillResult(TensorDictModule(net, in_keys=["observation"], out_keys=["action"]), train_mse, val_mse, losses)
