"""n-step returns (replay/nstep.py) and ADQNLoss's n-step term: hand-computed windows, the streaming
writer against the batch function, resume, and bad input."""

import pytest
import torch
from tensordict import TensorDict

from robozoo.agents import ADQNLoss, make_qnet
from robozoo.replay.nstep import NStepWriter, add_nstep


def stream(rewards, dones, terminated=None, obs_dim=1):
    """A time-ordered transition stream; observation t is [t], next observation [t + 1]."""
    T = len(rewards)
    terminated = dones if terminated is None else terminated
    t = torch.arange(T, dtype=torch.float32).unsqueeze(-1).expand(T, obs_dim)
    return TensorDict({"observation": t.clone(), "action": torch.zeros(T, 1), "next": {
        "observation": t + 1, "reward": torch.tensor(rewards, dtype=torch.float32).unsqueeze(-1),
        "done": torch.tensor(dones).unsqueeze(-1), "terminated": torch.tensor(terminated).unsqueeze(-1),
        "truncated": torch.tensor([d and not x for d, x in zip(dones, terminated)]).unsqueeze(-1)}}, [T])


def test_windows_by_hand_stop_at_termination_and_truncation():
    # episode 1: steps 0-2, terminated at 2; episode 2: steps 3-4, truncated (time limit) at 4
    traj = add_nstep(stream([1.0, 2.0, 4.0, 8.0, 16.0], [False, False, True, False, True],
                            [False, False, True, False, False]), n=2, gamma=0.5)
    assert traj["nstep", "reward"].squeeze(-1).tolist() == [1 + 0.5 * 2, 2 + 0.5 * 4, 4.0, 8 + 0.5 * 16, 16.0]
    assert traj["nstep", "steps"].squeeze(-1).tolist() == [2, 2, 1, 2, 1]
    assert traj["nstep", "observation"].squeeze(-1).tolist() == [2.0, 3.0, 3.0, 5.0, 5.0]
    # a window ending at the termination does not bootstrap; one ending at the truncation does
    assert traj["nstep", "terminated"].squeeze(-1).tolist() == [False, True, True, False, False]


def test_n1_is_the_one_step_transition():
    traj = add_nstep(stream([1.0, -1.0, 3.0], [False, False, True]), n=1, gamma=0.9)
    assert torch.equal(traj["nstep", "reward"], traj["next", "reward"])
    assert torch.equal(traj["nstep", "observation"], traj["next", "observation"])
    assert torch.equal(traj["nstep", "terminated"], traj["next", "terminated"])


def test_writer_releases_the_same_rows_as_the_batch_function_and_resumes():
    torch.manual_seed(0)
    T, n, gamma = 23, 4, 0.9
    streams = [stream(torch.randn(T).tolist(), (torch.rand(T) < 0.2).tolist()) for _ in range(2)]
    for s, off in zip(streams, (0.0, 100.0)):  # tell the envs' rows apart by their observation
        s["observation"] += off
    expected = torch.cat([add_nstep(s.clone(), n, gamma) for s in streams])
    writer, rows = NStepWriter(n, gamma), []
    for t in range(T):
        if t == 11:  # checkpoint and resume mid-stream: the pending rows travel in the state dict
            state = writer.state_dict()
            writer = NStepWriter(n, gamma)
            writer.load_state_dict(state)
        out = writer(torch.stack([streams[0][t], streams[1][t]]))
        assert out.batch_size[0] <= 2 * n
        rows.append(out)
    got = torch.cat(rows)
    released = got["observation"].squeeze(-1)
    # every row whose window the writer has seen complete is released, exactly once
    for s, off in zip(streams, (0.0, 100.0)):
        ends = s["next", "done"].squeeze(-1).nonzero().squeeze(-1).tolist()
        last_done = ends[-1] if ends else -1
        complete = [t for t in range(T) if t <= last_done or t + n <= T]
        mine = sorted(x - off for x in released.tolist() if off <= x < off + 100)
        assert mine == complete
    order = expected["observation"].squeeze(-1)
    for i, obs in enumerate(released.tolist()):
        j = int((order == obs).nonzero())
        for key in (("nstep", "reward"), ("nstep", "observation"), ("nstep", "terminated"), ("nstep", "steps")):
            assert torch.allclose(got[key][i].float(), expected[key][j].float()), (key, obs)


