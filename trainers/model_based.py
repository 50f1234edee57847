"""The model-based loop (the MBRL thesis): plan on the learned model, act, append the transition, refit.

:func:`model_based_online` runs it for a number of episodes; :class:`TimedPolicy` counts
the actions a policy chooses and the seconds it spends choosing them (the thesis reports
time per action beside success).
"""

from __future__ import annotations

import time
from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from ..agents.dynamics import DynamicsModel
from ..common.config import global_rng_state, set_global_rng_state
from .action_log import ActionLog, replay_actions

__all__ = ["TimedPolicy", "model_based_online", "model_rows", "MODEL_KEYS", "log_and_checkpoint"]

#: what a dynamics model fits on
MODEL_KEYS = ("observation", "action", ("next", "observation"))


class TimedPolicy:
    """A policy wrapper that counts actions (rows of each batch) and the seconds spent choosing them: wall-clock
    (``ms_per_action``) and this process's CPU time (``cpu_ms_per_action``: what an idle core's wall time would be
    for single-threaded planning, so it holds when other jobs share the machine)."""

    def __init__(self, policy: Callable[[TensorDictBase], TensorDictBase]) -> None:
        self.policy, self.seconds, self.cpu_seconds, self.actions = policy, 0.0, 0.0, 0

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        t0, c0 = time.perf_counter(), time.process_time()
        with torch.no_grad():
            out = self.policy(td)
        self.seconds += time.perf_counter() - t0
        self.cpu_seconds += time.process_time() - c0
        self.actions += td.batch_size.numel()
        return out

    @property
    def ms_per_action(self) -> float:
        return 1000 * self.seconds / max(self.actions, 1)

    @property
    def cpu_ms_per_action(self) -> float:
        return 1000 * self.cpu_seconds / max(self.actions, 1)


def model_rows(td: TensorDictBase) -> TensorDictBase:
    """A step's :data:`MODEL_KEYS` rows ``[N]``; where the env reports the action it actually carried out
    (``("next", "applied_action")``: a real arm's safety layer may clamp or refuse a command), that one:
    the model is of the arm, and a refused command's "nothing moved" is not the arm's dynamics."""
    rows = td.select(*MODEL_KEYS).reshape(-1)
    applied = td.get(("next", "applied_action"), None)
    if applied is not None:
        rows.set("action", applied.reshape(rows.shape[0], -1).to(rows.get("action").dtype))
    return rows


def _timed_fit(model: DynamicsModel, data: TensorDictBase) -> float:
    t0 = time.perf_counter()
    model.fit(data)
    return time.perf_counter() - t0


def model_based_online(env: EnvBase, model: DynamicsModel, policy: Callable[[TensorDictBase], TensorDictBase],
                       data: TensorDictBase, *, episodes: int, refit_every: int, max_transitions: int,
                       final_refit: bool = True, on_refit: Callable[[dict], None] | None = None,
                       resume: dict | None = None) -> tuple[TensorDictBase, dict]:
    """Act with ``policy`` (planning on ``model``) for ``episodes`` episodes, refitting every ``refit_every`` transitions.

    Args:
        env: the real env, one batch dim ``[K]``; ``K`` transitions per step.
        model: the dynamics model the policy plans on; refitted in place.
        policy: the planner (or a policy acting on its plans); one with ``loop_state()`` /
            ``load_loop_state()`` (:class:`~robozoo.agents.HeldActionPolicy`) has its plans checkpointed.
        data: the transitions so far (:data:`MODEL_KEYS`, batch ``[N]``), which ``model`` was fit
            on; the model fits on the latest ``max_transitions`` of them.
        final_refit: fit once more on everything when the loop ends, so the returned model
            has seen the transitions since the last refit.
        on_refit: called after every refit, and once when the loop ends, with the loop's state
            (tensors, numbers: ``torch.save`` and ``weights_only`` loading take it) — a checkpoint.
        resume: such a state: the identically seeded ``env`` is replayed through its action log,
            the model refit on the data it had been fit on, the policy's plans and the RNGs restored,
            and the loop goes on as the uninterrupted one would.

    Returns:
        ``(data, stats)``: the transitions, and ``refits``, ``refit_s``, ``online_episodes``,
        ``online_env_steps``, ``online_success_rate``.
    """
    c = dict(fit_s=0.0, fits=0, episodes=0, successes=0, since_fit=0, steps=0)
    K, log, fitted = env.batch_size.numel(), ActionLog(), data
    if resume is None:
        td = env.reset()
    else:
        td, _ = replay_actions(env, resume["env_actions"], log, resume["observation"])
        data, fitted = (TensorDict(resume[k], [len(resume[k]["action"])]) for k in ("data", "fitted"))
        c = dict(resume["counts"])
        model.fit(fitted)
        if hasattr(policy, "load_loop_state"):
            policy.load_loop_state(resume["policy"])
        set_global_rng_state(resume["rng"])

    def checkpoint() -> None:
        if on_refit is not None:
            on_refit({"env_actions": log.tensor(), "observation": td.get("observation").clone(), "data": data.to_dict(),
                      "fitted": fitted.to_dict(), "counts": dict(c), "rng": global_rng_state(),
                      "policy": policy.loop_state() if hasattr(policy, "loop_state") else None})

    while c["episodes"] < episodes:
        td = policy(td)
        log.append(td.get("action"))
        td, td_next = env.step_and_maybe_reset(td)
        data = torch.cat([data, model_rows(td)])[-max_transitions:]
        c["since_fit"], c["steps"] = c["since_fit"] + K, c["steps"] + K
        done = td.get(("next", "done")).reshape(-1)
        c["episodes"] += int(done.sum())
        c["successes"] += int((done & td.get(("next", "success")).reshape(-1)).sum())
        td = td_next
        if c["since_fit"] >= refit_every or (final_refit and c["episodes"] >= episodes and c["since_fit"] > 0):
            c["fit_s"], c["fits"], c["since_fit"], fitted = c["fit_s"] + _timed_fit(model, data), c["fits"] + 1, 0, data
            checkpoint()
        elif c["episodes"] >= episodes:
            checkpoint()
    return data, {"refits": c["fits"], "refit_s": c["fit_s"], "online_episodes": c["episodes"],
                  "online_env_steps": c["steps"], "online_success_rate": c["successes"] / max(c["episodes"], 1)}


def log_and_checkpoint(run, offset: int = 0) -> Callable[[dict], None]:
    """An ``on_refit`` for :func:`model_based_online` that logs the online phase to a
    :class:`~robozoo.common.RunOutputs` and writes its state as the run's checkpoint, at env step
    ``offset`` (the warm-up's transitions) + the online steps."""

    def on_refit(state: dict) -> None:
        counts = state["counts"]
        step = offset + counts["steps"]
        run.advance(step - run.env_steps)
        run.log({"train/online_episodes": counts["episodes"], "train/model_transitions": len(state["data"]["action"]),
                 "train/online_success_rate": counts["successes"] / max(counts["episodes"], 1)}, step)
        run.save_checkpoint(state, step)

    return on_refit
