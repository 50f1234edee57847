"""Kill -9 at a random moment, then ``--resume``: the same metrics as the run that was never interrupted.

For each Trainer recipe (RLPD, ADQN, DDPG): run A uninterrupted; run B with the same command, SIGKILLed
at a random time after its first checkpoint, then resumed. ``metrics.csv`` of B (rows up to the kill's
checkpoint from B's first process, the rest from the resumed one) must equal A's, every column but
the wall-clock ``train/sps``. Two processes giving A's numbers is also the determinism check: the same
command with the same seed gives the same metrics. How the Trainer makes this hold:
trainers/off_policy.py (its module docstring, "Exact resume").
"""

import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
BUDGET = ["--smoke", "--total-env-steps", "300", "--checkpoint-every", "100", "--eval-every", "100",
          "--eval-episodes", "2", "--log-every", "50", "--demos", "10"]
RECIPES = {"rlpd": ["--hidden", "32", "--utd-ratio", "2"], "adqn": ["--pretrain-steps", "200", "--hidden", "32"], "ddpg": ["--hidden", "32"]}


def _cmd(recipe, out, *extra):
    return [sys.executable, str(ROOT / "recipes" / f"{recipe}.py"), *BUDGET, *RECIPES[recipe], "--out", str(out), *extra]


def _metrics(out):
    with (out / "metrics.csv").open() as f:
        return [{k: v for k, v in row.items() if k != "train/sps"} for row in csv.DictReader(f)]


