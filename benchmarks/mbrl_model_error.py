"""One-step model error of the MBRL recipe's GP on its own test episodes: the flat model vs the learned forward kinematics.

    python benchmarks/mbrl_model_error.py [--task zoo:reach-4dof] [--seed 1] [-- recipe flags]

Runs ``recipes/mbrl_arm.py``'s loop as the recipe does (warm-up, online plan/act/refit, the final model on
``--eval-episodes`` test targets), keeps the test episodes, then fits the flat GP (``--no-learned-fk``) and the
learned-FK GP on the same online data and prints, as JSON, each one's end-effector error on the test steps
(mean, median, 90th percentile, mm) and, for each failed test episode, its final and closest distance to the
target, how many joints end at a limit, and the model's error near the target (within 5 cm).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
import mbrl_arm  # noqa: E402
from torchrl.envs import InitTracker, TransformedEnv  # noqa: E402

from robozoo.agents import DynamicsModelEnv, make_arm_planner  # noqa: E402
from robozoo.agents.dynamics import random_transitions  # noqa: E402
from robozoo.collectors.rollout import run_episodes  # noqa: E402
from robozoo.common import parse_config, seed_everything  # noqa: E402
from robozoo.envs import make_env  # noqa: E402
from robozoo.trainers import model_based_online, model_rows  # noqa: E402


def eef_error_mm(model, steps, dof: int) -> torch.Tensor:
    pred, _ = model.predict(steps["observation"], steps["action"], with_std=False)
    return (pred[:, dof:dof + 3] - steps["next", "observation"][:, dof:dof + 3]).norm(dim=-1) * 1e3


def main(argv: list[str]) -> dict:
    cfg = parse_config(mbrl_arm.Config, ["--task", "zoo:reach-4dof", "--seed", "1", *argv])
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    env, eval_env = (TransformedEnv(make_env(cfg.task, **mbrl_arm.env_options(cfg)), InitTracker()) for _ in range(2))
    env.set_seed(cfg.seed), eval_env.set_seed(cfg.seed + 1)
    data = model_rows(random_transitions(env, cfg.warmup, seed=cfg.seed))
    model = mbrl_arm.make_model(cfg, env).fit(data)
    acting, _ = make_arm_planner(env, DynamicsModelEnv.from_env(env, model), cfg.search, seed=cfg.seed)
    data, _ = model_based_online(env, model, acting, data, episodes=cfg.train_episodes, refit_every=cfg.refit_every,
                                 max_transitions=cfg.max_transitions, final_refit=cfg.final_refit)
    arm, dof = env.base_env.arm, env.base_env.arm.dof
    episodes = list(run_episodes(eval_env, acting, cfg.eval_episodes, keep_steps=True))
    steps = torch.cat([e.steps.select("observation", "action", ("next", "observation")) for e in episodes])
    out = {"task": cfg.task, "seed": cfg.seed, "learned_fk_in_the_loop": cfg.learned_fk, "transitions": len(data),
           "test_steps": len(steps), "success_rate": sum(e.success for e in episodes) / len(episodes)}
    for name, learned_fk in (("flat", False), ("learned_fk", True)):
        m = mbrl_arm.make_model(mbrl_arm.Config(**{**vars(cfg), "learned_fk": learned_fk}), env).fit(data)
        err = eef_error_mm(m, steps, dof)
        out[name] = {q: round(float(v), 2) for q, v in
                     (("mean_mm", err.mean()), ("median_mm", err.median()), ("p90_mm", err.quantile(0.9)))}
    low, high = torch.tensor(arm.low), torch.tensor(arm.high)
    out["failures"] = []
    for e in episodes:
        if e.success:
            continue
        nxt, obs = e.steps["next", "observation"], e.steps["observation"]
        d = (nxt[:, dof:dof + 3] - nxt[:, dof + 3:dof + 6]).norm(dim=-1)
        near = (obs[:, dof:dof + 3] - obs[:, dof + 3:dof + 6]).norm(dim=-1) < 0.05
        err = eef_error_mm(model, e.steps, dof)
        q = nxt[-1, :dof]
        out["failures"].append({"final_cm": round(float(d[-1]) * 100, 1), "closest_cm": round(float(d.min()) * 100, 1),
                                "joints_at_limit": int(((q - low).abs() < 1e-3).sum() + ((q - high).abs() < 1e-3).sum()),
                                "error_near_target_mm": round(float(err[near].mean()), 1) if near.any() else None})
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
