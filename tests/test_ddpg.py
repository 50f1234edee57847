"""DDPG (+ Nair et al.'s BC with Q-filter): actor, exploration noise, critic target, actor loss, Updater, learning."""

import copy
import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded, OneHot
from torchrl.envs.utils import ExplorationType, set_exploration_type

from robozoo.agents import EnsembleCritic
from robozoo.agents.ddpg import DDPGLoss, make_ddpg_actor, make_ddpg_exploration
from robozoo.trainers import Updater, pretrain

torch.set_num_threads(1)
OBS, ACT = 3, 2


def batch(B=6, seed=0, *, demo=None, terminated=None, low=-1.0, high=1.0):
    g = torch.Generator().manual_seed(seed)
    term = torch.zeros(B, 1, dtype=torch.bool) if terminated is None else torch.tensor(terminated).reshape(B, 1)
    flag = torch.zeros(B, 1, dtype=torch.bool) if demo is None else torch.tensor(demo).reshape(B, 1)
    return TensorDict({"observation": torch.randn(B, OBS, generator=g),
                       "action": torch.rand(B, ACT, generator=g) * (high - low) + low, "is_demo": flag,
                       "next": {"observation": torch.randn(B, OBS, generator=g), "reward": torch.randn(B, 1, generator=g),
                                "terminated": term}}, [B])


def constant_actor(value, low=-1.0, high=1.0):
    """An actor whose action is ``value`` (a list, inside the box) for every state: zero last layer, bias = tanh⁻¹."""
    spec = Bounded(low, high, (ACT,))
    actor = make_ddpg_actor(OBS, spec, hidden=(4,))
    set_constant_action(actor, value, low, high)
    return actor


def set_constant_action(actor, value, low=-1.0, high=1.0):
    last = [m for m in actor.modules() if isinstance(m, nn.Linear)][-1]
    unit = (torch.tensor(value) - low) / (high - low) * 2 - 1  # the tanh output
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.atanh(unit))


def linear_critic(coefs, offsets=None):
    """``Q_i(s, a) = coefs[i] · a_0 + offsets[i]`` exactly (for |a_0| < 10): one ReLU unit a_0 + 10, then the head."""
    E = len(coefs)
    offsets = offsets or [0.0] * E
    critic = EnsembleCritic(OBS, ACT, num_qs=E, hidden=2, depth=1, layernorm=False)
    with torch.no_grad():
        w = torch.zeros(E, OBS + ACT, 2)
        w[:, OBS, 0] = 1.0  # unit 0 reads a_0
        critic.linears[0].weight.copy_(w)
        critic.linears[0].bias.copy_(torch.tensor([10.0, 0.0]).expand(E, 1, 2))
        head = torch.zeros(E, 2, 1)
        head[:, 0, 0] = torch.tensor(coefs)
        critic.head.weight.copy_(head)
        critic.head.bias.copy_((torch.tensor(offsets) - 10.0 * torch.tensor(coefs)).reshape(E, 1, 1))
    return critic


def set_linear_critic(critic, coefs, offsets=None):
    critic.load_state_dict(linear_critic(coefs, offsets).state_dict())


# -- actor and exploration ----------------------------------------------------------------------------

def test_actor_is_tanh_scaled_to_the_box_and_starts_near_zero():
    spec = Bounded(torch.tensor([-2.0, 0.0]).expand(4, ACT), torch.tensor([2.0, 1.0]).expand(4, ACT), (4, ACT))  # 4 envs
    actor = make_ddpg_actor(OBS, spec, hidden=(16, 16))
    last = [m for m in actor.modules() if isinstance(m, nn.Linear)][-1]
    assert last.weight.abs().max() <= 3e-3 and last.bias.abs().max() <= 3e-3  # Lillicrap et al.: U(±3e-3)
    action = actor(TensorDict({"observation": 100 * torch.randn(64, OBS)}, [64]))["action"]
    assert bool(((action[:, 0] > -2) & (action[:, 0] < 2) & (action[:, 1] > 0) & (action[:, 1] < 1)).all())
    set_constant_action(actor, [1.0, 0.75], low=torch.tensor([-2.0, 0.0]), high=torch.tensor([2.0, 1.0]))
    out = actor(TensorDict({"observation": torch.randn(3, OBS)}, [3]))["action"]
    torch.testing.assert_close(out, torch.tensor([[1.0, 0.75]] * 3))  # c + h tanh(·)
    with pytest.raises(TypeError, match="Bounded"):
        make_ddpg_actor(OBS, OneHot(3))


