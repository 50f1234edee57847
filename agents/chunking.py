"""Action-chunking imitation learners on TorchRL's pieces: chunked regression and Diffusion Policy.

A chunked policy reads the last ``n_obs`` observations ``o[t-n_obs+1..t]`` (TorchRL's
``CatFrames``, padded at an episode's start by repeating its first frame) and predicts ``H``
actions ``a[t..t+H-1]`` (the targets and pad mask of TorchRL's ``ActionChunkTransform``).
At act time either ``k ≤ H`` of them run before the next prediction (TorchRL's
``MultiStepActorWrapper``, receding horizon; Diffusion Policy executes 8 of 16), or every step
predicts and the overlapping predictions of one step are averaged (:class:`TemporalEnsemble`,
ACT's temporal ensembling).

- :class:`ChunkActor`: an MLP ``[.., n_obs·D] -> [.., H, A]`` (tanh: robozoo's actions are in ``[-1, 1]``).
- :class:`ChunkBCLoss`: torchrl's ``BCLoss`` (L1 or L2 over the chunk, padded steps masked out)
  as a :class:`~robozoo.agents.loss.RobozooLoss`, so the shared Updater steps it.
- :class:`ACTActor`, :class:`ACTChunkLoss`: ACT (Zhao et al. 2023) on torchrl's ``ACTModel`` / ``ACTLoss``.
- :class:`ChunkDenoiser`, :func:`make_diffusion_actor`, :class:`DiffusionChunkLoss`: Diffusion
  Policy (Chi et al. 2023) on torchrl's ``DiffusionActor`` / ``DiffusionBCLoss`` (ε-prediction,
  DDPM training) with :func:`ddim_sample` for few-step deterministic acting (Song et al. 2021).
- :class:`ChunkPolicy`: either execution mode around any chunk actor, for batched or unbatched envs.

Every actor here is a ``TensorDictModule`` reading ``observation_history`` and writing
``action_chunk`` (the key ``MultiStepActorWrapper`` maps to ``action``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import Tensor, nn
from torchrl.modules import DiffusionActor, MultiStepActorWrapper
from torchrl.objectives import BCLoss as TorchRLBCLoss
from torchrl.objectives import DiffusionBCLoss

from .bc import _ObsSelect
from .loss import RobozooLoss
from .networks import ObservationNormalizer

__all__ = ["HISTORY_KEY", "CHUNK_KEY", "PAD_KEY", "ChunkActor", "ChunkBCLoss", "ACTActor", "ACTChunker", "ACTChunkLoss", "ChunkDenoiser", "DiffusionChunkLoss",
           "make_diffusion_actor", "ddim_sample", "DDIMPolicy", "TemporalEnsemble", "temporal_weights", "ChunkPolicy",
           "diffusion_betas"]

#: the stacked observations ``[.., n_obs·D]`` (CatFrames' out key, at train and act time alike)
HISTORY_KEY = "observation_history"
#: the predicted (or target) action chunk ``[.., H, A]``
CHUNK_KEY = "action_chunk"
#: ``ActionChunkTransform``'s pad mask ``[.., H]`` (True: the step ran past the episode's end)
PAD_KEY = "action_is_pad"


class _History(nn.Module):
    """``[.., n_obs·D] -> [.., n_obs·D']``: each frame standardised, then the entries the policy reads
    (:class:`~robozoo.agents.bc._ObsSelect`, as the BC actors pick robomimic's ``obs_keys``)."""

    def __init__(self, obs_dim: int, n_obs: int, obs_index: Sequence[int] | None, obs_stats):
        super().__init__()
        self.obs_dim, self.n_obs = obs_dim, n_obs
        self.norm = ObservationNormalizer(*obs_stats) if obs_stats is not None else nn.Identity()
        self.select = _ObsSelect(obs_dim, obs_index)
        self.out_dim = n_obs * self.select.in_dim

    def forward(self, history: Tensor) -> Tensor:
        if history.shape[-1] != self.n_obs * self.obs_dim:
            raise ValueError(f"the policy reads {self.n_obs} frames of {self.obs_dim} entries ({self.n_obs * self.obs_dim}), "
                             f"got {history.shape[-1]}; build the history with n_obs={self.n_obs}")
        return self.select(self.norm(history.unflatten(-1, (self.n_obs, self.obs_dim)))).flatten(-2)


def _mlp(sizes: Sequence[int], act: type[nn.Module] = nn.ReLU) -> list[nn.Module]:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), act()]
    return layers


