"""DQN / ADQN: Q-network, greedy and ε-greedy policies, the large-margin loss, double-DQN targets, BC, pre-training."""

import copy
import math

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn
from torchrl.data import Binary, Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from robozoo.agents.dqn import (ADQNLoss, DiscreteBCLoss, GreedyQValueModule, large_margin_loss, make_dqn_policy,
                                make_qnet)
from robozoo.trainers import Updater, pretrain

torch.set_num_threads(1)
OBS, N = 3, 4


def one_hot(idx, n=N):
    return F.one_hot(torch.as_tensor(idx), n)


def batch(B=6, seed=0, *, demo=None, terminated=None, n=N, obs=OBS):
    g = torch.Generator().manual_seed(seed)
    term = torch.zeros(B, 1, dtype=torch.bool) if terminated is None else torch.tensor(terminated).reshape(B, 1)
    flag = torch.zeros(B, 1, dtype=torch.bool) if demo is None else torch.tensor(demo).reshape(B, 1)
    return TensorDict({"observation": torch.randn(B, obs, generator=g), "action": one_hot(torch.randint(n, (B,), generator=g), n),
                       "is_demo": flag, "next": {"observation": torch.randn(B, obs, generator=g),
                                                 "reward": torch.randn(B, 1, generator=g), "terminated": term}}, [B])


def set_linear(layer: nn.Linear, weight, bias):
    with torch.no_grad():
        layer.weight.copy_(torch.tensor(weight, dtype=torch.float32))
        layer.bias.copy_(torch.tensor(bias, dtype=torch.float32))


def linears(net):
    return [m for m in net.modules() if isinstance(m, nn.Linear)]


# -- the large-margin loss --------------------------------------------------------------------------

def test_large_margin_loss_by_hand_including_ties():
    m = 0.75  # exact in binary, so every value below is exact
    q = torch.tensor([[1.0, 3.0, 2.0],    # demo action 0 trails: max(1, 3.75, 2.75) − 1 = 2.75
                      [2.0, 2.0, 0.0],    # tie with another action: costs the full margin, 0.75
                      [2.0, 1.5, 0.0],    # demo action is the argmax by 0.5 < margin: max(2, 2.25, .75) − 2 = 0.25
                      [2.0, 1.25, 0.0],   # leads by exactly the margin: max(2, 2, .75) − 2 = 0
                      [5.0, 1.0, 0.0],    # leads by more: 0
                      [1.0, 1.0, 1.0]])   # all tied, demo action 2: 0.75
    a_e = torch.tensor([0, 0, 0, 0, 0, 2])
    assert large_margin_loss(q, a_e, m).tolist() == [2.75, 0.75, 0.25, 0.0, 0.0, 0.75]
    # the default margin is DQfD's 0.8: a demo argmax leading by 0.5 costs 0.8 − 0.5
    assert large_margin_loss(q[2:3], a_e[2:3]).item() == pytest.approx(0.3, abs=1e-6)
    assert ADQNLoss(make_qnet(OBS, N)).margin == 0.8


def test_large_margin_gradient_pushes_the_demo_action_up_and_the_violator_down():
    q = torch.tensor([[1.0, 3.0, 2.0], [5.0, 1.0, 0.0]], requires_grad=True)
    large_margin_loss(q, torch.tensor([0, 0]), 0.8).sum().backward()
    assert q.grad.tolist() == [[-1.0, 1.0, 0.0], [0.0, 0.0, 0.0]]  # a margin already met: no gradient


class _Recorder(nn.Module):
    """Wraps a Q-network and keeps the gradient of its (grad-carrying) output."""

    def __init__(self, net):
        super().__init__()
        self.net, self.outputs = net, []

    def forward(self, x):
        q = self.net(x)
        if q.requires_grad:
            q.retain_grad()
            self.outputs.append(q)
        return q


