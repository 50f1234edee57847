"""DDPG (Lillicrap et al. 2015), with and without demonstrations (Nair et al. 2018).

    python recipes/ddpg.py [--env zoo:kinova-reach] [--demos 0 | 50 | PATH.hdf5] [--lambda-bc 0] [--smoke]

The comparisons, by flag (``benchmarks/ddpg_learning.py`` runs them):

================  =========================================================================
DDPG              the defaults: no demos
DDPG + demos      ``--demos 50``: every batch is 50/50 demo/agent data (symmetric sampling)
DDPG + BC         ``--demos 50 --lambda-bc 1``: the same batches plus Nair et al.'s
                  Q-filtered behaviour-cloning term on the demo rows
Nair et al.'s     ``--lambda-bc 10 --her 0.8 --target-range auto --gamma 0.95`` (HER, the clipped
pieces            target; ``--demo-resets P``: demo-state starts); with ``--num-qs 2`` (TD3's
                  clipped double-Q) 81 % on Kinova at 50k steps: docs/RESULTS.md, issue 18
================  =========================================================================

The agent: deterministic tanh actor and critic, Polyak-averaged targets, Gaussian or Ornstein–Uhlenbeck
exploration, one critic and one actor step per env step. ``--env-options``: on the default env ``actions=continuous``.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from typing import Literal

from torchrl.envs import InitTracker, TransformedEnv

from robozoo.agents import DDPGLoss, EnsembleCritic, make_ddpg_actor, make_ddpg_exploration
from robozoo.common import apply_smoke, parse_config, parse_env_options
from robozoo.envs import DemoStateResets, make_env
from robozoo.envs.kinova import ACHIEVED, GOAL, REWARD_STEP, REWARD_SUCCESS, hindsight_reward
from robozoo.replay import HindsightRelabel, make_offline_buffer
from robozoo.replay.mixing import SymmetricSampler, make_online_buffer
from robozoo.trainers import OffPolicyConfig, OffPolicyRun, Updater


@dataclasses.dataclass(frozen=True)
class Config(OffPolicyConfig):
    """DDPG and its demo variants; every choice is a flag."""

    env: str = "zoo:kinova-reach"
    """a continuous-action task spec (see robozoo.envs.make_env)"""
    env_options: str | None = None
    """env options as key=value pairs, e.g. 'max_steps=200,frame_skip=4'; None: 'actions=continuous' on the
    default env, none on any other"""
    demos: str = "0"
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
    num_qs: int = 1
    """critic ensemble size; 2 gives TD3's clipped double-Q target min(Q'_1, Q'_2) (Fujimoto et al. 2018)"""
    reward_scale: float | None = None
    """the TD target uses reward_scale * r; None: 0.01 on the default env (its +100/-10/-1 rewards), 1 otherwise"""
    n_step: int = 0
    """n > 0: bootstrap from n-step windows (D4PG's target) on demos and agent data alike; 0: one-step (DDPG)"""
    target_range: str | None = None
    """clip the TD target to 'lo,hi' (scaled units; HER's, Nair et al.'s clip); 'auto': the default env's [-1, 1]"""
    demo_resets: float = 0.0
    """share of training episodes started from a demo state (Nair et al.'s resets; needs --demos); 0: off"""
    her: float = 0.0
    """share of agent rows relabelled with future achieved goals (HER, as Nair et al.); default env only; 0: off"""
    tau: float = 0.005
    """Polyak rate of the target actor and critic"""
    out: str = "runs/ddpg"


#: What --smoke changes (fields left at their defaults): a budget of seconds (tests/test_recipes.py).
SMOKE = dict(total_env_steps=1200, warmup_steps=200, hidden=64, batch_size=64, eval_every=400, eval_episodes=10,
             log_every=200, checkpoint_every=600)


def task_options(cfg: Config) -> dict:
    """``--env-options``, with the default env's ``actions=continuous`` when none are given."""
    if cfg.env_options is None:
        return {"actions": "continuous"} if cfg.env == Config.env else {}
    return parse_env_options(cfg.env_options)