class ChunkActor(nn.Module):
    """Chunked regression: ``a[t..t+H-1] = tanh(f(o[t-n_obs+1..t]))``, an MLP ``[.., n_obs·D] -> [.., H, A]``.

    Args:
        obs_dim: ``D``, entries of one observation.
        action_dim: ``A``.
        n_obs: frames of history it reads.
        horizon: ``H``, actions it predicts.
        hidden: MLP widths.
        obs_index: the observation entries it reads (default all ``D``).
        obs_stats: ``(loc [D], scale [D])`` to standardise each frame (e.g. the demos' mean and std).

    >>> actor = ChunkActor(5, 2, n_obs=2, horizon=4, hidden=(16,))
    >>> actor(torch.zeros(3, 10)).shape
    torch.Size([3, 4, 2])
    """

    def __init__(self, obs_dim: int, action_dim: int, *, n_obs: int = 2, horizon: int = 16,
                 hidden: Sequence[int] = (512, 512, 512), obs_index: Sequence[int] | None = None, obs_stats=None):
        super().__init__()
        self.history = _History(obs_dim, n_obs, obs_index, obs_stats)
        self.n_obs, self.horizon, self.action_dim = n_obs, horizon, action_dim
        self.net = nn.Sequential(*_mlp([self.history.out_dim, *hidden]), nn.Linear(hidden[-1], horizon * action_dim))

    def forward(self, history: Tensor) -> Tensor:
        return torch.tanh(self.net(self.history(history))).unflatten(-1, (self.horizon, self.action_dim))


class _ChunkLossBase(RobozooLoss):
    """What both chunk losses share: one ``critic`` part (the Updater's gradient steps) on ``actor_network``."""

    networks = {"critic": "actor_network"}
    out_keys = ["loss_critic"]
    missing_key_hint = "sample chunks (robozoo.replay.make_chunk_buffer)"

    def _chunk_batch(self, td: TensorDictBase, horizon: int, action_dim: int) -> tuple[Tensor, Tensor]:
        B = td.batch_size[0]
        chunk = self._read(td, CHUNK_KEY)
        if tuple(chunk.shape[1:]) != (horizon, action_dim):
            raise ValueError(f"{type(self).__name__}: the actor predicts [B, {horizon}, {action_dim}] chunks but the batch's "
                             f"{CHUNK_KEY!r} is {list(chunk.shape)}; build the buffer with the actor's horizon and the "
                             "env's action width")
        return self._read(td, HISTORY_KEY), self._read(td, PAD_KEY, (B, horizon))


