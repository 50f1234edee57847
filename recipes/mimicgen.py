"""MimicGen (Mandlekar et al., CoRL 2023): a few scripted source demos -> many generated ones.

1. sources: ``--sources N`` successful scripted-expert demos (with datagen info) written to
   ``DIR/sources.hdf5``, or ``--sources PATH`` an existing file (run ``prepare`` on a robomimic
   file recorded elsewhere first);
2. generate ``--generate`` demos on ``--workers`` processes (or ``--backend ray``):
   ``DIR/demo.hdf5``, ``DIR/demo_failed.hdf5``, ``DIR/stats.json``;
3. print the generation rate, time per demo and env steps/s.

    python recipes/mimicgen.py --task Stack --sources 10 --generate 1000 [--strategy random] [--workers 2]
    python recipes/mimicgen.py --task Lift --method demo_noise        # the Demo-Noise baseline
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Literal

from robozoo.collectors.mimicgen import GenerationShortfall, generate, progress_logger, sources_file, task_spec
from robozoo.common import RunConfig, RunOutputs, apply_smoke, parse_config, seed_everything


@dataclasses.dataclass(frozen=True)
class Config(RunConfig):
    """Generate demos with MimicGen from a few scripted source demos."""

    task: str = "Lift"
    """robosuite task with a built-in spec (Lift, Stack, NutAssemblySquare, PickPlaceCan)"""
    sources: str = "10"
    """source demos: a number of scripted demos to record, or a path to an HDF5 file with datagen info"""
    generate: int = 1000
    """generated demos to keep (successes)"""
    method: Literal["mimicgen", "demo_noise"] = "mimicgen"
    """mimicgen, or demo_noise (replay a source's actions with noise from a new initial state)"""
    strategy: Literal["default", "random", "nearest_neighbor_object", "nearest_neighbor_robot_distance"] = "default"
    """source selection (default: the task spec's, nearest-neighbour by object for the built-ins)"""
    action_noise: float = 0.05
    """σ of the action noise (MimicGen: 0.05)"""
    settle_tolerance: float | None = None
    """hold the last waypoint before a gripper change until the eef is this close (m); None: never (MimicGen)"""
    workers: int = 2
    """worker processes (0: this process)"""
    backend: Literal["process", "ray"] = "process"
    """worker processes, or Ray tasks"""
    ray_address: str | None = None
    """an existing Ray cluster's address (default: a local one with --workers CPUs)"""
    max_attempts: int | None = None
    """give up after this many attempts (default 20 x --generate)"""
    horizon: int = 400
    """env steps per attempt at most"""
    out: str = "runs/mimicgen"


#: What --smoke changes: 2 sources, a few attempts in this process.
SMOKE = dict(sources="2", generate=2, workers=0, max_attempts=6)


def main(cfg: Config) -> dict:
    cfg = apply_smoke(cfg, SMOKE)
    seed_everything(cfg.seed)
    out = Path(cfg.out)
    overrides = {"action_noise": cfg.action_noise}
    if cfg.strategy != "default":
        overrides["selection"] = cfg.strategy
    spec = dataclasses.replace(task_spec(cfg.task, **overrides), settle_tolerance=cfg.settle_tolerance)
    run = RunOutputs(cfg.out, cfg, total_env_steps=cfg.generate, logger=cfg.logger, resume=cfg.resume)
    path = sources_file(cfg.sources, spec, out, horizon=cfg.horizon, seed=cfg.seed, resume=cfg.resume)
    try:
        stats = generate(path, cfg.generate, out, spec, env_kwargs={"horizon": cfg.horizon}, workers=cfg.workers,
                         backend=cfg.backend, ray_address=cfg.ray_address, seed=cfg.seed, max_attempts=cfg.max_attempts,
                         method=cfg.method, noise=cfg.action_noise, progress=progress_logger(run, cfg.generate),
                         guarantee=not cfg.smoke, resume=cfg.resume)
    except GenerationShortfall as err:  # what succeeded is written: finish the run's outputs, then say so
        stats, short = err.stats, err
    else:
        short = None
    summary = {**stats, "sources_file": str(path), "demos_file": str(out / "demo.hdf5") if stats["successes"] else None}
    run.finish(summary)
    if short is not None:
        raise SystemExit(f"recipes/mimicgen.py: {short}")
    print(f"{cfg.method} on {spec.env}: {stats['successes']} successes in {stats['attempts']} attempts "
          f"(generation rate {stats['generation_rate']:.1%}), {stats['wall_s']:.0f} s, "
          f"{stats['seconds_per_demo'] or float('nan'):.2f} s per demo, {stats['env_steps_per_s']:.0f} env steps/s "
          f"on {cfg.workers} worker(s); wrote {out / 'demo.hdf5'}")
    return summary


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
