"""``--device``: every training recipe refuses a missing GPU before writing anything, and trains on CUDA where one is."""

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
