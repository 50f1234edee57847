"""The thesis' whole MBRL numerical study: task x actuation noise x method x seed, on the sweep driver.

Every cell is one ``recipes/mbrl_arm.py`` run (``learning_sweep.run_one``: a subprocess, one
thread, skipped when its ``summary.json`` exists, so an interrupted study continues), in
``DIR/<task>_noise<n>/<method>/seed<N>``. Writes ``DIR/study.md`` (the table), ``study.json``
and ``study.png`` (success vs noise per task), and prints the JSON.

    python benchmarks/mbrl_study.py [--tasks zoo:reach-2dof ...] [--seeds 0 1 2] [--jobs 2] [--out DIR]
        [--table-only] [-- recipe flags]
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from learning_sweep import ROOT, run_one

from robozoo.common import atomic_write

#: The thesis' numerical studies: task -> actuation noise levels (placing: the thesis names none; ours).
STUDY = {
    "zoo:reach-2dof": (0.0, 0.025, 0.05, 0.075, 0.1, 0.15, 0.2),
    "zoo:place-2d": (0.0, 0.1, 0.2),
    "zoo:reach-3dof": (0.0, 0.05, 0.1),
    "zoo:reach-4dof": (0.0, 0.05, 0.1),
}
#: The study's runs: label -> recipe flags. The GP run distils, so it gives two rows: its planner is MBRL(GPR),
#: its actor MBRL(GPR)+AN (the thesis trains the AN on that same MBRL(GPR) agent's choices).
METHODS = {"IK": ["--model", "ik"], "MBRL(GPR)": ["--model", "gp", "--distill"], "MBRL(ANN)": ["--model", "nn"],
           "MBRL(SVR)": ["--model", "svr"]}


def write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda f: f.write(text.encode()))


def cell_dir(out: Path, task: str, noise: float) -> Path:
    return out / f"{task.split(':')[1]}_noise{noise:g}"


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


def run_cells(tasks: dict, methods: dict, seeds: list[int], out: Path, *, jobs: int = 2, extra: list[str] = ()) -> None:
    """Every task x noise x method x seed run that has no summary yet, ``jobs`` at a time."""
    cells = [(task, noise, label, seed) for task, noises in tasks.items() for noise in noises for label in methods
             for seed in seeds]

    def one(cell):
        task, noise, label, seed = cell
        run_one("mbrl_arm.py", methods, cell_dir(out, task, noise), label, seed, ["--task", task, "--noise", str(noise)],
                list(extra))

    with ThreadPoolExecutor(jobs) as pool:
        list(pool.map(one, cells))


def tabulate(tasks: dict, methods: dict, seeds: list[int], out: Path) -> dict:
    """The table over every cell with all its seeds on disk: writes study.md, study.json and study.png."""
    rows = []
    for task, noises in tasks.items():
        for noise in noises:
            for label, flags in methods.items():
                paths = [cell_dir(out, task, noise) / label / f"seed{s}" / "summary.json" for s in seeds]
                if not all(p.exists() for p in paths):
                    continue
                cells = [json.loads(p.read_text()) for p in paths]
                rows.append(study_row(task, noise, label, cells))
                if "--distill" in flags:
                    rows.append(study_row(task, noise, label + "+AN", cells, actor=True))
    episodes = rows[0]["episodes_per_seed"] if rows else 0
    lines = [f"success rate over {episodes} test targets x {len(seeds)} seeds (mean; per seed); model training time "
             "(s, incl. distillation); time per action (ms, planner or actor, per arm of a batch); wall time per run (s)",
             "", "| task | noise | method | success | per seed | train (s) | ms / action | wall (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['task']} | {r['noise']:.1%} | {r['method']} | {r['success_mean']:.0%} | "
                     f"{', '.join(f'{x:.0%}' for x in r['success_per_seed'])} | {r['fit_s']:.1f} | "
                     f"{r['ms_per_action']:.1f} | {r['wall_s']:.0f} |")
    write_text(out / "study.md", "\n".join(lines) + "\n")
    write_text(out / "study.json", json.dumps(rows, indent=2))
    if rows:
        plot_study(rows, out / "study.png")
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


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description="The thesis' MBRL study (task x noise x method x seed).")
    p.add_argument("--tasks", nargs="+", default=[], help=f"run only these tasks' cells (of {list(STUDY)})")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--table-only", action="store_true", help="run nothing; tabulate the cells on disk")
    p.add_argument("--out", default=str(ROOT / "runs" / "mbrl_study"))
    args = p.parse_args(argv)
    unknown = set(args.tasks) - set(STUDY)
    if unknown:
        p.error(f"--tasks: unknown {sorted(unknown)}; the study's tasks are {list(STUDY)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.table_only:
        run_cells({t: STUDY[t] for t in (args.tasks or STUDY)}, METHODS, args.seeds, out, jobs=args.jobs, extra=extra)
    result = tabulate(STUDY, METHODS, args.seeds, out)
    print((out / "study.md").read_text())
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