def test_margin_applies_to_demo_rows_only_and_its_value_by_hand():
    torch.manual_seed(0)
    net = make_qnet(OBS, N, hidden=(8,))
    td = batch(6, demo=[True, False, True, False, False, True])
    demo = td["is_demo"].squeeze(-1)
    grads, outs = {}, {}
    for lam in (0.0, 2.0):
        rec = _Recorder(net)
        loss = ADQNLoss(rec, lambda_margin=lam, lambda_l2=0.0)
        out = loss.critic_loss(td.clone())
        out["loss_critic"].backward()
        grads[lam], outs[lam] = rec.outputs[0].grad, out
    q = net(td["observation"]).detach()
    a = td["action"].argmax(-1)
    j_e = large_margin_loss(q, a, 0.8)
    expected = 2.0 * (j_e * demo).sum() / 6  # λ · per-sample margin, averaged over the whole batch
    assert outs[2.0]["margin_loss"].item() == pytest.approx(expected.item(), rel=1e-6)
    assert outs[2.0]["td_loss"].item() == pytest.approx(outs[0.0]["td_loss"].item())
    margin_grad = grads[2.0] - grads[0.0]  # dJ/dQ(s, ·) of the margin term alone
    assert bool((margin_grad[~demo] == 0).all())  # non-demo rows contribute nothing
    assert margin_grad[demo].abs().sum() > 0
    for i in torch.nonzero(demo).flatten().tolist():  # demo rows: +λ/B at the violator, −λ/B at a_E
        violator = (q[i] + 0.8 * (torch.arange(N) != a[i])).argmax()
        by_hand = torch.zeros(N)
        if violator != a[i]:
            by_hand[violator], by_hand[a[i]] = 2.0 / 6, -2.0 / 6
        torch.testing.assert_close(margin_grad[i], by_hand)


def test_margin_over_demos_is_the_mean_over_demo_rows_whatever_their_share():
    torch.manual_seed(0)
    net = make_qnet(OBS, N, hidden=(8,))
    for flags in ([True, False, True, False, False, True], [True] + [False] * 5):
        td = batch(6, demo=flags)
        demo = td["is_demo"].squeeze(-1)
        j_e = large_margin_loss(net(td["observation"]).detach(), td["action"].argmax(-1), 0.8)
        over_demos = ADQNLoss(net, lambda_margin=2.0, lambda_l2=0.0, margin_over="demos").critic_loss(td.clone())
        over_batch = ADQNLoss(net, lambda_margin=2.0, lambda_l2=0.0).critic_loss(td.clone())
        assert over_demos["margin_loss"].item() == pytest.approx(2.0 * j_e[demo].mean().item(), rel=1e-6)
        # the batch mean is the demo-row mean times the demo share (issue 18's lead: it falls with the share)
        assert over_batch["margin_loss"].item() == pytest.approx(over_demos["margin_loss"].item() * demo.sum().item() / 6,
                                                                 rel=1e-6)
    no_demos = ADQNLoss(net, lambda_margin=2.0, margin_over="demos").critic_loss(batch(6, demo=[False] * 6))
    assert no_demos["margin_loss"].item() == 0.0  # no demo rows: no margin term, not 0/0
    with pytest.raises(ValueError, match="margin_over"):
        ADQNLoss(net, margin_over="demo")


def test_lambda_zero_is_plain_double_dqn_and_needs_no_demo_flag():
    torch.manual_seed(0)
    net = make_qnet(OBS, N, hidden=(8,))
    td = batch(5).exclude("is_demo")
    out = ADQNLoss(net, lambda_margin=0.0, lambda_l2=0.0).critic_loss(td)
    assert out["margin_loss"].item() == 0.0
    assert out["loss_critic"].item() == pytest.approx(out["td_loss"].item())
    # λ > 0 but no demo row in the batch: the margin term is exactly zero
    out = ADQNLoss(net, lambda_l2=0.0).critic_loss(batch(5, demo=[False] * 5))
    assert out["margin_loss"].item() == 0.0 and out["demo_fraction"].item() == 0.0


# -- the TD target ------------------------------------------------------------------------------------

def tiny_qnet():
    """Q(s) = relu(s) for 2-d s and 2 actions (identity layers); the target head is set per test."""
    net = make_qnet(2, 2, hidden=(2,))
    first, head = linears(net)
    set_linear(first, [[1, 0], [0, 1]], [0, 0])
    set_linear(head, [[1, 0], [0, 1]], [0, 0])
    return net


