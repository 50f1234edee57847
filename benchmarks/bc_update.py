"""Imitation learners' update speed at the recipes' shapes, against robomimic's own BC-RNN in the same run.

Each variant takes gradient steps (forward, backward, optimiser) on pre-built minibatches at the
low-dim NutAssemblySquare shapes (23 observation entries as robomimic's keys, 7 actions):

- ``robozoo_bc_rnn``: ``recipes/bc.py --preset mimicgen`` (2 x 400 LSTM, GMM 5 modes, B 100, L 10, Adam);
- ``robomimic_bc_rnn``: robomimic 0.3.0's ``BC_RNN_GMM`` at the same config (``algo_factory``, ``train_on_batch``);
- ``torch_lstm_floor``: the bare fused ``nn.LSTM`` + linear head + MSE + fused Adam at the same
  shapes (what torch's CPU LSTM allows; no GMM, no robomimic bookkeeping);
- ``robozoo_chunk``, ``robozoo_act``, ``robozoo_diffusion``: ``--model chunk|act|diffusion`` at their
  ``MODEL_DEFAULTS`` (2 frames -> 16 x 7 actions; chunk: MLP 3 x 512, B 256; act: ACTModel 128 wide, 1 + 2
  layers, B 64; diffusion: denoiser MLP 3 x 512, B 256, EMA).

Variants run interleaved round by round; each rate is the best round (best of ``--rounds`` x
``--steps``), so load from other processes hits all alike. ``samples_per_s`` = steps/s x rows per
step (windows x L for the RNNs). ``matmul_gflops`` is the best fp32 square matmul of the same rounds.

robomimic's model code imports ``torchvision`` for its image encoders, which the low-dim BC-RNN never
calls; PyPI's torchvision wheels are CUDA builds whose ops do not load beside the CPU torch, so when
``import torchvision`` fails the benchmark puts an empty stand-in module in its place (only the
names robomimic imports; calling any of them raises).

    python benchmarks/bc_update.py [--rounds 3] [--steps 20] [--threads 1] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import types

import torch
from torch import nn

from robozoo.agents import BCLoss, BCRNNActor
from robozoo.common import resolve_device
from robozoo.recipes.bc import MODEL_DEFAULTS
from robozoo.trainers import Updater
from robozoo.trainers.imitation import make_learner

OBS, ACT, B_RNN, L, H_RNN, MODES = 23, 7, 100, 10, 400, 5


def _episodes(n: int = 20, T: int = 120) -> list:
    from tensordict import TensorDict
    g = torch.Generator().manual_seed(0)
    return [TensorDict({"observation": torch.randn(T, OBS, generator=g),
                        "action": torch.rand(T, ACT, generator=g) * 2 - 1}, [T]) for _ in range(n)]


def _stub_torchvision() -> bool:
    """An empty ``torchvision`` when the real one does not import (see the module docstring); True if stubbed."""
    try:
        import torchvision  # noqa: F401
        return False
    except Exception:  # noqa: BLE001 - a CUDA wheel raises RuntimeError on import, a missing one ImportError
        for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
            del sys.modules[name]

    def refuse(*_, **__):
        raise RuntimeError("torchvision stand-in: the image encoders are not available in this benchmark")

    root = types.ModuleType("torchvision")
    transforms = types.ModuleType("torchvision.transforms")
    functional = types.ModuleType("torchvision.transforms.functional")
    models = types.ModuleType("torchvision.models")
    transforms.Lambda = transforms.Compose = refuse
    transforms.functional, root.transforms, root.models = functional, transforms, models
    sys.modules.update({"torchvision": root, "torchvision.transforms": transforms,
                        "torchvision.transforms.functional": functional, "torchvision.models": models})
    return True


def robomimic_bc_rnn(device: torch.device):
    """robomimic 0.3.0's BC-RNN-GMM at the preset's settings; returns ``step()``."""
    stubbed = _stub_torchvision()
    import robomimic.utils.obs_utils as ObsUtils
    from robomimic.algo import algo_factory
    from robomimic.config import config_factory

    config = config_factory("bc")
    with config.values_unlocked():
        config.algo.rnn.enabled, config.algo.rnn.horizon = True, L
        config.algo.rnn.hidden_dim, config.algo.rnn.num_layers = H_RNN, 2
        config.algo.gmm.enabled, config.algo.gmm.num_modes = True, MODES
        config.algo.actor_layer_dims = ()
        config.algo.optim_params.policy.learning_rate.initial = 1e-3
        config.observation.modalities.obs.low_dim = ["obs"]
        config.train.seq_length = L
    ObsUtils.initialize_obs_utils_with_config(config)
    algo = algo_factory(algo_name="bc", config=config, obs_key_shapes={"obs": [OBS]}, ac_dim=ACT, device=device)
    batch = {"obs": {"obs": torch.randn(B_RNN, L, OBS)}, "goal_obs": None,
             "actions": torch.rand(B_RNN, L, ACT) * 2 - 1}
    batch = algo.process_batch_for_training(batch)
    algo.set_train()

    def step():
        algo.train_on_batch(batch, epoch=0, validate=False)

    return step, type(algo).__name__, stubbed


def robozoo_bc_rnn(device: torch.device):
    from tensordict import TensorDict
    actor = BCRNNActor(OBS, ACT, rnn_hidden=H_RNN, rnn_layers=2, gmm_modes=MODES).to(device)
    updater = Updater(BCLoss(actor), utd_ratio=1, lr=1e-3)
    td = TensorDict({"observation": torch.randn(B_RNN, L, OBS), "action": torch.rand(B_RNN, L, ACT) * 2 - 1,
                     "mask": torch.ones(B_RNN, L)}, [B_RNN, L], device=device)
    return lambda: updater.critic_step(td)


def torch_lstm_floor(device: torch.device):
    lstm, head = nn.LSTM(OBS, H_RNN, 2, batch_first=True).to(device), nn.Linear(H_RNN, ACT).to(device)
    opt = torch.optim.Adam([*lstm.parameters(), *head.parameters()], lr=1e-3, fused=True)
    x, y = torch.randn(B_RNN, L, OBS, device=device), torch.rand(B_RNN, L, ACT, device=device)

    def step():
        loss = (head(lstm(x)[0]) - y).square().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step


def robozoo_chunked(model: str, device: torch.device):
    """A chunked family at ``recipes/bc.py``'s defaults for it (``MODEL_DEFAULTS``)."""
    d = MODEL_DEFAULTS[model]
    learner = make_learner(model, _episodes(), device=device, obs_index=None, hidden=d["hidden"], layers=d["layers"],
                           batch_size=d["batch_size"])
    updater = Updater(learner.loss, utd_ratio=1, lr=d["lr"], weight_decay=d["weight_decay"], ema_decay=d["ema"] or None)
    batches = [learner.sample() for _ in range(4)]
    count = iter(range(10 ** 9))
    return lambda: updater.critic_step(batches[next(count) % 4])


