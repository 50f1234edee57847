"""`make demo`'s job (until RLPD lands): scripted demos -> HDF5 -> read back -> evaluate.

1. run the task's scripted expert and keep ``--demos`` successful episodes;
2. write them as a robomimic/MimicGen HDF5 file (``DIR/demos.hdf5``);
3. read the file back, check it is bit-exact, and report the success rate of the
   demos *as read from disk*;
4. evaluate the expert for ``--eval-episodes`` fresh episodes.

    python recipes/demo.py [--env zoo:reach-2dof] [--demos 50] [--smoke] [--out DIR]
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import torch

from robozoo.collectors import collect_demos, evaluate, make_expert
from robozoo.common import RunConfig, RunOutputs, parse_config, seed_everything
from robozoo.envs import make_env
from robozoo.replay import read_demos, write_demos


@dataclasses.dataclass(frozen=True)
class Config(RunConfig):
    """Generate scripted demos, round-trip them through HDF5 and evaluate the expert."""

    env: str = "zoo:reach-2dof"
    """task spec (any task with a scripted expert: see robozoo.collectors.EXPERTS)"""
    demos: int = 50
    """number of successful demos to write"""
    eval_episodes: int = 50
    """episodes for evaluating the expert"""
    num_envs: int = 16
    """envs stepped together while collecting and evaluating"""
    out: str = "runs/demo"


def main(cfg: Config) -> dict:
    """Run the job; returns the summary dict (also written to ``DIR/summary.json``)."""
    if cfg.smoke:
        cfg = dataclasses.replace(cfg, demos=min(cfg.demos, 8), eval_episodes=min(cfg.eval_episodes, 8))
    seed_everything(cfg.seed)
    t0 = time.perf_counter()
    run = RunOutputs(cfg.out, cfg, total_env_steps=0, logger=cfg.logger, resume=cfg.resume)
    env = make_env(cfg.env, num_envs=cfg.num_envs)
    env.set_seed(cfg.seed)
    expert = make_expert(env)
    path = Path(cfg.out) / "demos.hdf5"

    ckpt = run.load_checkpoint() if cfg.resume else None
    if ckpt is not None and ckpt.get("demos_written") and path.exists():
        print(f"resuming: demos already written to {path}")
    else:
        ckpt = None
        demos = collect_demos(env, expert, cfg.demos)
        write_demos(path, demos, env.dataset_meta())
        steps = 0
        for ep in demos:
            steps += ep.shape[0]
            run.log({"train/demo_return": float(ep["next", "reward"].sum()), "train/demo_length": ep.shape[0]}, steps)
        run.advance(steps)
        run.save_checkpoint({"demos_written": True, "demos": str(path)}, steps)

    back, meta = read_demos(path)
    if ckpt is None:  # the demos are still in memory: the file must hold them bit for bit
        for i, (a, b) in enumerate(zip(demos, back)):
            keys = set(a.keys(True, True))
            if keys != set(b.keys(True, True)) or not all(torch.equal(a[k], b[k]) for k in keys):
                raise RuntimeError(f"demo {i} read back from {path} differs from the one written")
    demo_success = sum(bool(ep["next", "success"].any()) for ep in back) / len(back)
    env_steps = sum(ep.shape[0] for ep in back)

    result = evaluate(env, expert, cfg.eval_episodes)
    run.log({"eval/success_rate": result["success_rate"] or 0.0, "eval/return_mean": result["return_mean"]}, env_steps)
    summary = {
        "success_rate": result["success_rate"],
        "return_mean": result["return_mean"],
        "env_steps": env_steps + result["env_steps"],
        "wall_s": time.perf_counter() - t0,
        "demos_file": str(path),
        "demos_read_back": len(back),
        "demo_success_rate_from_file": demo_success,
        "eval_episodes": result["episodes"],
    }
    paths = run.finish(summary)
    print(
        f"{cfg.env}: wrote {len(back)} demos to {path} and read them back "
        f"(success rate of the demos on disk {demo_success:.0%}); "
        f"scripted expert success rate over {result['episodes']} episodes: {result['success_rate']:.0%}"
    )
    print(f"run folder: {cfg.out}  summary: {paths['summary']}  plot: {paths['learning_curve']}")
    return summary


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
