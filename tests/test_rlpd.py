"""RLPD agent core: the batched LayerNorm critic ensemble, subset-min targets, the loss and the update step."""

import copy
import math
import os

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.modules import TanhNormal

from robozoo.agents import (EnsembleCritic, EnsembleLayerNorm, EnsembleLinear, RLPDLoss, make_actor, random_subset,
                            subset_min, tanh_normal_sample)
from robozoo.trainers import Updater

OBS, ACT = 3, 2


def batch(B=5, seed=0, terminated=None):
    g = torch.Generator().manual_seed(seed)
    term = torch.zeros(B, 1, dtype=torch.bool) if terminated is None else torch.tensor(terminated).reshape(B, 1)
    return TensorDict({"observation": torch.randn(B, OBS, generator=g), "action": torch.rand(B, ACT, generator=g) * 2 - 1,
                       "next": {"observation": torch.randn(B, OBS, generator=g), "reward": torch.randn(B, 1, generator=g),
                                "terminated": term}}, [B])


def constant_critic(values, *, hidden=4):
    """A critic whose member i outputs values[i] for every input (zero head weight, bias = value)."""
    critic = EnsembleCritic(OBS, ACT, num_qs=len(values), hidden=hidden)
    with torch.no_grad():
        critic.head.weight.zero_()
        critic.head.bias.copy_(torch.tensor(values, dtype=torch.float32).reshape(-1, 1, 1))
    return critic


def make_loss(critic=None, **kw):
    torch.manual_seed(0)
    critic = critic if critic is not None else EnsembleCritic(OBS, ACT, num_qs=3, hidden=8)
    return RLPDLoss(make_actor(OBS, ACT, hidden=(8,)), critic, **kw)


# -- subset-min ------------------------------------------------------------------------------------

def test_subset_min_matches_hand_computation_on_three_critics():
    q = torch.tensor([[[1.0], [5.0]], [[3.0], [2.0]], [[2.0], [4.0]]])  # E=3 critics, B=2
    by_hand = {(0, 1): [1.0, 2.0], (0, 2): [1.0, 4.0], (1, 2): [2.0, 2.0]}  # min over each 2-subset
    for seed in range(6):
        drawn = tuple(sorted(torch.randperm(3, generator=torch.Generator().manual_seed(seed))[:2].tolist()))
        got = subset_min(q, 2, torch.Generator().manual_seed(seed))
        assert got.squeeze(-1).tolist() == by_hand[drawn]
    assert subset_min(q, 3).squeeze(-1).tolist() == [1.0, 2.0]  # Z = E: the plain min


def test_subset_is_fresh_every_call_and_distinct():
    g = torch.Generator().manual_seed(0)
    subsets = {tuple(sorted(random_subset(3, 2, g).tolist())) for _ in range(60)}
    assert subsets == {(0, 1), (0, 2), (1, 2)}
    assert all(len(set(random_subset(10, 2, g).tolist())) == 2 for _ in range(20))
    with pytest.raises(ValueError, match="num_min_qs"):
        random_subset(3, 4)


def test_target_uses_the_subset_min_of_target_critics_by_hand():
    # Target critics output 1, 3, 2; no entropy backup: y = r + γ(1 − d) min_{i∈Z} c_i.
    loss = make_loss(constant_critic([1.0, 3.0, 2.0]), num_min_qs=2, backup_entropy=False, gamma=0.9,
                     generator=torch.Generator().manual_seed(3))
    td = batch(4, terminated=[False, True, False, False])
    g = torch.Generator().manual_seed(3)
    torch.randn(4, ACT, generator=g)  # the policy noise is drawn first ...
    members = torch.randperm(3, generator=g)[:2].tolist()  # ... then the subset
    m = min([1.0, 3.0, 2.0][i] for i in members)
    r = td["next", "reward"].squeeze(-1)
    expected = torch.stack([r[0] + 0.9 * m, r[1], r[2] + 0.9 * m, r[3] + 0.9 * m]).unsqueeze(-1)
    torch.testing.assert_close(loss.td_target(td), expected)


