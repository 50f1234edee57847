"""MBRL for arm control (the M.Eng. thesis): a learned dynamics model + CMA-ES action search, optionally
distilled into an actor network (MBRL+AN), compared with analytic IK.

    python recipes/mbrl_arm.py [--task zoo:reach-2dof] [--model gp|nn|svr|kinematics|ik] [--planner cmaes|cem|mppi]
        [--distill] [--noise 0.1] [--seed N] [--smoke] [--out DIR]
    python recipes/mbrl_arm.py --study [--seeds 0 1 2] [--out DIR]    # the thesis' whole numerical study

The loop, one function each: random warm-up transitions (motor babbling) → fit the model →
plan / act / append the transition → refit every ``--refit-every`` transitions, for
``--train-episodes`` episodes; then the final model plans on ``--eval-episodes`` fresh targets
(the reported success rate, planning time per action and total model-fit time). ``--distill``
then regresses an actor on the planner's choices (:mod:`robozoo.agents.distill`) and
evaluates the actor alone. ``--model ik`` is the analytic-IK controller (no learning);
``--model kinematics`` the ideal model (the search's own ceiling).

The search: CMA-ES over one action *held* for ``--hold-steps`` steps, scored by the path's
closest predicted approach (``CMAESPlanner(escape_steps=R, escape_when="always")``); a
one-step greedy search (``--hold-steps 0``) stalls against the joint limits
(docs/ARCHITECTURE.md, "MBRL").
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import InitTracker, TransformedEnv

from robozoo.agents.distill import collect_planner_dataset, distill_actor
from robozoo.agents.dynamics import JointLimitedDynamics, make_dynamics, random_transitions
from robozoo.agents.planners import (CMAESPlanner, DynamicsModelEnv, HeldActionPolicy, make_ik_baseline,
                                     zero_value_estimator)
from robozoo.collectors import evaluate
from robozoo.common import RunConfig, apply_smoke, atomic_write, config_to_dict, parse_config, seed_everything


def write_text(path: Path, text: str) -> None:
    """Atomically write a text file (a crash leaves the old file or none, never half of one)."""
    atomic_write(path, lambda f: f.write(text.encode()))
from robozoo.envs import make_env

#: The thesis' numerical studies: task -> actuation noise levels (placing: the thesis names none; ours).
STUDY = {
    "zoo:reach-2dof": (0.0, 0.025, 0.05, 0.075, 0.1, 0.15, 0.2),
    "zoo:place-2d": (0.0, 0.1, 0.2),
    "zoo:reach-3dof": (0.0, 0.05, 0.1),
    "zoo:reach-4dof": (0.0, 0.05, 0.1),
}
#: The study's runs: (label, --model, --distill). The GP run distils, so it gives two rows: its planner is
#: MBRL(GPR), its actor MBRL(GPR)+AN (the thesis trains the AN on that same MBRL(GPR) agent's choices).
METHODS = (("IK", "ik", False), ("MBRL(GPR)", "gp", True), ("MBRL(ANN)", "nn", False), ("MBRL(SVR)", "svr", False))


@dataclasses.dataclass(frozen=True)
class Config(RunConfig):
    """One MBRL run (or, with --study, the thesis' table)."""

    task: str = "zoo:reach-2dof"
    """zoo:reach-2dof | zoo:reach-3dof | zoo:reach-4dof | zoo:place-2d"""
    model: Literal["gp", "nn", "svr", "kinematics", "ik"] = "gp"
    """dynamics model (ik: the analytic-IK controller, no model)"""
    planner: Literal["cmaes", "cem", "mppi"] = "cmaes"
    """action search on the model (cem/mppi: torchrl's planners on the same model env)"""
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
    joint_limits: bool = True
    """feed the model the joint step the controller commands at the joint limits (JointLimitedDynamics); False:
    the raw action, whose saturation at a limit the smooth model must learn (and rounds off)"""
    final_refit: bool = True
    """refit once more on everything collected when the online phase ends (else the final model misses the
    transitions since the last refit: up to refit_every - 1 of ~300 online ones on the 2-DoF arm)"""
    max_transitions: int = 1000
    """the model fits on the most recent this many transitions (exact GP cost grows as N^3)"""
    gp_iterations: int = 50
    """Adam steps of the GP's marginal-likelihood fit"""
    hold_steps: int | None = None
    """R, steps the searched action is held for; None: enough to cross the widest joint range at full speed"""
    max_hold: int = 8
    """the most steps one held-action plan is acted on before planning again (HeldActionPolicy: sooner at the
    plan's predicted closest approach and at an episode's start); 1 plans every step. Measured (2-DoF, GP, 10 %
    noise, seed 0, 50 targets): 1 -> 92 %, 114 ms/action; 8 -> 90 %, 30 ms/action"""
    horizon: int = 1
    """H, action-sequence length of the search (CEM/MPPI need H >= 1 too)"""
    optim_steps: int = 10
    """search iterations per action (CMA-ES generations, CEM/MPPI steps)"""
    population: int = 16
    """candidates per iteration"""
    sigma: float = 1.0
    """CMA-ES's initial step size (action units; the box is [-1, 1])"""
    escape_tol: float = 1e-4
    """the held path's score is its closest predicted approach less this per step (metres), so sooner wins ties.
    Ideal model, 50 targets x seeds 1, 2 (2/3/4-DoF, place-2d): these defaults (sigma 1, 16 x 10) 100/100, 94/84,
    92/92, 100/100 %; sigma 0.5, 32 x 15, tol 1e-3: 98/100, 94/96, 86/90, 100/100 % at 3x the model calls"""
    eval_episodes: int = 50
    """test targets"""
    distill_episodes: int = 30
    """planner episodes on the training env whose (state, action) pairs the actor regresses on"""
    distill_resets: int = 100
    """also label this many fresh start states with the planner (wider coverage than the episodes' paths; each costs
    one held-action search, 0.22 s on the 2-DoF arm with 1,000 GP transitions)"""
    distill_steps: int = 3000
    """Adam steps of the actor regression"""
    study: bool = False
    """run the whole numerical study (STUDY x METHODS x --seeds) and write DIR/study.md"""
    seeds: tuple[int, ...] = (0, 1, 2)
    """seeds of --study"""
    study_tasks: tuple[str, ...] = ()
    """run only these tasks' cells of --study (e.g. one per process; the table lists the cells that exist)"""
    table_only: bool = False
    """with --study: run nothing, write the table and plot from the cells on disk"""
    torch_threads: int = 1
    """intra-op threads"""
    out: str = "runs/mbrl_arm"


#: What --smoke changes (fields left at their defaults): seconds, on the 2-DoF arm (tests/test_mbrl_recipe.py).
SMOKE = dict(warmup=200, train_episodes=10, refit_every=400, gp_iterations=20, eval_episodes=10, distill_episodes=10,
             distill_steps=500, seeds=(0,))


def make_model(cfg: Config, env):
    """The dynamics model; its inputs are the joints and the action (the end effector and target follow from them).

    With ``joint_limits`` it is fed the joint step the controller commands (:class:`JointLimitedDynamics`).
    """
    dof = env.arm.dof
    if cfg.model == "gp":
        model = make_dynamics("gp", iterations=cfg.gp_iterations, input_dims=range(dof), seed=cfg.seed)
    elif cfg.model == "svr":  # deterministic: scikit-learn's SVR has no random state
        model = make_dynamics("svr", input_dims=range(dof))
    else:
        model = make_dynamics(cfg.model, input_dims=range(dof), seed=cfg.seed)
    return JointLimitedDynamics(model, env.arm.low, env.arm.high, env.max_delta) if cfg.joint_limits else model


def make_planner(cfg: Config, env, model_env):
    """CMA-ES (held-action search, acted on for up to ``max_hold`` steps), or torchrl's CEM / MPPI on the same model env.

    Returns ``(policy, planner)``: the policy acts, the planner labels states for distillation.
    """
    if cfg.planner == "cmaes":
        arm = env.arm
        hold = cfg.hold_steps if cfg.hold_steps is not None else math.ceil(max(arm.high - arm.low) / env.max_delta)
        planner = CMAESPlanner(model_env, planning_horizon=cfg.horizon, optim_steps=cfg.optim_steps,
                               population=cfg.population, sigma=cfg.sigma, escape_steps=hold, escape_tol=cfg.escape_tol,
                               escape_when="always" if hold else "stalled", seed=cfg.seed)
        return (HeldActionPolicy(planner, cfg.max_hold) if hold and cfg.max_hold > 1 else planner), planner
    from torchrl.modules.planners import CEMPlanner, MPPIPlanner

    top_k = max(2, cfg.population // 8)
    if cfg.planner == "cem":
        planner = CEMPlanner(model_env, planning_horizon=cfg.horizon, optim_steps=cfg.optim_steps,
                             num_candidates=cfg.population, top_k=top_k)
        return planner, planner
    value = zero_value_estimator(env.observation_spec["observation"].shape[-1])  # V = 0: the predicted return alone
    planner = MPPIPlanner(model_env, value, temperature=50.0, planning_horizon=cfg.horizon, optim_steps=cfg.optim_steps,
                          num_candidates=cfg.population, top_k=top_k)
    return planner, planner


class Timed:
    """A policy wrapper that counts actions and the seconds spent choosing them."""

    def __init__(self, policy) -> None:
        self.policy, self.seconds, self.actions = policy, 0.0, 0

    def __call__(self, td):
        t0 = time.perf_counter()
        with torch.no_grad():
            out = self.policy(td)
        self.seconds += time.perf_counter() - t0
        self.actions += int(np.prod(td.batch_size)) if td.batch_dims else 1
        return out

    @property
    def ms_per_action(self) -> float:
        return 1000 * self.seconds / max(self.actions, 1)


def online_phase(cfg: Config, env, model, planner, data: TensorDict) -> tuple[TensorDict, dict]:
    """Plan, act, append, refit every ``refit_every`` transitions, for ``train_episodes`` episodes."""
    fit_s, fits, episodes, successes, since_fit, steps = 0.0, 0, 0, 0, 0, 0
    td = env.reset()
    while episodes < cfg.train_episodes:
        td = planner(td)
        td, td_next = env.step_and_maybe_reset(td)
        data = torch.cat([data, td.select("observation", "action", ("next", "observation")).reshape(-1)])[-cfg.max_transitions:]
        since_fit += cfg.num_envs
        steps += cfg.num_envs
        done = td.get(("next", "done")).reshape(-1)
        episodes += int(done.sum())
        successes += int((done & td.get(("next", "success")).reshape(-1)).sum())
        if since_fit >= cfg.refit_every:
            t0 = time.perf_counter()
            model.fit(data)
            fit_s, fits, since_fit = fit_s + time.perf_counter() - t0, fits + 1, 0
        td = td_next
    if cfg.final_refit and since_fit > 0:  # the test targets are planned with a model of all the data
        t0 = time.perf_counter()
        model.fit(data)
        fit_s, fits = fit_s + time.perf_counter() - t0, fits + 1
    return data, {"refits": fits, "refit_s": fit_s, "online_episodes": episodes, "online_env_steps": steps,
                  "online_success_rate": successes / max(episodes, 1)}


def run(cfg: Config) -> dict:
    """One run: returns (and writes to ``DIR/summary.json``) success rate, fit and planning times."""
    t_start = time.perf_counter()
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    # InitTracker: the held-action policy plans afresh at every episode start
    env = TransformedEnv(make_env(cfg.task, num_envs=cfg.num_envs, noise=cfg.noise), InitTracker())
    eval_env = TransformedEnv(make_env(cfg.task, num_envs=cfg.num_envs, noise=cfg.noise), InitTracker())
    env.set_seed(cfg.seed)
    eval_env.set_seed(cfg.seed + 1)
    result: dict = {"task": cfg.task, "model": cfg.model, "planner": cfg.planner, "distill": cfg.distill,
                    "noise": cfg.noise, "seed": cfg.seed}
    if cfg.model == "ik":
        policy = Timed(make_ik_baseline(env))
        result.update(fit_s=0.0)
    else:
        if cfg.model == "kinematics":
            model = make_dynamics("kinematics", arm=env.arm, max_delta=env.max_delta)
            data, t0 = None, time.perf_counter()
        else:
            data = random_transitions(env, cfg.warmup, seed=cfg.seed).select("observation", "action", ("next", "observation"))
            model, t0 = make_model(cfg, env), time.perf_counter()
        model.fit(data)
        result["fit_s"] = time.perf_counter() - t0
        acting, planner = make_planner(cfg, env, DynamicsModelEnv.from_env(env, model))
        if cfg.model != "kinematics":
            data, online = online_phase(cfg, env, model, acting, data)
            result.update(online, fit_s=result["fit_s"] + online["refit_s"], transitions=len(data))
        policy = Timed(acting)
    res = evaluate(eval_env, policy, cfg.eval_episodes)
    result.update(success_rate=res["success_rate"], return_mean=res["return_mean"], length_mean=res["length_mean"],
                  plan_ms_per_action=policy.ms_per_action,
                  env_steps=(0 if cfg.model in ("ik", "kinematics") else cfg.warmup) + result.get("online_env_steps", 0))
    if cfg.distill:
        t0 = time.perf_counter()
        dataset = collect_planner_dataset(env, planner, cfg.distill_episodes, reset_states=cfg.distill_resets,
                                          acting=acting)
        fitted = distill_actor(dataset, steps=cfg.distill_steps, seed=cfg.seed)
        actor = Timed(fitted.actor)
        res = evaluate(eval_env, actor, cfg.eval_episodes)
        result.update(planner_success_rate=result["success_rate"], success_rate=res["success_rate"],
                      length_mean=res["length_mean"], distill_s=time.perf_counter() - t0, distill_pairs=len(dataset),
                      actor_ms_per_action=actor.ms_per_action, distill_val_mse=fitted.val_mse)
    result.update(wall_s=time.perf_counter() - t_start, config=config_to_dict(cfg))
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "summary.json", json.dumps(result, indent=2))
    return result


def study_row(task: str, noise: float, label: str, cells: list[dict], *, actor: bool = False) -> dict:
    """One row of the table from a cell's per-seed summaries (``actor``: the distilled actor of a distilling run)."""
    if actor:
        rates, fit = [c["success_rate"] for c in cells], [c["fit_s"] + c["distill_s"] for c in cells]
        ms = [c["actor_ms_per_action"] for c in cells]
    else:
        rates = [c.get("planner_success_rate", c["success_rate"]) for c in cells]
        fit, ms = [c["fit_s"] for c in cells], [c["plan_ms_per_action"] for c in cells]
    return {"task": task, "noise": noise, "method": label, "success_mean": float(np.mean(rates)),
            "success_per_seed": rates, "episodes_per_seed": cells[0]["config"]["eval_episodes"],
            "fit_s": float(np.mean(fit)), "ms_per_action": float(np.mean(ms)),
            "wall_s": float(np.mean([c["wall_s"] for c in cells]))}


def study(cfg: Config) -> dict:
    """Every task x noise x method x seed (resumable: a cell whose summary exists is read, not rerun); writes study.md.

    ``--study-tasks`` limits which cells are *run*; the table lists every cell with all its seeds on disk.
    """
    unknown = set(cfg.study_tasks) - set(STUDY)
    if unknown:
        raise ValueError(f"--study-tasks: unknown {sorted(unknown)}; the study's tasks are {list(STUDY)}")
    out, rows = Path(cfg.out), []
    for task, noises in STUDY.items():
        for noise in noises:
            for label, model, distill in METHODS:
                cells = []
                for seed in cfg.seeds:
                    run_dir = out / "study" / f"{task.split(':')[1]}_noise{noise:g}_{label}_seed{seed}"
                    path = run_dir / "summary.json"
                    if path.exists():
                        cells.append(json.loads(path.read_text()))
                        continue
                    if cfg.table_only or (cfg.study_tasks and task not in cfg.study_tasks):
                        break
                    cell = dataclasses.replace(cfg, task=task, noise=noise, model=model, distill=distill, seed=seed,
                                               study=False, study_tasks=(), out=str(run_dir))
                    cells.append(run(cell))
                    print(f"{task} noise {noise:.1%} {label} seed {seed}: {cells[-1].get('planner_success_rate', cells[-1]['success_rate']):.0%}"
                          f" ({cells[-1]['wall_s']:.0f} s)", flush=True)
                if len(cells) < len(cfg.seeds):
                    continue
                rows.append(study_row(task, noise, label, cells))
                if distill:
                    rows.append(study_row(task, noise, label + "+AN", cells, actor=True))
    lines = [f"success rate over {cfg.eval_episodes} test targets x {len(cfg.seeds)} seeds (mean; per seed); model "
             "training time (s, incl. distillation); time per action (ms, planner or actor, per arm of a batch of "
             f"{cfg.num_envs}); wall time per run (s)", "",
             "| task | noise | method | success | per seed | train (s) | ms / action | wall (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['task']} | {r['noise']:.1%} | {r['method']} | {r['success_mean']:.0%} | "
                     f"{', '.join(f'{x:.0%}' for x in r['success_per_seed'])} | {r['fit_s']:.1f} | "
                     f"{r['ms_per_action']:.1f} | {r['wall_s']:.0f} |")
    write_text(out / "study.md", "\n".join(lines) + "\n")
    write_text(out / "study.json", json.dumps(rows, indent=2))
    if rows:
        plot_study(rows, out / "study.png")
    print("\n".join(lines))
    return {"rows": rows, "table": str(out / "study.md"), "plot": str(out / "study.png")}


def plot_study(rows: list[dict], path: Path) -> None:
    """Success rate vs actuation noise, one panel per task, one line per method (mean over seeds, seeds as dots)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(dict.fromkeys(r["task"] for r in rows))
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.6 * len(tasks), 3.4), squeeze=False, sharey=True)
    for ax, task in zip(axes[0], tasks):
        for method in dict.fromkeys(r["method"] for r in rows):
            mine = [r for r in rows if r["task"] == task and r["method"] == method]
            if not mine:
                continue
            noise = [100 * r["noise"] for r in mine]
            line, = ax.plot(noise, [100 * r["success_mean"] for r in mine], "o-", label=method)
            for r in mine:
                ax.scatter([100 * r["noise"]] * len(r["success_per_seed"]), [100 * x for x in r["success_per_seed"]],
                           s=8, color=line.get_color(), alpha=0.4)
        ax.set(title=task, xlabel="actuation noise (%)", ylim=(-3, 103))
    axes[0][0].set_ylabel("test success (%)")
    axes[0][-1].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110))  # a reader never sees half a PNG
    plt.close(fig)


def main(cfg: Config) -> dict:
    cfg = apply_smoke(cfg, SMOKE)  # the smoke budget, except where a flag was given explicitly
    if not 0.0 <= cfg.noise <= 0.2:
        raise ValueError(f"--noise must be in [0, 0.2] (a fraction of the commanded step), got {cfg.noise}")
    if cfg.study:
        return study(cfg)
    result = run(cfg)
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main(parse_config(Config, sys.argv[1:]))
