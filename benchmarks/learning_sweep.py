"""The learning-sweep driver every ``benchmarks/*_learning.py`` shares: recipe runs × variants × seeds.

Every run is ``recipes/<recipe>`` as a user runs it (one subprocess, one torch thread, so
``--jobs 2`` fills the two cores), in ``DIR/<variant>/seed<N>``. A run whose
``summary.json`` exists is skipped, so an interrupted sweep continues where it stopped
(a run with a checkpoint resumes from it). Arguments after ``--`` go to every run.

Writes ``DIR/curves.png`` (success vs env steps and vs wall-clock, mean and min–max over
seeds), ``DIR/results.json`` and ``DIR/results.md`` (final success and area under the
success curve, normalised to [0, 1]), and prints the JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def run_one(recipe: str, variants: dict[str, list[str]], out: Path, variant: str, seed: int, task_flags: list[str],
            extra: list[str]) -> Path:
    """One recipe run (skipped when its summary already exists); returns its folder."""
    run_dir = out / variant / f"seed{seed}"
    if (run_dir / "summary.json").exists():
        return run_dir
    cmd = [sys.executable, str(ROOT / "recipes" / recipe), "--out", str(run_dir), "--seed", str(seed),
           "--torch-threads", "1", *task_flags, *variants[variant], *extra]
    resume = ["--resume"] if (run_dir / "checkpoint.pt").exists() else []
    if run_dir.exists() and not resume:  # a run that died before its first checkpoint: start it again
        for f in sorted(run_dir.rglob("*"), reverse=True):
            f.unlink() if f.is_file() else f.rmdir()
        run_dir.rmdir()
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    with open(out / f"{variant}_seed{seed}.log", "w") as log:
        proc = subprocess.run(cmd + resume, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed (exit {proc.returncode}); see {out / f'{variant}_seed{seed}.log'}")
    return run_dir


def auc(steps: np.ndarray, values: np.ndarray) -> float:
    """Area under the metric-vs-env-steps curve over the step range (for success: 1.0 = always 100 %)."""
    return float(np.trapezoid(values, steps) / (steps[-1] - steps[0])) if len(steps) > 1 else float(values[0])


def summarise(out: Path, variants: list[str], seeds: list[int], metric: str = "success_rate",
              step_label: str = "env steps") -> dict:
    """Table rows per variant and the curves figure, for ``metric`` (an eval_history key: success_rate or return_mean)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    is_rate = metric == "success_rate"
    label = "eval success rate" if is_rate else f"eval {metric.replace('_', ' ')}"
    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(11, 4))
    rows = {}
    for variant in variants:
        summaries = [json.loads((out / variant / f"seed{s}" / "summary.json").read_text()) for s in seeds]
        hists = [summary["eval_history"] for summary in summaries]
        n = min(len(h) for h in hists)
        steps = np.array([e["env_steps"] for e in hists[0][:n]], dtype=float)
        vals = np.array([[e[metric] for e in h[:n]] for h in hists], dtype=float)  # [seeds, evals]
        wall = np.array([[e.get("wall_s", np.nan) for e in h[:n]] for h in hists], dtype=float)
        finals, aucs = vals[:, -1], np.array([auc(steps, v) for v in vals])
        first90 = [next((w for w, v in zip(ws, vs) if v >= 0.9), None) for ws, vs in zip(wall, vals)] if is_rate else None
        rows[variant] = {
            "metric": metric, "final_mean": float(finals.mean()), "final_std": float(finals.std()),
            "final_per_seed": finals.tolist(), "auc_mean": float(aucs.mean()), "auc_std": float(aucs.std()),
            "env_steps": int(steps[-1]), "wall_s_mean": float(np.nanmean(wall[:, -1])),
            "wall_s_to_90pct": first90, "seeds": seeds,
        }
        if is_rate:  # best-of-N evaluations (what MimicGen and robomimic report; optimistic, so beside the last)
            best = vals.max(1)
            rows[variant].update(best_mean=float(best.mean()), best_std=float(best.std()), best_per_seed=best.tolist(),
                                 num_evaluations=n)
        line = ax_s.plot(steps, vals.mean(0), label=variant)[0]
        ax_s.fill_between(steps, vals.min(0), vals.max(0), color=line.get_color(), alpha=0.2)
        ax_t.plot(np.nanmean(wall, 0) / 60, vals.mean(0), label=variant, color=line.get_color())
    ylim = (-0.02, 1.02) if is_rate else None
    ax_s.set(xlabel=step_label, ylabel=label, ylim=ylim, title=f"{out.name}: mean, min-max over {len(seeds)} seeds")
    ax_t.set(xlabel="wall-clock (min, 1 thread per run)", ylabel=label, ylim=ylim)
    ax_s.legend()
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    fmt = (lambda x: f"{x:.0%}") if is_rate else (lambda x: f"{x:.1f}")
    name = "success" if is_rate else metric.replace("_", " ")
    lines = [f"| variant | final {name} (mean ± std) | per seed | AUC (mean ± std) | env steps | wall (min) |"
             + (" min to ≥ 90 % | best of N (mean, per seed) |" if is_rate else ""),
             "|---|---|---|---|---|---|" + ("---|---|" if is_rate else "")]
    for v, r in rows.items():
        line = (f"| {v} | {fmt(r['final_mean'])} ± {fmt(r['final_std'])} | {', '.join(fmt(x) for x in r['final_per_seed'])} | "
                f"{r['auc_mean']:.2f} ± {r['auc_std']:.2f} | {r['env_steps']} | {r['wall_s_mean'] / 60:.1f} |")
        if is_rate:
            line += " " + ", ".join("–" if t is None else f"{t / 60:.1f}" for t in r["wall_s_to_90pct"]) + " |"
            line += f" {fmt(r['best_mean'])} of {r['num_evaluations']} ({', '.join(fmt(x) for x in r['best_per_seed'])}) |"
        lines.append(line)
    (out / "results.md").write_text("\n".join(lines) + "\n")
    result = {"task": out.name, "metric": metric, "variants": rows, "curves": str(out / "curves.png"),
              "table": str(out / "results.md")}
    (out / "results.json").write_text(json.dumps(result, indent=2))
    return result


def sweep(recipe: str, variants: dict[str, list[str]], tasks: dict[str, list[str]], *, description: str,
          metrics: dict[str, str] | None = None, default_seeds: tuple[int, ...] = (0, 1, 2), argv=None,
          default_variants: list[str] | None = None, step_label: str = "env steps") -> dict:
    """Parse ``--task --variants --seeds --jobs --out [-- recipe flags]``, run what is missing, summarise.

    ``metrics``: the eval_history key each task is judged by (default ``success_rate``);
    ``default_variants``: what runs without ``--variants`` (default: all); ``step_label``: the curves' x axis.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--task", choices=sorted(tasks), default=next(iter(tasks)))
    p.add_argument("--variants", nargs="+", choices=sorted(variants), default=list(default_variants or variants))
    p.add_argument("--seeds", nargs="+", type=int, default=list(default_seeds))
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", default=None, help=f"default: runs/{Path(recipe).stem}_learning/<task>")
    args = p.parse_args(argv)
    out = Path(args.out or ROOT / "runs" / f"{Path(recipe).stem}_learning" / args.task)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(v, s) for s in args.seeds for v in args.variants]
    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(lambda job: run_one(recipe, variants, out, job[0], job[1], tasks[args.task], extra), jobs))
    result = summarise(out, args.variants, args.seeds, (metrics or {}).get(args.task, "success_rate"), step_label)
    print(json.dumps(result, indent=2))
    return result
