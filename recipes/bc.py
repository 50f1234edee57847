"""Imitation learning on a demo file: robomimic's BC / BC-RNN, chunked regression, Diffusion Policy.

The judge of generated data: a policy trained on the demos, evaluated every ``--eval-every`` gradient steps
in the file's env; the summary has the last and the best evaluation and their count (papers report the best).

    python recipes/bc.py --demos runs/mimicgen/demo.hdf5 --model chunk|diffusion|bc_rnn|bc [--preset mimicgen]
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Literal

import torch

from robozoo.common import RunConfig, RunOutputs, apply_smoke, override_defaults, parse_config, resolve_device, seed_everything
from robozoo.envs import make_env, observation_index
from robozoo.replay import read_demos
from robozoo.trainers.imitation import check_demos_fit_env, first_demos, history_env, make_learner, train_imitation
from robozoo.trainers.update import Updater, cosine_with_warmup


@dataclasses.dataclass(frozen=True)
class Config(RunConfig):
    """Imitation learning (BC, BC-RNN, chunked regression, Diffusion Policy) on an HDF5 demo file."""

    demos: str = ""
    """the HDF5 demo file (robomimic layout; its env_args say which env to evaluate in)"""
    num_demos: int | None = None
    """train on the file's first N demos (a success-vs-data curve); unset: all"""
    model: Literal["bc", "bc_rnn", "chunk", "act", "diffusion"] = "bc_rnn"
    """bc: MLP; bc_rnn: LSTM over windows (robomimic's BC-RNN); chunk: an MLP predicting --chunk actions from
    --n-obs frames; act: ACT (a CVAE transformer, torchrl's ACTModel); diffusion: Diffusion Policy (DDPM training, DDIM acting). Each family's defaults: MODEL_DEFAULTS"""
    preset: Literal["none", "mimicgen"] = "none"
    """mimicgen: BC-RNN at MimicGen's low-dim settings (2 x 400 LSTM, GMM 5 modes, lr 1e-3, sequences of 10, batch 100)"""
    gmm_modes: int = 0
    """bc/bc_rnn: 0 for a deterministic tanh head; K for robomimic's K-mode Gaussian-mixture head"""
    obs_keys: str = "robomimic"
    """the observation entries the policy reads: robomimic (its low-dim keys: each arm's eef_pos, eef_quat,
    gripper_qpos, and object-state; envs without a named layout read all), all, or names of the env's layout"""
    seq_len: int = 10
    """bc_rnn: window length, and the rollout steps between hidden-state resets (robomimic: 10)"""
    pad_windows: bool = True
    """bc_rnn: windows start at every step and are padded past an episode's end (robomimic's pad_seq_length)"""
    hidden: int | None = None
    """width of each layer (the LSTM's for bc_rnn); unset: the family's (MODEL_DEFAULTS), as below"""
    layers: int | None = None
    """layers (LSTM layers for bc_rnn, MLP layers otherwise)"""
    n_obs: int = 2
    """chunk/diffusion: frames of observation history read (Diffusion Policy: 2)"""
    chunk: int = 16
    """chunk/diffusion: H, actions predicted per call (Diffusion Policy: 16)"""
    execute: int | None = None
    """chunked families: actions run per prediction (receding horizon; Diffusion Policy: 8)"""
    temporal_ensemble: float | None = None
    """chunk/diffusion: ACT's temporal ensembling m (predict every step, exp(-m i)-weighted mean; ACT: 0.01)"""
    loss: Literal["l1", "l2"] = "l1"
    """chunk: the regression loss"""
    diffusion_steps: int = 100
    """diffusion: DDPM steps in training"""
    ddim_steps: int = 10
    """diffusion: DDIM steps per action chunk when acting"""
    batch_size: int | None = None
    lr: float | None = None
    """learning rate (robomimic: 1e-4; MimicGen's low-dim BC-RNN: 1e-3)"""
    weight_decay: float | None = None
    """AdamW's weight decay (0: Adam)"""
    lr_schedule: Literal["constant", "cosine"] | None = None
    """cosine: linear warm-up over --warmup-steps, then cosine to 0 at --steps"""
    warmup_steps: int | None = None
    ema: float | None = None
    """evaluate an EMA of the weights with this decay (0: off; Diffusion Policy keeps one)"""
    steps: int = 20_000
    """gradient steps"""
    eval_every: int = 5000
    eval_episodes: int = 50
    horizon: int | None = None  # env steps per evaluation episode (default: the file's)
    device: str = "cpu"
    """where the networks train and act: cpu or cuda (envs step on the CPU)"""
    torch_threads: int = 1
    out: str = "runs/bc"