def test_gaussian_exploration_adds_sigma_noise_only_when_random_and_stays_in_the_box():
    actor = constant_actor([0.0, 0.9])
    policy = make_ddpg_exploration(actor, ACT, noise="gaussian", sigma=0.2)
    td = TensorDict({"observation": torch.randn(20000, OBS)}, [20000])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(policy(td.clone())["action"], torch.tensor([0.0, 0.9]).expand(20000, 2))
    torch.manual_seed(0)
    with set_exploration_type(ExplorationType.RANDOM):
        a = policy(td.clone())["action"]
    assert a[:, 0].std().item() == pytest.approx(0.2, rel=0.03) and abs(a[:, 0].mean().item()) < 0.01
    assert a.max() <= 1.0 and (a[:, 1] == 1.0).any()  # projected onto the box
    with pytest.raises(ValueError, match="noise"):
        make_ddpg_exploration(actor, ACT, noise="uniform")


def test_ou_exploration_follows_the_discrete_ou_recursion_and_resets_at_episode_start():
    actor = constant_actor([0.0, 0.0])
    theta, sigma = 0.15, 0.2
    policy = make_ddpg_exploration(actor, ACT, noise="ou", sigma=sigma, theta=theta)  # dt = 1
    td = TensorDict({"observation": torch.randn(5, OBS), "is_init": torch.ones(5, 1, dtype=torch.bool)}, [5])
    torch.manual_seed(0)
    x, xs = torch.zeros(5, ACT), []
    for _ in range(3):
        x = x + theta * (0 - x) + sigma * torch.randn(5, ACT)  # x ← x + θ(μ − x) dt + σ √dt ε
        xs.append(x.clone())
    torch.manual_seed(0)
    with set_exploration_type(ExplorationType.RANDOM):
        for t in range(3):
            td = policy(td)
            torch.testing.assert_close(td["action"], xs[t].clamp(-1, 1))
            td["is_init"] = torch.zeros(5, 1, dtype=torch.bool)
        td["is_init"] = torch.tensor([[True], [False], [False], [False], [False]])
        torch.manual_seed(1)
        eps = torch.randn(5, ACT)
        torch.manual_seed(1)
        td = policy(td)
    torch.testing.assert_close(td["_ou_prev_noise"][0], sigma * eps[0])  # row 0 restarted from 0
    torch.testing.assert_close(td["_ou_prev_noise"][1], (1 - theta) * xs[2][1] + sigma * eps[1])


# -- the critic target and loss -----------------------------------------------------------------------

def test_critic_target_uses_target_actor_and_target_critic_by_hand():
    loss = DDPGLoss(constant_actor([-0.5, 0.0]), linear_critic([1.0]), gamma=0.9)
    set_constant_action(loss.target_actor_network, [0.5, 0.0])  # μ'(s') = [0.5, 0]
    set_linear_critic(loss.target_critic_network, [2.0], [1.0])  # Q'(s, a) = 2 a_0 + 1
    td = batch(3, terminated=[False, True, False])
    r = td["next", "reward"].squeeze(-1)
    expected = torch.stack([r[0] + 0.9 * 2.0, r[1], r[2] + 0.9 * 2.0]).unsqueeze(-1)  # Q'(s', μ'(s')) = 2
    torch.testing.assert_close(loss.td_target(td), expected)
    out = loss.critic_loss(td)
    q = td["action"][:, 0]  # Q(s, a) = a_0
    assert out["loss_critic"].item() == pytest.approx(((q - expected.squeeze(-1)) ** 2).mean().item(), rel=1e-5)
    torch.testing.assert_close(out["td_error"], (q - expected.squeeze(-1)).abs())
    torch.testing.assert_close(td["td_error"], out["td_error"])