def _kill_after_first_checkpoint(cmd, out, env, within_s):
    """Start ``cmd``, SIGKILL it a random 0..within_s s after ``out/checkpoint.pt`` appears; returns the delay."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 300
    while not (out / "checkpoint.pt").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    delay = random.uniform(0.0, within_s)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, f"the run ended before the kill ({delay:.2f} s after its checkpoint)"
    return delay


def test_bc_sigkill_then_resume_gives_the_uninterrupted_metrics(tmp_path):
    """recipes/bc.py too: its checkpoint holds the RNG, and each evaluation is seeded by its index."""
    from robozoo.collectors import collect_demos, make_expert
    from robozoo.envs import make_env
    from robozoo.replay import write_demos

    demo_env = make_env("zoo:reach-2dof", num_envs=4)
    demo_env.set_seed(0)
    demos = write_demos(tmp_path / "d.hdf5", collect_demos(demo_env, make_expert(demo_env), 8), demo_env.dataset_meta())
    a, b = tmp_path / "a", tmp_path / "b"
    cmd = lambda out, *extra: [sys.executable, str(ROOT / "recipes" / "bc.py"), "--demos", str(demos), "--model",  # noqa: E731
                               "bc", "--steps", "900", "--eval-every", "150", "--eval-episodes", "4", "--hidden", "32",
                               "--batch-size", "32", "--out", str(out), *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd(a), capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    delay = _kill_after_first_checkpoint(cmd(b), b, env, 0.5)  # 750 steps + 5 evaluations remain
    killed_at = torch.load(b / "checkpoint.pt", weights_only=True)["step"]
    assert 150 <= killed_at < 900
    resumed = subprocess.run(cmd(b, "--resume"), capture_output=True, text=True, timeout=600, env=env)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    rows_a, rows_b = _metrics(a), _metrics(b)
    assert len(rows_a) == len(rows_b) == 6
    for ra, rb in zip(rows_a, rows_b):
        assert ra == rb, f"killed {delay:.2f} s after a checkpoint, resumed from step {killed_at}: {ra} != {rb}"


@pytest.mark.skipif(not os.environ.get("ROBOZOO_SLOW_TESTS"), reason="~40-80 s; set ROBOZOO_SLOW_TESTS=1 (the "
                    "in-process interrupted-run test in tests/test_mbrl_recipe.py stays in make test)")
def test_mbrl_sigkill_then_resume_gives_the_uninterrupted_run(tmp_path):
    """recipes/mbrl_arm.py: checkpointed at every refit (data, the plans being held, the search's RNG, the
    action log); the resumed env is replayed and the model refit on the data it had been fit on."""
    a, b = tmp_path / "a", tmp_path / "b"
    cmd = lambda out, *extra: [sys.executable, str(ROOT / "recipes" / "mbrl_arm.py"), "--smoke", "--refit-every", "40",  # noqa: E731
                               "--gp-iterations", "10", "--out", str(out), *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd(a), capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    delay = _kill_after_first_checkpoint(cmd(b), b, env, 1.0)  # mid-episode: the arms are mid-plan
    killed_at = torch.load(b / "checkpoint.pt", weights_only=True)["step"]
    resumed = subprocess.run(cmd(b, "--resume"), capture_output=True, text=True, timeout=600, env=env)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "not deterministic" not in resumed.stderr
    rows_a, rows_b = _metrics(a), _metrics(b)
    assert len(rows_a) == len(rows_b) >= 3 and rows_a == rows_b, f"killed {delay:.2f} s after step {killed_at}"
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    same = ("success_rate", "return_mean", "length_mean", "transitions", "refits", "online_episodes",
            "online_env_steps", "online_success_rate", "env_steps")
    assert {k: sa[k] for k in same} == {k: sb[k] for k in same}, f"killed {delay:.2f} s after step {killed_at}"


_SLOW = pytest.mark.skipif(not os.environ.get("ROBOZOO_SLOW_TESTS"),
                           reason="~60 s each on a slow day; set ROBOZOO_SLOW_TESTS=1 (make test's 10-minute budget: "
                                  "RLPD's and BC's kill tests stay in it)")


@pytest.mark.parametrize("recipe", [pytest.param(r, marks=() if r == "rlpd" else _SLOW) for r in sorted(RECIPES)])
def test_sigkill_then_resume_gives_the_uninterrupted_metrics(tmp_path, recipe):
    a, b = tmp_path / "a", tmp_path / "b"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(_cmd(recipe, a), capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    delay = _kill_after_first_checkpoint(_cmd(recipe, b), b, env, 1.5)  # mid-episode, mid-update
    killed_at = torch.load(b / "checkpoint.pt", weights_only=True)["state"]["env_steps"]
    assert 100 <= killed_at < 300
    resumed = subprocess.run(_cmd(recipe, b, "--resume"), capture_output=True, text=True, timeout=600, env=env)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "not deterministic" not in resumed.stderr  # the replayed env landed on the checkpoint's observation
    rows_a, rows_b = _metrics(a), _metrics(b)
    assert len(rows_a) == len(rows_b) >= 6
    for ra, rb in zip(rows_a, rows_b):
        assert ra == rb, f"killed {delay:.2f} s after the checkpoint at step {killed_at}: {ra} != {rb}"
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    assert sa["success_rate"] == sb["success_rate"] and sa["env_steps"] == sb["env_steps"] == 300
    if recipe == "adqn":  # the pre-training losses survive the resume (were: "pretrain": {})
        assert sb["pretrain"] == sa["pretrain"] and sa["pretrain"]
    assert sb["wall_s"] >= 0.5 * sa["wall_s"]  # summed over both sessions, not the resumed one alone


@pytest.mark.parametrize("spec,options", [("zoo:reach-3dof", dict(num_envs=4, max_steps=20)),
                                          ("dmc:cheetah-run", dict(max_steps=30)),
                                          ("zoo:kinova-reach", dict(max_steps=20, actions="continuous")),
                                          ("robosuite:Lift", dict(horizon=30))])
def test_env_families_replay_exactly(spec, options):
    """What resume's replay rests on: two envs built after the same seeding and driven by the same actions,
    through their resets, observe bit-identical trajectories (robosuite too: its model seed now comes from
    numpy's global RNG when none is given, where robosuite would take OS entropy)."""
    import numpy as np

    from robozoo.envs import make_env

    runs = []
    for _ in range(2):
        np.random.seed(1)
        env = make_env(spec, **options)
        env.set_seed(7)
        actions = torch.Generator().manual_seed(0)
        td, obs = env.reset(), []
        for _ in range(70):  # at least two resets
            low, high = env.action_spec.space.low, env.action_spec.space.high
            td.set("action", low + (high - low) * torch.rand(env.action_spec.shape, generator=actions))
            _, td = env.step_and_maybe_reset(td)
            obs.append(td["observation"].clone())
        runs.append(torch.stack(obs))
    assert torch.equal(runs[0], runs[1])


def test_an_env_that_cannot_be_replayed_is_reset_with_a_warning():
    """A real robot (replayable = False) must not be driven through its past: the resume starts new episodes."""
    from robozoo.envs import make_env
    from robozoo.trainers.action_log import ActionLog, replay_actions

    env = make_env("zoo:reach-2dof")
    actions = env.action_spec.rand((3,))
    td, replayed = replay_actions(env, actions, log := ActionLog(), None)
    assert replayed and len(log) == 3
    env.replayable = False
    with pytest.warns(UserWarning, match="cannot be replayed.*starts new episodes"):
        td, replayed = replay_actions(env, actions, log := ActionLog(), None)
    assert not replayed and len(log) == 0 and "observation" in td.keys()
