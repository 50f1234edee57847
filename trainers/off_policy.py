"""The one off-policy training loop every agent shares (RLPD, SAC, SACfD, DDPG, ADQN).

Per env step: act (random during warm-up, then the exploration policy), write the
transition to the online buffer, then ``updater.step(sampler)`` (``G`` critic steps and
the actor/temperature step; see :mod:`robozoo.trainers.update`). Every ``eval_every`` env
steps the deterministic policy is evaluated; every ``checkpoint_every`` env steps the
whole training state (networks, optimisers, online buffer, counters, RNG) is written
atomically, and ``resume`` picks it up where it stopped.

Exact resume. A run killed at any moment and resumed from its last checkpoint gives the
metrics of the run that was never interrupted (tests/test_resume.py). Besides the state
above, the checkpoint holds python's, numpy's and torch's RNG states, the pending metrics
and episode returns, and the training env's **action log**: on resume the freshly made
(and identically seeded) env is reset and stepped through every logged action, which puts
it where it was, mid-episode, whatever the env (no simulator-specific state API; a
deterministic env is all it takes). The replayed observation is checked against the
checkpoint's: a nondeterministic env gets a warning with the difference. The replay costs
the env-only time of the run so far (a few % of a run at G = 5: the update dominates).
Each evaluation seeds the eval env with ``eval_seed + its index``, so evaluations do not
depend on what the eval env did before (and need no state of their own).

A batched env (``batch_size=[K]``) writes ``K`` transitions per step and runs ``K``
updater steps, so the update-to-data ratio stays ``G`` per transition.
"""

from __future__ import annotations

import time
from typing import Callable, Iterator

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import ReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..collectors import evaluate
from ..common.config import global_rng_state, set_global_rng_state
from ..common.run import RunOutputs
from ..replay.mixing import SymmetricSampler, grow_loaded_buffer
from ..replay.offline import TRANSITION_KEYS
from .action_log import ActionLog, replay_actions
from .update import Updater

__all__ = ["Trainer"]


