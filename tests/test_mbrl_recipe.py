"""recipes/mbrl_arm.py: --smoke reaches targets on the 2-DoF arm; benchmarks/mbrl_study.py writes the thesis' table and resumes."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from robozoo.agents import ArmSearch
from robozoo.recipes import mbrl_arm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def test_smoke_gp_mbrl_reaches_targets_on_the_2dof_arm(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "mbrl_arm.py"), "--smoke", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    # a uniform random policy reaches 1-2 % of these targets within 50 steps; the GP + CMA-ES loop nearly all
    assert s["model"] == "gp" and s["transitions"] > 200 and s["success_rate"] >= 0.8, s
    assert s["plan_ms_per_action"] > 0 and s["plan_cpu_ms_per_action"] > 0 and s["fit_s"] > 0
    assert {"return_mean", "env_steps", "wall_s", "config"} <= set(s) and s["env_steps"] >= 200


def test_study_writes_the_table_and_reuses_finished_cells(tmp_path):
    import mbrl_study

    tasks = {"zoo:reach-2dof": (0.0,)}  # one noise level: the cells are what is tested (make test's time)
    # a distilling run gives two rows: its planner's and its actor's (+AN)
    methods = {"IK": ["--model", "ik"], "MBRL(kin)": ["--model", "kinematics", "--distill"]}
    extra = ["--eval-episodes", "10", "--distill-episodes", "2", "--distill-resets", "4", "--distill-steps", "50"]
    mbrl_study.run_cells(tasks, methods, [0], tmp_path, jobs=2, extra=extra)
    result = mbrl_study.tabulate(tasks, methods, [0], tmp_path)
    rows = {(r["noise"], r["method"]): r for r in result["rows"]}
    assert set(rows) == {(0.0, m) for m in ("IK", "MBRL(kin)", "MBRL(kin)+AN")}
    assert rows[(0.0, "IK")]["success_mean"] == 1.0 and rows[(0.0, "MBRL(kin)")]["success_mean"] >= 0.9
    planner_cell = json.loads((tmp_path / "reach-2dof_noise0" / "MBRL(kin)" / "seed0" / "summary.json").read_text())
    assert rows[(0.0, "MBRL(kin)")]["success_per_seed"] == [planner_cell["planner_success_rate"]]
    assert rows[(0.0, "MBRL(kin)+AN")]["success_per_seed"] == [planner_cell["success_rate"]]
    table = (tmp_path / "study.md").read_text()
    assert "| zoo:reach-2dof | 0.0% | IK |" in table
    cell = tmp_path / "reach-2dof_noise0" / "IK" / "seed0" / "summary.json"
    before = cell.stat().st_mtime_ns
    mbrl_study.run_cells(tasks, methods, [0], tmp_path, extra=extra)  # resumes: finished cells are not rerun
    assert cell.stat().st_mtime_ns == before
    with pytest.raises(SystemExit):
        mbrl_study.main(["--tasks", "zoo:reach-9dof", "--out", str(tmp_path)])


def test_a_run_interrupted_after_a_refit_resumes_to_the_uninterrupted_one(tmp_path, monkeypatch):
    """In this process (the SIGKILL version is tests/test_resume.py's, slow-gated): the run dies right after
    its third checkpoint, mid-episode with plans being held; ``--resume`` gives the uninterrupted run."""
    from robozoo.common import RunOutputs

    flags = ["--refit-every", "20", "--gp-iterations", "5", "--num-envs", "4", "--train-episodes", "4",
             "--eval-episodes", "2", "--warmup", "100", "--restarts", "0"]
    cfg = lambda out, *extra: mbrl_arm.parse_config(mbrl_arm.Config, ["--smoke", *flags, "--out", str(out), *extra])  # noqa: E731
    a = mbrl_arm.run(cfg(tmp_path / "a"))
    save, saved = RunOutputs.save_checkpoint, []

    def dies_after_the_third(self, state, step):
        save(self, state, step)
        saved.append(step)
        if len(saved) == 3:
            raise KeyboardInterrupt  # as a kill: nothing after the checkpoint is written

    monkeypatch.setattr(RunOutputs, "save_checkpoint", dies_after_the_third)
    with pytest.raises(KeyboardInterrupt):
        mbrl_arm.run(cfg(tmp_path / "b"))
    monkeypatch.setattr(RunOutputs, "save_checkpoint", save)
    assert not (tmp_path / "b" / "summary.json").exists()
    b = mbrl_arm.run(cfg(tmp_path / "b", "--resume"))
    same = ("success_rate", "return_mean", "length_mean", "transitions", "refits", "online_episodes",
            "online_env_steps", "online_success_rate", "env_steps")
    assert {k: a[k] for k in same} == {k: b[k] for k in same}
    assert (tmp_path / "a" / "metrics.csv").read_text() == (tmp_path / "b" / "metrics.csv").read_text()
    assert a["refits"] > 3 and a["online_episodes"] >= 4


@pytest.mark.parametrize("planner", ["cem", "mppi"])
def test_torchrl_planners_run_in_the_loop(tmp_path, planner):
    search = ArmSearch(planner=planner, horizon=3, optim_steps=4, population=32)
    cfg = mbrl_arm.Config(out=str(tmp_path), model="kinematics", search=search, eval_episodes=4, num_envs=4)
    s = mbrl_arm.run(cfg)
    assert s["planner"] == planner and 0.0 <= s["success_rate"] <= 1.0


def test_the_task_flag_is_also_spelled_env_as_in_the_other_recipes():
    from robozoo.common import parse_config

    assert parse_config(mbrl_arm.Config, ["--env", "twin:braccio", "--camera", "sim"]).task == "twin:braccio"
    assert parse_config(mbrl_arm.Config, ["--task", "zoo:reach-3dof"]).task == "zoo:reach-3dof"


def test_bad_noise_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="noise"):
        mbrl_arm.main(mbrl_arm.Config(out=str(tmp_path), noise=0.5))


@pytest.mark.parametrize("model", ["nn", "svr"])
def test_every_learned_model_builds_in_the_recipe(model):
    from robozoo.envs import make_env

    m = mbrl_arm.make_model(mbrl_arm.Config(model=model), make_env("zoo:reach-2dof"))
    assert m.name == model and m.input_dims == [0, 1] and m.model.name == model  # inside JointLimitedDynamics