def test_target_gathers_members_like_subset_min_over_all_members():
    loss = make_loss(EnsembleCritic(OBS, ACT, num_qs=5, hidden=8), num_min_qs=2, generator=torch.Generator().manual_seed(7))
    td = batch(6)
    y = loss.td_target(td)
    g = torch.Generator().manual_seed(7)
    params = loss.actor_network.get_dist_params(TensorDict({"observation": td["next", "observation"]}, [6]))
    a, logp = tanh_normal_sample(params["loc"], params["scale"], generator=g)
    with torch.no_grad():
        q_all = loss.target_critic_network(td["next", "observation"], a)  # all E members ...
    next_v = subset_min(q_all, 2, g) - loss.alpha * logp  # ... then the pure subset-min
    torch.testing.assert_close(y, td["next", "reward"] + 0.99 * next_v)


def test_entropy_backup_changes_the_target_by_exactly_gamma_alpha_log_pi():
    td = batch(5, terminated=[False, False, True, False, False])
    on = make_loss(num_min_qs=2, backup_entropy=True, alpha_init=0.5, generator=torch.Generator().manual_seed(1))
    off = make_loss(num_min_qs=2, backup_entropy=False, alpha_init=0.5, generator=torch.Generator().manual_seed(1))
    g = torch.Generator().manual_seed(1)
    params = on.actor_network.get_dist_params(TensorDict({"observation": td["next", "observation"]}, [5]))
    _, logp = tanh_normal_sample(params["loc"], params["scale"], generator=g)
    not_done = (~td["next", "terminated"]).float()
    torch.testing.assert_close(off.td_target(td) - on.td_target(td), 0.99 * not_done * 0.5 * logp)


# -- the critic ensemble ---------------------------------------------------------------------------

def test_layernorm_after_every_hidden_linear_and_none_on_the_head():
    critic = EnsembleCritic(OBS, ACT, num_qs=4, hidden=8, depth=3)  # module by module, so hooks fire
    order = []
    for name, module in critic.named_modules():
        if isinstance(module, (EnsembleLinear, EnsembleLayerNorm)):
            module.register_forward_hook(lambda m, i, o, name=name: order.append(name))
    out = critic(torch.randn(6, OBS), torch.randn(6, ACT))
    assert order == ["linears.0", "norms.0", "linears.1", "norms.1", "linears.2", "norms.2", "head"]
    assert out.shape == (4, 6, 1)
    assert len(critic.norms) == critic.depth


def test_layernorm_normalises_each_member_and_sample():
    critic = EnsembleCritic(OBS, ACT, num_qs=4, hidden=16)
    seen = []
    critic.norms[0].register_forward_hook(lambda m, i, o: seen.append(o.clone()))  # ReLU runs in place after
    critic(torch.randn(7, OBS) * 10 + 3, torch.randn(7, ACT))
    h = seen[0]  # weight 1, bias 0 at init: zero mean, unit variance over the features
    torch.testing.assert_close(h.mean(-1), torch.zeros(4, 7), atol=1e-5, rtol=0)
    torch.testing.assert_close(h.var(-1, unbiased=False), torch.ones(4, 7), atol=1e-3, rtol=0)


def test_layernorm_false_has_no_layernorm():
    critic = EnsembleCritic(OBS, ACT, num_qs=2, hidden=8, layernorm=False)
    assert critic.norms is None
    assert not any(isinstance(m, (EnsembleLayerNorm, nn.LayerNorm)) for m in critic.modules())


@pytest.mark.parametrize("layernorm", [True, False])
def test_each_member_equals_a_plain_torch_mlp(layernorm):
    critic = EnsembleCritic(OBS, ACT, num_qs=3, hidden=8, depth=2, layernorm=layernorm)
    with torch.no_grad():  # non-trivial LayerNorm affine parameters
        for norm in critic.norms or []:
            norm.weight.uniform_(0.5, 1.5)
            norm.bias.uniform_(-0.5, 0.5)
    obs, act = torch.randn(5, OBS), torch.randn(5, ACT)
    q = critic(obs, act)
    for i in range(3):
        layers = []
        for k, lin in enumerate(critic.linears):
            linear = nn.Linear(lin.in_features, lin.out_features)
            linear.weight.data, linear.bias.data = lin.weight[i].T.clone(), lin.bias[i, 0].clone()
            layers.append(linear)
            if layernorm:
                ln = nn.LayerNorm(8, eps=1e-6)
                ln.weight.data, ln.bias.data = critic.norms[k].weight[i, 0].clone(), critic.norms[k].bias[i, 0].clone()
                layers.append(ln)
            layers.append(nn.ReLU())
        head = nn.Linear(8, 1)
        head.weight.data, head.bias.data = critic.head.weight[i].T.clone(), critic.head.bias[i, 0].clone()
        mlp = nn.Sequential(*layers, head)
        torch.testing.assert_close(q[i], mlp(torch.cat([obs, act], -1)))
    # member subsets and per-member inputs
    torch.testing.assert_close(critic(obs, act, members=torch.tensor([2, 0])), q[[2, 0]])
    per_member = critic(obs.expand(3, 5, OBS), act.expand(3, 5, ACT))
    torch.testing.assert_close(per_member, q)


