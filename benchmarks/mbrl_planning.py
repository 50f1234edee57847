"""MBRL planning speed: CMA-ES ms per action on a GP model, and GP fit time vs data size (one JSON object).

    python benchmarks/mbrl_planning.py [--transitions 1000] [--gp-iterations 50] [--calls 20]
                                       [--sizes 100 250 500 1000 2000] [--scaling-iterations N] [--quick]

For ``zoo:reach-2dof`` and ``zoo:reach-4dof``: a GP (:class:`~robozoo.agents.dynamics.GPDynamics`,
joint angles + action as inputs) on ``--transitions`` motor-babbling transitions of the
simulated arm, then the time of one planning call for one state (``ms_per_action``) and
for 16 states at once (``ms_per_batch16``), for CMA-ES in torch (scored by
``DynamicsModelEnv.imagine`` and by TorchRL's ``rollout``) and through pycma, and the
success rate of the torch planner in 8 episodes. ``held`` is the recipe's own search
(``recipes/mbrl_arm.make_planner``: one action held for ``R`` steps, scored by its closest
approach, acted on by ``HeldActionPolicy``): ms per plan, and ms per action in the loop (10
arms batched, 20 episodes, the re-planning rate included), with its ratio to the one-step
``torch`` search measured in the same process. Then GP fit seconds for each data size
(2-DoF arm, ``--scaling-iterations`` Adam steps; the cost is linear in them), and the mean-prediction time for a population
of 32. Times are wall-clock and process CPU time (the CPU time is what an idle machine's
wall time would be for this single-threaded code).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
from torchrl.envs import InitTracker, TransformedEnv  # noqa: E402

from robozoo.agents.dynamics import GPDynamics, random_transitions  # noqa: E402
from robozoo.agents.planners import ArmSearch, CMAESPlanner, DynamicsModelEnv, make_arm_planner  # noqa: E402
from robozoo.collectors import evaluate  # noqa: E402
from robozoo.envs import make_env  # noqa: E402


def _timed(fn, calls: int) -> dict:
    """Mean wall and CPU milliseconds of ``fn()`` over ``calls`` calls (after one warm-up call)."""
    fn()
    w, c = time.perf_counter(), time.process_time()
    for _ in range(calls):
        fn()
    return {"wall_ms": round((time.perf_counter() - w) / calls * 1e3, 2), "cpu_ms": round((time.process_time() - c) / calls * 1e3, 2)}


def _fit_timed(model, data) -> dict:
    w, c = time.perf_counter(), time.process_time()
    model.fit(data)
    return {"wall_s": round(time.perf_counter() - w, 2), "cpu_s": round(time.process_time() - c, 2)}


def planning(name: str, transitions: int, iterations: int, calls: int, seed: int) -> dict:
    env = make_env(f"zoo:{name}", num_envs=50)
    data = random_transitions(env, transitions, seed=seed)
    model = GPDynamics(iterations=iterations, input_dims=range(env.arm.dof))
    out = {"transitions": transitions, "gp_iterations": iterations, "gp_fit": _fit_timed(model, data)}
    model_env = DynamicsModelEnv.from_env(env, model)
    one = make_env(f"zoo:{name}")
    one.set_seed(seed)
    td1 = one.reset()
    batch = make_env(f"zoo:{name}", num_envs=16)
    batch.set_seed(seed)
    td16 = batch.reset()
    variants = {"torch": {}, "torch_rollout": {"use_rollout": True}, "pycma": {"backend": "cma"}}
    for label, kw in variants.items():
        planner = CMAESPlanner(model_env, seed=seed, **kw)
        out[label] = {"ms_per_action": _timed(lambda: planner(td1.clone()), calls),
                      "ms_per_batch16": _timed(lambda: planner(td16.clone()), max(calls // 4, 2))}
    out["torch"]["population"], out["torch"]["generations"] = 32, 15
    ev = make_env(f"zoo:{name}", num_envs=8)
    ev.set_seed(seed)
    out["torch"]["success_rate_8_episodes"] = evaluate(ev, CMAESPlanner(model_env, seed=seed), episodes=8)["success_rate"]
    out["held"] = held_search(name, model, seed, calls)
    out["held"]["ms_per_action_vs_one_step"] = round(out["held"]["ms_per_action_in_loop"] / out["torch"]["ms_per_action"]["cpu_ms"], 2)
    return out


def held_search(name: str, model, seed: int, calls: int) -> dict:
    """The recipe's held-action search on ``model``: per plan, and per action in the loop (CPU ms)."""
    search = ArmSearch()  # recipes/mbrl_arm.py's defaults
    env = TransformedEnv(make_env(f"zoo:{name}", num_envs=10), InitTracker())
    acting, planner = make_arm_planner(env, DynamicsModelEnv.from_env(env, model), search, seed=seed)
    env.set_seed(seed)
    td = env.reset()
    out = {"R": planner.escape_steps, "population": search.population, "generations": search.optim_steps,
           "max_hold": search.max_hold, "ms_per_plan_batch10": _timed(lambda: planner(td.clone()), max(calls // 4, 2))}
    c, actions = time.process_time(), 0

    def counted(t):
        nonlocal actions
        actions += t.batch_size.numel()
        return acting(t)

    res = evaluate(env, counted, 20)
    out["ms_per_action_in_loop"] = round((time.process_time() - c) / actions * 1e3, 2)  # incl. env stepping
    out["plans_per_action"] = round(acting.plans / actions, 3) if hasattr(acting, "plans") else 1.0
    out["success_rate_20_episodes"] = res["success_rate"]
    return out


def fit_scaling(sizes: list[int], iterations: int, seed: int) -> dict:
    env = make_env("zoo:reach-2dof", num_envs=50)
    data = random_transitions(env, max(sizes), seed=seed)
    out = {}
    for n in sizes:
        model = GPDynamics(iterations=iterations, input_dims=range(2))
        row = _fit_timed(model, data[:n])
        row["s_per_iteration_cpu"] = round(row["cpu_s"] / max(iterations, 1), 4)
        obs, act = data["observation"][:32], data["action"][:32]
        row["predict_32"] = _timed(lambda: model.predict(obs, act, with_std=False), 20)
        out[str(n)] = row
    return out


def plot_fit_scaling(table: dict, path: str) -> None:
    """GP fit seconds (and seconds per Adam step) vs transitions, log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted(int(k) for k in table if k.isdigit())
    per_step = [table[str(n)]["s_per_iteration_cpu"] for n in sizes]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.loglog(sizes, per_step, "o-", label="CPU s per Adam step (exact MLL)")
    ax.loglog(sizes, [per_step[0] * (n / sizes[0]) ** 3 for n in sizes], "--", color="gray", label="∝ N³")
    ax.set(xlabel="transitions N", ylabel="seconds", title=f"GP fit time ({table['iterations']} Adam steps per fit)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--transitions", type=int, default=1000)
    p.add_argument("--gp-iterations", type=int, default=50)
    p.add_argument("--calls", type=int, default=20)
    p.add_argument("--sizes", type=int, nargs="*", default=[100, 250, 500, 1000, 2000])
    p.add_argument("--scaling-iterations", type=int, default=None,
                   help="Adam steps per fit in the fit-vs-size table (default: --gp-iterations)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    p.add_argument("--plot", default=None, help="write the GP fit-time-vs-size curve to this PNG")
    p.add_argument("--skip-planning", action="store_true", help="only the fit-vs-size table (and --plot)")
    args = p.parse_args(argv)
    if args.quick:
        args.transitions, args.gp_iterations, args.calls, args.sizes = 200, 10, 3, [100, 200]
    scaling_iterations = args.gp_iterations if args.scaling_iterations is None else args.scaling_iterations
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    results = {"torch_threads": 1, "planning": {}, "gp_fit_vs_size": {}}
    for name in () if args.skip_planning else ("reach-2dof", "reach-4dof"):
        results["planning"][name] = planning(name, args.transitions, args.gp_iterations, args.calls, args.seed)
    results["gp_fit_vs_size"] = {"iterations": scaling_iterations, **fit_scaling(args.sizes, scaling_iterations, args.seed)}
    if args.plot:
        plot_fit_scaling(results["gp_fit_vs_size"], args.plot)
        results["plot"] = args.plot
    results["load_average"] = os.getloadavg()[0]
    results["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
