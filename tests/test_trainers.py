"""The loss contract (agents.loss.RobozooLoss) and the trainers' shared pieces: parameter groups, targets, the
Updater's refusal of other modules, pretrain's hook, and the compile fallback."""

import warnings

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from robozoo.agents import ADQNLoss, DDPGLoss, DiscreteBCLoss, EnsembleCritic, RLPDLoss, RobozooLoss, make_actor
from robozoo.agents.ddpg import make_ddpg_actor
from robozoo.agents.dqn import make_qnet
from robozoo.trainers import Updater, pretrain
from robozoo.trainers import update as update_module


def _losses():
    return {
        "rlpd": RLPDLoss(make_actor(3, 2, hidden=(8,)), EnsembleCritic(3, 2, num_qs=4, hidden=8)),
        "ddpg": DDPGLoss(make_ddpg_actor(3, 2, hidden=(8,)), EnsembleCritic(3, 2, num_qs=1, hidden=8)),
        "adqn": ADQNLoss(make_qnet(3, 2, hidden=(8,))),
        "bc": DiscreteBCLoss(make_qnet(3, 2, hidden=(8,))),
    }


@pytest.mark.parametrize("name, parts, targets", [("rlpd", {"critic", "actor", "alpha"}, 1),
                                                   ("ddpg", {"critic", "actor"}, 2), ("adqn", {"critic"}, 1),
                                                   ("bc", {"critic"}, 0)])
def test_every_loss_keeps_the_contract(name, parts, targets):
    loss = _losses()[name]
    assert isinstance(loss, RobozooLoss)
    groups = loss.parameter_groups()
    assert {p for p, params in groups.items() if params} == parts
    owners = {id(p): part for part, params in groups.items() for p in params}
    assert len(owners) == sum(len(v) for v in groups.values())  # no parameter in two groups
    pairs = loss.target_pairs()
    assert len(pairs) == targets
    for target, online in pairs:
        assert all(not p.requires_grad for p in target.parameters())
        assert all(torch.equal(a, b) for a, b in zip(target.parameters(), online.parameters()))
        assert not any(id(p) in owners for p in target.parameters())  # targets are never optimised
    updater = Updater(loss, utd_ratio=1)
    assert (updater.actor_optimizer is not None) == ("actor" in parts)
    assert (updater.alpha_optimizer is not None) == ("alpha" in parts)


def test_updater_refuses_a_module_that_is_not_a_robozoo_loss():
    with pytest.raises(TypeError, match="RobozooLoss"):
        Updater(nn.Linear(2, 2))


def test_set_keys_renames_one_loss_only():
    a, b = ADQNLoss(make_qnet(3, 2, hidden=(8,))), ADQNLoss(make_qnet(3, 2, hidden=(8,)))
    a.set_keys(is_demo="from_demo")
    assert a.tensor_keys.is_demo == "from_demo" and b.tensor_keys.is_demo == "is_demo"
    with pytest.raises(ValueError, match="not an accepted"):
        a.set_keys(bogus="x")


def test_pretrain_uses_its_hook_and_restores_the_updaters():
    loss = _losses()["adqn"]
    own_hook_calls, pretrain_calls = [], []
    updater = Updater(loss, utd_ratio=1, on_critic_step=lambda batch, out: own_hook_calls.append(1))
    a = torch.nn.functional.one_hot(torch.tensor([0, 1, 1, 0]), 2)

    def sample():
        return TensorDict({"observation": torch.randn(4, 3), "action": a, "is_demo": torch.ones(4, 1, dtype=torch.bool),
                           "next": {"observation": torch.randn(4, 3), "reward": torch.ones(4, 1),
                                    "terminated": torch.zeros(4, 1, dtype=torch.bool)}}, [4])

    pretrain(updater, sample, 3, on_critic_step=lambda batch, out: pretrain_calls.append(out["td_error"].shape))
    assert pretrain_calls == [torch.Size([4])] * 3 and own_hook_calls == []
    updater.step(sample)
    assert own_hook_calls == [1]


def test_compile_falls_back_to_eager_with_a_warning(monkeypatch):
    def broken_compile(fn):
        def fail(td):
            raise RuntimeError("no C++ compiler found")
        return fail

    monkeypatch.setattr(update_module.torch, "compile", broken_compile)
    double = update_module.compiled_or_eager(lambda td: td.set("y", td["x"] * 2))
    td = TensorDict({"x": torch.ones(3)}, [3])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert torch.equal(double(td)["y"], torch.full((3,), 2.0))
        assert torch.equal(double(td)["y"], torch.full((3,), 2.0))
    assert len(caught) == 1 and "no C++ compiler found" in str(caught[0].message)
    # a real error in the function (here: a missing key) is not hidden by the fallback
    missing = update_module.compiled_or_eager(lambda td: td["absent"])
    with pytest.raises(KeyError):
        missing(td)