def test_members_are_initialised_independently_like_nn_linear():
    critic = EnsembleCritic(OBS, ACT, num_qs=4, hidden=32)
    w = critic.linears[0].weight
    assert all(not torch.equal(w[0], w[i]) for i in range(1, 4))
    assert w.abs().max() <= 1 / math.sqrt(OBS + ACT)
    assert critic.linears[1].weight.abs().max() <= 1 / math.sqrt(32)


def test_shape_errors_name_both_shapes():
    critic = EnsembleCritic(OBS, ACT, num_qs=2, hidden=8)
    with pytest.raises(ValueError, match=r"\[B, 3\].*got \[5, 4\]"):
        critic(torch.randn(5, 4), torch.randn(5, ACT))
    with pytest.raises(ValueError, match=r"\[2, B, 2\].*got \[3, 5, 2\]"):
        critic(torch.randn(5, OBS), torch.randn(3, 5, ACT))


# -- the losses ------------------------------------------------------------------------------------

def test_critic_loss_matches_hand_computation():
    # Online critics output 1 and 3, target critics 2 and 4; r = [0.5, -1]; not terminated; no entropy.
    critic = constant_critic([1.0, 3.0])
    loss = make_loss(critic, num_min_qs=2, backup_entropy=False, gamma=0.5)
    with torch.no_grad():
        loss.target_critic_network.head.bias.copy_(torch.tensor([2.0, 4.0]).reshape(2, 1, 1))
    td = batch(2)
    td["next", "reward"] = torch.tensor([[0.5], [-1.0]])
    y = [0.5 + 0.5 * 2.0, -1.0 + 0.5 * 2.0]  # [1.5, 0.0]
    by_hand = ((1 - y[0]) ** 2 + (1 - y[1]) ** 2 + (3 - y[0]) ** 2 + (3 - y[1]) ** 2) / 4  # mean over members and batch
    out = loss.critic_loss(td)
    assert out["loss_critic"].item() == pytest.approx(by_hand)
    assert out["q_mean"].item() == pytest.approx(2.0)


def test_reward_scale_and_bias_enter_the_target_by_hand():
    # constant target critics 2 and 4 (Z = 2 -> min 2), gamma 0.5: y = (scale r + bias) + 0.5 * 2, terminal: y = scale r + bias
    loss = make_loss(constant_critic([0.0, 0.0]), num_min_qs=2, backup_entropy=False, gamma=0.5,
                     reward_scale=10.0, reward_bias=-1.0)
    with torch.no_grad():
        loss.target_critic_network.head.bias.copy_(torch.tensor([2.0, 4.0]).reshape(2, 1, 1))
    td = batch(2, terminated=[False, True])
    td["next", "reward"] = torch.tensor([[1.0], [0.0]])
    assert loss.td_target(td).flatten().tolist() == pytest.approx([10.0 - 1.0 + 1.0, -1.0])


def test_observation_normalizer_is_the_same_network_on_standardised_inputs():
    torch.manual_seed(0)
    loc, scale = torch.tensor([1.0, -2.0, 0.5]), torch.tensor([0.1, 3.0, 1e-6])  # the last dim is constant
    plain = EnsembleCritic(OBS, ACT, num_qs=3, hidden=8)
    normed = EnsembleCritic(OBS, ACT, num_qs=3, hidden=8, obs_stats=(loc, scale))
    normed.load_state_dict(plain.state_dict(), strict=False)
    obs, act = torch.randn(4, OBS), torch.rand(4, ACT) * 2 - 1
    expected = plain((obs - loc) / scale.clamp_min(1e-3), act)
    torch.testing.assert_close(normed(obs, act), expected)
    assert {"normalizer.loc", "normalizer.inv_scale"} <= set(normed.state_dict())  # saved with checkpoints
    actor = make_actor(OBS, ACT, hidden=(8,), obs_stats=(loc, scale))
    net = actor.module[0].module
    expected_loc = net.head(net.trunk((obs - loc) / scale.clamp_min(1e-3))).chunk(2, -1)[0]
    torch.testing.assert_close(net(obs)[0], expected_loc)
    with pytest.raises(ValueError, match="NaN"):
        EnsembleCritic(OBS, ACT, obs_stats=(torch.tensor([float("nan"), 0, 0]), torch.ones(3)))


