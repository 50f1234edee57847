"""recipes/adqn.py and recipes/ddpg.py --smoke: they train through the shared Trainer, beat a random policy
(0 successes in 200 random episodes on zoo:kinova-reach, discrete and continuous); their exact resume is tests/test_resume.py."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _run(recipe, *args):
    return subprocess.run([sys.executable, str(ROOT / "recipes" / recipe), *args], capture_output=True, text=True,
                          timeout=600)


def _summary(out):
    return json.loads((out / "summary.json").read_text())


def test_adqn_smoke_pretrains_beats_random_and_checkpoints_its_epsilon_writer_and_priorities(tmp_path):
    """The pre-trained policy beats random; the checkpoint holds ε, the n-step writer and the priorities
    (that a resume continues them exactly is tests/test_resume.py's kill test)."""
    out = tmp_path / "adqn"
    # half the smoke's pre-training (its greedy policy already reaches the target; make test's time)
    proc = _run("adqn.py", "--smoke", "--out", str(out), "--total-env-steps", "600", "--pretrain-steps", "1500")
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = _summary(out)
    assert s["env_steps"] == 600 and s["demo_transitions"] > 0
    assert {"loss/critic", "train/margin_loss", "train/demo_fraction"} <= set(s["pretrain"])
    # the pre-trained greedy policy reaches the target (a random policy: 0 of 200 episodes)
    assert sum(round(h["success_rate"] * 10) for h in s["eval_history"]) >= 2, s["eval_history"]  # 10 episodes each
    state = torch.load(out / "checkpoint.pt", weights_only=True)["state"]
    writer = state["online_buffer"]["_writer"]
    pending = sum(0 if rows is None else len(rows["observation"]) for rows in state["writer"]["pending"])
    assert 0 <= pending < 10 and state["writer"]["n"] == 10  # n-step windows still open
    assert writer["n_demo"] == s["demo_transitions"] and writer["write_count"] == s["demo_transitions"] + 600 - pending
    assert float(state["policy"]["module.1.eps"]) < 0.1  # annealed from 0.1 after pre-training
    assert state["online_buffer"]["_sampler"] is not None  # the priorities


@pytest.mark.parametrize("flags", [["--demos", "0"], ["--bc"], ["--no-keep-demos", "--no-priority"]])
def test_adqn_ablations_run(tmp_path, flags):
    """The flags' wiring, not learning: in this process (no interpreter start-up), a short budget."""
    from robozoo.common import parse_config
    from robozoo.recipes import adqn

    out = tmp_path / "run"
    cfg = parse_config(adqn.Config, ["--smoke", "--out", str(out), "--total-env-steps", "200", "--eval-episodes", "1",
                                     "--eval-every", "200", "--pretrain-steps", "100", "--demos", "5", *flags])
    s = adqn.main(cfg)
    assert s["env_steps"] == 200 and _summary(out)["env_steps"] == 200
    assert (s["demo_transitions"] == 0) == ("0" in flags)


def test_adqn_bc_without_demos_is_a_clear_error(tmp_path):
    from robozoo.common import parse_config
    from robozoo.recipes import adqn

    with pytest.raises(ValueError, match="needs demonstrations"):
        adqn.main(parse_config(adqn.Config, ["--smoke", "--out", str(tmp_path / "x"), "--bc", "--demos", "0"]))


def test_ddpg_smoke_with_demos_and_bc_moves_the_actor_onto_the_demos(tmp_path):
    """The BC term works: the Q-filtered cloning loss on demo rows falls as training goes on."""
    import csv

    out = tmp_path / "ddpg"
    proc = _run("ddpg.py", "--smoke", "--out", str(out), "--demos", "20", "--lambda-bc", "1", "--total-env-steps", "600",
                "--log-every", "100")  # half the smoke's budget: the BC loss falls ~50x in it (make test's time)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = _summary(out)
    assert s["env_steps"] == 600 and s["demo_transitions"] > 0
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert {"loss/critic", "loss/actor", "train/bc_loss", "train/q_filter_rate"} <= set(rows[0])
    bc = [float(r["train/bc_loss"]) for r in rows if r.get("train/bc_loss")]
    assert len(bc) >= 4 and bc[-1] < 0.5 * bc[0], bc


def test_ddpg_plain_with_ou_noise_and_env_options(tmp_path):
    out = tmp_path / "ddpg_ou"
    proc = _run("ddpg.py", "--smoke", "--out", str(out), "--noise", "ou", "--total-env-steps", "300",
                "--env-options", "actions=continuous,max_steps=50", "--eval-episodes", "2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "is_init" not in proc.stderr  # InitTracker is in place: torchrl's OU warning does not fire
    assert _summary(out)["config"]["env_options"] == "actions=continuous,max_steps=50"
    from robozoo.common import parse_config
    from robozoo.recipes import ddpg

    with pytest.raises(Exception, match="bogus"):  # in this process: no second interpreter start-up
        ddpg.main(parse_config(ddpg.Config, ["--smoke", "--out", str(tmp_path / "bad"), "--env-options",
                                             "actions=continuous,bogus=1"]))
    assert not (tmp_path / "bad" / "metrics.csv").exists()