#: each family's defaults for the options left unset (a flag or a --preset wins)
BASE = dict(hidden=400, layers=2, batch_size=100, lr=1e-4, weight_decay=0.0, lr_schedule="constant", warmup_steps=0,
            ema=0.0, execute=1)
MODEL_DEFAULTS = {
    "bc": {**BASE, "hidden": 1024},
    "bc_rnn": BASE,
    "chunk": {**BASE, "hidden": 512, "layers": 3, "batch_size": 256, "lr": 1e-3, "weight_decay": 1e-4,
              "lr_schedule": "cosine", "warmup_steps": 500},
    "act": {**BASE, "hidden": 128, "layers": 2, "batch_size": 64, "lr": 1e-4, "weight_decay": 1e-4},
    "diffusion": {**BASE, "hidden": 512, "layers": 3, "batch_size": 256, "lr": 3e-4, "weight_decay": 1e-6,
                  "lr_schedule": "cosine", "warmup_steps": 500, "ema": 0.999, "execute": 8},
}
#: --preset: a model and its settings (gmm_modes and seq_len are set only where still at their defaults)
PRESETS = {"none": {}, "mimicgen": dict(model="bc_rnn", hidden=400, layers=2, gmm_modes=5, lr=1e-3, seq_len=10,
                                        batch_size=100)}
#: What --smoke changes (fields left at their defaults).
SMOKE = dict(steps=200, eval_every=200, eval_episodes=2, hidden=32, batch_size=16, warmup_steps=20)


def resolve(cfg: Config) -> Config:
    """``cfg`` with --smoke's budget, then the preset's and the family's values in the options left unset."""
    preset = PRESETS[cfg.preset]
    if preset and cfg.model != preset["model"]:
        raise SystemExit(f"recipes/bc.py: --preset {cfg.preset} trains --model {preset['model']}, not {cfg.model!r}")
    return override_defaults(override_defaults(apply_smoke(cfg, SMOKE), preset), MODEL_DEFAULTS[cfg.model])


def main(cfg: Config) -> dict:
    cfg = resolve(cfg)
    if not cfg.demos:
        raise SystemExit("recipes/bc.py: pass --demos PATH (an HDF5 demo file)")
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    episodes, meta = read_demos(cfg.demos)
    args = meta.get("env_args") or {}
    options = dict(args.get("env_kwargs") or {})
    if cfg.horizon is not None:
        options["horizon" if args["env_name"].startswith("robosuite:") else "max_steps"] = cfg.horizon
    base = make_env(args["env_name"], **options)
    try:
        device = resolve_device(cfg.device)
        check_demos_fit_env(episodes := first_demos(episodes, cfg.num_demos, cfg.demos), base, cfg.demos)
        learner = make_learner(cfg.model, episodes, device=device, obs_index=observation_index(base, cfg.obs_keys),
                               hidden=cfg.hidden, layers=cfg.layers, batch_size=cfg.batch_size, gmm_modes=cfg.gmm_modes,
                               seq_len=cfg.seq_len, pad_windows=cfg.pad_windows, n_obs=cfg.n_obs, horizon=cfg.chunk,
                               execute=cfg.execute, temporal_ensemble=cfg.temporal_ensemble, loss_function=cfg.loss,
                               diffusion_steps=cfg.diffusion_steps, ddim_steps=cfg.ddim_steps, seed=cfg.seed)
    except ValueError as err:
        raise SystemExit(f"recipes/bc.py: {err}") from err
    schedule = cosine_with_warmup(cfg.steps, min(cfg.warmup_steps, cfg.steps - 1)) if cfg.lr_schedule == "cosine" else None
    updater = Updater(learner.loss, utd_ratio=1, lr=cfg.lr, weight_decay=cfg.weight_decay, lr_schedule=schedule,
                      ema_decay=cfg.ema or None)
    env = history_env(base, learner.n_obs)
    run = RunOutputs(cfg.out, cfg, total_env_steps=cfg.steps, logger=cfg.logger, resume=cfg.resume)
    summary = train_imitation(learner, updater, env, run, steps=cfg.steps, eval_every=cfg.eval_every,
                              eval_episodes=cfg.eval_episodes, seed=cfg.seed)
    summary.update(num_demos=len(episodes), demos=cfg.demos, device=str(device))
    run.finish(summary)
    print(f"{cfg.model} on {cfg.demos} ({len(episodes)} demos, {args['env_name']}): last success "
          f"{summary['success_rate']:.0%}, best {summary['best_success_rate']:.0%} at step {summary['best_step']} "
          f"(best of {summary['num_evaluations']} evaluations of {cfg.eval_episodes} episodes)")
    return summary


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