def test_double_dqn_target_by_hand():
    loss = ADQNLoss(tiny_qnet(), gamma=0.9, lambda_margin=0.0, lambda_l2=0.0)
    set_linear(linears(loss.target_value_network)[-1], [[3, 0], [0, 0.5]], [0, 0])  # Q'(s) = [3 s0, 0.5 s1]
    td = TensorDict({"observation": torch.tensor([[0.5, 0.25], [0.5, 0.25]]), "action": one_hot([0, 1], 2),
                     "next": {"observation": torch.tensor([[1.0, 2.0], [1.0, 2.0]]), "reward": torch.tensor([[0.5], [0.5]]),
                              "terminated": torch.tensor([[False], [True]])}}, [2])
    # online Q(s') = [1, 2] picks action 1; the target evaluates it: Q'(s', 1) = 0.5·2 = 1 (plain DQN: max Q' = 3)
    y = loss.td_target(td)
    torch.testing.assert_close(y, torch.tensor([0.5 + 0.9 * 1.0, 0.5]))  # the terminated row does not bootstrap
    loss.double_dqn = False
    torch.testing.assert_close(loss.td_target(td), torch.tensor([0.5 + 0.9 * 3.0, 0.5]))
    loss.double_dqn = True
    # Q(s, a) = relu(s)[a] = 0.5 and 0.25: δ = −0.9 and −0.25
    out = loss.critic_loss(td)
    assert out["td_loss"].item() == pytest.approx((0.9 ** 2 + 0.25 ** 2) / 2)
    torch.testing.assert_close(out["td_error"], torch.tensor([0.9, 0.25]))
    torch.testing.assert_close(td["td_error"], torch.tensor([0.9, 0.25]))  # written into the batch for the sampler
    # n-step windows: the bootstrap is discounted by γ^k
    td["steps_to_next_obs"] = torch.tensor([[3], [3]])
    torch.testing.assert_close(loss.td_target(td), torch.tensor([0.5 + 0.9 ** 3 * 1.0, 0.5]))


@pytest.mark.filterwarnings("ignore:No target network updater")  # we compare one step, no updates
def test_td_part_matches_torchrl_double_dqn_loss():
    from torchrl.modules import QValueActor
    from torchrl.objectives import DQNLoss

    torch.manual_seed(0)
    net = make_qnet(OBS, N, hidden=(16,))
    ours = ADQNLoss(net, gamma=0.9, lambda_margin=0.0, lambda_l2=0.0)
    with torch.no_grad():
        for p in ours.target_value_network.parameters():
            p.add_(0.3 * torch.randn_like(p))
    ref = DQNLoss(QValueActor(net, in_keys=["observation"], spec=OneHot(N, dtype=torch.int64)), double_dqn=True,
                  delay_value=True, loss_function="l2")
    ref.make_value_estimator(gamma=0.9)
    target = TensorDict.from_module(ours.target_value_network)
    for key, value in ref.target_value_network_params.items(True, True):  # keys ("module", "0", "module", *ours)
        value.data.copy_(target[key[3:]])
    td = batch(8, terminated=[False, True, False, False, True, False, False, False])
    td["next", "done"] = td["next", "terminated"].clone()
    assert ours.critic_loss(td.clone())["loss_critic"].item() == pytest.approx(ref(td.clone())["loss"].item(), rel=1e-6)


def test_importance_weights_scale_the_td_term_only():
    torch.manual_seed(0)
    loss = ADQNLoss(make_qnet(OBS, N, hidden=(8,)))
    td = batch(6, demo=[True, False] * 3)
    plain = loss.critic_loss(td.clone())
    w = torch.tensor([1.0, 0.5, 0.0, 2.0, 1.0, 0.25])
    weighted = loss.critic_loss(td.clone().set("priority_weight", w))
    delta2 = plain["td_error"] ** 2
    assert weighted["td_loss"].item() == pytest.approx((w * delta2).mean().item(), rel=1e-6)  # mean_b w_b δ_b²
    doubled = loss.critic_loss(td.clone().set("priority_weight", 2 * w))
    assert doubled["td_loss"].item() == pytest.approx(2 * weighted["td_loss"].item(), rel=1e-6)
    for key in ("margin_loss", "l2_loss", "td_error"):  # the weights touch the TD term and nothing else
        torch.testing.assert_close(weighted[key], plain[key])
    loss.set_keys(priority_weight="_weight")  # older torchrl samplers' name
    assert loss.critic_loss(td.clone().set("_weight", w))["td_loss"].item() == pytest.approx(weighted["td_loss"].item())