def test_nstep_target_bootstraps_from_the_window_by_hand():
    """D4PG's target: y = c R^(n) + γ^k (1 − d_k) Q'(s_{t+k}, μ'(s_{t+k})), from the nstep entries only."""
    loss = DDPGLoss(constant_actor([-0.5, 0.0]), linear_critic([1.0]), gamma=0.9, reward_scale=0.1, nstep=True)
    set_constant_action(loss.target_actor_network, [0.5, 0.0])
    set_linear_critic(loss.target_critic_network, [2.0], [1.0])  # Q'(·, μ'(·)) = 2
    td = batch(3)
    td["nstep"] = TensorDict({"reward": torch.tensor([[5.0], [1.0], [-2.0]]), "observation": torch.randn(3, OBS),
                              "terminated": torch.tensor([[False], [True], [False]]),
                              "steps": torch.tensor([[3], [2], [1]])}, [3])
    expected = torch.tensor([[0.5 + 0.9 ** 3 * 2.0], [0.1], [-0.2 + 0.9 * 2.0]])
    torch.testing.assert_close(loss.td_target(td), expected)
    del td["nstep"]
    with pytest.raises(KeyError, match="NStepWriter"):
        loss.td_target(td)


def test_two_critics_back_up_the_min_of_the_target_pair():
    loss = DDPGLoss(constant_actor([0.0, 0.0]), linear_critic([1.0, 1.0]), gamma=0.5)
    set_constant_action(loss.target_actor_network, [0.5, 0.0])
    set_linear_critic(loss.target_critic_network, [2.0, 4.0], [0.0, -1.5])  # 1.0 and 0.5 at a_0 = 0.5
    td = batch(2)
    torch.testing.assert_close(loss.td_target(td), td["next", "reward"] + 0.5 * 0.5)


def test_importance_weights_scale_the_critic_loss():
    torch.manual_seed(0)
    loss = DDPGLoss(make_ddpg_actor(OBS, ACT, hidden=(8,)), EnsembleCritic(OBS, ACT, num_qs=1, hidden=8))
    td = batch(5)
    plain = loss.critic_loss(td.clone())
    w = torch.tensor([1.0, 0.0, 2.0, 0.5, 1.0])
    weighted = loss.critic_loss(td.clone().set("priority_weight", w))
    assert weighted["loss_critic"].item() == pytest.approx((w * plain["td_error"] ** 2).mean().item(), rel=1e-5)


@pytest.mark.filterwarnings("ignore:No target network updater")
def test_matches_torchrl_ddpg_loss_with_target_actor():
    from torchrl.modules import ValueOperator
    from torchrl.objectives import DDPGLoss as TorchRLDDPGLoss

    class Single(nn.Module):  # EnsembleCritic [1, B, 1] -> [B, 1]
        def __init__(self, critic):
            super().__init__()
            self.critic = critic

        def forward(self, observation, action):
            return self.critic(observation, action)[0]

    torch.manual_seed(0)
    actor = make_ddpg_actor(OBS, Bounded(-2.0, 2.0, (ACT,)), hidden=(8,), final_init=0)
    critic = EnsembleCritic(OBS, ACT, num_qs=1, hidden=8, layernorm=False)
    ours = DDPGLoss(actor, critic, gamma=0.9)
    with torch.no_grad():
        for p in [*ours.target_actor_network.parameters(), *ours.target_critic_network.parameters()]:
            p.add_(0.3 * torch.randn_like(p))
    ref = TorchRLDDPGLoss(actor, ValueOperator(Single(critic), in_keys=["observation", "action"]), delay_actor=True,
                          delay_value=True, loss_function="l2")
    ref.make_value_estimator(gamma=0.9)
    ref.target_actor_network_params.data.update_(TensorDict.from_module(ours.target_actor_network))
    target_value = TensorDict.from_module(ValueOperator(Single(ours.target_critic_network), in_keys=["observation", "action"]))
    ref.target_value_network_params.data.update_(target_value)
    td = batch(8, terminated=[False, True] * 4, low=-2.0, high=2.0)
    td["next", "done"] = td["next", "terminated"].clone()
    got, want = ours(td.clone()), ref(td.clone())
    assert got["loss_critic"].item() == pytest.approx(want["loss_value"].item(), rel=1e-5)
    assert got["loss_actor"].item() == pytest.approx(want["loss_actor"].item(), rel=1e-5)


# -- the actor loss: BC with the Q-filter -------------------------------------------------------------