def test_writer_rejects_a_checkpoint_of_another_n():
    writer = NStepWriter(3, 0.99)
    writer(stream([1.0], [False])[:1])
    with pytest.raises(ValueError, match="n=3.*n=5|--n-step"):
        NStepWriter(5, 0.99).load_state_dict(writer.state_dict())


@pytest.mark.parametrize("n, gamma", [(0, 0.9), (2.5, 0.9), (3, 1.5)])
def test_bad_n_or_gamma_is_named(n, gamma):
    with pytest.raises(ValueError, match="n must be an integer|gamma must be in"):
        NStepWriter(n, gamma)


def test_adqn_nstep_term_by_hand():
    torch.manual_seed(0)
    qnet = make_qnet(2, 3, hidden=(8,))
    loss = ADQNLoss(qnet, gamma=0.9, lambda_margin=0.0, lambda_l2=0.0, lambda_nstep=0.5, reward_scale=0.1)
    B = 4
    obs, nobs, kobs = torch.randn(B, 2), torch.randn(B, 2), torch.randn(B, 2)
    a = torch.nn.functional.one_hot(torch.tensor([0, 2, 1, 1]), 3)
    steps = torch.tensor([[10], [3], [10], [1]])
    terminated_k = torch.tensor([[False], [True], [False], [False]])
    R = torch.tensor([[5.0], [10.0], [-1.0], [0.5]])
    batch = TensorDict({"observation": obs, "action": a, "next": {
        "observation": nobs, "reward": torch.ones(B, 1), "terminated": torch.zeros(B, 1, dtype=torch.bool)},
        "nstep": {"observation": kobs, "reward": R, "terminated": terminated_k, "steps": steps}}, [B])
    out = loss.critic_loss(batch)
    with torch.no_grad():
        q = qnet(obs).gather(-1, a.argmax(-1, keepdim=True)).squeeze(-1)
        y1 = 0.1 * 1.0 + 0.9 * qnet(nobs).gather(-1, qnet(nobs).argmax(-1, keepdim=True)).squeeze(-1)
        a_k = qnet(kobs).argmax(-1, keepdim=True)  # double DQN: online argmax, target (= online at init) value
        y_n = 0.1 * R.squeeze(-1) + 0.9 ** steps.squeeze(-1).float() * (~terminated_k.squeeze(-1)) * qnet(kobs).gather(-1, a_k).squeeze(-1)
    assert torch.allclose(out["td_loss"], (q - y1).square().mean(), atol=1e-6)
    assert torch.allclose(out["nstep_loss"], 0.5 * (q - y_n).square().mean(), atol=1e-6)
    assert torch.allclose(out["loss_critic"], out["td_loss"] + out["nstep_loss"], atol=1e-6)
    # priorities stay the one-step |δ| (DQfD)
    assert torch.allclose(out["td_error"], (q - y1).abs(), atol=1e-6)


def test_adqn_nstep_without_the_entries_says_how_to_write_them():
    loss = ADQNLoss(make_qnet(2, 2, hidden=(4,)), lambda_margin=0.0, lambda_nstep=1.0)
    batch = TensorDict({"observation": torch.randn(2, 2), "action": torch.eye(2, dtype=torch.int64), "next": {
        "observation": torch.randn(2, 2), "reward": torch.ones(2, 1), "terminated": torch.zeros(2, 1, dtype=torch.bool)}}, [2])
    with pytest.raises(KeyError, match="NStepWriter"):
        loss.critic_loss(batch)