class ChunkBCLoss(_ChunkLossBase):
    """Chunked behaviour cloning, ``L = mean over unpadded (b, i, j) of |π(o_b)_{ij} − a_{b,t+i,j}|`` (L1; or squared, L2).

    torchrl's ``BCLoss`` computes it (its ``pad_mask`` key drops the padded steps); this class
    gives it robozoo's loss contract.

    Args:
        actor: a :class:`ChunkActor` (or any module ``[B, n_obs·D] -> [B, H, A]`` with ``horizon``/``action_dim``).

    Keyword Args:
        loss_function: ``"l1"`` (ACT, and the chunked MLP's default) or ``"l2"``.

    Batch keys: ``observation_history [B, n_obs·D]``, ``action_chunk [B, H, A]``, ``action_is_pad [B, H]``.
    """

    def __init__(self, actor: nn.Module, *, loss_function: str = "l1", check_finite: bool = True):
        super().__init__()
        if loss_function not in ("l1", "l2"):
            raise ValueError(f"ChunkBCLoss: loss_function must be 'l1' or 'l2', got {loss_function!r}")
        self.actor_network, self.check_finite = actor, check_finite
        module = TensorDictModule(actor, in_keys=[HISTORY_KEY], out_keys=["prediction"])
        with warnings.catch_warnings():  # torchrl's BCLoss does not annotate the target params it never makes
            warnings.filterwarnings("ignore", message="The name target_actor_network_params wasn't part")
            self._bc = TorchRLBCLoss(module, loss_function=loss_function)
        self._bc.set_keys(action="prediction", pad_mask=PAD_KEY)

    def critic_loss(self, td: TensorDictBase) -> TensorDictBase:
        history, pad = self._chunk_batch(td, self.actor_network.horizon, self.actor_network.action_dim)
        batch = TensorDict({HISTORY_KEY: history, "prediction": td.get(CHUNK_KEY), PAD_KEY: pad}, td.batch_size)
        loss = self._bc(batch).get("loss_bc")
        if self.check_finite:
            self._check_finite(loss, td)
        return TensorDict({"loss_critic": loss}, [])


