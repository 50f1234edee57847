"""RLPD (Ball, Smith, Kostrikov, Levine, ICML 2023): SAC + LayerNorm critic ensemble +
symmetric 50/50 offline/online batches + a high update-to-data ratio.

    python recipes/rlpd.py [--env zoo:reach-2dof] [--demos 100 | --demos PATH.hdf5]
        [--offline-ratio 0.5] [--seeded-buffer] [--ensemble 10] [--subset 2] [--utd 10]
        [--layernorm/--no-layernorm] [--backup-entropy/--no-backup-entropy] [--depth 2]
        [--smoke] [--out DIR] [--seed N] [--resume]

Presets by flag: ``--offline-ratio 0`` is SAC from scratch (with ``--ensemble 2 --subset 2
--utd 1`` it is the SAC of Haarnoja et al.), ``--seeded-buffer`` is SACfD (the prior data
copied into the online buffer, sampled uniformly), ``--no-layernorm`` the paper's ablation.

The defaults are the default task (sparse ``zoo:reach-2dof``, 2 cm, 25-step episodes, 100
scripted demos, 4,000 env steps, ``make demo``). Four settings differ from the paper's
reference code, each because of a measurement on this 2-core machine (docs/ARCHITECTURE.md,
"RLPD's default task"): ``--utd 10``, ``--init-temperature 0.1``, ``--reward-bias -1`` and
``--obs-norm``. ``--utd 20 --init-temperature 1 --reward-bias 0 --no-obs-norm`` restores them.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import torch

from robozoo.agents import EnsembleCritic, RLPDLoss, Updater, make_actor, tune_malloc
from robozoo.agents.trainer import Trainer
from robozoo.collectors import observation_stats, prior_demos
from robozoo.common import RunConfig, RunOutputs, apply_smoke, parse_config, seed_everything
from robozoo.envs import make_env
from robozoo.replay import make_offline_buffer
from robozoo.replay.mixing import SymmetricSampler, make_online_buffer, seed_online_buffer


@dataclasses.dataclass(frozen=True)
class Config(RunConfig):
    """RLPD; every choice of the paper is a flag."""

    env: str = "zoo:reach-2dof"
    """task spec (see robozoo.envs.make_env)"""
    sparse: bool = True
    """sparse reward (1 on success), as in the paper's prior-data tasks"""
    max_steps: int | None = None
    """episode length (the env's max_steps option); None: 25 on the default task (2.5x the expert's ~10 steps),
    the env's own default on any other"""
    tolerance: float | None = None
    """success radius in m (the zoo arms' tolerance option); None: 0.02 on the default task, the env's own default
    (1 cm for the zoo arms) on any other"""
    demos: str = "100"
    """prior data: a number of scripted demos to generate (written to DIR/prior.hdf5), or a path to an HDF5 file"""
    offline_ratio: float = 0.5
    """fraction r of each batch drawn from the prior data (0 = SAC without prior data)"""
    seeded_buffer: bool = False
    """SACfD: copy the prior data into the online buffer and sample uniformly (overrides --offline-ratio)"""
    ensemble: int = 10
    """E, number of critics"""
    subset: int = 2
    """Z, size of the random critic subset the target minimises over"""
    utd: int = 10
    """G, critic steps per env step (update-to-data ratio; the paper's 20 halves env steps per minute here)"""
    layernorm: bool = True
    """LayerNorm after every hidden layer of the critics"""
    backup_entropy: bool = False
    """subtract alpha * log pi in the TD target; off for sparse-reward tasks, as the reference code runs antmaze and
    Adroit-binary (with it on, the entropy bonus per step outweighs a sparse success that ends the episode)"""
    depth: int = 2
    """hidden layers of each critic"""
    obs_norm: bool = True
    """standardise observations in actor and critics with the mean/std of 1,000 random-policy env steps"""
    hidden: int = 256
    """width of the actor's and critics' hidden layers"""
    batch_size: int = 256
    """minibatch size B"""
    gamma: float = 0.99
    """discount"""
    tau: float = 0.005
    """Polyak rate of the target critics"""
    lr: float = 3e-4
    """Adam learning rate of actor, critics and temperature"""
    init_temperature: float = 0.1
    """initial SAC temperature alpha (the reference code uses 1.0 for 1M-step runs; at one Adam step per env step
    log alpha moves ~3e-4 per step, so from 1.0 the actor stays near-uniform for a 4k-step budget)"""
    reward_scale: float = 1.0
    """the TD target uses reward_scale * r + reward_bias (on offline and online data alike)"""
    reward_bias: float = -1.0
    """see reward_scale; -1 turns a sparse 0/1 reward into -1 per step until success (0 for raw rewards)"""
    total_env_steps: int = 4000
    """online env steps"""
    warmup_steps: int = 100
    """uniformly random actions before the first update"""
    eval_every: int = 250
    """env steps between evaluations"""
    eval_episodes: int = 20
    """episodes per evaluation"""
    eval_envs: int = 10
    """evaluation envs stepped together (natively batched for the zoo arms, a SerialEnv otherwise)"""
    checkpoint_every: int = 1000
    """env steps between checkpoints"""
    log_every: int = 250
    """env steps between train/ and loss/ metrics"""
    torch_threads: int = 2
    """intra-op threads; 1 is faster for small networks and on a loaded machine"""
    out: str = "runs/rlpd"


