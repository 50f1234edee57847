"""ADQN (Q-learning + ANN from demonstrations, Kinova Gen3 reaching among obstacles): DQN pre-trained
on demos, then TD + a large-margin loss on demo samples, demos kept and prioritised in replay.

    python recipes/adqn.py [--env zoo:kinova-reach] [--demos 50 | --demos PATH.hdf5] [--pretrain-steps 5000]
        [--keep-demos/--no-keep-demos] [--priority/--no-priority] [--bc] [--lambda-margin 1.0] [--margin 0.8]
        [--margin-over batch|demos] [--demo-share 0.25] [--smoke] [--out DIR] [--seed N] [--resume]

The paper's comparisons, by flag (``benchmarks/adqn_learning.py`` runs them all):

====================  ===========================================================================
ADQN                  the defaults: pre-train on the demos, then one prioritised buffer of demos + agent data
DQN                   ``--demos 0``: no demos, no pre-training (same buffer, network, schedule)
ANN (BC)              ``--bc``: behaviour cloning on the demos (cross-entropy), nothing learnt online
pre-training only     ``--no-keep-demos``: pre-trained, then the demos are dropped online
no priority           ``--no-priority``: ADQN with uniform replay (α = 0, so every w_i = 1)
====================  ===========================================================================

The loss is DQfD's (Hester et al. 2018; agents/dqn.py); priorities are written back after every critic step.
"""

from __future__ import annotations

import dataclasses
import sys

from robozoo.agents import ADQNLoss, DiscreteBCLoss, make_dqn_policy, make_qnet
from robozoo.common import apply_smoke, parse_config
from robozoo.envs import make_env
from robozoo.replay.prioritized import make_prioritized_buffer
from robozoo.trainers import OffPolicyConfig, OffPolicyRun, Updater, pretrain


@dataclasses.dataclass(frozen=True)
class Config(OffPolicyConfig):
    """ADQN and its ablations; every choice is a flag."""

    env: str = "zoo:kinova-reach"
    """a discrete-action task spec (see robozoo.envs.make_env)"""
    demos: str = "50"
    """demonstrations: a number of scripted demos to generate (DIR/prior.hdf5), a path to an HDF5 file, or 0 (DQN)"""
    pretrain_steps: int = 5000
    """offline gradient steps on the demos alone before the first env step (0: none)"""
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
    margin_over: str = "batch"
    """average the margin loss over the whole batch, "batch" (DQfD: weight λ x demo share), or its demo rows, "demos" """
    lambda_l2: float = 1e-5
    """L2 regularisation of the Q-network (DQfD: 1e-5)"""
    n_step: int = 10
    """n of DQfD's n-step TD term J_n (DQfD: 10), on demos and agent data alike; 0: one-step TD only"""
    lambda_nstep: float = 1.0
    """λ_1, weight of the n-step term (DQfD: 1.0)"""
    reward_scale: float = 0.1
    """the TD target uses reward_scale * r (the 0.8 margin is in Q units; why 0.1: docs/ARCHITECTURE.md, "ADQN")"""
    double_dqn: bool = True
    """double-DQN target (online argmax, target evaluation)"""
    hidden: int = 128
    """width of the Q-network's two hidden layers (the paper: 2 x 128 ReLU)"""
    batch_size: int = 64
    lr: float = 1e-3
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
    demo_share: float | None = None
    """None: demos drawn in proportion to their priority mass (DQfD); ρ: a fixed share ρ of every batch, by priority"""
    buffer_size: int = 100_000
    """replay capacity (demos included; they are never evicted)"""
    eps_init: float | None = None
    """initial ε of ε-greedy exploration; None: 1.0 without pre-training, 0.1 after it (keeps the pre-trained policy)"""
    eps_end: float = 0.05
    """final ε"""
    eps_steps: int = 10_000
    """env steps over which ε falls linearly"""
    warmup_steps: int | None = None
    """uniformly random actions before the first update; None: 1,000 without pre-training, 0 after it"""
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
    loss = DiscreteBCLoss(qnet) if cfg.bc else ADQNLoss(
        qnet, gamma=cfg.gamma, double_dqn=cfg.double_dqn, lambda_margin=cfg.lambda_margin, margin=cfg.margin,
        lambda_l2=cfg.lambda_l2, reward_scale=cfg.reward_scale, lambda_nstep=cfg.lambda_nstep if cfg.n_step > 0 else 0.0,
        loss_function=cfg.loss_function, margin_over=cfg.margin_over)
    updater = Updater(loss, utd_ratio=1, tau=cfg.tau, target_update_period=cfg.target_update_period, lr=cfg.lr,
                      compile=cfg.compile, device=cfg.device)  # θ' ← (1 − τ) θ' + τ θ every C steps (τ = 1: DQN)
    return policy, loss, updater


def make_buffers(cfg: Config, demos):
    """``(demo buffer or None, online buffer, sampled buffer)``, prioritised or uniform, demos in kept slots: ADQN keeps
    them in its one buffer, pre-training only and DQN start online without; BC samples the demo buffer throughout."""
    def buffer(data):
        return make_prioritized_buffer(cfg.buffer_size, data, alpha=cfg.alpha if cfg.priority else 0.0, beta0=cfg.beta0,
                                       beta_steps=cfg.total_env_steps + cfg.pretrain_steps, demo_bonus=cfg.demo_bonus,
                                       batch_size=cfg.batch_size, demo_share=cfg.demo_share, device=cfg.device)
    demo_buffer = buffer(demos) if demos is not None else None
    online = demo_buffer if (demo_buffer is not None and cfg.keep_demos and not cfg.bc) else buffer(None)
    return demo_buffer, online, (demo_buffer if cfg.bc else online)


def main(cfg: Config) -> dict:
    """Pre-train, then train online; returns the summary (also in ``DIR/summary.json``)."""
    cfg = apply_smoke(cfg, SMOKE)  # the smoke budget, except where a flag was given explicitly
    if cfg.bc and cfg.demos == "0":
        raise ValueError("--bc (behaviour cloning) needs demonstrations: give --demos N or --demos PATH")
    run = OffPolicyRun(cfg, lambda **options: make_env(cfg.env, **options), n_step=cfg.n_step)
    policy, loss, updater = make_agent(cfg, run.env, run.obs_stats)
    demo_buffer, online, sampled = make_buffers(cfg, run.demos)
    prioritised, pretraining = cfg.priority and not cfg.bc, demo_buffer is not None and cfg.pretrain_steps > 0
    pretrained = {}
    if pretraining and run.state is None:  # a resumed run was pre-trained before its first checkpoint
        pretrained = {k: float(v) for k, v in pretrain(updater, demo_buffer.sample, cfg.pretrain_steps, on_critic_step=(
            demo_buffer.on_critic_step if prioritised else None)).items()}
        run.run.log({f"train/pretrain_{k.split('/')[-1]}": v for k, v in pretrained.items()}, 0)
    updater.on_critic_step = sampled.on_critic_step if prioritised else None
    warmup = cfg.warmup_steps if cfg.warmup_steps is not None else (0 if pretraining else 1000)
    return run.train("ADQN", policy, updater, sampled.sample, online, warmup_steps=warmup, summary={"pretrain": pretrained})


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