def test_l2_term_has_the_gradient_of_adam_weight_decay():
    torch.manual_seed(0)
    loss = ADQNLoss(make_qnet(OBS, N, hidden=(8,)), lambda_l2=1e-5)
    assert loss.lambda_l2 == 1e-5  # DQfD's default
    loss.l2_loss().backward()
    for p in loss.value_network.parameters():
        torch.testing.assert_close(p.grad, 1e-5 * p.detach())  # d/dθ (λ/2) Σ θ² = λ θ
    out = loss.critic_loss(batch(4))
    by_hand = 0.5 * 1e-5 * sum(float(p.detach().square().sum()) for p in loss.value_network.parameters())
    assert out["l2_loss"].item() == pytest.approx(by_hand, rel=1e-5)


# -- policies -----------------------------------------------------------------------------------------

def test_greedy_one_hot_picks_a_single_action_on_ties():
    module = GreedyQValueModule(spec=OneHot(3, dtype=torch.int64))
    td = module(TensorDict({"action_value": torch.tensor([[0.0, 0.0, 0.0], [1.0, 2.0, 2.0], [3.0, 1.0, 0.0]])}, [3]))
    assert td["action"].tolist() == [[1, 0, 0], [0, 1, 0], [1, 0, 0]]
    assert td["chosen_action_value"].squeeze(-1).tolist() == [0.0, 2.0, 3.0]


def test_policy_is_greedy_when_deterministic_and_eps_greedy_with_annealing_when_random():
    torch.manual_seed(0)
    net = make_qnet(OBS, N, hidden=(8,))
    policy = make_dqn_policy(net, OneHot(N, shape=(16, N), dtype=torch.int64), eps_init=1.0, eps_end=0.1,
                             annealing_num_steps=100)  # a batched env's spec
    obs = torch.randn(16, OBS)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a = policy(TensorDict({"observation": obs}, [16]))["action"]
    assert a.dtype == torch.int64 and torch.equal(a, one_hot(net(obs).argmax(-1)))
    assert policy[1].eps.item() == 1.0  # evaluation does not anneal
    with set_exploration_type(ExplorationType.RANDOM):
        actions = [policy(TensorDict({"observation": obs}, [16]))["action"] for _ in range(5)]
    assert all(x.dtype == torch.int64 and bool((x.sum(-1) == 1).all()) for x in actions)
    assert not all(torch.equal(x, a) for x in actions)  # ε ≈ 1: random actions
    assert policy[1].eps.item() == pytest.approx(1.0 - 5 * 16 * 0.9 / 100)  # 80 env steps of annealing
    with set_exploration_type(ExplorationType.RANDOM):
        for _ in range(10):
            policy(TensorDict({"observation": obs}, [16]))
    assert policy[1].eps.item() == pytest.approx(0.1)  # floored at eps_end
    with pytest.raises(TypeError, match="OneHot"):
        make_dqn_policy(net, Bounded(-1.0, 1.0, (N,)))


class ContextualBandit(EnvBase):
    """Two contexts (one-hot observation), two arms: reward 1 and success for the arm matching the context."""

    def __init__(self, seed=0):
        super().__init__(batch_size=[])
        self.observation_spec = Composite(observation=Unbounded((2,)), success=Binary(n=1, shape=(1,), dtype=torch.bool))
        self.action_spec = OneHot(2, dtype=torch.int64)
        self.reward_spec = Unbounded((1,))
        flag = lambda: Categorical(2, shape=(1,), dtype=torch.bool)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag())
        self.has_success, self._g, self._context = True, torch.Generator().manual_seed(seed), 0

    def _obs(self, success=False):
        return {"observation": F.one_hot(torch.tensor(self._context), 2).float(), "success": torch.tensor([success])}

    def _reset(self, td):
        self._context = int(torch.randint(2, (), generator=self._g))
        return TensorDict({**self._obs(), "done": torch.tensor([False]), "terminated": torch.tensor([False]),
                           "truncated": torch.tensor([False])}, [])

    def _step(self, td):
        hit = int(td["action"].argmax()) == self._context
        return TensorDict({**self._obs(hit), "reward": torch.tensor([float(hit)]), "done": torch.tensor([True]),
                           "terminated": torch.tensor([True]), "truncated": torch.tensor([False])}, [])

    def _set_seed(self, seed):
        self._g.manual_seed(int(seed or 0))


