"""DDPG (Lillicrap et al. 2015), with and without demonstrations (Nair et al. 2018).

    python recipes/ddpg.py [--env zoo:kinova-reach] [--env-options actions=continuous]
        [--demos 0 | --demos 50 | --demos PATH.hdf5] [--offline-ratio 0.5] [--lambda-bc 0]
        [--q-filter/--no-q-filter] [--noise gaussian|ou] [--smoke] [--out DIR] [--seed N] [--resume]

The comparisons, by flag (``benchmarks/ddpg_learning.py`` runs them):

================  =========================================================================
DDPG              the defaults: no demos
DDPG + demos      ``--demos 50``: every batch is 50/50 demo/agent data (symmetric sampling)
DDPG + BC         ``--demos 50 --lambda-bc 1``: the same batches plus Nair et al.'s
                  Q-filtered behaviour-cloning term on the demo rows
================  =========================================================================

The agent: deterministic tanh actor and one critic (256 × 256 ReLU), target networks
Polyak-averaged (τ = 0.005), Gaussian (σ = 0.1) or Ornstein–Uhlenbeck exploration, 1,000
uniformly random warm-up steps, one critic and one actor step per env step, all through the
shared Updater and Trainer. ``--env-options`` go to the env (on the default env:
``actions=continuous``, the continuous-Δxyz variant of the Kinova task).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import Literal

import torch
from torchrl.envs import InitTracker, TransformedEnv

from robozoo.agents import EnsembleCritic, Updater
from robozoo.agents.ddpg import DDPGLoss, make_ddpg_actor, make_ddpg_exploration
from robozoo.agents.trainer import Trainer
from robozoo.collectors import observation_stats, prior_demos
from robozoo.common import RunConfig, RunOutputs, apply_smoke, parse_config, parse_env_options, seed_everything
from robozoo.envs import make_env
from robozoo.replay import episodes_to_transitions, make_offline_buffer
from robozoo.replay.mixing import SymmetricSampler, make_online_buffer
from robozoo.replay.nstep import NStepWriter, add_nstep


@dataclasses.dataclass(frozen=True)
class Config(RunConfig):
    """DDPG and its demo variants; every choice is a flag."""

    env: str = "zoo:kinova-reach"
    """a continuous-action task spec (see robozoo.envs.make_env)"""
    env_options: str | None = None
    """env options as key=value pairs, e.g. 'max_steps=200,frame_skip=4'; None: 'actions=continuous' on the
    default env, none on any other"""
    demos: str = "0"
    """demonstrations: 0 (plain DDPG), a number of scripted demos to generate (DIR/prior.hdf5) or an HDF5 path"""
    offline_ratio: float = 0.5
    """fraction of every batch drawn from the demos (with --demos); Nair et al. draw a fixed share per batch too"""
    lambda_bc: float = 0.0
    """weight of the behaviour-cloning term on demo rows (Nair et al. 2018; 0: off)"""
    q_filter: bool = True
    """clone a demo action only where the critic rates it above the actor's (Nair et al.'s Q-filter)"""
    noise: Literal["gaussian", "ou"] = "gaussian"
    """exploration noise: Gaussian (TD3's) or Ornstein-Uhlenbeck (Lillicrap et al.; reset per episode)"""
    sigma: float | None = None
    """noise scale in action units; None: 0.1 Gaussian, 0.2 OU"""
    hidden: int = 256
    """width of the actor's and critic's two hidden layers"""
    layernorm: bool = False
    """LayerNorm in the critic (off: the paper's plain MLP)"""
    critics: int = 1
    """critic ensemble size; 2 gives TD3's clipped double-Q target min(Q'_1, Q'_2) (Fujimoto et al. 2018)"""
    obs_norm: bool = True
    """standardise observations with the mean/std of 1,000 random-policy env steps"""
    reward_scale: float | None = None
    """the TD target uses reward_scale * r; None: 0.01 on the default env (its +100/-10/-1 rewards), 1 otherwise"""
    batch_size: int = 256
    """minibatch size"""
    gamma: float = 0.99
    """discount"""
    n_step: int = 0
    """n > 0: bootstrap from n-step windows (D4PG's target) on demos and agent data alike; 0: one-step (DDPG)"""
    tau: float = 0.005
    """Polyak rate of the target actor and critic"""
    lr: float = 3e-4
    """Adam learning rate of actor and critic"""
    total_env_steps: int = 20_000
    """online env steps"""
    warmup_steps: int = 1000
    """uniformly random actions before the first update (the same for every variant)"""
    eval_every: int = 1000
    """env steps between evaluations"""
    eval_episodes: int = 20
    """episodes per evaluation (deterministic actor)"""
    eval_envs: int = 10
    """evaluation envs stepped together"""
    checkpoint_every: int = 5000
    """env steps between checkpoints"""
    log_every: int = 1000
    """env steps between train/ and loss/ metrics"""
    torch_threads: int = 1
    """intra-op threads"""
    out: str = "runs/ddpg"


#: What --smoke changes (fields left at their defaults): a budget of seconds (tests/test_recipes.py).
SMOKE = dict(total_env_steps=1200, warmup_steps=200, hidden=64, batch_size=64, eval_every=400, eval_episodes=10,
             log_every=200, checkpoint_every=600)


def task_options(cfg: Config) -> dict:
    """``--env-options``, with the default env's ``actions=continuous`` when none are given."""
    if cfg.env_options is None:
        return {"actions": "continuous"} if cfg.env == Config.env else {}
    return parse_env_options(cfg.env_options)


def make_agent(cfg: Config, env, obs_stats=None):
    """Actor, exploration policy, critic, the DDPG(+BC) loss and the shared Updater."""
    obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    actor = make_ddpg_actor(obs_dim, env.action_spec, hidden=(cfg.hidden, cfg.hidden), obs_stats=obs_stats)
    policy = make_ddpg_exploration(actor, env.action_spec, noise=cfg.noise, sigma=cfg.sigma)
    critic = EnsembleCritic(obs_dim, act_dim, num_qs=cfg.critics, hidden=cfg.hidden, depth=2, layernorm=cfg.layernorm,
                            obs_stats=obs_stats)
    reward_scale = cfg.reward_scale if cfg.reward_scale is not None else (0.01 if cfg.env == Config.env else 1.0)
    loss = DDPGLoss(actor, critic, gamma=cfg.gamma, lambda_bc=cfg.lambda_bc, q_filter=cfg.q_filter,
                    reward_scale=reward_scale, nstep=cfg.n_step > 0)
    return actor, policy, loss, Updater(loss, utd_ratio=1, tau=cfg.tau, lr=cfg.lr)


def main(cfg: Config) -> dict:
    """Train; returns the summary (also in ``DIR/summary.json``)."""
    cfg = apply_smoke(cfg, SMOKE)  # the smoke budget, except where a flag was given explicitly
    if cfg.lambda_bc > 0 and cfg.demos == "0":
        raise ValueError("--lambda-bc > 0 clones demonstrations: give --demos N or --demos PATH as well")
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    t0 = time.perf_counter()
    run = RunOutputs(cfg.out, cfg, total_env_steps=cfg.total_env_steps, logger=cfg.logger, resume=cfg.resume)
    options = task_options(cfg)
    env, eval_env = make_env(cfg.env, **options), make_env(cfg.env, num_envs=cfg.eval_envs, **options)
    env.set_seed(cfg.seed)
    eval_env.set_seed(cfg.seed + 1)
    if cfg.noise == "ou":  # the OU process restarts at every episode start, which InitTracker marks (is_init)
        env = TransformedEnv(env, InitTracker())
    offline = None
    if cfg.demos != "0":
        episodes, _ = prior_demos(cfg.demos, lambda: make_env(cfg.env, **options), cfg.out, seed=cfg.seed)
        transitions = episodes_to_transitions(episodes)
        if cfg.n_step > 0:
            transitions = add_nstep(transitions, cfg.n_step, cfg.gamma)
        offline = make_offline_buffer(transitions, batch_size=cfg.batch_size)
    obs_stats = observation_stats(eval_env, 1000) if cfg.obs_norm else None
    actor, policy, loss, updater = make_agent(cfg, env, obs_stats)
    online = make_online_buffer(cfg.total_env_steps)
    ratio = cfg.offline_ratio if offline is not None else 0.0
    sampler = SymmetricSampler(offline, online, batch_size=cfg.batch_size, offline_ratio=ratio)
    trainer = Trainer.from_config(cfg, env, policy, updater, sampler, online, run, eval_env=eval_env, eval_policy=actor,
                                  writer=NStepWriter(cfg.n_step, cfg.gamma) if cfg.n_step > 0 else None)
    state = run.load_checkpoint() if cfg.resume else None
    if state is not None:
        trainer.load_state_dict(state)
    final = trainer.train()
    summary = {
        "success_rate": final["success_rate"], "return_mean": final["return_mean"], "env_steps": trainer.env_steps,
        "wall_s": time.perf_counter() - t0, "demo_transitions": 0 if offline is None else len(offline),
        "eval_history": trainer.history,
    }
    paths = run.finish(summary)
    rate = "n/a" if final["success_rate"] is None else f"{final['success_rate']:.0%}"
    print(f"DDPG on {cfg.env}: final success rate {rate} after {trainer.env_steps} env steps ({summary['wall_s']:.0f} s)")
    print(f"run folder: {cfg.out}  plot: {paths['learning_curve']}")
    return summary


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
