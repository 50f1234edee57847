"""Action-chunking learners: chunk targets and pad masks, temporal ensembling, DDIM, learning, resume, bad input."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from robozoo.agents.chunking import (ChunkActor, ChunkBCLoss, ChunkPolicy, TemporalEnsemble, ddim_sample,
                                     diffusion_betas, temporal_weights)
from robozoo.replay.chunks import chunk_episode, make_chunk_buffer
from robozoo.trainers import Updater
from robozoo.trainers.update import cosine_with_warmup

ROOT = Path(__file__).resolve().parents[1]


def _episode(T, D=2, A=1, offset=0.0):
    obs = torch.arange(T * D, dtype=torch.float32).view(T, D) + offset
    act = torch.arange(T, dtype=torch.float32)[:, None].expand(T, A) + offset
    return TensorDict({"observation": obs, "action": act.clone()}, [T])


def test_chunk_targets_and_pad_masks_match_hand_built_windows_at_an_episodes_end():
    T, n_obs, H = 5, 3, 4
    ep = _episode(T)
    rows = chunk_episode(ep, n_obs=n_obs, horizon=H)
    a, o = ep["action"], ep["observation"]
    for t in range(T):
        idx = [min(t + i, T - 1) for i in range(H)]  # a[t..t+H-1], the last action repeated past the end
        assert torch.equal(rows["action_chunk"][t], a[idx])
        assert rows["action_is_pad"][t].tolist() == [t + i > T - 1 for i in range(H)]
        hist = [max(t - k, 0) for k in range(n_obs - 1, -1, -1)]  # o[t-n+1..t], the first frame repeated before 0
        assert torch.equal(rows["observation_history"][t], o[hist].flatten())


def test_chunk_buffer_rows_never_mix_episodes():
    torch.manual_seed(0)
    buffer = make_chunk_buffer([_episode(6), _episode(3, offset=1000.0)], n_obs=2, horizon=4, batch_size=500)
    b = buffer.sample()
    first = b["observation_history"][:, 0] >= 1000
    assert ((b["action_chunk"] >= 1000).all(-1).all(-1) == first).all()
    assert ((b["observation_history"] >= 1000).all(-1) == first).all()


def test_chunk_longer_than_every_episode_is_refused():
    with pytest.raises(ValueError, match="chunk horizon 9 is longer than every episode.*longest has 6"):
        make_chunk_buffer([_episode(6), _episode(3)], n_obs=2, horizon=9)


def test_chunk_loss_is_the_masked_l1_by_hand():
    torch.manual_seed(1)
    actor = ChunkActor(2, 1, n_obs=2, horizon=3, hidden=(8,))
    rows = chunk_episode(_episode(4), n_obs=2, horizon=3)
    for fn, err in (("l1", lambda d: d.abs()), ("l2", lambda d: d.square())):
        loss = ChunkBCLoss(actor, loss_function=fn).critic_loss(rows)["loss_critic"]
        per = err(actor(rows["observation_history"]) - rows["action_chunk"])[..., 0]  # [T, H]
        keep = ~rows["action_is_pad"]
        assert torch.allclose(loss, per[keep].mean())


def test_temporal_ensembling_weights_and_average_by_hand():
    w = temporal_weights(4, m=0.1)
    raw = [math.exp(-0.1 * i) for i in range(4)]
    assert torch.allclose(w, torch.tensor(raw) / sum(raw))

    class Counter(torch.nn.Module):  # chunk predicted at call k: a[i] = 10 k + i (i steps ahead)
        def __init__(self):
            super().__init__()
            self.k = 0

        def forward(self, history):
            self.k += 1
            return (10.0 * self.k + torch.arange(3.0))[None, :, None].expand(history.shape[0], 3, 1)

    ens = TemporalEnsemble(Counter(), horizon=3, m=0.5)
    step = lambda init: ens(TensorDict(observation_history=torch.zeros(1, 2), is_init=torch.tensor([[init]]), batch_size=[1]))
    got = [float(step(t == 0)["action"]) for t in range(4)]
    w2, w3 = temporal_weights(2, 0.5), temporal_weights(3, 0.5)
    # step 0: chunk 1's a[0]; step 1: chunk 1's a[1] (oldest) and chunk 2's a[0]; then three predictions each
    expected = [10.0, float(w2 @ torch.tensor([11.0, 20.0])), float(w3 @ torch.tensor([12.0, 21.0, 30.0])),
                float(w3 @ torch.tensor([22.0, 31.0, 40.0]))]
    assert got == pytest.approx(expected)
    assert float(step(True)["action"]) == 50.0  # a reset forgets the earlier predictions


def _toy_diffusion(mu=0.7, s=0.2, num_steps=50):
    """A 1-D DiffusionActor whose ε-network is the exact posterior mean for x0 ~ N(mu, s²)."""
    class Optimal(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.alpha_bar = None

        def forward(self, x):
            xt, t = x[:, :1], x[:, -1].long()
            ab = self.alpha_bar[t][:, None]
            return (1 - ab).sqrt() * (xt - ab.sqrt() * mu) / (ab * s * s + 1 - ab)  # E[ε | x_t]

    net = Optimal()
    beta_start, beta_end = diffusion_betas(num_steps)
    from torchrl.modules import DiffusionActor
    actor = DiffusionActor(action_dim=1, score_network=net, num_steps=num_steps, beta_start=beta_start,
                           beta_end=beta_end, in_keys=["observation_history"], out_keys=["x"])
    net.alpha_bar = actor.module.alphas_cumprod
    return actor


def test_ddim_is_deterministic_under_a_seed_and_matches_ddpms_mean_on_a_1d_toy():
    actor = _toy_diffusion()
    cond = torch.zeros(4000, 1)
    a = ddim_sample(actor, cond, steps=10, generator=torch.Generator().manual_seed(3), clip=None)
    b = ddim_sample(actor, cond, steps=10, generator=torch.Generator().manual_seed(3), clip=None)
    assert torch.equal(a, b)
    torch.manual_seed(0)
    with torch.no_grad():
        ddpm = actor.module(cond)  # torchrl's full stochastic DDPM chain
    assert float(a.mean()) == pytest.approx(0.7, abs=0.02) and float(ddpm.mean()) == pytest.approx(0.7, abs=0.02)
    assert float(a.mean()) == pytest.approx(float(ddpm.mean()), abs=0.02)


def test_diffusion_betas_keep_ddpms_final_alpha_bar():
    start, end = diffusion_betas(100)
    alpha_bar = torch.cumprod(1 - torch.linspace(start, end, 100), 0)[-1]
    assert 1e-5 < float(alpha_bar) < 1e-4  # DDPM's T = 1000 schedule ends at ~4e-5
    default = torch.cumprod(1 - torch.linspace(1e-4, 0.02, 100), 0)[-1]
    assert float(default) > 0.3  # torchrl's defaults at 100 steps leave most of the signal in x_T


def test_receding_horizon_policy_runs_execute_actions_per_prediction_batched_and_unbatched():
    from robozoo.envs import make_env
    from robozoo.trainers.imitation import history_env

    calls = []

    class Chunker(torch.nn.Module):
        def forward(self, history):
            calls.append(history.shape[0])
            return torch.zeros(history.shape[0], 6, 2)

    for kw in ({}, {"num_envs": 3}):
        calls.clear()
        env = history_env(make_env("zoo:reach-2dof", **kw), n_obs=2)
        policy = ChunkPolicy(Chunker(), horizon=6, execute=4)
        td = env.reset()
        for _ in range(9):
            td, td = env.step_and_maybe_reset(policy(td))
        assert len(calls) == 3  # steps 0, 4, 8
    with pytest.raises(ValueError, match="execute must be in"):
        ChunkPolicy(Chunker(), horizon=6, execute=7)


def _reach_demos(n=50):
    from robozoo.collectors import collect_demos, make_expert
    from robozoo.envs import make_env

    env = make_env("zoo:reach-2dof", num_envs=10, tolerance=0.03)
    env.set_seed(0)
    return env, collect_demos(env, make_expert(env), n)


#: per family: (width, layers, batch, lr, steps) that learn the task in seconds on a CPU core
LEARN = {"chunk": (128, 2, 128, 2e-3, 600), "act": (64, 2, 32, 1e-3, 300), "diffusion": (128, 2, 128, 2e-3, 600)}


@pytest.mark.parametrize("model", sorted(LEARN))
def test_chunked_learners_beat_a_random_policy_on_reaching(model):
    """50 expert demos of zoo:reach-2dof, 3 cm target (random: ~10 % of episodes); a few hundred steps."""
    from robozoo.collectors import evaluate
    from robozoo.trainers.imitation import history_env, make_learner

    torch.manual_seed(0)
    env, demos = _reach_demos()
    hidden, layers, batch, lr, steps = LEARN[model]
    learner = make_learner(model, demos, device=torch.device("cpu"), obs_index=None, hidden=hidden, layers=layers,
                           batch_size=batch, n_obs=2, horizon=4, execute=2, ddim_steps=8)
    updater = Updater(learner.loss, utd_ratio=1, lr=lr, lr_schedule=cosine_with_warmup(steps, 50))
    for _ in range(steps):
        updater.critic_step(learner.sample())
    result = evaluate(history_env(env, learner.n_obs), learner.policy(learner.network), 30)
    assert result["success_rate"] >= 0.3, result


def _reach_file(tmp_path, n=8):
    from robozoo.collectors import collect_demos, make_expert
    from robozoo.envs import make_env
    from robozoo.replay import write_demos

    env = make_env("zoo:reach-2dof", num_envs=4)
    env.set_seed(0)
    return write_demos(tmp_path / "d.hdf5", collect_demos(env, make_expert(env), n), env.dataset_meta())


def _bc(**options):
    """``recipes/bc.py``'s ``main`` in this process (what its CLI calls), with ``--smoke``."""
    from robozoo.recipes.bc import Config, main

    return main(Config(smoke=True, **{k: str(v) if isinstance(v, Path) else v for k, v in options.items()}))