def test_q_filter_masks_bc_to_demo_rows_where_the_demo_action_is_better():
    loss = DDPGLoss(constant_actor([0.5, 0.0]), linear_critic([1.0]), lambda_bc=2.0)  # Q(s, a) = a_0, μ(s) = [0.5, 0]
    td = batch(4, demo=[True, True, True, False])
    mu = loss.actor_network(td.select("observation"))["action"][0].detach()  # [0.5, 0] up to tanh rounding
    td["action"] = torch.tensor([[0.9, 0.0],              # demo, Q = 0.9 > 0.5: cloned, ‖μ − a‖² = 0.16
                                 [0.1, 0.3],              # demo, Q = 0.1 < 0.5: filtered out
                                 [float(mu[0]), 0.2],     # demo, Q ties with Q(s, μ(s)): filtered out (strict >)
                                 [1.0, 0.0]])             # not a demo: never cloned
    out = loss.actor_loss(td)
    assert out["rl_loss"].item() == pytest.approx(-0.5)  # −mean Q(s, μ(s))
    assert out["bc_loss"].item() == pytest.approx(2.0 * 0.16 / 3, rel=1e-5)  # λ_BC · (1/N_D) Σ filtered ‖·‖²
    assert out["q_filter_rate"].item() == pytest.approx(1 / 3)
    assert out["loss_actor"].item() == pytest.approx(-0.5 + 2.0 * 0.16 / 3, rel=1e-5)
    loss.q_filter = False
    out = loss.actor_loss(td)
    assert out["bc_loss"].item() == pytest.approx(2.0 * (0.16 + (0.16 + 0.09) + 0.04) / 3, rel=1e-5)
    out["loss_actor"].backward()
    assert all(p.grad is None for p in loss.critic_network.parameters())  # the actor step leaves the critic alone
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.actor_network.parameters())
    plain = DDPGLoss(constant_actor([0.5, 0.0]), linear_critic([1.0]))  # λ_BC = 0: plain DDPG, no flag needed
    assert plain.actor_loss(td.exclude("is_demo"))["bc_loss"].item() == 0.0


def test_demo_flag_key_defaults_to_the_symmetric_sampler_column():
    from robozoo.replay.mixing import SymmetricSampler, make_online_buffer

    demos, online = make_online_buffer(16), make_online_buffer(16)
    demos.extend(batch(8, seed=1).exclude("is_demo"))
    online.extend(batch(8, seed=2).exclude("is_demo"))
    td = SymmetricSampler(demos, online, batch_size=8)()
    loss = DDPGLoss(constant_actor([0.0, 0.0]), linear_critic([1.0]), lambda_bc=1.0, q_filter=False)
    assert loss.tensor_keys.is_demo == "is_demo"
    out = loss.actor_loss(td)
    bc = (td["action"][:4] ** 2).sum(-1).mean()  # μ = 0: the 4 offline rows' ‖a‖²
    assert out["bc_loss"].item() == pytest.approx(bc.item(), rel=1e-5)


# -- the update step and learning ---------------------------------------------------------------------

def test_one_updater_step_changes_actor_and_critic_and_moves_both_targets_by_tau():
    torch.manual_seed(0)
    loss = DDPGLoss(make_ddpg_actor(OBS, ACT, hidden=(8,)), EnsembleCritic(OBS, ACT, num_qs=1, hidden=8), lambda_bc=1.0)
    updater = Updater(loss, utd_ratio=1, tau=0.1)
    nets = {"critic": (loss.critic_network, loss.target_critic_network),
            "actor": (loss.actor_network, loss.target_actor_network)}
    before = {k: (copy.deepcopy(o.state_dict()), copy.deepcopy(t.state_dict())) for k, (o, t) in nets.items()}
    metrics = updater.step(lambda: batch(16, demo=[True, False] * 8))
    assert {"loss/critic", "loss/actor", "train/bc_loss", "train/q_filter_rate", "train/q_mean"} <= set(metrics)
    for k, (online, target) in nets.items():
        online0, target0 = before[k]
        online1, target1 = online.state_dict(), target.state_dict()
        for name, value in online0.items():
            if name.endswith(("_low", "_high")):  # TanhModule's bound buffers
                continue
            assert not torch.equal(value, online1[name]), (k, name)
        # the critic step's Polyak update comes first: the actor target moves towards the pre-step actor
        critic_like = online0 if k == "actor" else online1
        for name in target0:
            if name.endswith(("_low", "_high")):
                continue
            torch.testing.assert_close(target1[name], target0[name] + 0.1 * (critic_like[name] - target0[name]))


