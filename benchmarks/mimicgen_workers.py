"""MimicGen generation throughput with 1 and 2 worker processes, in one run, printed as JSON.

    python benchmarks/mimicgen_workers.py [--task Lift] [--sources runs/mg_lift/sources.hdf5] [--demos 40]

Records 10 source demos first when ``--sources`` is not given. Each setting generates
``--demos`` successes from the same sources and seed; the ratio is demos per second of
the wall time, each worker process's start-up (imports, env construction) included.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from robozoo.collectors import make_expert  # noqa: E402
from robozoo.collectors.mimicgen import collect_sources, generate, task_spec  # noqa: E402
from robozoo.envs import make_env  # noqa: E402
from robozoo.replay import write_demos  # noqa: E402


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="Lift")
    p.add_argument("--sources", default=None)
    p.add_argument("--demos", type=int, default=40)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--horizon", type=int, default=400)
    args = p.parse_args(argv)
    spec = task_spec(args.task)
    tmp = Path(tempfile.mkdtemp(prefix="mg_bench_"))
    sources = args.sources
    if sources is None:
        env = make_env(spec.env, horizon=args.horizon)
        env.set_seed(0)
        sources = write_demos(tmp / "sources.hdf5", collect_sources(env, make_expert(env), 10), env.dataset_meta())
    results = {"task": spec.env, "demos": args.demos, "cpus": os.cpu_count(), "runs": {}}
    for w in args.workers:
        t0 = time.perf_counter()
        stats = generate(sources, args.demos, tmp / f"w{w}", spec, env_kwargs={"horizon": args.horizon}, workers=w,
                         seed=0)
        wall = time.perf_counter() - t0
        results["runs"][w] = {"wall_s": round(wall, 1), "demos_per_s": round(args.demos / wall, 3),
                              "generation_rate": stats["generation_rate"], "env_steps_per_s": stats["env_steps_per_s"]}
    base = results["runs"][args.workers[0]]["demos_per_s"]
    results["speedup_vs_first"] = {w: round(r["demos_per_s"] / base, 2) for w, r in results["runs"].items()}
    print(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
