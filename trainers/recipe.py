"""One off-policy run built from a recipe's config: what RLPD, DDPG and ADQN share.

A recipe composes its agent and buffers between the two calls::

    run = OffPolicyRun(cfg, make_task)           # seeds, run folder, envs, demos, observation stats
    actor, loss, updater = make_agent(cfg, run.env, run.obs_stats)
    ...                                          # buffers and sampler from run.demos
    return run.train("RLPD", actor, updater, sampler, online)

The config is an :class:`OffPolicyConfig`.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import ReplayBuffer
from torchrl.envs import EnvBase

from ..collectors import observation_stats, prior_demos
from ..common import RunConfig, RunOutputs, resolve_device, seed_everything
from ..replay import episodes_to_transitions
from ..replay.nstep import NStepWriter, add_nstep
from .collection import Collection
from .off_policy import Trainer
from .update import Updater, tune_malloc

__all__ = ["OffPolicyConfig", "OffPolicyRun", "DevicePolicy"]


class DevicePolicy(TensorDictModuleBase):
    """``policy`` run on ``device`` for an env whose TensorDicts live elsewhere (the CPU): its ``in_keys`` go
    over, its ``out_keys`` come back.

    >>> from tensordict import TensorDict
    >>> from tensordict.nn import TensorDictModule
    >>> p = DevicePolicy(TensorDictModule(torch.nn.Linear(2, 1), ["observation"], ["action"]), "cpu")
    >>> p(TensorDict(observation=torch.ones(3, 2), batch_size=[3]))["action"].shape
    torch.Size([3, 1])
    """

    def __init__(self, policy: TensorDictModuleBase, device: torch.device | str):
        super().__init__()
        self.policy, self.device = policy, torch.device(device)
        self.in_keys, self.out_keys = list(policy.in_keys), list(policy.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self.policy(tensordict.select(*self.in_keys, strict=False).to(self.device))
        return tensordict.update(out.select(*self.out_keys, strict=False).to(tensordict.device or "cpu"))


@dataclasses.dataclass(frozen=True)
class OffPolicyConfig(RunConfig):
    """The options every off-policy recipe shares (:class:`OffPolicyRun` and :class:`Trainer` read them).

    A recipe's config subclasses it and redeclares a field only to change its default.
    """

    env: str = "zoo:reach-2dof"
    """task spec (see robozoo.envs.make_env)"""
    demos: str = "0"
    """demonstrations: a number of scripted demos to generate (DIR/prior.hdf5), an HDF5 path, or 0 (none)"""
    obs_norm: bool = True
    """standardise observations in the networks with the mean/std of 1,000 random-policy env steps"""
    batch_size: int = 256
    """minibatch size B"""
    gamma: float = 0.99
    """discount"""
    lr: float = 3e-4
    """Adam learning rate of every network"""
    total_env_steps: int = 20_000
    """online env steps"""
    warmup_steps: int = 1000
    """uniformly random actions before the first update"""
    eval_every: int = 1000
    """env steps between evaluations"""
    eval_episodes: int = 20
    """episodes per evaluation (deterministic policy)"""
    final_eval_episodes: int | None = None
    """episodes of the last evaluation, the reported result (default: eval_episodes)"""
    eval_envs: int = 10
    """evaluation envs stepped together (natively batched for the zoo arms, a SerialEnv otherwise)"""
    checkpoint_every: int = 5000
    """env steps between checkpoints"""
    log_every: int = 1000
    """env steps between train/ and loss/ metrics"""
    torch_threads: int = 1
    """intra-op threads"""
    compile: bool = False
    """run the losses through torch.compile (cached on disk by torch; falls back to eager where compiling fails)"""
    collector: Literal["local", "multiprocess", "ray"] = "local"
    """who steps the env: this process (exactly resumable), or --workers processes / Ray actors (trainers/collection.py)"""
    workers: int = 2
    """env copies stepped in parallel by --collector multiprocess|ray"""
    collect_steps: int = 25
    """env steps per worker per collected batch (the policy the workers act with is at most one batch old)"""
    ray_address: str | None = None
    """an existing Ray cluster for --collector ray (default: a local Ray with --workers CPUs)"""
    device: str = "cpu"
    """where the networks, buffers and minibatches live: cpu or cuda (envs step on the CPU)"""


class OffPolicyRun:
    """Sets up one run, in a fixed order (so a seed gives the same run whatever the recipe).

    1. ``seed_everything(cfg.seed)``, ``torch.set_num_threads``, :func:`tune_malloc`;
    2. the run folder (:class:`~robozoo.common.RunOutputs`; with ``--resume`` its checkpoint
       is read into :attr:`state`);
    3. ``env = make_task()`` seeded ``cfg.seed``, ``eval_env = make_task(num_envs=cfg.eval_envs)``
       seeded ``cfg.seed + 1``;
    4. the demos (``cfg.demos``: a count of scripted demos or an HDF5 path; ``"0"``: none) as
       transitions :attr:`demos` (``[N]``, with n-step windows when ``n_step > 0``);
    5. :attr:`obs_stats`: ``(loc, scale)`` of 1,000 random-policy steps of ``eval_env`` when
       ``cfg.obs_norm`` (``None`` otherwise).

    Args:
        cfg: the recipe's :class:`OffPolicyConfig`.
        make_task: ``make_task(**options)`` builds the task env (``num_envs=K`` batched).

    Keyword Args:
        n_step: write DQfD / D4PG n-step windows onto the demos (:mod:`robozoo.replay.nstep`).
    """

    def __init__(self, cfg: OffPolicyConfig, make_task: Callable[..., EnvBase], *, n_step: int = 0) -> None:
        self.cfg, self.n_step, self.make_task = cfg, n_step, make_task
        self.device = resolve_device(cfg.device)  # before the run folder: a missing GPU writes nothing
        if self.device.type != "cpu" and cfg.collector != "local":
            raise ValueError(f"--device {cfg.device} trains with --collector local (the workers act on CPU copies of the "
                             "policy); pass --collector local, or --device cpu")
        seed_everything(cfg.seed)
        torch.set_num_threads(cfg.torch_threads)
        tune_malloc()
        self.run = RunOutputs(cfg.out, cfg, total_env_steps=cfg.total_env_steps, logger=cfg.logger, resume=cfg.resume)
        self.state = self.run.load_checkpoint() if cfg.resume else None
        self.env, self.eval_env = make_task(), make_task(num_envs=cfg.eval_envs)
        self.env.set_seed(cfg.seed)
        self.eval_env.set_seed(cfg.seed + 1)
        self.demos: TensorDictBase | None = None
        self.demo_states: torch.Tensor | None = None
        self.demo_path = None
        if cfg.demos != "0":
            episodes, self.demo_path = prior_demos(cfg.demos, make_task, cfg.out, seed=cfg.seed)
            self.demos = episodes_to_transitions(episodes)
            # every demo step's simulator state, where the file has them (reset_to: Nair et al.'s demo resets)
            self.demo_states = torch.cat([ep["state"] for ep in episodes]) if all("state" in ep for ep in episodes) else None
            if n_step > 0:
                self.demos = add_nstep(self.demos, n_step, cfg.gamma)
        # eval_env: random actions there leave the training env's RNG stream alone
        self.obs_stats = observation_stats(self.eval_env, 1000) if cfg.obs_norm else None

    @property
    def num_demo_transitions(self) -> int:
        return 0 if self.demos is None else self.demos.batch_size[0]

    def nstep_writer(self) -> NStepWriter | None:
        """The Trainer's writer of n-step windows for the agent's own data (``None`` without n-step)."""
        return NStepWriter(self.n_step, self.cfg.gamma) if self.n_step > 0 else None

    def train(self, name: str, policy, updater: Updater, sampler: Callable[[], TensorDictBase], online: ReplayBuffer,
              *, eval_policy=None, summary: dict | None = None, **trainer_options) -> dict:
        """Build the :class:`Trainer` (schedule from ``cfg``), resume it, train, write and print the summary.

        Args:
            name: the method's name for the closing line (``"RLPD"``).
            policy, updater, sampler, online: as :class:`Trainer` takes them.
            eval_policy: the deterministic policy to evaluate (default: ``policy``).
            summary: extra entries for ``summary.json`` (checkpointed: a resumed run reports the first session's).
            trainer_options: override :class:`Trainer` keywords (e.g. ``warmup_steps``).

        Returns:
            the summary: ``success_rate``, ``return_mean``, ``env_steps``, ``wall_s``,
            ``demo_transitions``, ``eval_history`` and ``summary``'s entries.
        """
        cfg = self.cfg
        if self.device.type != "cpu":  # the env's TensorDicts stay on the CPU; the networks read and write across
            policy, eval_policy = DevicePolicy(policy, self.device), DevicePolicy(eval_policy or policy, self.device)
        trainer = Trainer.from_config(cfg, self.env, policy, updater, sampler, online, self.run, eval_env=self.eval_env,
                                      eval_policy=eval_policy, writer=self.nstep_writer(), eval_seed=cfg.seed + 1,
                                      **trainer_options)
        if cfg.collector != "local":  # workers step copies of the task with copies of the policy
            trainer.collector = Collection(cfg.collector, self.make_task, policy, workers=cfg.workers,
                                           steps=cfg.collect_steps, warmup_steps=trainer.warmup_steps,
                                           ray_address=cfg.ray_address)
        trainer.summary = dict(summary or {})
        if self.state is not None:
            trainer.load_state_dict(self.state)
        final = trainer.train()
        result = {"success_rate": final["success_rate"], "return_mean": final["return_mean"],
                  "env_steps": trainer.env_steps, "wall_s": self.run.wall_s,  # summed over resumed sessions
                  "demo_transitions": self.num_demo_transitions, **trainer.summary, "eval_history": trainer.history}
        paths = self.run.finish(result)
        rate = "n/a" if final["success_rate"] is None else f"{final['success_rate']:.0%}"
        minutes, seconds = divmod(round(result["wall_s"]), 60)
        print(f"{name} on {cfg.env}: final success rate {rate} after {trainer.env_steps} env steps; "
              f"took {minutes} min {seconds:02d} s")
        print(f"run folder: {cfg.out}  plot: {paths['learning_curve']}")
        return result
