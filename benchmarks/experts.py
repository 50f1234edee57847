"""Scripted-expert success rates: 50 evaluation episodes per task, printed as one JSON object.

    python benchmarks/experts.py [--episodes 50] [--seed 0] [--only zoo:reach-2dof ...]
    python benchmarks/experts.py --only none --tabletop 8 --episodes 2   # every zoo:tabletop task (MT3's family)
    python benchmarks/experts.py --only TwoArmLiftDex TwoArmLiftGR1       # DexMimicGen's hand / humanoid variants

Episode success = ``success`` true at some step (robomimic's convention).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from robozoo.collectors import EXPERTS, evaluate, make_expert  # noqa: E402
from robozoo.envs import make_env  # noqa: E402

#: spec -> options (the zoo arms batched; the others unbatched, as their experts are stateless)
TASKS = {
    "zoo:reach-2dof": {"num_envs": 10},
    "zoo:reach-3dof": {"num_envs": 10},
    "zoo:reach-4dof": {"num_envs": 10},
    "zoo:kinova-reach": {},
    "dmc:reacher-easy": {},
    "robosuite:Lift": {},
    "robosuite:Stack": {"horizon": 150},
    "robosuite:NutAssemblySquare": {"horizon": 200},
    "robosuite:PickPlaceCan": {"horizon": 250},
    "robosuite:TwoArmLift": {"horizon": 200},
    "robosuite:TwoArmHandover": {"horizon": 300},
    "robosuite:TwoArmTransport": {"horizon": 500},
}


def _variants() -> dict:
    """DexMimicGen's robot variants of a task (their specs' env options): label -> (spec, options)."""
    from robozoo.collectors.mimicgen import MULTI_ARM_TASKS

    return {name: (s.env, {**s.env_kwargs, "horizon": 200}) for name, s in MULTI_ARM_TASKS.items()
            if s.env_kwargs}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", nargs="*", default=None)
    p.add_argument("--tabletop", type=int, default=0, help="also every zoo:tabletop task on this many instances per class")
    args = p.parse_args(argv)
    results = {}
    for label, (spec, options) in ({k: (k, v) for k, v in TASKS.items()} | _variants()).items():
        if args.only and label not in args.only or spec not in EXPERTS:
            continue
        env = make_env(spec, **options)
        env.set_seed(args.seed)
        t0 = time.perf_counter()
        res = evaluate(env, make_expert(env), args.episodes)
        results[label] = {
            "success_rate": res["success_rate"], "return_mean": round(res["return_mean"], 3),
            "length_mean": res["length_mean"], "episodes": res["episodes"], "seed": args.seed,
            "wall_s": round(time.perf_counter() - t0, 1),
        }
        env.close()
    if args.tabletop:
        from robozoo.envs.tabletop import task_family

        ok = {}
        for task in task_family(args.tabletop):
            env = make_env("zoo:tabletop", task=task)
            env.set_seed(args.seed)
            res = evaluate(env, make_expert(env), args.episodes, stop_on_success=True)
            ok.setdefault(task.skill, []).append(res["success_rate"])
            env.close()
        results["zoo:tabletop"] = {skill: sum(v) / len(v) for skill, v in ok.items()} | {
            "tasks": sum(len(v) for v in ok.values()), "episodes_per_task": args.episodes, "seed": args.seed}
    print(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