def test_ensemble_members_get_different_gradients():
    loss = make_loss(EnsembleCritic(OBS, ACT, num_qs=4, hidden=8))
    loss.critic_loss(batch(16))["loss_critic"].backward()
    for p in loss.critic_network.parameters():
        assert p.grad is not None
        assert all(not torch.allclose(p.grad[0], p.grad[i]) for i in range(1, 4)), p.shape
    assert all(p.grad is None for p in loss.target_critic_network.parameters())
    assert all(p.grad is None for p in loss.actor_network.parameters())


def test_actor_loss_uses_the_mean_of_all_critics_and_leaves_critic_grads_alone():
    loss = make_loss(constant_critic([1.0, 3.0, 8.0]), alpha_init=0.5, generator=torch.Generator().manual_seed(2))
    td = batch(4)
    out = loss.actor_loss(td)
    g = torch.Generator().manual_seed(2)
    params = loss.actor_network.get_dist_params(TensorDict({"observation": td["observation"]}, [4]))
    _, logp = tanh_normal_sample(params["loc"], params["scale"], generator=g)
    assert out["loss_actor"].item() == pytest.approx((0.5 * logp - 4.0).mean().item(), abs=1e-5)  # mean(1, 3, 8) = 4
    out["loss_actor"].backward()
    assert all(p.grad is None for p in loss.critic_network.parameters())
    assert all(p.grad is not None for p in loss.actor_network.parameters())
    torch.testing.assert_close(td["action_log_prob"], logp.detach())


def test_alpha_loss_is_alpha_times_entropy_gap():
    loss = make_loss(alpha_init=2.0)
    assert loss.target_entropy == -ACT / 2 and loss.log_alpha.item() == pytest.approx(math.log(2.0))
    td = batch(4)
    td["action_log_prob"] = torch.full((4, 1), -0.25)  # entropy 0.25
    out = loss.alpha_loss(td)
    assert out["loss_alpha"].item() == pytest.approx(2.0 * (0.25 + ACT / 2))
    out["loss_alpha"].backward()
    assert loss.log_alpha.grad.item() > 0  # entropy above target: gradient descent lowers α


def test_tanh_normal_log_prob_matches_torchrl():
    loc, scale = torch.randn(200, 3), torch.rand(200, 3) + 0.1
    a, logp = tanh_normal_sample(loc, scale)
    torch.testing.assert_close(TanhNormal(loc, scale).log_prob(a), logp.squeeze(-1), atol=2e-3, rtol=1e-4)
    low, high = torch.tensor([-2.0, 0.0, -1.0]), torch.tensor([2.0, 1.0, 3.0])
    a, logp = tanh_normal_sample(loc, scale, low=low, high=high)
    assert bool(((a >= low) & (a <= high)).all())
    torch.testing.assert_close(TanhNormal(loc, scale, low=low, high=high).log_prob(a), logp.squeeze(-1), atol=2e-3, rtol=1e-4)


def test_actor_bounds_from_a_batched_spec():
    from torchrl.data import Bounded

    from robozoo.agents.networks import actor_bounds

    spec = Bounded(torch.tensor([[-2.0, 0.0]] * 4), torch.tensor([[2.0, 1.0]] * 4), (4, ACT))  # 4 envs
    actor = make_actor(OBS, spec, hidden=(8,))
    low, high = actor_bounds(actor)
    assert low.tolist() == [-2.0, 0.0] and high.tolist() == [2.0, 1.0]
    loss = RLPDLoss(actor, EnsembleCritic(OBS, ACT, num_qs=2, hidden=8))
    action, _ = loss._policy(torch.randn(7, OBS))
    assert bool(((action >= low) & (action <= high)).all())


def test_set_keys_and_missing_key_error():
    loss = make_loss()
    td = batch(3).rename_key_("action", "act")
    with pytest.raises(KeyError, match=r"the batch lacks .*action"):
        loss.critic_loss(td)
    loss.set_keys(action="act")
    assert loss.critic_loss(td)["loss_critic"].dim() == 0


# -- the update step -------------------------------------------------------------------------------