# -- ACT ---------------------------------------------------------------------------------------------------------------
class ACTActor(nn.Module):
    """ACT (Zhao et al. 2023) on low-dim inputs: torchrl's ``ACTModel`` (a CVAE encoder over the expert chunk and a
    DETR-style transformer decoder) reading the standardised observation history.

    ``forward(history, action_chunk=None)`` -> ``(action_pred [.., H, A], mu, log_var)``: with the expert chunk
    (training) the latent comes from the encoder; without it, ``z = 0`` (the prior's mean, as ACT acts).

    Args:
        obs_dim, action_dim, n_obs, horizon, obs_index, obs_stats: as :class:`ChunkActor`.
        hidden: the transformer width; ``encoder_layers`` / ``decoder_layers``, ``heads``: its shape
            (ACT: 256, 4, 7, 8); ``latent_dim``: the CVAE latent (ACT: 32).
    """

    def __init__(self, obs_dim: int, action_dim: int, *, n_obs: int = 1, horizon: int = 16, hidden: int = 256,
                 encoder_layers: int = 2, decoder_layers: int = 4, heads: int = 8, latent_dim: int = 32,
                 dropout: float = 0.1, obs_index: Sequence[int] | None = None, obs_stats=None):
        super().__init__()
        from torchrl.modules.models import ACTModel

        self.history = _History(obs_dim, n_obs, obs_index, obs_stats)
        self.horizon, self.action_dim = horizon, action_dim
        self.model = ACTModel(self.history.out_dim, action_dim, horizon, hidden_dim=hidden, nheads=heads,
                              num_encoder_layers=encoder_layers, num_decoder_layers=decoder_layers,
                              latent_dim=latent_dim, dropout=dropout)

    def forward(self, history: Tensor, action_chunk: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        return self.model(self.history(history), action_chunk)


class ACTChunker(nn.Module):
    """An :class:`ACTActor` as a chunk predictor ``[B, n_obs·D] -> [B, H, A]`` (``z = 0``, eval mode: no dropout)."""

    def __init__(self, actor: ACTActor):
        super().__init__()
        self.actor = actor

    def forward(self, history: Tensor) -> Tensor:
        was_training = self.actor.training
        self.actor.eval()
        try:
            return self.actor(history)[0].clamp(-1, 1)
        finally:
            self.actor.train(was_training)


class ACTChunkLoss(_ChunkLossBase):
    """ACT's loss, ``L = ||â − a||_1 + β KL(q(z | o, a) || N(0, I))`` (Zhao et al. 2023, Alg. 1), by torchrl's ``ACTLoss``.

    ACT drops the padded steps from the L1 term; torchrl's ``ACTLoss`` averages over every step, so the
    padded steps (copies of the episode's last action) stay in, as in :class:`DiffusionChunkLoss`.

    Args:
        actor: an :class:`ACTActor`.
        kl_weight: β (ACT: 10).
    """

    def __init__(self, actor: ACTActor, *, kl_weight: float = 10.0, check_finite: bool = True):
        super().__init__()
        from torchrl.objectives import ACTLoss

        self.actor_network, self.check_finite = actor, check_finite
        module = TensorDictModule(actor, in_keys=["observation", "action_chunk"], out_keys=["action_pred", "mu", "log_var"])
        self._act = ACTLoss(module, kl_weight=kl_weight)
        self._act.set_keys(action_chunk=CHUNK_KEY)

    def critic_loss(self, td: TensorDictBase) -> TensorDictBase:
        history, _ = self._chunk_batch(td, self.actor_network.horizon, self.actor_network.action_dim)
        out = self._act(TensorDict({"observation": history, CHUNK_KEY: td.get(CHUNK_KEY)}, td.batch_size))
        loss = out.get("loss_act")
        if self.check_finite:
            self._check_finite(loss, td)
        return TensorDict({"loss_critic": loss, "loss_kl": out.get("loss_kl"),
                           "loss_reconstruction": out.get("loss_reconstruction")}, [])


# -- Diffusion Policy --------------------------------------------------------------------------------------------------
def diffusion_betas(num_steps: int, alpha_bar_final: float = 4e-5) -> tuple[float, float]:
    """``(beta_start, beta_end)`` of a linear schedule over ``num_steps`` steps whose last ``ᾱ_T`` is about ``alpha_bar_final``.

    torchrl's ``DiffusionActor`` defaults (1e-4, 0.02) are DDPM's for T = 1,000 steps; at 100 steps
    they leave ``ᾱ_T ≈ 0.36``, so the reverse chain would start from N(0, I) where training never
    saw it. Scaling both ends by ``1000 / num_steps`` keeps DDPM's ``ᾱ_T`` (≈ 4e-5).

    >>> start, end = diffusion_betas(100)
    >>> round(start, 6), round(end, 3)
    (0.001, 0.2)
    """
    scale = 1000.0 / num_steps
    start, end = 1e-4 * scale, 0.02 * scale
    if end >= 1.0:
        raise ValueError(f"diffusion_betas: {num_steps} steps are too few for a linear schedule (beta_end {end:.2f} >= 1); "
                         "use >= 21 steps")
    return start, end


class ChunkDenoiser(nn.Module):
    """The noise predictor ``ε_θ(x_t, o, t)`` of Diffusion Policy for flat chunks ``x_t [.., H·A]``.

    It takes torchrl's ``DiffusionActor`` input, ``cat(x_t, o, t)`` along the last dim (``t`` the
    raw step index), splits it, embeds ``t`` sinusoidally (Diffusion Policy's
    ``SinusoidalPosEmb``) and the observation history as :class:`ChunkActor` does, and runs an
    MLP with Mish (Diffusion Policy's activation) over the three.

    Args:
        obs_dim, action_dim, n_obs, horizon, obs_index, obs_stats: as :class:`ChunkActor`.
        hidden: MLP widths.
        time_dim: width of the step embedding.
    """

    def __init__(self, obs_dim: int, action_dim: int, *, n_obs: int = 2, horizon: int = 16,
                 hidden: Sequence[int] = (1024, 1024, 1024), time_dim: int = 64,
                 obs_index: Sequence[int] | None = None, obs_stats=None):
        super().__init__()
        self.history = _History(obs_dim, n_obs, obs_index, obs_stats)
        self.chunk_dim, self.hist_dim, self.time_dim = horizon * action_dim, n_obs * obs_dim, time_dim
        half = time_dim // 2
        self.register_buffer("freqs", torch.exp(-math.log(10_000.0) * torch.arange(half) / max(half - 1, 1)),
                             persistent=False)
        self.net = nn.Sequential(*_mlp([self.chunk_dim + self.history.out_dim + time_dim, *hidden], nn.Mish),
                                 nn.Linear(hidden[-1], self.chunk_dim))

    def forward(self, x: Tensor) -> Tensor:
        noisy, history, t = x.split([self.chunk_dim, self.hist_dim, 1], dim=-1)
        angle = t * self.freqs
        return self.net(torch.cat([noisy, self.history(history), angle.sin(), angle.cos()], dim=-1))


def make_diffusion_actor(denoiser: ChunkDenoiser, *, num_steps: int = 100) -> DiffusionActor:
    """torchrl's ``DiffusionActor`` around ``denoiser``: reads ``observation_history``, writes a flat
    ``action_chunk_flat [.., H·A]``; its schedule from :func:`diffusion_betas`. (Its own ``forward`` runs
    the whole DDPM chain; :func:`ddim_sample` / :class:`DDIMPolicy` act in a few steps.)"""
    beta_start, beta_end = diffusion_betas(num_steps)
    return DiffusionActor(action_dim=denoiser.chunk_dim, score_network=denoiser, num_steps=num_steps,
                          beta_start=beta_start, beta_end=beta_end, in_keys=[HISTORY_KEY],
                          out_keys=["action_chunk_flat"])


class DiffusionChunkLoss(_ChunkLossBase):
    """Diffusion Policy's training loss, ``L = E_{t, ε} ||ε − ε_θ(√ᾱ_t a + √(1−ᾱ_t) ε, o, t)||²`` (Chi et al. 2023, Eq. 5;
    Ho et al. 2020, Eq. 14), computed by torchrl's ``DiffusionBCLoss`` on the flattened chunk.

    Padded steps stay in the target as copies of the episode's last action (Diffusion Policy pads
    them so); the mask is read only to check the batch.

    Args:
        actor: :func:`make_diffusion_actor`'s ``DiffusionActor``.
    """

    networks = {"critic": "actor_network"}

    def __init__(self, actor: DiffusionActor, *, horizon: int, action_dim: int, check_finite: bool = True):
        super().__init__()
        self.actor_network, self.horizon, self.action_dim, self.check_finite = actor, horizon, action_dim, check_finite
        self._diffusion = DiffusionBCLoss(actor)
        self._diffusion.set_keys(observation=HISTORY_KEY, action="action_chunk_flat")

    def critic_loss(self, td: TensorDictBase) -> TensorDictBase:
        history, _ = self._chunk_batch(td, self.horizon, self.action_dim)
        batch = TensorDict({HISTORY_KEY: history, "action_chunk_flat": td.get(CHUNK_KEY).flatten(-2)}, td.batch_size)
        loss = self._diffusion(batch).get("loss_diffusion_bc")
        if self.check_finite:
            self._check_finite(loss, td)
        return TensorDict({"loss_critic": loss}, [])


@torch.no_grad()
def ddim_sample(actor: DiffusionActor, history: Tensor, *, steps: int = 10, generator: torch.Generator | None = None,
                clip: float | None = 1.0) -> Tensor:
    """DDIM's deterministic reverse process (Song et al. 2021, Eq. 12 with σ = 0) over ``steps`` of the actor's schedule.

    ``x_T ~ N(0, I)`` (drawn from ``generator``), then for ``t`` on ``steps`` evenly spaced steps,
    ``x̂_0 = (x_t − √(1−ᾱ_t) ε_θ) / √ᾱ_t`` (clipped to ``±clip``, as Diffusion Policy clips samples)
    and ``x_{t'} = √ᾱ_{t'} x̂_0 + √(1−ᾱ_{t'}) ε̂``, with ``ε̂`` re-derived from the clipped ``x̂_0``.

    Args:
        actor: a ``DiffusionActor`` (its ``module`` holds the denoiser and ``alphas_cumprod``).
        history: the conditioning ``[B, ·]``.
        steps: denoising steps (1 to the actor's ``num_steps``).
        generator: the source of ``x_T`` (a seeded generator repeats the sample exactly).
        clip: bound on ``x̂_0`` (None: unclipped).

    Returns:
        ``x_0 [B, action_dim]``.
    """
    ddpm = actor.module
    if not 1 <= steps <= ddpm.num_steps:
        raise ValueError(f"ddim_sample: steps must be in [1, {ddpm.num_steps}], got {steps}")
    alpha_bar = ddpm.alphas_cumprod.to(history.device, torch.float32)
    ts = torch.linspace(ddpm.num_steps - 1, 0, steps).round().long().tolist()
    x = torch.randn(history.shape[0], ddpm.action_dim, generator=generator, device="cpu").to(history.device)
    for i, t in enumerate(ts):
        a_t = alpha_bar[t]
        a_prev = alpha_bar[ts[i + 1]] if i + 1 < len(ts) else torch.ones((), device=history.device)
        t_in = torch.full((history.shape[0], 1), float(t), device=history.device)
        eps = ddpm.score_network(torch.cat([x, history, t_in], dim=-1))
        x0 = (x - (1 - a_t).sqrt() * eps) / a_t.sqrt()
        if clip is not None:
            x0 = x0.clamp(-clip, clip)
            eps = (x - a_t.sqrt() * x0) / (1 - a_t).sqrt()
        x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
    return x


class DDIMPolicy(nn.Module):
    """A ``DiffusionActor`` as a chunk predictor ``[B, n_obs·D] -> [B, H, A]`` by :func:`ddim_sample` (seeded, so repeatable)."""

    def __init__(self, actor: DiffusionActor, *, horizon: int, action_dim: int, steps: int = 10, seed: int = 0):
        super().__init__()
        self.actor, self.horizon, self.action_dim, self.steps = actor, horizon, action_dim, steps
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, history: Tensor) -> Tensor:
        x = ddim_sample(self.actor, history, steps=self.steps, generator=self.generator)
        return x.clamp(-1, 1).unflatten(-1, (self.horizon, self.action_dim))


