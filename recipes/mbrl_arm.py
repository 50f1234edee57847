"""MBRL for arm control (the M.Eng. thesis): a learned dynamics model + CMA-ES action search, optionally
distilled into an actor network (MBRL+AN), compared with analytic IK.

    python recipes/mbrl_arm.py [--task|--env zoo:reach-2dof|twin:braccio] [--camera sim|none] [--model gp|nn|svr|kinematics|ik]
        [--planner cmaes|cem|mppi] [--distill] [--noise 0.1] [--seed N] [--smoke] [--out DIR]

Random warm-up transitions → fit → plan / act / refit (:func:`robozoo.trainers.model_based_online`) → the final
model plans on fresh test targets; ``--distill`` then evaluates an actor regressed on the planner's choices.
``--model ik`` is analytic IK, ``--model kinematics`` the ideal model. The study: ``benchmarks/mbrl_study.py``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from typing import Annotated, Literal

import torch
import tyro
from torchrl.envs import InitTracker, TransformedEnv

from robozoo.agents import ArmSearch, DynamicsModelEnv, make_arm_planner
from robozoo.agents.dynamics import make_arm_dynamics, random_transitions
from robozoo.collectors import evaluate, make_ik_baseline
from robozoo.common import RunConfig, RunOutputs, apply_smoke, parse_config, resolve_device, seed_everything
from robozoo.envs import make_env
from robozoo.trainers import (TimedPolicy, collect_planner_dataset, distill_actor, log_and_checkpoint,
                              model_based_online, model_rows)


@dataclasses.dataclass(frozen=True)
class Config(RunConfig):
    """One MBRL run."""

    task: Annotated[str, tyro.conf.arg(aliases=("--env",))] = "zoo:reach-2dof"
    """(or --env, the other recipes' name) zoo:reach-2dof | -3dof | -4dof | zoo:place-2d | twin:braccio (the Braccio's twin behind its driver) | real:braccio"""
    camera: str = "sim"
    """twin:braccio: sim (targets detected by its RGB-D camera) or none (true targets: privileged)"""
    model: Literal["gp", "nn", "svr", "kinematics", "ik"] = "gp"
    """dynamics model (ik: the analytic-IK controller, no model)"""
    distill: bool = False
    """MBRL+AN: regress an actor on the planner's actions and evaluate the actor alone"""
    noise: float = 0.0
    """uniform actuation noise, a fraction of the commanded step (0-0.2)"""
    num_envs: int = 10
    """arms stepped (and planned for) together"""
    warmup: int = 300
    """random-action transitions before the first fit"""
    train_episodes: int = 20
    """online plan/act/append/refit episodes"""
    refit_every: int = 200
    """transitions between refits during the online phase"""
    learned_fk: bool = True
    """joint model + learned forward kinematics (ForwardKinematicsDynamics); --no-learned-fk: the thesis' flat model"""
    joint_limits: bool = True
    """feed the model the joint step the controller commands at the joint limits (JointLimitedDynamics)"""
    final_refit: bool = True
    """refit once more on everything collected when the online phase ends"""
    max_transitions: int = 1000
    """the model fits on the most recent this many transitions (exact GP cost grows as N^3)"""
    gp_iterations: int = 50
    """Adam steps of the GP's marginal-likelihood fit"""
    search: Annotated[ArmSearch, tyro.conf.OmitArgPrefixes] = ArmSearch()
    """the action search (robozoo.agents.ArmSearch)"""
    eval_episodes: int = 50
    """test targets"""
    distill_episodes: int = 30
    """planner episodes on the training env whose (state, action) pairs the actor regresses on"""
    distill_resets: int = 100
    """also label this many fresh start states with the planner (wider coverage than the episodes' paths)"""
    distill_steps: int = 3000
    """Adam steps of the actor regression"""
    torch_threads: int = 1
    """intra-op threads"""
    device: str = "cpu"
    """where --model nn and the --distill actor train (cuda: a GPU); the gp and svr fit on the CPU, the envs step there"""
    out: str = "runs/mbrl_arm"


#: What --smoke changes (fields left at their defaults): seconds, on the 2-DoF arm (tests/test_mbrl_recipe.py).
SMOKE = dict(warmup=200, train_episodes=10, refit_every=400, gp_iterations=20, eval_episodes=10, distill_episodes=10, distill_steps=500)


def env_options(cfg: Config) -> dict:
    """The zoo arms are batched, with simulated actuation noise; the Braccio is one arm (whole-degree servos)."""
    hardware = {"twin": dict(camera=cfg.camera), "real": {}}.get(cfg.task.split(":")[0])
    return dict(num_envs=cfg.num_envs, noise=cfg.noise) if hardware is None else dict(num_envs=1, **hardware)


