"""``--device``: every training recipe (and MBRL's nn model) refuses a missing GPU before writing anything, and trains on CUDA where one is."""

import importlib

import pytest
import torch

RECIPES = ("rlpd", "ddpg", "adqn")
needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")
@pytest.mark.parametrize("recipe", RECIPES)
def test_device_cuda_without_a_gpu_names_the_fix_and_writes_nothing(recipe, tmp_path):
    mod = importlib.import_module(f"robozoo.recipes.{recipe}")
    out = tmp_path / recipe
    with pytest.raises(ValueError, match=r"no CUDA device.*pass --device cpu"):
        mod.main(mod.Config(smoke=True, device="cuda", out=str(out)))
    assert not out.exists()


def test_an_unknown_device_is_refused():
    from robozoo.common import resolve_device

    with pytest.raises(ValueError, match="'tpu' is not a torch device"):
        resolve_device("tpu")


def test_the_updater_moves_the_loss_before_it_holds_the_target_tensors():
    from robozoo.agents import EnsembleCritic, RLPDLoss, make_actor
    from robozoo.trainers import Updater

    loss = RLPDLoss(make_actor(3, 2, hidden=(8,)), EnsembleCritic(3, 2, num_qs=2, hidden=8))
    updater = Updater(loss, utd_ratio=1, device="cpu")
    assert all(t.device.type == "cpu" for t in updater._targets)
    target = dict(loss.named_parameters())
    assert all(any(s is p.data or s.data_ptr() == p.data_ptr() for p in target.values()) for s in updater._sources)


@needs_cuda
@pytest.mark.parametrize("recipe", RECIPES)
def test_recipes_train_on_cuda(recipe, tmp_path):
    mod = importlib.import_module(f"robozoo.recipes.{recipe}")
    summary = mod.main(mod.Config(smoke=True, device="cuda", out=str(tmp_path / recipe), total_env_steps=300))
    assert summary["env_steps"] == 300


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")
def test_mbrl_device_cuda_without_a_gpu_or_with_a_cpu_model_names_the_fix_and_writes_nothing(tmp_path):
    from robozoo.recipes import mbrl_arm

    with pytest.raises(ValueError, match=r"no CUDA device.*pass --device cpu"):
        mbrl_arm.main(mbrl_arm.Config(smoke=True, device="cuda", model="nn", out=str(tmp_path / "nn")))
    assert not (tmp_path / "nn").exists()


def test_mbrl_device_with_a_model_that_fits_on_the_cpu_is_refused(tmp_path, monkeypatch):
    from robozoo.recipes import mbrl_arm

    monkeypatch.setattr(mbrl_arm, "resolve_device", torch.device)  # as where a GPU is
    with pytest.raises(ValueError, match=r"--model gp fits on the CPU: pass --device cpu, or --model nn"):
        mbrl_arm.main(mbrl_arm.Config(smoke=True, device="cuda", model="gp", out=str(tmp_path / "gp")))
    assert not (tmp_path / "gp").exists()


def _nn_fit(device):
    from robozoo.agents.dynamics import NNDynamics, arm_transitions
    from robozoo.envs.zoo_arm import ARMS

    data = arm_transitions(ARMS["reach-2dof"], 300, seed=0)
    model = NNDynamics(hidden=(32, 32), ensemble_size=3, probabilistic=True, steps=200, device=device).fit(data)
    mean, std = model.predict(data["observation"][:50], data["action"][:50])
    return model, mean, std


@needs_cuda
def test_the_nn_dynamics_and_the_distilled_actor_train_on_cuda_and_answer_on_the_cpu():
    from tensordict import TensorDict

    from robozoo.trainers import distill_actor

    cpu, mean, std = _nn_fit("cpu")
    gpu, mean_g, std_g = _nn_fit("cuda")
    assert next(gpu.layers.parameters()).device.type == "cuda" and mean_g.device.type == "cpu"
    assert torch.allclose(mean, mean_g, atol=1e-2) and torch.allclose(std, std_g, atol=1e-2)  # same draws, float noise
    data = TensorDict(observation=torch.randn(400, 4), action=torch.rand(400, 2) * 2 - 1, batch_size=[400])
    fitted = distill_actor(data, steps=100, device="cuda")
    assert next(fitted.actor.parameters()).device.type == "cpu" and fitted.actor(data[:3])["action"].shape == (3, 2)


def test_the_nn_dynamics_on_the_cpu_device_is_the_default_model():
    from robozoo.agents.dynamics import NNDynamics

    model, mean, std = _nn_fit("cpu")
    assert NNDynamics().device == torch.device("cpu") and torch.isfinite(mean).all()
    assert (std[:, model.learned_dims] > 0).all() and (std[:, ~model.learned_dims] == 0).all()


@needs_cuda
def test_mbrl_nn_model_trains_on_cuda_and_plans(tmp_path):
    from robozoo.recipes import mbrl_arm

    summary = mbrl_arm.main(mbrl_arm.Config(smoke=True, device="cuda", model="nn", out=str(tmp_path / "nn")))
    assert 0.0 <= summary["success_rate"] <= 1.0