class Trainer:
    """Owns the loop, the counters and the checkpoint of one training run.

    Args:
        env: the training env (unbatched or one batch dim).
        policy: the exploration policy (a TensorDictModule writing ``action``; sampled
            under ``ExplorationType.RANDOM``).
        updater: an :class:`~robozoo.trainers.Updater` around the agent's loss.
        sampler: returns one training minibatch per call (e.g. a
            :class:`~robozoo.replay.mixing.SymmetricSampler`).
        online: the online ReplayBuffer the env's transitions go to.
        run: the run's :class:`~robozoo.common.run.RunOutputs`.

    Keyword Args:
        total_env_steps: training budget in env steps (transitions).
        warmup_steps: uniformly random actions before the first update (RLPD/SAC's
            ``start_training``); they go to the online buffer.
        eval_env: the env for evaluation; a separate instance, so evaluating never cuts a
            training episode short.
        eval_policy: the deterministic policy to evaluate (default: ``policy``).
        eval_every, eval_episodes: evaluation period (env steps) and size.
        final_eval_episodes: size of the evaluation at ``total_env_steps``, the run's reported
            result (default: ``eval_episodes``); a larger final evaluation narrows its error
            bar (20 episodes: ±9 points at 80 %; 100: ±4) for the cost of one evaluation.
        log_every: period (env steps) of ``train/`` and ``loss/`` metrics.
        checkpoint_every: period (env steps) of ``checkpoint.pt``.
        writer: optional map from each step's transitions ``[B]`` to the rows written to
            ``online`` (e.g. :class:`~robozoo.replay.nstep.NStepWriter`, which holds rows back
            until their n-step window is complete); its ``state_dict`` is checkpointed.
        collector: a :class:`~robozoo.trainers.collection.Collection` whose workers step copies of the env
            (``--collector multiprocess|ray``); ``None``: this process steps ``env`` (``--collector local``).
        eval_seed: seed the eval env with ``eval_seed + k`` before the ``k``-th evaluation
            (``None``: the eval env's stream runs on across evaluations, which a resumed
            run cannot reproduce).
    """

    def __init__(
        self,
        env: EnvBase,
        policy: Callable[[TensorDictBase], TensorDictBase],
        updater: Updater,
        sampler: Callable[[], TensorDictBase],
        online: ReplayBuffer,
        run: RunOutputs,
        *,
        total_env_steps: int,
        warmup_steps: int = 0,
        eval_env: EnvBase,
        eval_policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
        eval_every: int = 5000,
        eval_episodes: int = 10,
        final_eval_episodes: int | None = None,
        log_every: int = 1000,
        checkpoint_every: int = 10_000,
        writer: Callable[[TensorDictBase], TensorDictBase] | None = None,
        eval_seed: int | None = None,
        collector=None,
    ) -> None:
        if len(env.batch_size) > 1:
            raise ValueError(f"Trainer expects an env with at most one batch dim, got batch_size={env.batch_size}")
        self.env, self.policy, self.updater, self.sampler, self.online, self.run = env, policy, updater, sampler, online, run
        self.total_env_steps, self.warmup_steps = total_env_steps, warmup_steps
        if eval_env is env:
            raise ValueError("Trainer: eval_env must be another env instance than env (evaluation resets it)")
        self.eval_env, self.eval_policy = eval_env, eval_policy or policy
        self.eval_every, self.eval_episodes = eval_every, eval_episodes
        self.final_eval_episodes = final_eval_episodes or eval_episodes
        self.log_every, self.checkpoint_every = log_every, checkpoint_every
        self.env_steps, self.episodes = 0, 0
        self.history: list[dict] = []  # evaluation results, in order
        self.last_eval: dict | None = None
        self._keys = list(TRANSITION_KEYS)
        self.writer, self.eval_seed, self.collector = writer, eval_seed, collector
        # the loop's state between env steps, checkpointed with the rest (see the module docstring)
        self._td: TensorDictBase | None = None
        self._ep_ret: torch.Tensor | None = None
        self._metrics: dict = {}
        self._actions = ActionLog()
        self._replay: dict | None = None  # a resumed run's action log, replayed when train() starts
        self.summary: dict = {}  # a recipe's extra summary.json entries (e.g. ADQN's pre-training losses)

    #: the run-config fields :meth:`from_config` reads (every Trainer recipe's Config has them)
    CONFIG_FIELDS = ("total_env_steps", "warmup_steps", "eval_every", "eval_episodes", "final_eval_episodes",
                     "checkpoint_every", "log_every")

    @classmethod
    def from_config(cls, cfg, env: EnvBase, policy, updater: Updater, sampler, online: ReplayBuffer, run: RunOutputs,
                    **kwargs) -> "Trainer":
        """A Trainer with the schedule of a recipe's ``cfg`` (:data:`CONFIG_FIELDS`); ``kwargs`` add or override."""
        schedule = {f: getattr(cfg, f) for f in cls.CONFIG_FIELDS if hasattr(cfg, f)}
        return cls(env, policy, updater, sampler, online, run, **{**schedule, **kwargs})

    # -- checkpoint -----------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything needed to continue: networks, optimisers, online buffer (with its sampler's
        priorities and writer's cursor), exploration state (e.g. ε), counters, RNG."""
        return {
            "loss_module": self.updater.loss_module.state_dict(),
            "updater": self.updater.state_dict(),
            "online_buffer": self.online.state_dict(),
            "policy": self.policy.state_dict() if isinstance(self.policy, nn.Module) else None,
            "writer": self.writer.state_dict() if hasattr(self.writer, "state_dict") else None,
            "sampler": self.sampler.state_dict() if isinstance(self.sampler, SymmetricSampler) else None,
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "history": self.history,
            "rng": global_rng_state(),
            "env_actions": self._actions.tensor(),
            "observation": None if self._td is None else self._td.get("observation").clone(),
            "episode_return": None if self._ep_ret is None else self._ep_ret.clone(),
            "pending_metrics": dict(self._metrics),
            "summary": self.summary,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`'s output (a checkpoint of other networks: a ValueError naming the changed options)."""
        try:
            self.updater.loss_module.load_state_dict(state["loss_module"])
            self.updater.load_state_dict(state["updater"])
        except (RuntimeError, KeyError, ValueError) as err:
            raise self.run.state_mismatch("networks and optimisers", err) from err
        self.online.load_state_dict(state["online_buffer"])
        grow_loaded_buffer(self.online)  # a resume to a larger budget: the checkpoint's buffer was smaller
        if state["policy"] is not None and isinstance(self.policy, nn.Module):
            self.policy.load_state_dict(state["policy"])
        if state["writer"] is not None and hasattr(self.writer, "load_state_dict"):
            self.writer.load_state_dict(state["writer"])
        if state.get("sampler") is not None and isinstance(self.sampler, SymmetricSampler):
            self.sampler.load_state_dict(state["sampler"])  # its own generator's stream, if it has one
        self.env_steps, self.episodes, self.history = state["env_steps"], state["episodes"], list(state["history"])
        if "rng" in state:
            set_global_rng_state(state["rng"])
        else:  # a checkpoint from before exact resume: torch's RNG only, and no action log to replay
            torch.set_rng_state(state["torch_rng"])
        self._metrics, self.summary = dict(state.get("pending_metrics", {})), dict(state.get("summary", self.summary))
        self._replay = state if "env_actions" in state else None

    def _checkpoint(self) -> None:
        self.run.save_checkpoint(self.state_dict(), self.env_steps)

    # -- loop -----------------------------------------------------------------------
    def evaluate(self, episodes: int | None = None) -> dict:
        """Evaluate the deterministic policy on ``episodes`` (default ``eval_episodes``) episodes;
        logs ``eval/success_rate`` and ``eval/return_mean``."""
        episodes = episodes or self.eval_episodes
        if self.eval_seed is not None:
            self.eval_env.set_seed(self.eval_seed + len(self.history))
        res = evaluate(self.eval_env, self.eval_policy, episodes)
        res["env_steps"], res["train_env_steps"] = self.env_steps, self.env_steps
        metrics = {"eval/return_mean": res["return_mean"]}
        if res["success_rate"] is not None:
            metrics["eval/success_rate"] = res["success_rate"]
        self.run.log(metrics, self.env_steps)
        self.history.append({**{k: res[k] for k in ("env_steps", "success_rate", "return_mean")},
                             "episodes": episodes, "wall_s": round(self.run.wall_s, 1)})  # wall_s: time-to-success curves
        self.last_eval = res
        return res

    def train(self) -> dict:
        """Run until ``total_env_steps``; returns the final evaluation."""
        if self.env_steps == 0:
            self.evaluate()  # the untrained policy, so every curve starts at step 0
        steps = self._collected() if self.collector is not None else self._stepped()
        t0, steps0, metrics = time.perf_counter(), self.env_steps, self._metrics
        next_log = (self.env_steps // self.log_every + 1) * self.log_every
        next_eval = (self.env_steps // self.eval_every + 1) * self.eval_every
        next_ckpt = (self.env_steps // self.checkpoint_every + 1) * self.checkpoint_every
        try:
            for td in steps if self.env_steps < self.total_env_steps else ():
                B = td.batch_size[0]  # one env step's transitions [B], acted by the policy of the last update
                rows = td.select(*self._keys)
                if self.writer is not None:
                    rows = self.writer(rows)
                if rows.batch_size[0]:
                    self.online.extend(rows)
                self.env_steps += B
                self.run.advance(B)
                if self._ep_ret is None or self._ep_ret.shape[0] != B:
                    self._ep_ret = torch.zeros(B)
                nxt, ep_ret = td.get("next"), self._ep_ret
                ep_ret += nxt.get("reward").reshape(B)
                done = nxt.get("done").reshape(B)
                if done.any():
                    self.episodes += int(done.sum())
                    metrics["train/episode_return"] = float(ep_ret[done].mean())
                    ep_ret[done] = 0.0
                updating = self.env_steps >= self.warmup_steps and len(self.online) > 0  # a writer may hold rows back
                if updating:
                    for _ in range(B):
                        out = self.updater.step(self.sampler)
                if self.env_steps >= next_log:
                    next_log += self.log_every
                    if updating:
                        metrics.update({k: float(v) for k, v in out.items()})
                    metrics["train/sps"] = (self.env_steps - steps0) / (time.perf_counter() - t0)
                    self.run.log(metrics, self.env_steps)
                    metrics.clear()
                if self.env_steps >= next_eval:
                    next_eval += self.eval_every
                    self.evaluate(self.final_eval_episodes if self.env_steps >= self.total_env_steps else None)
                if self.env_steps >= next_ckpt:
                    next_ckpt += self.checkpoint_every
                    self._checkpoint()
                if self.env_steps >= self.total_env_steps:
                    break
        finally:
            steps.close()
            if self.collector is not None:
                self.collector.shutdown()  # the workers stop here
        if self.last_eval is None or self.last_eval["env_steps"] != self.env_steps:
            self.evaluate(self.final_eval_episodes)
        self._checkpoint()
        return self.last_eval

    def _stepped(self) -> Iterator[TensorDictBase]:
        """The local loop's env steps: act (random during warm-up), step, yield the transitions ``[B]``;
        the next action is taken after the consumer's updates, with the updated policy."""
        env, B = self.env, (1 if len(self.env.batch_size) == 0 else self.env.batch_size[0])
        if self._replay is not None:  # resumed: the env is replayed through the checkpoint's action log
            state, self._replay = self._replay, None
            td, replayed = replay_actions(env, state["env_actions"], self._actions, state["observation"])
            returns = state["episode_return"] if replayed else None  # (not replayed: new episodes)
            self._ep_ret = None if returns is None else returns.clone()
        else:
            td, self._ep_ret = env.reset(), torch.zeros(B)
        if self._ep_ret is None:  # a checkpoint written before the first step
            self._ep_ret = torch.zeros(B)
        while True:
            if self.env_steps < self.warmup_steps:
                td.set("action", env.action_spec.rand())
            else:
                with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
                    td = self.policy(td)
            self._actions.append(td.get("action"))
            td, td_next = env.step_and_maybe_reset(td)
            self._td = td_next
            yield td.reshape(-1)
            td = td_next

    def _collected(self) -> Iterator[TensorDictBase]:
        """The collector's batches ``[workers, T]``, one time slice ``[workers]`` at a time (so the n-step
        writer sees each worker's steps in order); the workers get the new weights after every batch."""
        self._replay = None  # the workers' episodes restart on resume (not replayed)
        for batch in self.collector:
            for t in range(batch.shape[1]):
                yield batch[:, t]
            self.collector.sync()


