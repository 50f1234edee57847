"""Behaviour cloning on a demo file, as robomimic trains it (BC, BC-RNN, optional GMM head).

The judge of generated data in MimicGen: BC-RNN (sequences of 10) trained on the demos,
evaluated every ``--eval-every`` gradient steps in the file's own env; the summary reports
the last and the best evaluation (the papers report the best checkpoint's).

    python recipes/bc.py --demos runs/mimicgen/demo.hdf5 [--model bc_rnn|bc] [--gmm-modes 5] [--steps 20000]
"""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import Literal

import torch
from torchrl.envs import InitTracker, TransformedEnv

from robozoo.agents import BCActor, BCLoss, BCPolicy, BCRNNActor
from robozoo.collectors import evaluate
from robozoo.common import (RunConfig, RunOutputs, apply_smoke, global_rng_state, parse_config, seed_everything,
                            set_global_rng_state)
from robozoo.envs import make_env, observation_index
from robozoo.replay import make_offline_buffer, make_sequence_buffer, read_demos
from robozoo.trainers import Updater, pretrain


@dataclasses.dataclass(frozen=True)
class Config(RunConfig):
    """Behaviour cloning (robomimic's BC / BC-RNN) on an HDF5 demo file."""

    demos: str = ""
    """the HDF5 demo file (robomimic layout; its env_args say which env to evaluate in)"""
    model: Literal["bc", "bc_rnn"] = "bc_rnn"
    """bc: MLP; bc_rnn: LSTM over windows of --seq-len steps (MimicGen's policy)"""
    gmm_modes: int = 0
    """0: deterministic tanh head; K: robomimic's K-mode Gaussian-mixture head"""
    obs_keys: str = "robomimic"
    """the observation entries the policy reads: robomimic (its low-dim keys: each arm's eef_pos,
    eef_quat, gripper_qpos, and object-state; envs without a named layout read all), all, or
    comma-separated names of the env's observation_layout"""
    seq_len: int = 10
    """BC-RNN window length, and the rollout steps between hidden-state resets (robomimic: 10)"""
    pad_windows: bool = True
    """BC-RNN windows start at every step and are padded past an episode's end (robomimic's pad_seq_length);
    off: only windows that fit inside an episode, so its last steps are ~seq_len times rarer in the loss"""
    hidden: int = 400
    """LSTM width (BC-RNN, 2 layers) or MLP width (BC, 2 layers; robomimic: 1024)"""
    batch_size: int = 100
    lr: float = 1e-4
    """Adam learning rate (robomimic: 1e-4)"""
    steps: int = 20_000
    """gradient steps"""
    eval_every: int = 5000
    eval_episodes: int = 50
    horizon: int | None = None
    """env steps per evaluation episode (default: the file's env option)"""
    torch_threads: int = 1
    out: str = "runs/bc"


#: What --smoke changes (fields left at their defaults).
SMOKE = dict(steps=200, eval_every=200, eval_episodes=2, hidden=32, batch_size=16)


def main(cfg: Config) -> dict:
    cfg = apply_smoke(cfg, SMOKE)
    if not cfg.demos:
        raise SystemExit("recipes/bc.py: pass --demos PATH (an HDF5 demo file)")
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    episodes, meta = read_demos(cfg.demos)
    args = meta.get("env_args") or {}
    options = dict(args.get("env_kwargs") or {})
    if cfg.horizon is not None:
        options["horizon" if args["env_name"].startswith("robosuite:") else "max_steps"] = cfg.horizon
    env = TransformedEnv(make_env(args["env_name"], **options), InitTracker())  # is_init resets the RNN state
    obs_dim, act_dim = episodes[0]["observation"].shape[-1], episodes[0]["action"].shape[-1]
    try:
        index = observation_index(env.base_env, cfg.obs_keys)
    except ValueError as err:
        raise SystemExit(f"recipes/bc.py: {err}") from err
    if cfg.model == "bc_rnn":
        actor = BCRNNActor(obs_dim, act_dim, rnn_hidden=cfg.hidden, gmm_modes=cfg.gmm_modes, obs_index=index)
        sample = make_sequence_buffer(episodes, cfg.seq_len, batch_size=cfg.batch_size, pad=cfg.pad_windows)
    else:
        actor = BCActor(obs_dim, act_dim, hidden=(cfg.hidden, cfg.hidden), gmm_modes=cfg.gmm_modes, obs_index=index)
        sample = make_offline_buffer(episodes, batch_size=cfg.batch_size, keys=["observation", "action"]).sample
    updater = Updater(BCLoss(actor), utd_ratio=1, lr=cfg.lr)
    policy = BCPolicy(actor, horizon=cfg.seq_len)
    run = RunOutputs(cfg.out, cfg, total_env_steps=cfg.steps, logger=cfg.logger, resume=cfg.resume)
    state = run.load_checkpoint()
    if state is not None:
        try:
            actor.load_state_dict(state["actor"]), updater.load_state_dict(state["updater"])
            if "rng" in state:  # checkpoints written before exact resume hold none
                set_global_rng_state(state["rng"])
        except (RuntimeError, KeyError, ValueError) as err:
            raise run.state_mismatch("BC policy", err) from err
    history, t0 = list(state["history"]) if state else [], time.perf_counter()
    while run.env_steps < cfg.steps:  # "env_steps" counts gradient steps here: BC takes none in the env
        n = min(cfg.eval_every, cfg.steps - run.env_steps)
        metrics = pretrain(updater, sample, n, demo_only=False)
        run.advance(n)
        policy.reset()
        env.set_seed(cfg.seed + 1 + len(history))  # per evaluation: a resumed run evaluates the same episodes
        # as robomimic's rollouts: an episode ends at its first success (batched zoo envs end there by themselves)
        result = evaluate(env, policy, cfg.eval_episodes, stop_on_success=not env.batch_size)
        history.append({"step": run.env_steps, "success_rate": result["success_rate"]})
        run.log({"loss/bc": float(metrics["loss/critic"]), "eval/success_rate": result["success_rate"]}, run.env_steps)
        run.save_checkpoint({"actor": actor.state_dict(), "updater": updater.state_dict(), "history": history,
                             "rng": global_rng_state()}, run.env_steps)
    best = max(history, key=lambda h: h["success_rate"])
    summary = {"success_rate": history[-1]["success_rate"], "best_success_rate": best["success_rate"],
               "best_step": best["step"], "eval_history": history, "num_demos": len(episodes),
               "demos": cfg.demos, "model": cfg.model, "train_s": time.perf_counter() - t0}
    run.finish(summary)
    print(f"{cfg.model} on {cfg.demos} ({len(episodes)} demos, {args['env_name']}): final success "
          f"{summary['success_rate']:.0%}, best {best['success_rate']:.0%} at step {best['step']} "
          f"({cfg.eval_episodes} episodes per evaluation)")
    return summary


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