def test_updater_state_carries_the_lr_schedule_and_ema_exactly():
    torch.manual_seed(0)
    rows = chunk_episode(_episode(6), n_obs=2, horizon=3)

    def make():
        torch.manual_seed(1)
        actor = ChunkActor(2, 1, n_obs=2, horizon=3, hidden=(8,))
        return actor, Updater(ChunkBCLoss(actor), utd_ratio=1, lr=1e-2, weight_decay=1e-3,
                              lr_schedule=cosine_with_warmup(40, 5), ema_decay=0.9)

    actor, whole = make()
    for _ in range(40):
        whole.critic_step(rows)
    first, part = make()
    for _ in range(20):
        part.critic_step(rows)
    state, weights = part.state_dict(), first.state_dict()
    second, resumed = make()
    second.load_state_dict(weights), resumed.load_state_dict(state)
    for _ in range(20):
        resumed.critic_step(rows)
    assert resumed.critic_optimizer.param_groups[0]["lr"] == whole.critic_optimizer.param_groups[0]["lr"] == 0.0
    assert all(torch.equal(a, b) for a, b in zip(actor.state_dict().values(), second.state_dict().values()))
    assert all(torch.equal(a, b) for a, b in zip(whole.ema.state_dict().values(), resumed.ema.state_dict().values()))
    plain = Updater(ChunkBCLoss(actor), utd_ratio=1)
    with pytest.raises(ValueError, match="schedulers are absent here"):
        plain.load_state_dict(state)