def make_model(cfg: Config, env):
    """The dynamics model on the joints and the action (:func:`robozoo.agents.dynamics.make_arm_dynamics`)."""
    options = {"gp": {"iterations": cfg.gp_iterations, "seed": cfg.seed}, "svr": {}, "kinematics": {}}.get(
        cfg.model, {"seed": cfg.seed, "device": resolve_device(cfg.device)})  # nn
    return make_arm_dynamics(cfg.model, env.arm, env.max_delta, learned_fk=cfg.learned_fk, joint_limits=cfg.joint_limits, **options)


def run(cfg: Config) -> dict:
    """One run: returns (and writes to ``DIR/summary.json``) success rate, fit and planning times. Checkpointed at
    each online refit; ``--resume`` continues exactly (:func:`robozoo.trainers.model_based_online`)."""
    if resolve_device(cfg.device).type != "cpu" and not (cfg.model == "nn" or cfg.distill):  # before the run folder
        raise ValueError(f"--device {cfg.device} trains --model nn and the --distill actor; --model {cfg.model} fits on "
                         "the CPU: pass --device cpu, or --model nn, or --distill")
    out = RunOutputs(cfg.out, cfg, total_env_steps=cfg.warmup + 50 * cfg.train_episodes, logger=cfg.logger, resume=cfg.resume)
    resume = out.load_checkpoint()
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    env, eval_env = (TransformedEnv(make_env(cfg.task, **env_options(cfg)), InitTracker()) for _ in range(2))  # re-plan at resets
    env.set_seed(cfg.seed), eval_env.set_seed(cfg.seed + 1)
    result: dict = {"task": cfg.task, "model": cfg.model, "planner": cfg.search.planner, "distill": cfg.distill,
                    "noise": cfg.noise, "seed": cfg.seed, "fit_s": 0.0}
    if cfg.model == "ik":
        policy = TimedPolicy(make_ik_baseline(env))
    else:
        data = None if cfg.model == "kinematics" else model_rows(random_transitions(env, cfg.warmup, seed=cfg.seed))
        model, t0 = make_model(cfg, env), time.perf_counter()
        model.fit(data)
        result["fit_s"] = time.perf_counter() - t0
        acting, planner = make_arm_planner(env, DynamicsModelEnv.from_env(env, model), cfg.search, seed=cfg.seed)
        if cfg.model != "kinematics":
            data, online = model_based_online(env, model, acting, data, episodes=cfg.train_episodes, resume=resume,
                                              refit_every=cfg.refit_every, max_transitions=cfg.max_transitions,
                                              final_refit=cfg.final_refit, on_refit=log_and_checkpoint(out, cfg.warmup))
            result.update(online, fit_s=result["fit_s"] + online["refit_s"], transitions=len(data))
        policy = TimedPolicy(acting)
    res = evaluate(eval_env, policy, cfg.eval_episodes)
    result.update(getattr(eval_env.base_env, "hardware_report", dict)())  # the Braccio: detection errors, refusals
    result.update(success_rate=res["success_rate"], return_mean=res["return_mean"], length_mean=res["length_mean"],
                  plan_ms_per_action=policy.ms_per_action, plan_cpu_ms_per_action=policy.cpu_ms_per_action,
                  env_steps=(0 if cfg.model in ("ik", "kinematics") else cfg.warmup) + result.get("online_env_steps", 0))
    if cfg.distill:
        t0 = time.perf_counter()
        dataset = collect_planner_dataset(env, planner, cfg.distill_episodes, reset_states=cfg.distill_resets, acting=acting)
        fitted = distill_actor(dataset, steps=cfg.distill_steps, seed=cfg.seed, device=resolve_device(cfg.device))
        res = evaluate(eval_env, actor := TimedPolicy(fitted.actor), cfg.eval_episodes)
        result.update(planner_success_rate=result["success_rate"], success_rate=res["success_rate"], length_mean=res["length_mean"],
                      distill_s=time.perf_counter() - t0, distill_pairs=len(dataset), actor_ms_per_action=actor.ms_per_action, distill_val_mse=fitted.val_mse)
    return json.loads(out.finish(result)["summary"].read_text())  # + wall_s (over resumed sessions), config


def main(cfg: Config) -> dict:
    """One run (``--smoke``: a budget of seconds); returns the summary."""
    cfg = apply_smoke(cfg, SMOKE)  # the smoke budget, except where a flag was given explicitly
    print(json.dumps(result := run(cfg), indent=2))  # (the env refuses a --noise outside [0, 0.2], naming the range)
    return result


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