def test_dqn_solves_a_contextual_bandit_through_the_shared_trainer(tmp_path):
    """Policy + ADQNLoss + Updater + Trainer + evaluate (run_episodes) end to end, unchanged."""
    from robozoo.trainers import Trainer
    from robozoo.collectors import evaluate
    from robozoo.common import RunConfig, RunOutputs
    from robozoo.replay.mixing import SymmetricSampler, make_online_buffer

    torch.manual_seed(0)
    env, eval_env = ContextualBandit(0), ContextualBandit(1)
    net = make_qnet(2, 2, hidden=(32, 32))
    policy = make_dqn_policy(net, env.action_spec, eps_init=1.0, eps_end=0.05, annealing_num_steps=150)
    assert evaluate(eval_env, policy, 20)["success_rate"] < 1.0  # untrained (greedy on one arm ~ 50%)
    updater = Updater(ADQNLoss(net, lambda_margin=0.0), utd_ratio=1, tau=0.05, lr=1e-3)
    online = make_online_buffer(1000)
    run = RunOutputs(str(tmp_path / "dqn"), RunConfig(), total_env_steps=300)
    trainer = Trainer(env, policy, updater, SymmetricSampler(None, online, batch_size=32, offline_ratio=0.0), online,
                      run, total_env_steps=300, warmup_steps=50, eval_env=eval_env, eval_every=300, eval_episodes=20,
                      final_eval_episodes=50, log_every=100, checkpoint_every=1000)
    final = trainer.train()
    assert final["success_rate"] == 1.0
    # the evaluation at total_env_steps is the larger final one, and is not repeated
    assert [(h["env_steps"], h["episodes"]) for h in trainer.history] == [(0, 20), (300, 50)]
    assert policy[1].eps.item() == pytest.approx(0.05)


def test_double_dqn_learns_a_chain_mdp_value_function():
    """Chain 0..4, actions left/right, reward 1 for stepping into state 4 (terminal), γ = 0.9: Q* is known in closed form."""
    torch.manual_seed(0)
    gamma, S = 0.9, 5
    s = torch.arange(4).repeat_interleave(2).repeat(64)  # every (s, a) of the non-terminal states, 64 times
    a = torch.tensor([0, 1]).repeat(4 * 64)
    s2 = torch.where(a == 1, s + 1, (s - 1).clamp_min(0))
    data = TensorDict({"observation": F.one_hot(s, S).float(), "action": one_hot(a, 2), "next": {
        "observation": F.one_hot(s2, S).float(), "reward": (s2 == 4).float().unsqueeze(-1),
        "terminated": (s2 == 4).unsqueeze(-1)}}, [len(s)])
    net = make_qnet(S, 2, hidden=(32, 32))
    updater = Updater(ADQNLoss(net, gamma=gamma, lambda_margin=0.0, lambda_l2=0.0), utd_ratio=1, tau=0.1, lr=3e-3)
    for _ in range(600):
        updater.step(lambda: data[torch.randint(len(s), (64,))])
    v = [gamma ** (3 - k) for k in range(4)]  # V*(s) = γ^(3 − s)
    q_star = torch.tensor([[gamma * v[max(k - 1, 0)], v[k]] for k in range(4)])  # [Q*(s, left), Q*(s, right)]
    q = net(F.one_hot(torch.arange(4), S).float()).detach()
    assert q.argmax(-1).tolist() == [1, 1, 1, 1]
    torch.testing.assert_close(q, q_star, atol=0.05, rtol=0)


# -- behaviour cloning and pre-training ---------------------------------------------------------------

