"""recipes/mbrl_arm.py: --smoke reaches targets on the 2-DoF arm; the study mode writes the thesis' table and resumes."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))


def test_smoke_gp_mbrl_reaches_targets_on_the_2dof_arm(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "mbrl_arm.py"), "--smoke", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    # a uniform random policy reaches 1-2 % of these targets within 50 steps; the GP + CMA-ES loop nearly all
    assert s["model"] == "gp" and s["transitions"] > 200 and s["success_rate"] >= 0.8, s
    assert s["plan_ms_per_action"] > 0 and s["fit_s"] > 0
    assert {"return_mean", "env_steps", "wall_s", "config"} <= set(s) and s["env_steps"] >= 200


def test_study_writes_the_table_and_reuses_finished_cells(tmp_path, monkeypatch):
    import mbrl_arm

    monkeypatch.setattr(mbrl_arm, "STUDY", {"zoo:reach-2dof": (0.0, 0.2)})
    # a distilling run gives two rows: its planner's and its actor's (+AN)
    monkeypatch.setattr(mbrl_arm, "METHODS", (("IK", "ik", False), ("MBRL(kin)", "kinematics", True)))
    cfg = mbrl_arm.Config(out=str(tmp_path), study=True, seeds=(0,), eval_episodes=10, distill_episodes=2,
                          distill_resets=4, distill_steps=50)
    result = mbrl_arm.main(cfg)
    rows = {(r["noise"], r["method"]): r for r in result["rows"]}
    assert set(rows) == {(n, m) for n in (0.0, 0.2) for m in ("IK", "MBRL(kin)", "MBRL(kin)+AN")}
    assert rows[(0.0, "IK")]["success_mean"] == 1.0 and rows[(0.0, "MBRL(kin)")]["success_mean"] >= 0.9
    planner_cell = json.loads((tmp_path / "study" / "reach-2dof_noise0_MBRL(kin)_seed0" / "summary.json").read_text())
    assert rows[(0.0, "MBRL(kin)")]["success_per_seed"] == [planner_cell["planner_success_rate"]]
    assert rows[(0.0, "MBRL(kin)+AN")]["success_per_seed"] == [planner_cell["success_rate"]]
    table = (tmp_path / "study.md").read_text()
    assert "| zoo:reach-2dof | 20.0% | IK |" in table
    cell = tmp_path / "study" / "reach-2dof_noise0_IK_seed0" / "summary.json"
    before = cell.stat().st_mtime_ns
    mbrl_arm.main(cfg)  # resumes: finished cells are read back, not rerun
    assert cell.stat().st_mtime_ns == before
    with pytest.raises(ValueError, match="study-tasks"):
        mbrl_arm.main(dataclasses.replace(cfg, study_tasks=("zoo:reach-9dof",)))


@pytest.mark.parametrize("planner", ["cem", "mppi"])
def test_torchrl_planners_run_in_the_loop(tmp_path, planner):
    import mbrl_arm

    cfg = mbrl_arm.Config(out=str(tmp_path), model="kinematics", planner=planner, horizon=3, eval_episodes=4,
                          optim_steps=4, population=32, num_envs=4)
    s = mbrl_arm.run(cfg)
    assert s["planner"] == planner and 0.0 <= s["success_rate"] <= 1.0


def test_bad_noise_is_a_clear_error(tmp_path):
    import mbrl_arm

    with pytest.raises(ValueError, match="noise"):
        mbrl_arm.main(mbrl_arm.Config(out=str(tmp_path), noise=0.5))


@pytest.mark.parametrize("model", ["nn", "svr"])
def test_every_learned_model_builds_in_the_recipe(model):
    import mbrl_arm

    from robozoo.envs import make_env

    m = mbrl_arm.make_model(mbrl_arm.Config(model=model), make_env("zoo:reach-2dof"))
    assert m.name == model and m.input_dims == [0, 1] and m.model.name == model  # inside JointLimitedDynamics
