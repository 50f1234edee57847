"""Behaviour cloning as robomimic does it (Mandlekar et al., CoRL 2021): BC, BC-RNN, GMM heads.

- :class:`BCActor`: an MLP ``s -> a`` (robomimic's BC; low-dim default 2 x 1024 ReLU).
- :class:`BCRNNActor`: an LSTM over observation sequences and an MLP decoder (robomimic's
  BC-RNN, the policy MimicGen trains on its data: 2 x 400 LSTM, sequences of 10). At
  rollout the hidden state is carried from step to step and reset every ``horizon`` steps
  (robomimic's ``rnn_horizon``), so the policy sees the contexts it was trained on.
- Either ends in a deterministic head (``a = tanh(f(s))``: robozoo's actions are in
  ``[-1, 1]``) or, with ``gmm_modes=K``, robomimic's Gaussian-mixture head:
  ``π(a|s) = Σ_k w_k N(a; tanh(μ_k), diag(σ_k²))``, ``σ = softplus(·) + σ_min``.
- :class:`BCLoss`: ``L = mean_b ||π(s_b) − a_b||²`` (deterministic) or
  ``L = −mean_b log π(a_b|s_b)`` (GMM), over the rows of a batch ``[B]`` or of sequences
  ``[B, L]`` (masked by ``mask`` where windows are padded). Its one part is ``"critic"``
  (the part the Updater takes its gradient steps on, as for :class:`~.dqn.DiscreteBCLoss`).
- Both read the whole observation or, with ``obs_index``, the entries robomimic's ``obs_keys``
  name (its low-dim policies see eef pose, gripper and object state; no joint velocities).
- :class:`BCPolicy`: the actor as an env policy (``action`` from ``observation``), holding
  the recurrent state between steps and resetting it at ``is_init`` / every ``horizon`` steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn
from torch.distributions import Categorical, Independent, MixtureSameFamily, Normal

from .loss import RobozooLoss, TransitionKeys

__all__ = ["BCActor", "BCRNNActor", "BCLoss", "BCPolicy", "GMMHead"]


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers)


class GMMHead(nn.Module):
    """robomimic's GMM output: ``K`` modes, ``tanh`` means, ``softplus`` scales + ``min_std``."""

    def __init__(self, in_dim: int, action_dim: int, modes: int = 5, min_std: float = 1e-4):
        super().__init__()
        self.modes, self.action_dim, self.min_std = modes, action_dim, min_std
        self.out = nn.Linear(in_dim, modes * (2 * action_dim + 1))

    def forward(self, h: Tensor) -> MixtureSameFamily:
        K, A = self.modes, self.action_dim
        out = self.out(h)
        mean, scale, logits = out[..., : K * A], out[..., K * A : 2 * K * A], out[..., 2 * K * A :]
        mean = torch.tanh(mean.unflatten(-1, (K, A)))
        std = F.softplus(scale.unflatten(-1, (K, A))) + self.min_std
        return MixtureSameFamily(Categorical(logits=logits), Independent(Normal(mean, std), 1))

    @staticmethod
    def mode(dist: MixtureSameFamily) -> Tensor:
        """The mean of the most probable mode (robomimic's low-noise evaluation, deterministically)."""
        k = dist.mixture_distribution.logits.argmax(-1, keepdim=True)
        means = dist.component_distribution.base_dist.loc
        return means.gather(-2, k.unsqueeze(-1).expand(*k.shape, means.shape[-1])).squeeze(-2)


class _ObsSelect(nn.Module):
    """The input entries an actor reads (robomimic's ``obs_keys``). Not in the state dict (checkpoints
    from before it load unchanged): the run's config names the keys, and the input width is checked
    by the first layer's weights."""

    def __init__(self, obs_dim: int, obs_index: Sequence[int] | None):
        super().__init__()
        self.all = obs_index is None
        index = torch.as_tensor([] if self.all else list(obs_index), dtype=torch.long)  # (empty: every entry is read)
        if not self.all and (index.numel() == 0 or int(index.min()) < 0 or int(index.max()) >= obs_dim):
            raise ValueError(f"obs_index must pick at least one of the {obs_dim} observation entries, got "
                             f"{index.tolist()}")
        self.register_buffer("obs_index", index, persistent=False)
        self.in_dim = obs_dim if self.all else index.numel()

    def forward(self, obs: Tensor) -> Tensor:
        return obs if self.all else obs[..., self.obs_index]


class BCActor(nn.Module):
    """MLP behaviour-cloning actor ``[..., D] -> [..., A]`` (or a GMM over ``A`` with ``gmm_modes``).

    Args:
        obs_dim, action_dim: sizes.
        hidden: MLP widths (robomimic low-dim BC: (1024, 1024)).
        gmm_modes: 0 for a deterministic ``tanh`` head, ``K`` for a ``K``-mode GMM.
        obs_index: the observation entries it reads (default: all ``obs_dim``).
    """

    recurrent: ClassVar[bool] = False

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...] = (1024, 1024), gmm_modes: int = 0,
                 obs_index: Sequence[int] | None = None):
        super().__init__()
        self.select = _ObsSelect(obs_dim, obs_index)
        self.body = _mlp([self.select.in_dim, *hidden])
        self.head = GMMHead(hidden[-1], action_dim, gmm_modes) if gmm_modes else nn.Linear(hidden[-1], action_dim)

    def forward(self, obs: Tensor, state=None):
        """The action (deterministic head) or the action distribution (GMM); ``state`` is unused."""
        h = self.body(self.select(obs))
        return (self.head(h) if isinstance(self.head, GMMHead) else torch.tanh(self.head(h))), None


