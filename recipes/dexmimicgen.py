"""DexMimicGen (Jiang et al., ICRA 2025): multi-arm MimicGen — a few two-arm source demos -> many.

1. sources: ``--sources N`` successful scripted demos of a two-arm task (per-arm poses, gripper
   commands and subtask signals) written to ``DIR/sources.hdf5``, or ``--sources PATH``;
2. generate ``--generate`` demos under the task's multi-arm spec (parallel subtasks,
   coordination, ordering) on ``--workers`` processes (or ``--backend ray``): ``DIR/demo.hdf5``,
   ``DIR/demo_failed.hdf5``, ``DIR/stats.json``;
3. print the generation rate. ``--coordination replay|transform|translate`` and
   ``--no-ordering`` are the paper's ablations; ``--method demo_noise`` its baseline.

    python recipes/dexmimicgen.py --task TwoArmLift --sources 10 --generate 100
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Literal

from robozoo.collectors import write_demo_video
from robozoo.collectors.mimicgen import GenerationShortfall, generate, multi_arm_spec, progress_logger, sources_file
from robozoo.common import RunConfig, RunOutputs, apply_smoke, parse_config, seed_everything
from robozoo.envs import make_env
from robozoo.replay import read_demos


@dataclasses.dataclass(frozen=True)
class Config(RunConfig):
    """Generate two-arm demos with DexMimicGen from a few scripted source demos."""

    task: str = "TwoArmLift"
    """a built-in multi-arm spec: TwoArmLift, TwoArmLiftDex (dexterous hands), TwoArmLiftGR1 (humanoid),
    TwoArmHandover, TwoArmTransport"""
    sources: str = "10"
    """source demos: a number of scripted demos to record, or a path to an HDF5 file with datagen info"""
    generate: int = 100
    """generated demos to keep (successes)"""
    method: Literal["mimicgen", "demo_noise"] = "mimicgen"
    """mimicgen (DexMimicGen's generator), or demo_noise (the baseline)"""
    coordination: Literal["default", "transform", "translate", "replay"] = "default"
    """every coordination's transform (default: the task spec's)"""
    ordering: bool = True
    """keep the ordering constraints (--no-ordering: the ablation)"""
    workers: int = 2
    """worker processes (0: this process)"""
    backend: Literal["process", "ray"] = "process"
    """worker processes, or Ray tasks"""
    max_attempts: int | None = None
    """give up after this many attempts (default 20 x --generate)"""
    horizon: int | None = None
    """env steps per attempt at most (default: the task spec's, 300; Transport 500)"""
    video: bool = True
    """write DIR/demo_0.mp4: the first generated demo, re-rendered"""
    out: str = "runs/dexmimicgen"


#: What --smoke changes: 2 sources, a few attempts in this process.
SMOKE = dict(sources="2", generate=1, workers=0, max_attempts=3, video=False)


def main(cfg: Config) -> dict:
    cfg = apply_smoke(cfg, SMOKE)
    seed_everything(cfg.seed)
    out = Path(cfg.out)
    spec = multi_arm_spec(cfg.task, mode=None if cfg.coordination == "default" else cfg.coordination,
                          ordering=cfg.ordering)
    run = RunOutputs(cfg.out, cfg, total_env_steps=cfg.generate, logger=cfg.logger, resume=cfg.resume)
    horizon = cfg.horizon or spec.horizon
    path = sources_file(cfg.sources, spec, out, horizon=horizon, seed=cfg.seed, resume=cfg.resume)
    env_kwargs = {**spec.env_kwargs, "horizon": horizon}
    try:
        stats = generate(path, cfg.generate, out, spec, env_kwargs=env_kwargs, workers=cfg.workers,
                         backend=cfg.backend, seed=cfg.seed, max_attempts=cfg.max_attempts, method=cfg.method,
                         progress=progress_logger(run, cfg.generate), guarantee=not cfg.smoke, resume=cfg.resume)
    except GenerationShortfall as err:  # what succeeded is written: finish the run's outputs, then say so
        stats, short = err.stats, err
    else:
        short = None
    summary = {**stats, "sources_file": str(path), "demos_file": str(out / "demo.hdf5") if stats["successes"] else None}
    if cfg.video and stats["successes"]:  # one generated demo, re-rendered from its states
        episode = read_demos(out / "demo.hdf5", demos=["demo_0"])[0][0]
        summary["video"] = str(write_demo_video(make_env(spec.env, **env_kwargs), episode, out / "demo_0.mp4"))
    run.finish(summary)
    if short is not None:
        raise SystemExit(f"recipes/dexmimicgen.py: {short}")
    print(f"{cfg.method} on {spec.env}: {stats['successes']} successes in {stats['attempts']} attempts "
          f"(generation rate {stats['generation_rate']:.1%}), {stats['wall_s']:.0f} s, "
          f"{stats['env_steps_per_s']:.0f} env steps/s on {cfg.workers} worker(s); wrote {out / 'demo.hdf5'}")
    return summary


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
