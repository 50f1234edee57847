"""ADQN (Q-learning + ANN from demonstrations, Kinova Gen3 reaching among obstacles): DQN pre-trained
on demos, then TD + a large-margin loss on demo samples, demos kept and prioritised in replay.

    python recipes/adqn.py [--env zoo:kinova-reach] [--demos 50 | --demos PATH.hdf5]
        [--pretrain-steps 5000] [--keep-demos/--no-keep-demos] [--priority/--no-priority]
        [--bc] [--lambda-margin 1.0] [--margin 0.8] [--smoke] [--out DIR] [--seed N] [--resume]

The paper's comparisons, by flag (``benchmarks/adqn_learning.py`` runs them all):

====================  ===========================================================================
ADQN                  the defaults: pre-train on the demos, then demos + agent data in one
                      prioritised buffer, TD on all rows, margin on demo rows
DQN                   ``--demos 0``: no demos, no pre-training (same buffer, network, schedule)
ANN (BC)              ``--bc``: behaviour cloning on the demos (cross-entropy), nothing learnt online
pre-training only     ``--no-keep-demos``: pre-trained, then the demos are dropped online
no priority           ``--no-priority``: ADQN with uniform replay (α = 0, so every w_i = 1)
====================  ===========================================================================

The loss (DQfD, Hester et al. 2018): ``J = J_DQ + λ_1 J_n + λ J_E + λ_L2 J_L2`` (agents/dqn.py), double-DQN
targets, 10-step returns on demos and agent data (``--n-step``, replay/nstep.py), a hard target copy every ``--target-update-period`` critic steps. Priorities are
``|δ| + ε`` (``ε_d`` more on demos), written back after every critic step.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import torch

from robozoo.agents import ADQNLoss, DiscreteBCLoss, Updater, make_dqn_policy, make_qnet, pretrain
from robozoo.agents.trainer import Trainer
from robozoo.collectors import observation_stats, prior_demos
from robozoo.common import RunConfig, RunOutputs, apply_smoke, parse_config, seed_everything
from robozoo.envs import make_env
from robozoo.replay import episodes_to_transitions
from robozoo.replay.nstep import NStepWriter, add_nstep
from robozoo.replay.prioritized import make_prioritized_buffer


@dataclasses.dataclass(frozen=True)
class Config(RunConfig):
    """ADQN and its ablations; every choice is a flag."""

    env: str = "zoo:kinova-reach"
    """a discrete-action task spec (see robozoo.envs.make_env)"""
    demos: str = "50"
    """demonstrations: a number of scripted demos to generate (DIR/prior.hdf5), a path to an HDF5 file, or 0 (DQN)"""
    pretrain_steps: int = 5000
    """offline gradient steps on the demos alone before the first env step (0: none; ~10 s here). Measured greedy
    success after it (reward scale 0.01, 50 eval episodes, seed 0): 2,000 steps 24 %, 5,000 steps 52 %; BC: 64 %"""
    keep_demos: bool = True
    """keep the demos in the online replay buffer (False: the paper's "pre-training only")"""
    priority: bool = True
    """prioritised replay (Schaul et al. 2016) with DQfD's demo bonus; False samples uniformly"""
    bc: bool = False
    """the paper's ANN baseline: behaviour cloning on the demos instead of Q-learning"""
    lambda_margin: float = 1.0
    """λ, weight of the large-margin loss on demo rows (DQfD: 1.0; 0 turns it off)"""
    margin: float = 0.8
    """l(a_E, a) for a != a_E (DQfD: 0.8)"""
    lambda_l2: float = 1e-5
    """L2 regularisation of the Q-network (DQfD: 1e-5)"""
    n_step: int = 10
    """n of DQfD's n-step TD term J_n (DQfD: 10), on demos and agent data alike; 0: one-step TD only"""
    lambda_nstep: float = 1.0
    """λ_1, weight of the n-step term (DQfD: 1.0)"""
    reward_scale: float = 0.1
    """the TD target uses reward_scale * r (+100/-10/-1 becomes +10/-1/-0.1). The 0.8 margin is in Q units: at
    scale 1 it is noise next to Q ~ 60 and pre-training does not separate the demo action (0 % greedy success);
    at 0.01 it exceeds the whole return range and inflates Q past its bound of 1 (measured batch Q 1.3-2.2)"""
    double_dqn: bool = True
    """double-DQN target (online argmax, target evaluation)"""
    hidden: int = 128
    """width of the Q-network's two hidden layers (the paper: 2 x 128 ReLU)"""
    obs_norm: bool = True
    """standardise observations with the mean/std of 1,000 random-policy env steps (saved in the network)"""
    batch_size: int = 64
    """minibatch size"""
    gamma: float = 0.99
    """discount"""
    lr: float = 1e-3
    """Adam learning rate"""
    target_update_period: int = 500
    """critic steps between target updates (DQN's C)"""
    tau: float = 1.0
    """target update rate: 1 is DQN's hard copy every C steps; 0.005 with C = 1 is a soft Polyak target"""
    loss_function: str = "l2"
    """TD error loss: l2 (DQfD) or smooth_l1 (Huber, DQN's error clipping)"""
    alpha: float = 0.6
    """priority exponent (Schaul et al. 2016); --no-priority sets 0"""
    beta0: float = 0.4
    """initial importance-sampling exponent, annealed to 1 over the run"""
    demo_bonus: float = 1.0
    """ε_d, priority bonus of demo transitions (DQfD)"""
    buffer_size: int = 100_000
    """replay capacity (demos included; they are never evicted)"""
    eps_init: float | None = None
    """initial ε of ε-greedy exploration; None: 1.0 without pre-training, 0.1 after it (the pre-trained greedy
    policy already reaches the target; full randomness would throw that away)"""
    eps_end: float = 0.05
    """final ε"""
    eps_steps: int = 10_000
    """env steps over which ε falls linearly"""
    total_env_steps: int = 20_000
    """online env steps"""
    warmup_steps: int | None = None
    """uniformly random actions before the first update; None: 1,000 without pre-training, 0 after it"""
    eval_every: int = 1000
    """env steps between evaluations"""
    eval_episodes: int = 20
    """episodes per evaluation (greedy policy)"""
    eval_envs: int = 10
    """evaluation envs stepped together"""
    checkpoint_every: int = 5000
    """env steps between checkpoints"""
    log_every: int = 1000
    """env steps between train/ and loss/ metrics"""
    torch_threads: int = 1
    """intra-op threads (1 is fastest for a 2 x 128 network)"""
    out: str = "runs/adqn"


#: What --smoke changes (fields left at their defaults): a budget of seconds (tests/test_adqn_recipe.py).
SMOKE = dict(total_env_steps=1500, demos="20", pretrain_steps=3000, eval_every=500, eval_episodes=10, log_every=250,
             eps_steps=1000, checkpoint_every=1000)


def make_agent(cfg: Config, env, obs_stats=None):
    """Q-network, the ε-greedy policy, the ADQN (or BC) loss and the shared Updater."""
    obs_dim, n_actions = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    qnet = make_qnet(obs_dim, n_actions, hidden=(cfg.hidden, cfg.hidden), obs_stats=obs_stats)
    pretrained = cfg.pretrain_steps > 0 and cfg.demos != "0"
    eps_init = cfg.eps_init if cfg.eps_init is not None else (0.1 if pretrained else 1.0)
    policy = make_dqn_policy(qnet, env.action_spec, eps_init=eps_init, eps_end=min(cfg.eps_end, eps_init),
                             annealing_num_steps=cfg.eps_steps)
    if cfg.bc:
        loss = DiscreteBCLoss(qnet)
    else:
        loss = ADQNLoss(qnet, gamma=cfg.gamma, double_dqn=cfg.double_dqn, lambda_margin=cfg.lambda_margin,
                        margin=cfg.margin, lambda_l2=cfg.lambda_l2, reward_scale=cfg.reward_scale,
                        lambda_nstep=cfg.lambda_nstep if cfg.n_step > 0 else 0.0,
                        loss_function=cfg.loss_function)
    # θ' ← (1 − τ) θ' + τ θ every C critic steps (τ = 1: DQN's hard copy)
    updater = Updater(loss, utd_ratio=1, tau=cfg.tau, target_update_period=cfg.target_update_period, lr=cfg.lr)
    return policy, loss, updater


def make_buffer(cfg: Config, demos):
    """One replay buffer: the demos (if any) in kept slots, agent data FIFO, prioritised or uniform."""
    return make_prioritized_buffer(cfg.buffer_size, demos, alpha=cfg.alpha if cfg.priority else 0.0, beta0=cfg.beta0,
                                   beta_steps=cfg.total_env_steps + cfg.pretrain_steps, demo_bonus=cfg.demo_bonus,
                                   batch_size=cfg.batch_size)


def priority_hook(buffer):
    """Write ``|δ|`` back after every critic step (DQfD adds ε_a, and ε_d on demos, in the sampler)."""
    def update(batch, out):
        buffer.update_priority(batch.get("index"), out.get("td_error"))
    return update


def main(cfg: Config) -> dict:
    """Pre-train, then train online; returns the summary (also in ``DIR/summary.json``)."""
    cfg = apply_smoke(cfg, SMOKE)  # the smoke budget, except where a flag was given explicitly
    if cfg.bc and cfg.demos == "0":
        raise ValueError("--bc (behaviour cloning) needs demonstrations: give --demos N or --demos PATH")
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    t0 = time.perf_counter()
    run = RunOutputs(cfg.out, cfg, total_env_steps=cfg.total_env_steps, logger=cfg.logger, resume=cfg.resume)
    env, eval_env = make_env(cfg.env), make_env(cfg.env, num_envs=cfg.eval_envs)
    env.set_seed(cfg.seed)
    eval_env.set_seed(cfg.seed + 1)
    demos = None
    if cfg.demos != "0":
        episodes, _ = prior_demos(cfg.demos, lambda: make_env(cfg.env), cfg.out, seed=cfg.seed)
        demos = episodes_to_transitions(episodes)
        if cfg.n_step > 0:
            demos = add_nstep(demos, cfg.n_step, cfg.gamma)
    obs_stats = observation_stats(eval_env, 1000) if cfg.obs_norm else None
    policy, loss, updater = make_agent(cfg, env, obs_stats)
    demo_buffer = make_buffer(cfg, demos) if demos is not None else None
    # ADQN keeps the demos in its one buffer; pre-training only and DQN start online without them;
    # BC trains on the demo buffer throughout and its online data goes unused
    online = demo_buffer if (demo_buffer is not None and cfg.keep_demos and not cfg.bc) else make_buffer(cfg, None)
    sampler = demo_buffer if cfg.bc else online
    state = run.load_checkpoint() if cfg.resume else None
    pretrained, pretraining = {}, demo_buffer is not None and cfg.pretrain_steps > 0
    if pretraining and state is None:  # a resumed run was pre-trained before its first checkpoint
        if not cfg.bc and cfg.priority:
            updater.on_critic_step = priority_hook(demo_buffer)
        pretrained = {k: float(v) for k, v in pretrain(updater, demo_buffer.sample, cfg.pretrain_steps).items()}
        run.log({f"train/pretrain_{k.split('/')[-1]}": v for k, v in pretrained.items()}, 0)
    updater.on_critic_step = priority_hook(sampler) if (cfg.priority and not cfg.bc) else None
    warmup = cfg.warmup_steps if cfg.warmup_steps is not None else (0 if pretraining else 1000)
    trainer = Trainer.from_config(cfg, env, policy, updater, sampler.sample, online, run, warmup_steps=warmup,
                                  eval_env=eval_env, writer=NStepWriter(cfg.n_step, cfg.gamma) if cfg.n_step > 0 else None)
    if state is not None:
        trainer.load_state_dict(state)
    final = trainer.train()
    summary = {
        "success_rate": final["success_rate"], "return_mean": final["return_mean"], "env_steps": trainer.env_steps,
        "wall_s": time.perf_counter() - t0, "demo_transitions": 0 if demos is None else demos.batch_size[0],
        "pretrain": pretrained, "eval_history": trainer.history,
    }
    paths = run.finish(summary)
    print(f"ADQN on {cfg.env}: final success rate {final['success_rate']:.0%} after {trainer.env_steps} env steps "
          f"({summary['wall_s']:.0f} s)")
    print(f"run folder: {cfg.out}  plot: {paths['learning_curve']}")
    return summary


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