class BCRNNActor(nn.Module):
    """LSTM behaviour-cloning actor over sequences ``[B, L, D] -> [B, L, A]`` (robomimic's BC-RNN).

    Args:
        obs_dim, action_dim: sizes.
        rnn_hidden: LSTM width (robomimic low-dim: 400), ``rnn_layers`` its depth (2).
        hidden: decoder MLP widths after the LSTM (robomimic: none).
        gmm_modes, obs_index: as :class:`BCActor`.
    """

    recurrent: ClassVar[bool] = True

    def __init__(self, obs_dim: int, action_dim: int, rnn_hidden: int = 400, rnn_layers: int = 2,
                 hidden: tuple[int, ...] = (), gmm_modes: int = 0, obs_index: Sequence[int] | None = None):
        super().__init__()
        self.select = _ObsSelect(obs_dim, obs_index)
        self.lstm = nn.LSTM(self.select.in_dim, rnn_hidden, rnn_layers, batch_first=True)
        self.body = _mlp([rnn_hidden, *hidden]) if hidden else nn.Identity()
        width = hidden[-1] if hidden else rnn_hidden
        self.head = GMMHead(width, action_dim, gmm_modes) if gmm_modes else nn.Linear(width, action_dim)

    def forward(self, obs: Tensor, state: tuple[Tensor, Tensor] | None = None):
        """``obs [B, L, D]`` (``[B, D]`` is one step) -> (action or distribution, new (h, c) state)."""
        step = obs.dim() == 2
        obs = self.select(obs)
        out, state = self.lstm(obs.unsqueeze(1) if step else obs, state)
        h = self.body(out.squeeze(1) if step else out)
        return (self.head(h) if isinstance(self.head, GMMHead) else torch.tanh(self.head(h))), state


class BCLoss(RobozooLoss):
    """Behaviour cloning: ``||π(s) − a||²`` (deterministic head) or ``−log π(a|s)`` (GMM head).

    Args:
        actor: a :class:`BCActor` or :class:`BCRNNActor`.

    Batch keys: ``observation`` and ``action`` of shape ``[B, D]`` / ``[B, A]`` (MLP) or
    ``[B, L, ·]`` (RNN), and an optional bool ``mask`` ``[B, L]`` of the real (unpadded) steps.
    """

    _AcceptedKeys = TransitionKeys
    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    networks = {"critic": "actor_network"}
    out_keys = ["loss_critic"]

    def __init__(self, actor: nn.Module, *, check_finite: bool = True):
        super().__init__()
        self.actor_network = actor
        self.check_finite = check_finite

    def critic_loss(self, td: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        obs, action = self._read(td, k.observation), self._read(td, k.action)
        if getattr(self.actor_network, "recurrent", False) and obs.dim() != 3:
            raise ValueError(f"BCLoss: a recurrent actor needs sequences [B, L, D], got {list(obs.shape)}; sample "
                             "windows (robozoo.replay.make_sequence_buffer)")
        out, _ = self.actor_network(obs)
        if isinstance(out, torch.distributions.Distribution):
            per_row = -out.log_prob(action)  # −log π(a|s)
        else:
            if out.shape != action.shape:
                raise ValueError(f"BCLoss: the actor maps to {list(out.shape)} but the actions are {list(action.shape)}")
            per_row = (out - action).square().sum(-1)  # ||π(s) − a||²
        mask = td.get("mask", None)
        loss = per_row.mean() if mask is None else (per_row * mask).sum() / mask.sum().clamp_min(1)
        if self.check_finite:
            self._check_finite(loss, td)
        return TensorDict({"loss_critic": loss}, [])


class BCPolicy(TensorDictModuleBase):
    """A BC actor as an env policy: writes ``action`` from ``observation``.

    A recurrent actor keeps its ``(h, c)`` here (one env, or a batch of them) and starts
    from zero at ``is_init`` (a reset) and every ``horizon`` steps (robomimic's ``rnn_horizon``).
    A GMM actor acts with its most probable mode's mean.
    """

    in_keys = ["observation"]
    out_keys = ["action"]

    def __init__(self, actor: nn.Module, horizon: int = 10, *, device: torch.device | str = "cpu"):
        super().__init__()
        self.actor, self.horizon, self.device = actor, horizon, torch.device(device)
        self.reset()

    def reset(self) -> None:
        """Forget the recurrent state (the next call starts every env from zero)."""
        self.state, self.t = None, None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        unbatched = obs.dim() == 1
        x = (obs.unsqueeze(0) if unbatched else obs).to(self.device)
        B = x.shape[0]
        recurrent = getattr(self.actor, "recurrent", False)
        if recurrent:
            if self.state is None or self.t.shape[0] != B:
                lstm = self.actor.lstm
                zeros = x.new_zeros(lstm.num_layers, B, lstm.hidden_size)
                self.state, self.t = (zeros, zeros.clone()), torch.zeros(B, dtype=torch.long)
            restart = self.t % self.horizon == 0
            is_init = tensordict.get("is_init", None)
            if is_init is not None:
                restart |= is_init.reshape(B).bool().cpu()
            h, c = self.state
            rows = restart.to(self.device)
            h[:, rows], c[:, rows], self.t[restart] = 0.0, 0.0, 0
        with torch.no_grad():
            out, state = self.actor(x, self.state)
        if recurrent:
            self.state, self.t = state, self.t + 1
        action = (GMMHead.mode(out) if isinstance(out, torch.distributions.Distribution) else out).to(obs.device)
        return tensordict.set("action", action.squeeze(0) if unbatched else action)