def test_bc_loss_is_cross_entropy_on_demo_rows_by_hand():
    net = make_qnet(OBS, 3, hidden=(4,))
    first, head = linears(net)
    set_linear(head, torch.zeros(3, 4).tolist(), [1.0, 2.0, 0.0])  # logits [1, 2, 0] for every state
    td = TensorDict({"observation": torch.randn(4, OBS), "action": one_hot([1, 0, 2, 0], 3),
                     "is_demo": torch.tensor([[True], [True], [False], [True]])}, [4])
    log_z = math.log(math.e + math.e ** 2 + 1)
    by_hand = ((log_z - 2) + (log_z - 1) + (log_z - 1)) / 3  # rows 0, 1, 3; row 2 is not a demo
    out = DiscreteBCLoss(net).critic_loss(td)
    assert out["loss_critic"].item() == pytest.approx(by_hand, rel=1e-6)
    assert out["accuracy"].item() == pytest.approx(1 / 3)  # argmax is action 1: right on row 0 only


def test_pretraining_on_demos_makes_the_greedy_policy_follow_them():
    """ADQN's offline phase: zero rewards, so only the margin term teaches the demo actions."""
    torch.manual_seed(0)
    n = 512
    obs = torch.randn(n, OBS)
    demos = TensorDict({"observation": obs, "action": one_hot(obs.argmax(-1), N),  # action 3 is never demonstrated
                        "is_demo": torch.ones(n, 1, dtype=torch.bool),
                        "next": {"observation": torch.randn(n, OBS), "reward": torch.zeros(n, 1),
                                 "terminated": torch.zeros(n, 1, dtype=torch.bool)}}, [n])
    net = make_qnet(OBS, N, hidden=(64, 64))
    updater = Updater(ADQNLoss(net), utd_ratio=1, tau=0.05, lr=1e-3)
    metrics = pretrain(updater, lambda: demos[torch.randint(n, (64,))], 300)
    assert {"loss/critic", "train/margin_loss", "train/td_loss"} <= set(metrics)
    test = torch.randn(256, OBS)
    assert (net(test).argmax(-1) == test.argmax(-1)).float().mean() > 0.9
    bc_net = make_qnet(OBS, N, hidden=(64, 64))  # the "ANN" baseline through the same helper
    pretrain(Updater(DiscreteBCLoss(bc_net), utd_ratio=1, lr=1e-3), lambda: demos[torch.randint(n, (64,))], 300)
    assert (bc_net(test).argmax(-1) == test.argmax(-1)).float().mean() > 0.9
    mixed = demos[:8].clone()
    mixed["is_demo"][0] = False
    with pytest.raises(ValueError, match="demo-only"):
        pretrain(updater, lambda: mixed, 1)


def test_one_updater_step_changes_the_network_and_moves_the_target_by_tau():
    torch.manual_seed(0)
    loss = ADQNLoss(make_qnet(OBS, N, hidden=(8,)))
    assert loss.target_pairs() == [(loss.target_value_network, loss.value_network)]
    assert not hasattr(loss, "actor_loss")
    updater = Updater(loss, utd_ratio=1, tau=0.1)
    online0 = copy.deepcopy(loss.value_network.state_dict())
    target0 = copy.deepcopy(loss.target_value_network.state_dict())
    metrics = updater.step(lambda: batch(16, demo=[True, False] * 8))
    assert {"loss/critic", "train/td_loss", "train/margin_loss", "train/l2_loss", "train/q_mean"} <= set(metrics)
    online1, target1 = loss.value_network.state_dict(), loss.target_value_network.state_dict()
    for name in online0:
        assert not torch.equal(online0[name], online1[name]), name
        torch.testing.assert_close(target1[name], target0[name] + 0.1 * (online1[name] - target0[name]))
    assert all(p.grad is None for p in loss.target_value_network.parameters())


