"""Scripted-expert success rates: 50 evaluation episodes per task, printed as one JSON object.

    python benchmarks/experts.py [--episodes 50] [--seed 0] [--only zoo:reach-2dof ...]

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
}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", nargs="*", default=None)
    args = p.parse_args(argv)
    results = {}
    for spec, options in TASKS.items():
        if args.only and spec not in args.only or spec not in EXPERTS:
            continue
        env = make_env(spec, **options)
        env.set_seed(args.seed)
        t0 = time.perf_counter()
        res = evaluate(env, make_expert(env), args.episodes)
        results[spec] = {
            "success_rate": res["success_rate"], "return_mean": round(res["return_mean"], 3),
            "length_mean": res["length_mean"], "episodes": res["episodes"], "seed": args.seed,
            "wall_s": round(time.perf_counter() - t0, 1),
        }
        env.close()
    print(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
