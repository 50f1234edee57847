"""Collection throughput: env steps/s per ``--collector`` backend and worker count, against the raw simulator.

For each backend (``local``: the Trainer's own loop in this process; ``multiprocess``: torchrl's
``MultiSyncCollector``; ``ray``: torchrl's ``RayCollector`` on a local Ray) and worker count, and
for two policies (``random``: uniform actions; ``actor``: an RLPD actor network, 256 x 256, acting
as in training, whose cost is a trained one's), the rate of collected transitions with the
policy weights synced after every batch, as the Trainer does. ``raw_steps_per_s`` is
``robosuite.make(task).step`` in this process, measured first; the issue's target is
``>= 80 %`` of ``raw x workers`` at 2 workers (``_targets``). ``raw_parallel_steps_per_s[N]`` is
the raw simulator in ``N`` processes at once, no collector: what the machine's cores give, the
ceiling any collector's ``N`` workers share (``of_raw_parallel``); on a machine whose cores are
independent it is ``N x raw``. Prints one JSON object.

    python benchmarks/collection_throughput.py [--task robosuite:Lift] [--seconds 20] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402

from env_step import _rate, raw_robosuite_stepper  # noqa: E402
from robozoo.agents import make_actor  # noqa: E402
from robozoo.envs import make_env  # noqa: E402
from robozoo.trainers import Collection  # noqa: E402


def _policy(kind: str, env):
    if kind == "random":
        from torchrl.envs.utils import RandomPolicy

        return RandomPolicy(env.action_spec)
    return make_actor(env.observation_spec["observation"].shape[-1], env.action_spec, hidden=(256, 256))


def local_rate(task: str, policy_kind: str, seconds: float) -> float:
    """The Trainer's local loop: act, ``step_and_maybe_reset``, next."""
    env = make_env(task)
    policy, state = _policy(policy_kind, env), {"td": None}
    state["td"] = env.reset()

    def step():
        with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
            td = policy(state["td"])
        _, state["td"] = env.step_and_maybe_reset(td)

    return _rate(step, 1, seconds)


def collected_rate(kind: str, task: str, policy_kind: str, workers: int, seconds: float, steps: int = 25) -> float:
    env = make_env(task)
    coll = Collection(kind, functools.partial(make_env, task), _policy(policy_kind, env), workers=workers, steps=steps)
    try:
        it = iter(coll)
        next(it)  # start-up and the first batch are not counted
        coll.sync()
        frames, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            frames += next(it).numel()
            coll.sync()
        return frames / (time.perf_counter() - t0)
    finally:
        coll.shutdown()
        if kind == "ray":
            import ray

            ray.shutdown()


def _raw_worker(task: str, seconds: float, queue) -> None:
    torch.set_num_threads(1)
    queue.put(_rate(raw_robosuite_stepper(task), 1, seconds))


def raw_parallel_rate(task: str, processes: int, seconds: float) -> float:
    """Summed steps/s of the raw simulator stepping in ``processes`` processes at the same time."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_raw_worker, args=(task, seconds, queue)) for _ in range(processes)]
    for proc in procs:
        proc.start()
    rates = [queue.get(timeout=seconds + 300) for _ in procs]
    for proc in procs:
        proc.join()
    return sum(rates)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="robosuite:Lift")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--backends", nargs="+", default=["local", "multiprocess", "ray"])
    p.add_argument("--steps", type=int, default=25, help="env steps per worker per batch (the weights sync after each)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    raw = _rate(raw_robosuite_stepper(args.task.split(":", 1)[1]), 1, args.seconds)
    parallel = {w: raw_parallel_rate(args.task.split(":", 1)[1], w, args.seconds) for w in args.workers}
    out: dict = {"task": args.task, "raw_steps_per_s": round(raw, 1), "cpus": os.cpu_count(), "steps": args.steps,
                 "raw_parallel_steps_per_s": {w: round(r, 1) for w, r in parallel.items()}, "rates": {}}
    for policy in ("random", "actor"):
        for kind in args.backends:
            for w in ([1] if kind == "local" else args.workers):
                rate = (local_rate(args.task, policy, args.seconds) if kind == "local"
                        else collected_rate(kind, args.task, policy, w, args.seconds, steps=args.steps))
                out["rates"][f"{kind}@{w}/{policy}"] = {"steps_per_s": round(rate, 1),
                                                         "of_raw_x_workers": round(rate / (raw * w), 3),
                                                         "of_raw_parallel": round(rate / parallel.get(w, raw * w), 3)}
                print(json.dumps({f"{kind}@{w}/{policy}": out["rates"][f"{kind}@{w}/{policy}"]}), file=sys.stderr)
    out["_targets"] = {k: {"target": ">= 0.8 of raw x 2", "met": v["of_raw_x_workers"] >= 0.8}
                       for k, v in out["rates"].items() if k.split("@")[1].startswith("2/")}
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
