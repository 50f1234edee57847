"""MT3 (Vitiello, Dreczkowski, Johns, Science Robotics 2025): one demo per task, retrieval + alignment + interaction.

1. library: ``--demos-per-task K`` scripted demos of each of ``--tasks N`` ``zoo:tabletop`` tasks
   (seen instances), written to ``OUT/library.hdf5`` (or ``--library PATH``, reused);
2. the encoder (``--encoder pointnet``: an autoencoder trained on the library's clouds; ``d2``:
   the fixed histogram) and, for the BC methods, the BC heads, trained on the library;
3. evaluation: ``--episodes E`` new poses of each task (``seen``) and of the same tasks on
   held-out instances (``unseen``), with the failure breakdown MT3 reports (wrong retrieval,
   pose error, alignment failure, interaction failure), pose errors against the simulator's
   truth and the time spent on retrieval + pose estimation: ``OUT/results.json``.

    python recipes/mt3.py --tasks 120 --demos-per-task 1 --method ret-ret
    python recipes/mt3.py --tasks 30 --demos-per-task 3 --method mono-bc
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Literal

import numpy as np

from robozoo.collectors.retrieval.evaluation import run_episode, summarise
from robozoo.collectors.retrieval.library import build_library, read_library, write_library
from robozoo.collectors.retrieval.policy import make_policy
from robozoo.common import RunConfig, RunOutputs, apply_smoke, parse_config, seed_everything
from robozoo.envs import make_env
from robozoo.envs.tabletop import spread_tasks


@dataclasses.dataclass(frozen=True)
class Config(RunConfig):
    """MT3's retrieval policies (or their BC alternatives) over the zoo:tabletop task family."""

    tasks: int = 120
    """tasks (skill x object instance), spread evenly over the skills"""
    demos_per_task: int = 1
    """demos of each task in the library"""
    method: Literal["ret-ret", "ret-bc", "bc-ret", "bc-bc", "mono-bc"] = "ret-ret"
    """alignment-interaction: retrieval (ret) or BC; mono-bc: one BC policy over whole trajectories"""
    encoder: Literal["pointnet", "d2"] = "pointnet"
    """cloud embedding for retrieval and the BC inputs"""
    episodes: int = 2
    """evaluation episodes per task and split"""
    splits: str = "seen,unseen"
    """seen: new poses of the demos' objects; unseen: held-out instances of the same classes"""
    library: str | None = None
    """an existing library file (default: OUT/library.hdf5, recorded if missing)"""
    encoder_steps: int = 1500
    """PointNet autoencoder training steps"""
    bc_steps: int = 3000
    """BC training steps"""
    out: str = "runs/mt3"


#: What --smoke changes: 6 tasks (one per kind of skill), 1 episode each, short training.
SMOKE = dict(tasks=6, episodes=1, encoder_steps=50, bc_steps=50)


def main(cfg: Config) -> dict:
    cfg = apply_smoke(cfg, SMOKE)
    seed_everything(cfg.seed)
    out = Path(cfg.out)
    splits = [s.strip() for s in cfg.splits.split(",") if s.strip()]
    bad = [s for s in splits if s not in ("seen", "unseen")]
    if bad or not splits:
        raise SystemExit(f"--splits: expected a comma list of seen, unseen; got {cfg.splits!r}")
    tasks = {s: spread_tasks(cfg.tasks, s) for s in splits}
    seen = spread_tasks(cfg.tasks, "seen")
    run = RunOutputs(cfg.out, cfg, total_env_steps=cfg.episodes * sum(len(t) for t in tasks.values()),
                     logger=cfg.logger, resume=cfg.resume)
    t0 = time.perf_counter()
    path = Path(cfg.library) if cfg.library else out / "library.hdf5"
    if not path.exists():
        write_library(path, build_library(seen, cfg.demos_per_task, seed=cfg.seed))
        print(f"recorded {cfg.demos_per_task} demo(s) of each of {len(seen)} tasks to {path} "
              f"({time.perf_counter() - t0:.0f} s)")
    library = read_library(path)
    policy = make_policy(cfg.method, library, encoder=cfg.encoder, encoder_steps=cfg.encoder_steps,
                         bc_steps=cfg.bc_steps, seed=cfg.seed)
    demo_poses = {i: d.meta["object_pose"] for i, d in enumerate(library)}
    results, done = {}, 0
    for split, split_tasks in tasks.items():
        episodes = []
        for i, task in enumerate(split_tasks):
            env = make_env("zoo:tabletop", task=task)
            env.set_seed(10_000 * (cfg.seed + 1) + 100 * i + (0 if split == "seen" else 50))  # not the library's
            for _ in range(cfg.episodes):
                episodes.append(run_episode(env, policy, task, demo_poses))
            env.close()
            done += cfg.episodes
            run.advance(cfg.episodes)
            run.log({f"eval/{split}_success": float(np.mean([e["success"] for e in episodes]))}, done)
        results[split] = summarise(episodes, split)
        (out / f"episodes_{split}.json").write_text(json.dumps(episodes, indent=1))
    summary = dict(method=cfg.method, encoder=cfg.encoder, demos_per_task=cfg.demos_per_task, tasks=len(seen),
                   library=str(path), wall_s=time.perf_counter() - t0, **results)
    (out / "results.json").write_text(json.dumps(summary, indent=1))
    run.finish({k: v for k, v in summary.items() if not isinstance(v, dict)})
    for split, r in results.items():
        skills = ", ".join(f"{k} {v:.0%}" for k, v in r["per_skill"].items())
        print(f"{cfg.method} ({cfg.encoder}, {cfg.demos_per_task} demo/task) {split}: {r['success']:.1%} over "
              f"{r['tasks']} tasks x {cfg.episodes} ({skills}); failures {r['failures']}")
    return summary


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
