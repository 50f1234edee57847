"""Imitation learning from a demo file: one factory per policy family, and the one train/evaluate loop.

:func:`make_learner` builds what a learner needs from the demos (network, loss, minibatch
sampler, env-side transforms, and how to act with a set of weights) for

- ``bc`` / ``bc_rnn``: robomimic's BC and BC-RNN (:mod:`robozoo.agents.bc`);
- ``chunk``: chunked regression (:class:`~robozoo.agents.chunking.ChunkActor`, torchrl's ``BCLoss``);
- ``act``: ACT on torchrl's ``ACTModel`` / ``ACTLoss`` (``z = 0`` when acting);
- ``diffusion``: Diffusion Policy on torchrl's ``DiffusionActor`` / ``DiffusionBCLoss``, acting by DDIM.

:func:`train_imitation` runs the gradient steps in blocks of ``eval_every`` through the shared
:class:`~robozoo.trainers.Updater`, evaluates each block's weights (the EMA's when kept) in the
demos' env, checkpoints, and reports the last and the best evaluation with their count.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs import CatFrames, Compose, EnvBase, InitTracker, TransformedEnv

from ..agents import BCActor, BCLoss, BCPolicy, BCRNNActor
from ..agents.chunking import (HISTORY_KEY, ACTActor, ACTChunker, ACTChunkLoss, ChunkActor, ChunkBCLoss, ChunkDenoiser, ChunkPolicy, DDIMPolicy,
                               DiffusionChunkLoss, make_diffusion_actor)
from ..agents.loss import RobozooLoss
from ..collectors import evaluate
from ..common import RunOutputs, global_rng_state, set_global_rng_state
from ..replay import make_offline_buffer, make_sequence_buffer
from ..replay.chunks import demo_observation_stats, make_chunk_buffer
from .offline import pretrain
from .update import Updater

__all__ = ["MODELS", "Learner", "make_learner", "history_env", "check_demos_fit_env", "first_demos", "train_imitation"]

#: the policy families :func:`make_learner` builds
MODELS = ("bc", "bc_rnn", "chunk", "act", "diffusion")


@dataclasses.dataclass
class Learner:
    """What :func:`train_imitation` needs of a policy family.

    Attributes:
        model: the family's name (one of :data:`MODELS`).
        network: the trained module (its ``state_dict`` is the checkpoint's policy).
        loss: the :class:`~robozoo.agents.RobozooLoss` the Updater steps.
        sample: one minibatch per call, on the training device.
        policy: ``policy(weights)`` -> an env policy acting with ``weights`` (the network or its EMA copy).
        n_obs: frames of observation history the policy reads (chunked families; None: it reads ``observation``).
    """

    model: str
    network: nn.Module
    loss: RobozooLoss
    sample: Callable[[], TensorDictBase]
    policy: Callable[[nn.Module], TensorDictModuleBase]
    n_obs: int | None = None


def history_env(env: EnvBase, n_obs: int | None = None) -> TransformedEnv:
    """``env`` with ``InitTracker`` (``is_init`` resets recurrent and chunk state) and, given ``n_obs``, a
    ``CatFrames`` writing ``observation_history`` (the first frame repeated after a reset, as the
    training rows of :func:`robozoo.replay.chunks.chunk_episode` are padded)."""
    transforms: list = [InitTracker()]
    if n_obs is not None:
        transforms.append(CatFrames(N=n_obs, dim=-1, in_keys=["observation"], out_keys=[HISTORY_KEY], padding="same"))
    return TransformedEnv(env, Compose(*transforms))


def check_demos_fit_env(episodes: list[TensorDictBase], env: EnvBase, source: str) -> None:
    """Refuse demos whose observation or action width differs from the env's, naming both (two-arm demos in a one-arm env...)."""
    obs_w, act_w = episodes[0]["observation"].shape[-1], episodes[0]["action"].shape[-1]
    env_obs, env_act = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    if (obs_w, act_w) != (env_obs, env_act):
        arms = getattr(env, "arm_names", None)
        where = f" ({len(arms)} arm{'s' * (len(arms) != 1)}: {list(arms)})" if arms else ""
        raise ValueError(f"{source}: the demos have {act_w}-wide actions and {obs_w}-wide observations, but the env"
                         f"{where} takes {env_act}-wide actions and gives {env_obs}-wide observations; evaluate them "
                         "in the env they were recorded in (the file's env_args), or record demos in this env")


def first_demos(episodes: list[TensorDictBase], num_demos: int | None, source: str) -> list[TensorDictBase]:
    """The first ``num_demos`` demos in file order (all when None): the points of a success-vs-data curve
    (generated demos are written in attempt order, so the first N are a random draw of the scenes)."""
    if num_demos is not None and not 1 <= num_demos <= len(episodes):
        raise ValueError(f"{source}: --num-demos {num_demos}, but the file has {len(episodes)} demos; pass 1 to "
                         f"{len(episodes)}, or generate more")
    return episodes if num_demos is None else episodes[:num_demos]


def make_learner(model: str, episodes: list[TensorDictBase], *, device: torch.device, obs_index: list[int] | None,
                 hidden: int, layers: int = 2, batch_size: int = 100, gmm_modes: int = 0, seq_len: int = 10,
                 pad_windows: bool = True, n_obs: int = 2, horizon: int = 16, execute: int = 8,
                 temporal_ensemble: float | None = None, loss_function: str = "l1", diffusion_steps: int = 100,
                 ddim_steps: int = 10, seed: int = 0) -> Learner:
    """The :class:`Learner` of family ``model`` on ``episodes`` (see the module docstring).

    Args:
        model: one of :data:`MODELS`.
        episodes: the demos (batch ``[T]`` each).
        device: where the network, its minibatches and its forward passes live (envs stay on the CPU).
        obs_index: the observation entries the policy reads (None: all).
        hidden, layers: MLP widths/depth (the LSTM's for ``bc_rnn``; for ``act`` the transformer's width and
            decoder layers, with ``layers // 2`` encoder layers and ``hidden // 32`` heads).
        batch_size: rows (windows for ``bc_rnn``) per minibatch.
        gmm_modes: ``bc``/``bc_rnn``: robomimic's GMM head with this many modes (0: deterministic).
        seq_len, pad_windows: ``bc_rnn``'s windows (robomimic: 10, padded).
        n_obs, horizon, execute: chunked families: frames read, actions predicted, actions run per prediction.
        temporal_ensemble: chunked families: ACT's ``m`` (predict every step, average), instead of ``execute``.
        loss_function: ``chunk``'s ``"l1"`` or ``"l2"``.
        diffusion_steps, ddim_steps: ``diffusion``'s training (DDPM) and acting (DDIM) steps.
        seed: the DDIM sampler's noise seed.
    """
    if model not in MODELS:
        raise ValueError(f"make_learner: unknown model {model!r}; choose one of {list(MODELS)}")
    obs_dim, act_dim = episodes[0]["observation"].shape[-1], episodes[0]["action"].shape[-1]
    widths = (hidden,) * layers
    if model in ("bc", "bc_rnn"):
        if model == "bc_rnn":
            network = BCRNNActor(obs_dim, act_dim, rnn_hidden=hidden, rnn_layers=layers, gmm_modes=gmm_modes,
                                 obs_index=obs_index)
            draw = make_sequence_buffer(episodes, seq_len, batch_size=batch_size, pad=pad_windows)
        else:
            network = BCActor(obs_dim, act_dim, hidden=widths, gmm_modes=gmm_modes, obs_index=obs_index)
            draw = make_offline_buffer(episodes, batch_size=batch_size, keys=["observation", "action"]).sample
        network = network.to(device)
        return Learner(model, network, BCLoss(network), lambda: draw().to(device),
                       lambda weights: BCPolicy(weights, horizon=seq_len, device=device))
    stats = demo_observation_stats(episodes)
    buffer = make_chunk_buffer(episodes, n_obs=n_obs, horizon=horizon, batch_size=batch_size, device=device)
    common: dict[str, Any] = dict(n_obs=n_obs, horizon=horizon, obs_index=obs_index, obs_stats=stats)
    if model == "chunk":
        network = ChunkActor(obs_dim, act_dim, hidden=widths, **common).to(device)
        loss: RobozooLoss = ChunkBCLoss(network, loss_function=loss_function)
        chunker: Callable[[nn.Module], nn.Module] = lambda weights: weights
    elif model == "act":
        network = ACTActor(obs_dim, act_dim, hidden=hidden, encoder_layers=max(1, layers // 2), decoder_layers=layers,
                           heads=max(1, hidden // 32), **common).to(device)
        loss = ACTChunkLoss(network)
        chunker = ACTChunker
    else:
        network = make_diffusion_actor(ChunkDenoiser(obs_dim, act_dim, hidden=widths, **common),
                                       num_steps=diffusion_steps).to(device)
        loss = DiffusionChunkLoss(network, horizon=horizon, action_dim=act_dim)
        chunker = lambda weights: DDIMPolicy(weights, horizon=horizon, action_dim=act_dim, steps=ddim_steps, seed=seed)
    return Learner(model, network, loss, buffer.sample,
                   lambda weights: ChunkPolicy(chunker(weights), horizon=horizon, execute=execute,
                                               temporal_ensemble=temporal_ensemble, device=device), n_obs=n_obs)


def train_imitation(learner: Learner, updater: Updater, env: EnvBase, run: RunOutputs, *, steps: int, eval_every: int,
                    eval_episodes: int, seed: int) -> dict:
    """Train ``learner`` for ``steps`` gradient steps, evaluating every ``eval_every`` in ``env``; resumes from ``run``.

    Each evaluation runs ``eval_episodes`` episodes (an episode ends at its first success, as
    robomimic's rollouts) with the EMA weights when the Updater keeps them, from seeds fixed
    per evaluation (a resumed run evaluates the same episodes). ``run.env_steps`` (and each
    evaluation's ``env_steps``) counts gradient steps here.

    Returns:
        the summary: ``success_rate`` (the last evaluation), ``best_success_rate`` / ``best_step``
        (best-of-``num_evaluations``: optimistic, so both are reported), ``eval_history``, ``train_s``.

    Raises:
        ValueError: the checkpoint holds another policy family, or weights that do not fit.
    """
    state = run.load_checkpoint()
    if state is not None:
        if state.get("model", learner.model) != learner.model:
            raise ValueError(f"resume: {run.checkpoint_path} holds a {state['model']!r} policy, not {learner.model!r}; pass "
                             f"--model {state['model']} to resume it, or a new --out to train a {learner.model!r} policy")
        try:
            learner.network.load_state_dict(state["actor"]), updater.load_state_dict(state["updater"])
            set_global_rng_state(state["rng"])
        except (RuntimeError, KeyError, ValueError) as err:
            raise run.state_mismatch(f"{learner.model} policy", err) from err
    history = list(state["history"]) if state else []
    train_s = state.get("train_s", 0.0) if state else 0.0
    while run.env_steps < steps:
        n = min(eval_every, steps - run.env_steps)
        t_train = time.perf_counter()
        metrics = pretrain(updater, learner.sample, n, demo_only=False)
        train_s += time.perf_counter() - t_train
        run.advance(n)
        policy = learner.policy(updater.ema.module if updater.ema is not None else learner.network)
        env.set_seed(seed + 1 + len(history))
        result = evaluate(env, policy, eval_episodes, stop_on_success=not env.batch_size)
        history.append({"env_steps": run.env_steps, "success_rate": result["success_rate"],
                        "eval_s": result["wall_s"], "train_s": train_s, "wall_s": run.wall_s})
        run.log({"loss/bc": float(metrics["loss/critic"]), "eval/success_rate": result["success_rate"],
                 "train/lr": updater.critic_optimizer.param_groups[0]["lr"]}, run.env_steps)
        run.save_checkpoint({"model": learner.model, "actor": learner.network.state_dict(), "updater": updater.state_dict(),
                             "history": history, "rng": global_rng_state(), "train_s": train_s}, run.env_steps)
    best = max(history, key=lambda h: h["success_rate"])
    return {"success_rate": history[-1]["success_rate"], "best_success_rate": best["success_rate"],
            "best_step": best["env_steps"], "num_evaluations": len(history), "eval_episodes": eval_episodes,
            "eval_history": history, "model": learner.model, "train_s": train_s,
            "steps_per_s": run.env_steps / train_s if train_s else None}