def test_ddpg_solves_a_one_dimensional_continuous_bandit():
    """r(s, a) = −(a − s)², one-step episodes: μ(s) must learn a ≈ s (random actions are ~0.6 off)."""
    torch.manual_seed(0)
    n = 2048
    s, a = torch.rand(n, 1) * 1.6 - 0.8, torch.rand(n, 1) * 2 - 1
    data = TensorDict({"observation": s, "action": a, "next": {"observation": s, "reward": -(a - s) ** 2,
                                                                "terminated": torch.ones(n, 1, dtype=torch.bool)}}, [n])
    actor = make_ddpg_actor(1, 1, hidden=(64, 64))
    loss = DDPGLoss(actor, EnsembleCritic(1, 1, num_qs=1, hidden=64, layernorm=False))
    updater = Updater(loss, utd_ratio=1, tau=0.05, lr=1e-3)
    for _ in range(600):
        updater.step(lambda: data[torch.randint(n, (128,))])
    test = torch.linspace(-0.8, 0.8, 33).unsqueeze(-1)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        act = actor(TensorDict({"observation": test}, [33]))["action"]
    assert (act - test).abs().mean() < 0.1


def test_bc_pretraining_on_demos_imitates_them():
    """Offline phase through the shared pretrain helper: the BC term alone moves μ(s) to the demo action."""
    torch.manual_seed(0)
    n = 512
    s = torch.rand(n, 1) * 1.6 - 0.8
    demos = TensorDict({"observation": s, "action": -s, "is_demo": torch.ones(n, 1, dtype=torch.bool),
                        "next": {"observation": s, "reward": torch.zeros(n, 1), "terminated": torch.ones(n, 1, dtype=torch.bool)}}, [n])
    actor = make_ddpg_actor(1, 1, hidden=(64, 64))
    updater = Updater(DDPGLoss(actor, EnsembleCritic(1, 1, num_qs=1, hidden=16), lambda_bc=10.0, q_filter=False), utd_ratio=1, lr=1e-3)
    metrics = pretrain(updater, lambda: demos[torch.randint(n, (64,))], 300)
    assert {"loss/critic", "loss/actor", "train/bc_loss"} <= set(metrics)
    test = torch.linspace(-0.8, 0.8, 17).unsqueeze(-1)
    with torch.no_grad():
        act = actor(TensorDict({"observation": test}, [17]))["action"]
    assert (act + test).abs().mean() < 0.1


# -- bad inputs ---------------------------------------------------------------------------------------

def test_bad_inputs_raise_clear_errors():
    loss = DDPGLoss(make_ddpg_actor(OBS, ACT, hidden=(8,)), EnsembleCritic(OBS, ACT, num_qs=1, hidden=8), lambda_bc=1.0)
    with pytest.raises(KeyError, match=r"lacks \W*action\W"):
        loss.critic_loss(batch(4).exclude("action"))
    with pytest.raises(KeyError, match=r"lacks \W*next\W+terminated\W"):
        loss.critic_loss(batch(4).exclude(("next", "terminated")))
    with pytest.raises(KeyError, match=r"lacks \W*is_demo\W.*lambda_bc=0"):
        loss.actor_loss(batch(4).exclude("is_demo"))
    with pytest.raises(ValueError, match=r"'action' must have shape \[4, 2\], got \[4, 3\]"):
        loss.critic_loss(batch(4).set("action", torch.zeros(4, 3)))
    td = batch(4)
    td["observation"][1, 0] = float("nan")
    with pytest.raises(ValueError, match=r"critic loss is nan; the batch has non-finite values in \['observation'\]"):
        loss.critic_loss(td)
    with pytest.raises(ValueError, match="actor loss is nan"):
        loss.actor_loss(td)
    with pytest.raises(TypeError, match="EnsembleCritic"):
        DDPGLoss(make_ddpg_actor(OBS, ACT), nn.Linear(OBS + ACT, 1))
    with pytest.raises(TypeError, match="actor_network"):
        DDPGLoss(nn.Linear(OBS, ACT), EnsembleCritic(OBS, ACT, num_qs=1))
    assert math.isfinite(loss(batch(4))["loss_actor"].item())