def matmul_gflops(device: torch.device) -> float:
    best = 0.0
    for n in (1024, 2048):
        a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
        for _ in range(3):
            t = time.perf_counter()
            a @ b
            if device.type == "cuda":
                torch.cuda.synchronize()
            best = max(best, 2 * n ** 3 / (time.perf_counter() - t) / 1e9)
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    device = resolve_device(args.device)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rm_step, rm_class, stubbed = robomimic_bc_rnn(device)
    variants = {"robozoo_bc_rnn": robozoo_bc_rnn(device), "robomimic_bc_rnn": rm_step,
                "torch_lstm_floor": torch_lstm_floor(device),
                **{f"robozoo_{m}": robozoo_chunked(m, device) for m in ("chunk", "act", "diffusion")}}
    rows = {"robozoo_bc_rnn": B_RNN * L, "robomimic_bc_rnn": B_RNN * L, "torch_lstm_floor": B_RNN * L,
            **{f"robozoo_{m}": MODEL_DEFAULTS[m]["batch_size"] for m in ("chunk", "act", "diffusion")}}
    for step in variants.values():  # warm-up
        step(), step()
    best = dict.fromkeys(variants, 0.0)
    gflops = 0.0
    for _ in range(args.rounds):
        for name, step in variants.items():
            if device.type == "cuda":
                torch.cuda.synchronize()
            t = time.perf_counter()
            for _ in range(args.steps):
                step()
            if device.type == "cuda":
                torch.cuda.synchronize()
            best[name] = max(best[name], args.steps / (time.perf_counter() - t))
        gflops = max(gflops, matmul_gflops(device))
    out = {"device": str(device), "threads": args.threads, "torch": torch.__version__, "matmul_gflops": gflops,
           "robomimic_algo": rm_class, "torchvision_stand_in": stubbed}
    for name, rate in best.items():
        out[f"{name}_steps_per_s"] = rate
        out[f"{name}_samples_per_s"] = rate * rows[name]
    out["robozoo_over_robomimic_bc_rnn"] = best["robozoo_bc_rnn"] / best["robomimic_bc_rnn"]
    out["robozoo_bc_rnn_over_torch_floor"] = best["robozoo_bc_rnn"] / best["torch_lstm_floor"]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