def test_one_update_changes_every_member_and_moves_targets_by_tau():
    loss = make_loss(EnsembleCritic(OBS, ACT, num_qs=4, hidden=8))
    updater = Updater(loss, utd_ratio=1, tau=0.1)
    online0 = copy.deepcopy(loss.critic_network.state_dict())
    target0 = copy.deepcopy(loss.target_critic_network.state_dict())
    updater.critic_step(batch(16))
    online1, target1 = loss.critic_network.state_dict(), loss.target_critic_network.state_dict()
    for name in online0:
        for i in range(4):  # every member of every parameter moved
            assert not torch.equal(online0[name][i], online1[name][i]), (name, i)
        torch.testing.assert_close(target1[name], target0[name] + 0.1 * (online1[name] - target0[name]))


@pytest.mark.parametrize("adam_impl", ["fused", "foreach", "single"])
def test_updater_runs_G_critic_steps_then_actor_and_alpha(adam_impl):
    loss = make_loss()
    updater = Updater(loss, utd_ratio=3, adam_impl=adam_impl)
    calls = []

    def sample():
        calls.append(1)
        return batch(8, seed=len(calls))

    actor0 = [p.detach().clone() for p in loss.actor_network.parameters()]
    log_alpha0 = loss.log_alpha.item()
    metrics = updater.step(sample)
    assert len(calls) == 3
    assert {"loss/critic", "loss/actor", "loss/alpha", "train/alpha", "train/entropy"} <= set(metrics)
    assert all(isinstance(v, torch.Tensor) and v.dim() == 0 and not v.requires_grad for v in metrics.values())
    assert all(not torch.equal(a, p) for a, p in zip(actor0, loss.actor_network.parameters()))
    assert loss.log_alpha.item() != log_alpha0
    state = updater.state_dict()
    fresh = Updater(loss, utd_ratio=3, adam_impl=adam_impl)
    fresh.load_state_dict(state)
    assert fresh.num_steps == 1


def test_updater_rejects_bad_settings():
    loss = make_loss()
    with pytest.raises(ValueError, match="tau"):
        Updater(loss, tau=0.0)
    with pytest.raises(ValueError, match="utd_ratio"):
        Updater(loss, utd_ratio=0)
    with pytest.raises(TypeError, match="critic_loss"):
        Updater(nn.Linear(2, 2))
    with pytest.raises(ValueError, match="adam_impl"):
        Updater(loss, adam_impl="sgd")


@pytest.mark.skipif(not os.environ.get("ROBOZOO_SLOW_TESTS"), reason="torch.compile warm-up ~15 s; set ROBOZOO_SLOW_TESTS=1")
def test_compiled_update_matches_eager():
    import torch._inductor.config as inductor_config

    def run(compile):
        loss = make_loss()
        updater = Updater(loss, utd_ratio=2, compile=compile)
        torch.manual_seed(1)
        metrics = [updater.step(lambda: batch(8)) for _ in range(2)]
        return metrics, loss

    old = inductor_config.fallback_random
    inductor_config.fallback_random = True  # the same random numbers as eager
    try:
        (eager, eager_loss), (compiled, compiled_loss) = run(False), run(True)
    finally:
        inductor_config.fallback_random = old
    for a, b in zip(eager, compiled):
        assert a.keys() == b.keys()
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5)
    for p, q in zip(eager_loss.parameters(), compiled_loss.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)


def test_rlpd_learns_a_contextual_bandit():
    """End to end through RLPDLoss + Updater: with r(s, a) = -|a - s|^2 and one-step episodes,
    the deterministic policy must learn a ~= s (a uniform random policy is ~0.5 off per dim)."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from robozoo.trainers import Updater

    torch.manual_seed(0)
    actor = make_actor(2, 2, hidden=(64, 64))
    loss = RLPDLoss(actor, EnsembleCritic(2, 2, num_qs=4, hidden=64), num_min_qs=2, backup_entropy=False,
                    alpha_init=0.01)
    updater = Updater(loss, utd_ratio=1)
    n = 4096
    s, a = torch.rand(n, 2) * 1.6 - 0.8, torch.rand(n, 2) * 2 - 1
    data = TensorDict({"observation": s, "action": a, "next": {
        "observation": s, "reward": -((a - s) ** 2).sum(-1, keepdim=True),
        "terminated": torch.ones(n, 1, dtype=torch.bool)}}, [n])
    for _ in range(1500):
        updater.step(lambda: data[torch.randint(n, (128,))])
    test = torch.rand(256, 2) * 1.6 - 0.8
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        act = actor(TensorDict({"observation": test}, [256]))["action"]
    assert (act - test).abs().mean() < 0.1
