"""Env step rate: robozoo's TorchRL envs against the raw simulators, in one process.

Prints one JSON object keyed by env spec. For each: ``robozoo_steps_per_s`` (a
``step_and_maybe_reset`` loop, as TorchRL's Collector runs it), ``raw_steps_per_s``
(dm_control ``suite`` ``env.step``, robosuite ``env.step``, or raw ``mujoco.mj_step`` with
the same frame skip for the zoo arms) and ``overhead`` = raw rate / robozoo rate. Rates
count single-env steps: a batched step of B envs counts B, against the raw simulator
stepping one env. ``@K16``/``@B1`` name the batch (``num_envs``), ``@unbatched`` the env
made without ``num_envs``. dm_control specs also report TorchRL's own ``DMControlEnv``
stepped the same way, and the batched one a ``SerialEnv`` of 16 unbatched robozoo envs
(what ``num_envs=16`` gave before the env was natively batched). Each rate is the best of
``--repeats`` interleaved trials, so background load hits every side alike. ``_targets``
holds the issue's overhead targets and whether this run met them.

    python benchmarks/env_step.py [--seconds 1.0] [--repeats 5] [--only zoo:reach-2dof]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from robozoo.envs import make_env  # noqa: E402


def _rate(step, per_call: int, seconds: float) -> float:
    """Steps/s of ``step()`` (each call = ``per_call`` single-env steps) over ~``seconds``."""
    step()  # warm-up
    n, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        for _ in range(10):
            step()
        n += 10
    return n * per_call / elapsed


def robozoo_stepper(env):
    """A closure stepping ``env`` like a Collector: fixed random action, auto-reset."""
    torch.manual_seed(0)
    state = {"td": env.reset()}
    action = env.action_spec.rand()

    def step():
        td = state["td"]
        td.set("action", action)
        _, state["td"] = env.step_and_maybe_reset(td)

    return step


def raw_zoo_stepper(env):
    """One arm, raw ``mj_step`` with the env's frame skip (``nstep``: no Python loop per substep).

    On the workload robozoo_stepper gives the env, so both time the same physics: a fixed
    random action, i.e. the servo target ``clip(q + a * max_delta)`` (one numpy call a
    step), from a uniform start drawn again every ``max_steps`` steps; the arm runs into a
    joint limit and pushes against it, so the limit constraint is solved most steps. (The
    earlier baseline, one arm resting at a single target for the whole trial, decays into
    subnormal floats ~1e-322 that slow MuJoCo's arithmetic by 30-40 %, which flattered the
    ratio.)
    """
    m, d = env.model, mujoco.MjData(env.model)
    rng, fs, T = np.random.default_rng(0), env.frame_skip, env.max_steps
    low, high = env.arm.low, env.arm.high
    delta = rng.uniform(-1.0, 1.0, env.arm.dof) * env.max_delta
    count = [0]

    def step():
        if count[0] % T == 0:
            mujoco.mj_resetData(m, d)
            d.qpos[:] = rng.uniform(low, high)
        count[0] += 1
        np.clip(d.qpos + delta, low, high, out=d.ctrl)
        mujoco.mj_step(m, d, nstep=fs)

    return step


def raw_dmc_stepper(name: str):
    from dm_control import suite

    domain, task = name.split("-", 1)
    env = suite.load(domain, task, task_kwargs={"random": 0})
    spec = env.action_spec()
    a = np.random.default_rng(0).uniform(spec.minimum, spec.maximum)
    env.reset()

    def step():
        if env.step(a).last():
            env.reset()

    return step


def raw_robosuite_stepper(name: str):
    import robosuite
    from robosuite.controllers import load_composite_controller_config

    env = robosuite.make(
        name, robots="Panda", controller_configs=load_composite_controller_config(controller="BASIC", robot="Panda"),
        has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False, reward_shaping=False,
        control_freq=20, horizon=200, hard_reset=False,  # as robozoo's wrapper builds it
    )
    env.reset()
    a = np.random.default_rng(0).uniform(-1, 1, env.action_dim)

    def step():
        _, _, done, _ = env.step(a)
        if done:
            env.reset()

    return step


def torchrl_dmc_stepper(name: str):
    """TorchRL's own DMControlEnv, stepped the same way (for comparison with robozoo's wrapper)."""
    from torchrl.envs import DMControlEnv

    return robozoo_stepper(DMControlEnv(*name.split("-", 1)))


def serial_dmc_stepper(name: str, num_envs: int):
    """A ``SerialEnv`` of unbatched robozoo dm_control envs (what ``num_envs`` gave before native batching)."""
    from torchrl.envs import SerialEnv

    return robozoo_stepper(SerialEnv(num_envs, lambda: make_env(f"dmc:{name}")))


def cases():
    """spec -> (robozoo env factory, raw stepper factory, single-env steps per robozoo call,
    {name: (stepper factory, single-env steps per call)} of other wrappers timed alongside)."""
    torchrl_dmc = lambda name: {"torchrl_DMControlEnv": (lambda: torchrl_dmc_stepper(name), 1)}  # noqa: E731
    return {
        "zoo:reach-2dof": (lambda: make_env("zoo:reach-2dof", num_envs=64), raw_zoo_stepper, 64, {}),
        "zoo:reach-2dof@B1": (lambda: make_env("zoo:reach-2dof", num_envs=1), raw_zoo_stepper, 1, {}),
        "zoo:reach-2dof@unbatched": (lambda: make_env("zoo:reach-2dof"), raw_zoo_stepper, 1, {}),
        "zoo:reach-4dof": (lambda: make_env("zoo:reach-4dof", num_envs=64), raw_zoo_stepper, 64, {}),
        "dmc:cheetah-run": (lambda: make_env("dmc:cheetah-run"), lambda env: raw_dmc_stepper("cheetah-run"), 1,
                            torchrl_dmc("cheetah-run")),
        "dmc:reacher-easy": (lambda: make_env("dmc:reacher-easy"), lambda env: raw_dmc_stepper("reacher-easy"), 1,
                             torchrl_dmc("reacher-easy")),
        "dmc:reacher-easy@K16": (lambda: make_env("dmc:reacher-easy", num_envs=16),
                                 lambda env: raw_dmc_stepper("reacher-easy"), 16,
                                 {"serial_DMCEnv": (lambda: serial_dmc_stepper("reacher-easy", 16), 16)}),
        "robosuite:Lift": (lambda: make_env("robosuite:Lift"), lambda env: raw_robosuite_stepper("Lift"), 1, {}),
    }


#: The issue's overhead targets (raw rate / robozoo rate, per single-env step).
TARGETS = {"dmc:reacher-easy@K16": 1.5, "zoo:reach-2dof@unbatched": 3.0, "zoo:reach-2dof@B1": 3.0}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=1.0, help="length of each timed trial")
    p.add_argument("--repeats", type=int, default=5, help="interleaved trials; the best of each side is kept")
    p.add_argument("--only", nargs="*", default=None, help="specs to run (default: all)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    results = {}
    for spec, (make, make_raw, per_call, others) in cases().items():
        if args.only and spec not in args.only:
            continue
        env = make()
        ours, raw = robozoo_stepper(env), make_raw(env)
        theirs = {name: (factory(), n) for name, (factory, n) in others.items()}
        r_ours, r_raw, r_theirs = [], [], {name: [] for name in theirs}
        for _ in range(args.repeats):
            r_ours.append(_rate(ours, per_call, args.seconds))
            r_raw.append(_rate(raw, 1, args.seconds))
            for name, (step, n) in theirs.items():
                r_theirs[name].append(_rate(step, n, args.seconds))
        best_ours, best_raw = max(r_ours), max(r_raw)
        results[spec] = {
            "robozoo_steps_per_s": round(best_ours, 1),
            "raw_steps_per_s": round(best_raw, 1),
            "overhead": round(best_raw / best_ours, 3),
            "robozoo_us_per_env_step": round(1e6 / best_ours, 2),
            "raw_us_per_env_step": round(1e6 / best_raw, 2),
            "batch": per_call,
        }
        for name, rates in r_theirs.items():
            results[spec][f"{name}_steps_per_s"] = round(max(rates), 1)
            results[spec][f"{name}_overhead"] = round(best_raw / max(rates), 3)
        env.close()
    results["_targets"] = {
        spec: {"overhead": results[spec]["overhead"], "target": target, "met": results[spec]["overhead"] <= target}
        for spec, target in TARGETS.items()
        if spec in results
    }
    results["_meta"] = {"torch_threads": 1, "repeats": args.repeats, "seconds": args.seconds, "cpus": os.cpu_count()}
    print(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