# -- execution -------------------------------------------------------------------------------------------------------
def temporal_weights(n: int, m: float = 0.01) -> Tensor:
    """ACT's temporal-ensembling weights ``w_i = exp(−m·i)`` over the ``n`` predictions of one step,
    ``i = 0`` the oldest (ACT gives the oldest the largest weight), normalised to sum to 1.

    >>> temporal_weights(3, m=0.5)
    tensor([0.5065, 0.3072, 0.1863])
    """
    w = torch.exp(-m * torch.arange(n, dtype=torch.float32))
    return w / w.sum()


class TemporalEnsemble(TensorDictModuleBase):
    """ACT's temporal ensembling (Zhao et al. 2023, Sec. 3.3): predict a chunk every step, act with the
    ``exp(−m·i)``-weighted mean of every earlier prediction for this step (:func:`temporal_weights`).

    Holds, per env, the last ``H`` chunks; an ``is_init`` row (a reset) forgets that env's.

    Args:
        chunker: a module ``[B, n_obs·D] -> [B, H, A]``.
        m: the weight decay rate (ACT: 0.01).
    """

    in_keys = [HISTORY_KEY, "is_init"]
    out_keys = ["action"]

    def __init__(self, chunker: nn.Module, *, horizon: int, m: float = 0.01):
        super().__init__()
        self.chunker, self.horizon, self.m = chunker, horizon, m
        self.reset()

    def reset(self) -> None:
        """Forget every env's predictions."""
        self.chunks, self.age = None, None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        history = tensordict.get(HISTORY_KEY)
        B, H = history.shape[0], self.horizon
        with torch.no_grad():
            chunk = self.chunker(history)  # [B, H, A]
        if self.chunks is None or self.chunks.shape[0] != B:
            self.chunks = chunk.new_zeros(B, H, H, chunk.shape[-1])  # [env, slot (oldest first), step ahead, A]
            self.age = torch.zeros(B, dtype=torch.long)
        is_init = tensordict.get("is_init", None)
        if is_init is not None:
            self.age[is_init.reshape(B).cpu()] = 0
        self.chunks = torch.cat([self.chunks[:, 1:], chunk[:, None]], dim=1)  # the newest chunk in the last slot
        self.age = (self.age + 1).clamp(max=H)
        # slot s (0 oldest) was predicted H-1-s steps ago, so its action for now is at index H-1-s
        now = self.chunks[:, torch.arange(H), torch.arange(H - 1, -1, -1)]  # [B, H slots, A]
        action = torch.empty(B, chunk.shape[-1], dtype=chunk.dtype, device=chunk.device)
        for n in self.age.unique().tolist():  # envs whose episode has n predictions for this step
            rows = (self.age == n).to(chunk.device)
            action[rows] = torch.einsum("s,bsa->ba", temporal_weights(n, self.m).to(chunk), now[rows][:, H - n:])
        return tensordict.set("action", action)


