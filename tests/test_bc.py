"""agents/bc.py: robomimic's BC / BC-RNN / GMM losses by hand, the rollout state, and learning a task."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from robozoo.agents.bc import BCActor, BCLoss, BCPolicy, BCRNNActor
from robozoo.trainers import Updater, pretrain

ROOT = Path(__file__).resolve().parents[1]


def test_deterministic_loss_is_the_squared_error_by_hand():
    torch.manual_seed(0)
    actor = BCActor(3, 2, hidden=(8,))
    obs, act = torch.randn(5, 3), torch.rand(5, 2) * 2 - 1
    loss = BCLoss(actor).critic_loss(TensorDict(observation=obs, action=act, batch_size=[5]))["loss_critic"]
    pred, _ = actor(obs)
    assert torch.allclose(loss, ((pred - act) ** 2).sum(-1).mean())
    assert pred.abs().max() < 1  # tanh head: inside the action box


def test_gmm_negative_log_likelihood_by_hand_for_one_mode():
    """K = 1: −log N(a; tanh μ, σ²), σ = softplus(·) + 1e-4, summed over action dims."""
    torch.manual_seed(1)
    actor = BCActor(3, 2, hidden=(8,), gmm_modes=1)
    obs, act = torch.randn(4, 3), torch.rand(4, 2) * 2 - 1
    loss = BCLoss(actor).critic_loss(TensorDict(observation=obs, action=act, batch_size=[4]))["loss_critic"]
    out = actor.head.out(actor.body(obs))
    mu, std = torch.tanh(out[:, :2]), F.softplus(out[:, 2:4]) + 1e-4
    nll = (0.5 * ((act - mu) / std) ** 2 + std.log() + 0.5 * math.log(2 * math.pi)).sum(-1)
    assert torch.allclose(loss, nll.mean(), atol=1e-5)


def test_rnn_loss_masks_padded_steps_and_refuses_flat_batches():
    torch.manual_seed(2)
    actor = BCRNNActor(3, 2, rnn_hidden=8)
    obs, act = torch.randn(2, 4, 3), torch.rand(2, 4, 2)
    mask = torch.tensor([[1, 1, 1, 0], [1, 1, 0, 0]], dtype=torch.float32)
    loss = BCLoss(actor).critic_loss(TensorDict(observation=obs, action=act, mask=mask, batch_size=[2, 4]))
    pred, _ = actor(obs)
    per_step = ((pred - act) ** 2).sum(-1)
    assert torch.allclose(loss["loss_critic"], (per_step * mask).sum() / 5)
    with pytest.raises(ValueError, match=r"sequences \[B, L, D\]"):
        BCLoss(actor).critic_loss(TensorDict(observation=obs[:, 0], action=act[:, 0], batch_size=[2]))


def test_policy_carries_the_lstm_state_and_resets_it_every_horizon_and_at_is_init():
    torch.manual_seed(3)
    actor = BCRNNActor(3, 2, rnn_hidden=8)
    policy = BCPolicy(actor, horizon=3)
    obs = torch.ones(3)
    acts = [policy(TensorDict(observation=obs))["action"].clone() for _ in range(7)]
    assert not torch.allclose(acts[0], acts[1])  # the state carries over
    assert torch.allclose(acts[0], acts[3]) and torch.allclose(acts[1], acts[4]) and torch.allclose(acts[0], acts[6])
    seq, _ = actor(obs.expand(1, 3, 3))  # the same as the training-time sequence from zero state
    assert torch.allclose(torch.stack(acts[:3]), seq[0], atol=1e-6)
    out = policy(TensorDict(observation=obs, is_init=torch.tensor([True])))["action"]  # t = 1 after the 7th: reset
    assert torch.allclose(out, acts[0])


def test_bc_and_bc_rnn_learn_the_2dof_reaching_expert_and_beat_random(tmp_path):
    """50 expert demos of zoo:reach-2dof with a 3 cm target (a random policy: 10 of 100 episodes): both
    clone the expert well past random (the expert's actions are 64 % saturated, so not to its 100 %)."""
    from robozoo.collectors import collect_demos, evaluate, make_expert
    from robozoo.envs import make_env
    from robozoo.replay import make_offline_buffer, make_sequence_buffer

    torch.manual_seed(0)
    env = make_env("zoo:reach-2dof", num_envs=10, tolerance=0.03)
    env.set_seed(0)
    demos = collect_demos(env, make_expert(env), 50)
    D = demos[0]["observation"].shape[-1]
    for actor, sample in (
        (BCActor(D, 2, hidden=(64, 64)), make_offline_buffer(demos, batch_size=64, keys=["observation", "action"]).sample),
        (BCRNNActor(D, 2, rnn_hidden=64), make_sequence_buffer(demos, 5, batch_size=32)),
    ):
        pretrain(Updater(BCLoss(actor), utd_ratio=1, lr=3e-3), sample, 800, demo_only=False)
        result = evaluate(env, BCPolicy(actor, horizon=5), 30)
        assert result["success_rate"] >= 0.3, (type(actor).__name__, result)  # 3x random


def test_bc_recipe_smoke_on_a_demo_file(tmp_path):
    from robozoo.collectors import collect_demos, make_expert
    from robozoo.envs import make_env
    from robozoo.replay import write_demos

    env = make_env("zoo:reach-2dof", num_envs=4)
    path = write_demos(tmp_path / "d.hdf5", collect_demos(env, make_expert(env), 8), env.dataset_meta())
    out = tmp_path / "bc"
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "bc.py"), "--smoke", "--demos", str(path),
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["num_demos"] == 8 and s["model"] == "bc_rnn" and len(s["eval_history"]) == 1
    assert (out / "checkpoint.pt").exists()