def test_hard_target_copy_every_c_steps_and_the_priority_hook():
    """DQN's hard target (τ = 1, period C): unchanged for C − 1 critic steps, then an exact copy; the hook sees every batch."""
    torch.manual_seed(0)
    loss = ADQNLoss(make_qnet(OBS, N, hidden=(8,)))
    seen = []
    updater = Updater(loss, utd_ratio=1, tau=1.0, target_update_period=3,
                      on_critic_step=lambda b, out: seen.append((b.batch_size[0], out["td_error"].shape)))
    target0 = copy.deepcopy(loss.target_value_network.state_dict())
    for step in range(1, 7):
        updater.step(lambda: batch(8, seed=step, demo=[True, False] * 4))
        target, online = loss.target_value_network.state_dict(), loss.value_network.state_dict()
        for name in target0:
            if step % 3 == 0:
                assert torch.equal(target[name], online[name]), (step, name)
            elif step < 3:
                assert torch.equal(target[name], target0[name]), (step, name)
            else:  # steps 4, 5: still the copy made at step 3, which the online net has moved away from
                assert not torch.equal(target[name], online[name]), (step, name)
    assert seen == [(8, torch.Size([8]))] * 6 and updater.num_critic_steps == 6
    with pytest.raises(ValueError, match="target_update_period"):
        Updater(loss, target_update_period=0)


def test_reward_scale_scales_the_td_target_reward_only():
    loss = ADQNLoss(make_qnet(OBS, N, hidden=(8,)), reward_scale=0.01)
    ref = ADQNLoss(make_qnet(OBS, N, hidden=(8,)))
    ref.load_state_dict(loss.state_dict())
    b = batch(5)
    y, y_ref = loss.td_target(b), ref.td_target(b)
    torch.testing.assert_close(y - y_ref, -0.99 * b["next", "reward"].reshape(5))  # (0.01 − 1) · r


def test_qnet_with_obs_stats_standardises_its_input():
    loc, scale = torch.tensor([1.0, -2.0, 0.5]), torch.tensor([2.0, 4.0, 0.1])
    net = make_qnet(OBS, N, hidden=(8,), obs_stats=(loc, scale))
    x = torch.randn(4, OBS)
    torch.testing.assert_close(net(x), net[1]((x - loc) / scale))
    assert {"0.loc", "0.inv_scale"} <= set(net.state_dict())


# -- bad inputs ---------------------------------------------------------------------------------------

def test_bad_inputs_raise_clear_errors():
    loss = ADQNLoss(make_qnet(OBS, N, hidden=(8,)))
    with pytest.raises(KeyError, match=r"lacks \W*action\W"):
        loss.critic_loss(batch(4).exclude("action"))
    with pytest.raises(KeyError, match=r"lacks \W*is_demo\W.*lambda_margin=0"):
        loss.critic_loss(batch(4).exclude("is_demo"))
    with pytest.raises(KeyError, match=r"lacks \W*next\W+reward\W"):
        loss.critic_loss(batch(4).exclude(("next", "reward")))
    td = batch(4)
    td["action"] = td["action"].argmax(-1)  # indices instead of one-hot
    with pytest.raises(ValueError, match=r"one-hot \[B, \|A\|\] = \[4, 4\], got \[4\]"):
        loss.critic_loss(td)
    td = batch(4)
    td["action"][0] = torch.tensor([1, 1, 0, 0])
    with pytest.raises(ValueError, match="exactly one 1 per row"):
        loss.critic_loss(td)
    td = batch(4)
    td["next", "reward"][2] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite values in \[\"\('next', 'reward'\)\"\]"):
        loss.critic_loss(td)
    with pytest.raises(ValueError, match=r"must have shape \[4, 1\], got \[4\]"):
        loss.critic_loss(batch(4).set(("next", "reward"), torch.zeros(4)))
    with pytest.raises(ValueError, match="priority_weight"):
        loss.critic_loss(batch(4).set("priority_weight", torch.ones(4, 2)))
    with pytest.raises(ValueError, match=r"\[B, \|S\|\] to \[B, \|A\|\]"):
        ADQNLoss(_Flat()).critic_loss(batch(4))
    with pytest.raises(TypeError, match="plain Q-network"):
        ADQNLoss(make_dqn_policy(make_qnet(OBS, N), N))
    with pytest.raises(ValueError, match="loss_function"):
        ADQNLoss(make_qnet(OBS, N), loss_function="l3")
    with pytest.raises(KeyError, match="demo flag"):
        DiscreteBCLoss(make_qnet(OBS, N)).critic_loss(batch(4).exclude("is_demo"))


class _Flat(nn.Module):
    """A broken Q-network returning one value per row."""

    def forward(self, x):
        return x.sum(-1)