def target_range(cfg: Config, c: float) -> tuple[float, float] | None:
    """``--target-range`` as numbers: 'auto' is zoo:kinova-reach's [c r_step / (1 − γ), c r_success] = [−1, 1]."""
    if cfg.target_range is None:
        return None
    if cfg.target_range == "auto" and cfg.env == Config.env:
        return c * REWARD_STEP / (1 - cfg.gamma), c * REWARD_SUCCESS
    try:
        lo, hi = (float(x) for x in cfg.target_range.split(","))
    except ValueError:
        raise ValueError(f"--target-range must be 'lo,hi' or 'auto' (on {Config.env}), got {cfg.target_range!r}") from None
    return lo, hi


def nair_extras(cfg: Config, run: OffPolicyRun, online, options: dict) -> HindsightRelabel | None:
    """``--demo-resets`` (wraps the training env) and ``--her`` (returns the relabeller of the agent's rows)."""
    if cfg.demo_resets > 0:  # evaluation keeps the task's own starts
        run.env = TransformedEnv(run.env, DemoStateResets(run.demo_states, cfg.demo_resets, seed=cfg.seed))
    if cfg.her == 0:
        return None
    if cfg.env != Config.env or cfg.n_step or cfg.collector != "local":  # one env's steps in order, one-step targets
        raise ValueError(f"--her needs {Config.env} (its target is in the observation), --n-step 0 and --collector "
                         f"local; got {cfg.env}, --n-step {cfg.n_step}, --collector {cfg.collector}")
    reward = functools.partial(hindsight_reward, tolerance=float(options.get("tolerance", 0.02)))
    return HindsightRelabel(online, reward, GOAL, ACHIEVED, ratio=cfg.her)


def make_agent(cfg: Config, env, obs_stats=None):
    """Actor, exploration policy, critic, the DDPG(+BC) loss and the shared Updater."""
    obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    actor = make_ddpg_actor(obs_dim, env.action_spec, hidden=(cfg.hidden, cfg.hidden), obs_stats=obs_stats)
    policy = make_ddpg_exploration(actor, env.action_spec, noise=cfg.noise, sigma=cfg.sigma)
    critic = EnsembleCritic(obs_dim, act_dim, num_qs=cfg.num_qs, hidden=cfg.hidden, depth=2, layernorm=cfg.layernorm,
                            obs_stats=obs_stats)
    reward_scale = cfg.reward_scale if cfg.reward_scale is not None else (0.01 if cfg.env == Config.env else 1.0)
    loss = DDPGLoss(actor, critic, gamma=cfg.gamma, lambda_bc=cfg.lambda_bc, q_filter=cfg.q_filter,
                    reward_scale=reward_scale, nstep=cfg.n_step > 0, target_range=target_range(cfg, reward_scale))
    return actor, policy, loss, Updater(loss, utd_ratio=1, tau=cfg.tau, lr=cfg.lr, compile=cfg.compile, device=cfg.device)


def main(cfg: Config) -> dict:
    """Train; returns the summary (also in ``DIR/summary.json``)."""
    cfg = apply_smoke(cfg, SMOKE)  # the smoke budget, except where a flag was given explicitly
    if cfg.lambda_bc > 0 and cfg.demos == "0":
        raise ValueError("--lambda-bc > 0 clones demonstrations: give --demos N or --demos PATH as well")
    options = task_options(cfg)
    run = OffPolicyRun(cfg, lambda **extra: make_env(cfg.env, **options, **extra), n_step=cfg.n_step)
    if cfg.noise == "ou":  # the OU process restarts at every episode start, which InitTracker marks (is_init)
        run.env = TransformedEnv(run.env, InitTracker())
    offline = make_offline_buffer(run.demos, batch_size=cfg.batch_size, device=run.device) if run.demos is not None else None
    actor, policy, loss, updater = make_agent(cfg, run.env, run.obs_stats)
    online = make_online_buffer(cfg.total_env_steps, device=run.device)
    relabel = nair_extras(cfg, run, online, options)
    sampler = SymmetricSampler(offline, online, batch_size=cfg.batch_size, online_relabel=relabel,
                               offline_ratio=cfg.offline_ratio if offline is not None else 0.0)
    return run.train("DDPG", policy, updater, sampler, online, eval_policy=actor)


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