def test_a_resumed_chunk_run_matches_the_uninterrupted_one(tmp_path):
    path = _reach_file(tmp_path)
    common = dict(demos=path, model="chunk", eval_every=100, ema=0.9, lr_schedule="constant")
    _bc(**common, steps=200, out=tmp_path / "whole")
    _bc(**common, steps=100, out=tmp_path / "part")
    with pytest.warns(UserWarning, match="changed options"):
        _bc(**common, steps=200, out=tmp_path / "part", resume=True)
    whole, part = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("whole", "part"))
    assert [h["success_rate"] for h in whole["eval_history"]] == [h["success_rate"] for h in part["eval_history"]]
    a = torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=False)["state"]["actor"]
    b = torch.load(tmp_path / "part" / "checkpoint.pt", weights_only=False)["state"]["actor"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_bc_recipe_refuses_bad_input_with_the_fix_and_writes_nothing_over(tmp_path):
    path = _reach_file(tmp_path)
    out = tmp_path / "run"
    _bc(demos=path, model="chunk", out=out)
    before = (out / "checkpoint.pt").read_bytes()
    with pytest.raises(ValueError, match=r"holds a 'chunk' policy, not 'diffusion'; pass --model chunk"):
        _bc(demos=path, model="diffusion", out=out, resume=True)
    assert (out / "checkpoint.pt").read_bytes() == before
    with pytest.raises(SystemExit, match="longer than every episode"):
        _bc(demos=path, model="chunk", chunk=500, out=tmp_path / "long")
    with pytest.raises(SystemExit, match="--preset mimicgen trains --model bc_rnn, not 'chunk'"):
        _bc(demos=path, model="chunk", preset="mimicgen", out=tmp_path / "preset")
    with pytest.raises(SystemExit, match=r"--num-demos 999, but the file has \d+ demos; pass 1 to"):
        _bc(demos=path, model="chunk", num_demos=999, out=tmp_path / "many")
    assert not (tmp_path / "many").exists()
    if not torch.cuda.is_available():
        with pytest.raises(SystemExit, match=r"no CUDA device.*pass --device cpu"):
            _bc(demos=path, device="cuda", out=tmp_path / "gpu")
        assert not (tmp_path / "gpu").exists()


def test_presets_and_family_defaults_fill_only_the_options_left_unset():
    from robozoo.recipes.bc import Config, resolve

    cfg = resolve(Config(preset="mimicgen", lr=3e-4))
    assert (cfg.hidden, cfg.gmm_modes, cfg.lr, cfg.batch_size, cfg.lr_schedule) == (400, 5, 3e-4, 100, "constant")
    chunk = resolve(Config(model="chunk", lr_schedule="constant", execute=8))
    assert (chunk.hidden, chunk.layers, chunk.lr_schedule, chunk.execute, chunk.lr) == (512, 3, "constant", 8, 1e-3)


def test_num_demos_trains_on_the_files_first_demos():
    from robozoo.trainers.imitation import first_demos

    _, demos = _reach_demos(4)
    first = first_demos(demos, 2, "f.hdf5")
    assert len(first) == 2 and all(a is b for a, b in zip(first, demos)) and first_demos(demos, None, "f.hdf5") is demos
    with pytest.raises(ValueError, match="--num-demos 0, but the file has 4 demos"):
        first_demos(demos, 0, "f.hdf5")


def test_demos_of_another_action_width_are_refused_naming_both():
    from robozoo.envs import make_env
    from robozoo.trainers.imitation import check_demos_fit_env

    env = make_env("zoo:reach-2dof")
    ep = TensorDict({"observation": torch.zeros(3, env.observation_spec["observation"].shape[-1]),
                     "action": torch.zeros(3, 14)}, [3])
    with pytest.raises(ValueError, match="14-wide actions.*takes 2-wide actions"):
        check_demos_fit_env([ep], env, "two_arm.hdf5")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
@pytest.mark.parametrize("model", ["bc_rnn", "chunk", "act", "diffusion"])
def test_learners_train_and_act_on_cuda(model):
    from robozoo.trainers.imitation import history_env, make_learner

    env, demos = _reach_demos(10)
    learner = make_learner(model, demos, device=torch.device("cuda"), obs_index=None, hidden=32, batch_size=16,
                           horizon=4, execute=2)
    updater = Updater(learner.loss, utd_ratio=1, lr=1e-3, ema_decay=0.9)
    updater.critic_step(learner.sample())
    assert next(learner.network.parameters()).is_cuda
    env = history_env(env, learner.n_obs)
    td = learner.policy(updater.ema.module)(env.reset())
    assert td["action"].device.type == "cpu" and td["action"].shape == env.action_spec.shape


@pytest.mark.skipif(not os.environ.get("ROBOZOO_SLOW_TESTS"),
                    reason="robomimic's 2 x 400 BC-RNN and every learner, ~30 s; set ROBOZOO_SLOW_TESTS=1 (make test's 10 minutes)")
def test_bc_update_benchmark_prints_every_learners_rate_beside_robomimics():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bc_update.py"), "--rounds", "1", "--steps", "1"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout[proc.stdout.index("{"):])
    assert out["robomimic_algo"] == "BC_RNN_GMM" and out["device"] == "cpu"
    for name in ("robozoo_bc_rnn", "robomimic_bc_rnn", "torch_lstm_floor", "robozoo_chunk", "robozoo_act",
                 "robozoo_diffusion"):
        assert out[f"{name}_steps_per_s"] > 0
