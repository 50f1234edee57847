"""RLPD (Ball, Smith, Kostrikov, Levine, ICML 2023): SAC + LayerNorm critic ensemble +
symmetric 50/50 offline/online batches + a high update-to-data ratio.

    python recipes/rlpd.py [--env zoo:reach-2dof] [--demos 100 | --demos PATH.hdf5]
        [--offline-ratio 0.5] [--seeded-buffer] [--num-qs 10] [--num-min-qs 2] [--utd-ratio 5]
        [--layernorm/--no-layernorm] [--backup-entropy/--no-backup-entropy] [--depth 2]
        [--smoke] [--out DIR] [--seed N] [--resume]

Presets by flag: ``--offline-ratio 0`` is SAC from scratch (with ``--num-qs 2 --num-min-qs 2
--utd-ratio 1`` it is the SAC of Haarnoja et al.), ``--seeded-buffer`` is SACfD (the demos
copied into the online buffer, sampled uniformly), ``--no-layernorm`` the paper's ablation.
The defaults are the default task (``make demo``); where they differ from the paper's
reference code, and why: docs/ARCHITECTURE.md ("RLPD's default task").
"""

from __future__ import annotations

import dataclasses
import sys

from robozoo.agents import EnsembleCritic, RLPDLoss, make_actor
from robozoo.common import apply_smoke, parse_config
from robozoo.envs import make_env
from robozoo.replay import make_offline_buffer
from robozoo.replay.mixing import SymmetricSampler, make_online_buffer, seed_online_buffer
from robozoo.trainers import OffPolicyConfig, OffPolicyRun, Updater


@dataclasses.dataclass(frozen=True)
class Config(OffPolicyConfig):
    """RLPD; every choice of the paper is a flag."""

    env: str = "zoo:reach-2dof"
    sparse: bool = True
    """sparse reward (1 on success), as in the paper's prior-data tasks"""
    max_steps: int | None = None
    """episode length (the env's max_steps option); None: 25 on the default task, the env's own default on any other"""
    tolerance: float | None = None
    """success radius in m (the zoo arms' tolerance option); None: 0.02 on the default task, the env's own default
    (1 cm for the zoo arms) on any other"""
    demos: str = "100"
    """prior data: a number of scripted demos to generate (written to DIR/prior.hdf5), or a path to an HDF5 file"""
    offline_ratio: float = 0.5
    """fraction r of each batch drawn from the prior data (0 = SAC without prior data)"""
    seeded_buffer: bool = False
    """SACfD: copy the prior data into the online buffer and sample uniformly (overrides --offline-ratio)"""
    num_qs: int = 10
    """E, number of critics"""
    num_min_qs: int = 2
    """Z, size of the random critic subset the target minimises over"""
    utd_ratio: int = 5
    """G, critic steps per env step (the update-to-data ratio)"""
    layernorm: bool = True
    """LayerNorm after every hidden layer of the critics"""
    backup_entropy: bool = False
    """subtract alpha * log pi in the TD target (off for sparse-reward tasks, as the reference code runs them)"""
    depth: int = 2
    """hidden layers of each critic"""
    hidden: int = 256
    """width of the actor's and critics' hidden layers"""
    tau: float = 0.005
    """Polyak rate of the target critics"""
    init_temperature: float = 0.1
    """initial SAC temperature alpha (the reference code: 1.0)"""
    target_entropy: float | None = None
    """the temperature's entropy target H; None: -|A|/2 (the reference code; SAC's heuristic is -|A|)"""
    reward_scale: float = 1.0
    """the TD target uses reward_scale * r + reward_bias (on offline and online data alike)"""
    reward_bias: float | None = None
    """see reward_scale; default -1 with --sparse (a 0/1 reward becomes -1 per step until success), 0 otherwise"""
    total_env_steps: int = 4000
    warmup_steps: int = 100
    eval_every: int = 250
    final_eval_episodes: int | None = 100
    checkpoint_every: int = 1000
    log_every: int = 250
    torch_threads: int = 2
    compile: bool = True
    out: str = "runs/rlpd"


#: What --smoke changes (fields left at their defaults): a budget of seconds, eager (compiling costs more than it saves).
#: A flag given with its default value cannot be told apart from one left unset, so it is overridden too.
SMOKE = dict(total_env_steps=1000, utd_ratio=4, num_qs=4, hidden=64, batch_size=64, eval_every=250, eval_episodes=20,
             final_eval_episodes=20, warmup_steps=50, demos="50", log_every=50, torch_threads=1, compile=False)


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


def make_agent(cfg: Config, env, obs_stats=None):
    """Actor, E-critic ensemble, RLPD loss and the UTD updater (``obs_stats``: optional ``(loc, scale)``)."""
    obs_dim = env.observation_spec["observation"].shape[-1]
    actor = make_actor(obs_dim, env.action_spec, hidden=(cfg.hidden, cfg.hidden), obs_stats=obs_stats)
    critic = EnsembleCritic(obs_dim, env.action_spec.shape[-1], num_qs=cfg.num_qs, hidden=cfg.hidden,
                            depth=cfg.depth, layernorm=cfg.layernorm, obs_stats=obs_stats)
    loss = RLPDLoss(actor, critic, num_min_qs=cfg.num_min_qs, gamma=cfg.gamma, backup_entropy=cfg.backup_entropy,
                    alpha_init=cfg.init_temperature, reward_scale=cfg.reward_scale, target_entropy=cfg.target_entropy,
                    reward_bias=(-1.0 if cfg.sparse else 0.0) if cfg.reward_bias is None else cfg.reward_bias)
    return actor, loss, Updater(loss, utd_ratio=cfg.utd_ratio, tau=cfg.tau, lr=cfg.lr, compile=cfg.compile, device=cfg.device)


def make_sampler(cfg: Config, offline, online):
    """RLPD's symmetric sampler, or SACfD's seeded buffer."""
    if cfg.seeded_buffer:
        seed_online_buffer(online, offline)
        return SymmetricSampler(None, online, batch_size=cfg.batch_size, offline_ratio=0.0)
    ratio = cfg.offline_ratio if offline is not None else 0.0  # --demos 0: no prior data, every row online
    return SymmetricSampler(offline if ratio > 0 else None, online, batch_size=cfg.batch_size, offline_ratio=ratio)


def main(cfg: Config) -> dict:
    """Train; returns the summary (also in ``DIR/summary.json``)."""
    cfg = apply_smoke(cfg, SMOKE)  # the smoke budget, except where a flag was given explicitly
    run = OffPolicyRun(cfg, lambda **options: make_task(cfg, **options))
    offline = make_offline_buffer(run.demos, batch_size=cfg.batch_size, device=run.device) if run.demos is not None else None
    actor, loss, updater = make_agent(cfg, run.env, run.obs_stats)
    online = make_online_buffer(cfg.total_env_steps + run.num_demo_transitions, device=run.device)
    return run.train("RLPD", actor, updater, make_sampler(cfg, offline, online), online,
                     summary={"demos": str(run.demo_path)})


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