def test_an_actor_reads_only_its_obs_index_entries():
    torch.manual_seed(0)
    for actor in (BCActor(6, 2, hidden=(8,), obs_index=[0, 2]), BCRNNActor(6, 2, rnn_hidden=8, obs_index=[0, 2])):
        obs = torch.randn(3, 4, 6) if actor.recurrent else torch.randn(3, 6)
        other = obs.clone()
        other[..., [1, 3, 4, 5]] = 1e3  # the entries it does not read (e.g. joint velocities' contact spikes)
        assert torch.equal(actor(obs)[0], actor(other)[0])
        assert "select.obs_index" not in actor.state_dict()  # older checkpoints load unchanged
    with pytest.raises(ValueError, match="must pick at least one of the 6"):
        BCActor(6, 2, obs_index=[6])


def test_robomimic_obs_keys_are_eef_pose_gripper_and_object_state():
    from robozoo.envs import make_env, observation_index

    env = make_env("robosuite:NutAssemblySquare", horizon=5)
    index = observation_index(env, "robomimic")
    layout = dict(env.observation_layout)
    picked = [n for n, sl in env.observation_layout if sl.start in index]
    assert picked == ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "SquareNut_to_robot0_eef_pos",
                      "SquareNut_to_robot0_eef_quat", "SquareNut_pos", "SquareNut_quat"]
    assert len(index) == 23 and not set(index) & set(range(layout["robot0_joint_vel"].start, layout["robot0_joint_vel"].stop))
    assert observation_index(env, "robot0_eef_pos") == [layout["robot0_eef_pos"].start + i for i in range(3)]
    assert observation_index(env, "all") is None
    with pytest.raises(ValueError, match="'cube_pos'.*not in the env's observation"):
        observation_index(env, "robot0_eef_pos,cube_pos")
    zoo = make_env("zoo:reach-2dof")  # no named layout: robomimic's default reads everything, a name is refused
    assert observation_index(zoo, "robomimic") is None
    with pytest.raises(ValueError, match="--obs-keys all"):
        observation_index(zoo, "robot0_eef_pos")


def test_padded_windows_cover_an_episodes_last_steps_as_often_as_its_middle():
    """robomimic's pad_seq_length: a window starts at every step; the steps past an episode's end repeat
    its last step and are masked. Unpadded (SliceSampler) windows put the last step in 1 window of 8 here."""
    from robozoo.replay import make_sequence_buffer

    def episode(T, k):
        return TensorDict({"observation": torch.arange(T).float()[:, None] + 100 * k, "action": torch.zeros(T, 1),
                           ("next", "observation"): torch.zeros(T, 1), ("next", "reward"): torch.zeros(T, 1),
                           ("next", "done"): torch.zeros(T, 1, dtype=torch.bool)}, [T])

    torch.manual_seed(0)
    counts = {}
    for padded in (True, False):
        td = make_sequence_buffer([episode(12, 0), episode(3, 1)], 5, batch_size=4000, pad=padded)()
        obs, mask = td["observation"][..., 0], td.get("mask", torch.ones(4000, 5, dtype=torch.bool))
        assert ((obs >= 100).all(-1) | (obs < 100).all(-1)).all()  # no window crosses an episode boundary
        if padded:  # the real steps are consecutive, then the last one repeats under mask = False
            real = mask.sum(-1)
            assert torch.equal(mask, torch.arange(5) < real[:, None])
            last = obs.gather(1, (real - 1)[:, None])
            assert torch.equal(obs[~mask], last.expand(-1, 5)[~mask])
            assert (obs.diff(dim=-1)[mask[:, 1:]] == 1).all()
        counts[padded] = torch.bincount(obs[mask].long() % 100 + 12 * (obs[mask] >= 100).long(), minlength=15)
    padded, unpadded = counts[True].float(), counts[False].float()
    # padded: the first episode's last step (11) is in as many windows as a middle one (6); unpadded, ~5x fewer
    assert padded[11] > 0.8 * padded[6] and unpadded[11] < 0.3 * unpadded[6]
    assert unpadded[12:].sum() == 0 and padded[12:].sum() > 0  # the 3-step episode is only usable padded