class _Chunker(nn.Module):
    """Moves the history to the chunker's device and the chunk back to the env's."""

    def __init__(self, chunker: nn.Module, device: torch.device | str):
        super().__init__()
        self.chunker, self.device = chunker, torch.device(device)

    def forward(self, history: Tensor) -> Tensor:
        with torch.no_grad():
            return self.chunker(history.to(self.device)).to(history.device)


class ChunkPolicy(TensorDictModuleBase):
    """A chunk predictor as an env policy: ``observation_history`` (and ``is_init``) in, ``action`` out.

    ``execute=k`` runs ``k`` of every ``H`` predicted actions before predicting again (torchrl's
    ``MultiStepActorWrapper``, receding horizon); ``temporal_ensemble=m`` predicts every step and
    averages (:class:`TemporalEnsemble`). Unbatched envs (``batch_size=[]``) are lifted to a batch of one.
    The env needs ``InitTracker`` and a ``CatFrames`` writing ``observation_history``
    (:func:`robozoo.envs.history_transform`).

    Args:
        chunker: ``[B, n_obs·D] -> [B, H, A]`` (a :class:`ChunkActor`, a :class:`DDIMPolicy`, ...).
        horizon: ``H``.
        execute: actions run per prediction (1 to ``H``).
        temporal_ensemble: ACT's ``m``; ``None`` for receding-horizon execution.
        device: where the chunker runs (the env's tensors stay where they are).
    """

    in_keys = [HISTORY_KEY, "is_init"]
    out_keys = ["action"]

    def __init__(self, chunker: nn.Module, *, horizon: int, execute: int = 8, temporal_ensemble: float | None = None,
                 device: torch.device | str = "cpu"):
        super().__init__()
        if not 1 <= execute <= horizon:
            raise ValueError(f"ChunkPolicy: execute must be in [1, horizon={horizon}], got {execute}")
        chunker = _Chunker(chunker, device)
        if temporal_ensemble is not None:
            self.inner = TemporalEnsemble(chunker, horizon=horizon, m=temporal_ensemble)
        else:
            module = TensorDictModule(chunker, in_keys=[HISTORY_KEY], out_keys=[CHUNK_KEY])
            self.inner = MultiStepActorWrapper(module, n_steps=horizon, chunk_keys=[CHUNK_KEY], action_keys=["action"],
                                               replan_interval=execute)

    def reset(self) -> None:
        """Forget per-episode state (the ensemble's predictions; the receding-horizon cache lives in the TensorDict)."""
        if isinstance(self.inner, TemporalEnsemble):
            self.inner.reset()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims:
            return self.inner(tensordict)
        return self.inner(tensordict.reshape(1)).reshape(())