#: What --smoke changes (fields left at their defaults): a budget of seconds (tests/test_rlpd_recipe.py).
#: A flag given with its default value cannot be told apart from one left unset, so it is overridden too.
SMOKE = dict(total_env_steps=1000, utd=4, ensemble=4, hidden=64, batch_size=64, eval_every=250, eval_episodes=20,
             warmup_steps=50, demos="50", log_every=50, torch_threads=1)


#: The default task's options (``--env`` left at its default): why these, in docs/ARCHITECTURE.md.
DEFAULT_TASK = dict(max_steps=25, tolerance=0.02)


def make_task(cfg: Config, **options):
    """The task env with the config's reward, episode-length and tolerance options."""
    for name, default in DEFAULT_TASK.items():
        value = getattr(cfg, name)
        value = default if value is None and cfg.env == Config.env else value
        if value is not None:
            options[name] = value
    return make_env(cfg.env, sparse=cfg.sparse, **options)


def make_prior(cfg: Config, env, out: Path):
    """The offline buffer: generated scripted demos (``--demos N``) or an HDF5 file (``--demos PATH``)."""
    episodes, path = prior_demos(cfg.demos, lambda: make_task(cfg), out, seed=cfg.seed)
    return make_offline_buffer(episodes, batch_size=cfg.batch_size), path


def make_agent(cfg: Config, env, obs_stats=None):
    """Actor, E-critic ensemble, RLPD loss and the UTD updater (``obs_stats``: optional ``(loc, scale)``)."""
    obs_dim = env.observation_spec["observation"].shape[-1]
    actor = make_actor(obs_dim, env.action_spec, hidden=(cfg.hidden, cfg.hidden), obs_stats=obs_stats)
    critic = EnsembleCritic(obs_dim, env.action_spec.shape[-1], num_qs=cfg.ensemble, hidden=cfg.hidden,
                            depth=cfg.depth, layernorm=cfg.layernorm, obs_stats=obs_stats)
    loss = RLPDLoss(actor, critic, num_min_qs=cfg.subset, gamma=cfg.gamma, backup_entropy=cfg.backup_entropy,
                    alpha_init=cfg.init_temperature, reward_scale=cfg.reward_scale, reward_bias=cfg.reward_bias)
    return actor, loss, Updater(loss, utd_ratio=cfg.utd, tau=cfg.tau, lr=cfg.lr)


def make_sampler(cfg: Config, offline, online):
    """RLPD's symmetric sampler, or SACfD's seeded buffer."""
    if cfg.seeded_buffer:
        seed_online_buffer(online, offline)
        return SymmetricSampler(None, online, batch_size=cfg.batch_size, offline_ratio=0.0)
    return SymmetricSampler(offline if cfg.offline_ratio > 0 else None, online, batch_size=cfg.batch_size,
                            offline_ratio=cfg.offline_ratio)


def main(cfg: Config) -> dict:
    """Train; returns the summary (also in ``DIR/summary.json``)."""
    cfg = apply_smoke(cfg, SMOKE)  # the smoke budget, except where a flag was given explicitly
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    tune_malloc()
    t0 = time.perf_counter()
    run = RunOutputs(cfg.out, cfg, total_env_steps=cfg.total_env_steps, logger=cfg.logger, resume=cfg.resume)
    env, eval_env = make_task(cfg), make_task(cfg, num_envs=cfg.eval_envs)
    env.set_seed(cfg.seed)
    eval_env.set_seed(cfg.seed + 1)
    offline, prior_path = make_prior(cfg, env, Path(cfg.out))
    obs_stats = observation_stats(eval_env, 1000) if cfg.obs_norm else None  # eval_env: leaves env's RNG alone
    actor, loss, updater = make_agent(cfg, env, obs_stats)
    online = make_online_buffer(cfg.total_env_steps + len(offline))
    sampler = make_sampler(cfg, offline, online)
    trainer = Trainer.from_config(cfg, env, actor, updater, sampler, online, run, eval_env=eval_env)
    state = run.load_checkpoint() if cfg.resume else None
    if state is not None:
        trainer.load_state_dict(state)
    final = trainer.train()
    summary = {
        "success_rate": final["success_rate"], "return_mean": final["return_mean"], "env_steps": trainer.env_steps,
        "wall_s": time.perf_counter() - t0, "prior_data": str(prior_path), "prior_transitions": len(offline),
        "eval_history": trainer.history,
    }
    paths = run.finish(summary)
    print(f"RLPD on {cfg.env}: final success rate {final['success_rate']:.0%} after {trainer.env_steps} env steps "
          f"({summary['wall_s']:.0f} s)")
    print(f"run folder: {cfg.out}  plot: {paths['learning_curve']}")
    return summary


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
