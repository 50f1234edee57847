"""The bad-input catalogue (issue 17): every public entry point fed its bad inputs gives a clear error
that names the problem, and nothing is sent or written. docs/ARCHITECTURE.md lists the catalogue."""

from __future__ import annotations

import os
import re

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch

from robozoo.envs import make_env

#: one env per family (robosuite's case uses test_robosuite.py's shared env: its first build compiles numba)
ENVS = [("zoo:reach-2dof", {}), ("zoo:reach-3dof", {"num_envs": 4}), ("dmc:reacher-easy", {}),
        ("zoo:kinova-reach", {}), ("twin:braccio", {"camera": "none"})]  # robosuite: tests/test_robosuite.py


@pytest.mark.parametrize("spec, options", ENVS, ids=[s for s, _ in ENVS])
def test_every_env_refuses_nan_and_misshaped_actions_before_stepping(spec, options):
    env = make_env(spec, **options)
    try:
        td = env.reset()
        shape = env.action_spec.shape
        bad = torch.zeros(shape)
        bad.view(-1)[0] = float("nan")
        td["action"] = bad
        with pytest.raises(ValueError, match=r"non-finite entries.*nothing was sent"):
            env.step(td)
        td["action"] = torch.zeros(shape).view(-1)[0].expand(*shape).clone() * float("inf")
        with pytest.raises(ValueError, match="non-finite"):
            env.step(td)
        wrong = [torch.zeros(*shape[:-1], shape[-1] + 1)]  # one entry too many
        if not env.batch_size:
            wrong.append(torch.zeros(1, *shape))  # a [1, A] action on an unbatched env
        for action in wrong:
            td["action"] = action
            with pytest.raises(ValueError, match=re.escape(f"the action has shape {tuple(action.shape)}, expected "
                                                           f"{tuple(shape)}")):
                env.step(td)
        td["action"] = torch.zeros(shape)
        env.step(td)  # a good action still steps
    finally:
        env.close()


def _rlpd_batch(width=3, nan_key=None):
    from tensordict import TensorDict

    td = TensorDict({"observation": torch.randn(5, width), "action": torch.rand(5, 2) * 2 - 1, "next": {
        "observation": torch.randn(5, width), "reward": torch.randn(5, 1),
        "terminated": torch.zeros(5, 1, dtype=torch.bool)}}, [5])
    if nan_key is not None:
        td[nan_key][2] = float("nan")
    return td


@pytest.mark.parametrize("nan_key", [("next", "reward"), "observation", ("next", "observation")])
def test_a_nan_in_the_batch_stops_the_update_before_any_optimiser_step(nan_key):
    from robozoo.agents import EnsembleCritic, RLPDLoss, make_actor
    from robozoo.trainers import Updater

    loss = RLPDLoss(make_actor(3, 2, hidden=(8,)), EnsembleCritic(3, 2, num_qs=4, hidden=8))
    updater = Updater(loss, utd_ratio=2)
    before = {k: v.clone() for k, v in loss.state_dict().items()}
    with pytest.raises(ValueError, match=re.escape(f"the batch has non-finite values in [{str(nan_key)!r}]")):
        updater.step(lambda: _rlpd_batch(nan_key=nan_key))
    assert all(torch.equal(before[k], v) for k, v in loss.state_dict().items())  # nothing was stepped
    assert updater.num_critic_steps == 0


def test_a_wrong_observation_width_names_the_key_and_the_width():
    from robozoo.agents import EnsembleCritic, RLPDLoss, make_actor

    loss = RLPDLoss(make_actor(3, 2, hidden=(8,)), EnsembleCritic(3, 2, num_qs=4, hidden=8))
    with pytest.raises(ValueError, match=re.escape("('next', 'observation') must have shape [5, 3], got [5, 4]")):
        loss.critic_loss(_rlpd_batch(width=4))
    with pytest.raises(ValueError, match=re.escape("'observation' must have shape [5, 3], got [5, 4]")):
        loss.actor_loss(_rlpd_batch(width=4))


def test_rlpd_without_prior_data_samples_online_only_and_dense_rewards_are_not_shifted():
    from robozoo.recipes.rlpd import Config, make_agent, make_sampler
    from robozoo.replay import make_online_buffer

    env = make_env("zoo:reach-2dof")
    online = make_online_buffer(100)
    sampler = make_sampler(Config(demos="0"), None, online)  # --demos 0: SAC with RLPD's critic, no prior data
    assert sampler.offline_ratio == 0.0
    assert make_agent(Config(sparse=False), env)[1].reward_bias == 0.0  # a dense reward is left as it is
    assert make_agent(Config(sparse=True), env)[1].reward_bias == -1.0  # 0/1 -> -1 per step until success
    assert make_agent(Config(sparse=False, reward_bias=-0.5), env)[1].reward_bias == -0.5


def test_demo_collection_on_a_task_without_success_names_only_success():
    from robozoo.collectors import collect_demos

    env = make_env("dmc:cheetah-run", max_steps=5)
    with pytest.raises(RuntimeError, match="has no success signal.*only_success=False"):
        collect_demos(env, lambda td: td.set("action", torch.zeros(env.action_spec.shape)), 1, max_attempts=2)
    assert len(collect_demos(env, lambda td: td.set("action", torch.zeros(env.action_spec.shape)), 1,
                             only_success=False)) == 1
    with pytest.raises(Exception, match=r"--no-sparse"):
        make_env("dmc:cheetah-run", sparse=True)


def test_a_key_only_one_buffer_has_is_named_not_dropped_silently():
    from tensordict import TensorDict

    from robozoo.replay import SymmetricSampler, make_online_buffer

    offline, online = make_online_buffer(10), make_online_buffer(10)
    offline.extend(TensorDict({"observation": torch.zeros(4, 2), "nstep": {"steps": torch.ones(4, 1)}}, [4]))
    online.extend(TensorDict({"observation": torch.ones(4, 2)}, [4]))
    sampler = SymmetricSampler(offline, online, batch_size=4)
    with pytest.warns(UserWarning, match=r"\['nstep/steps'\] are in only one of the offline / online buffers"):
        batch = sampler.sample()
    assert sorted(batch.keys()) == ["is_demo", "observation"] and batch["is_demo"].sum() == 2


def test_a_checkpoint_of_another_network_size_names_the_changed_option_and_changes_nothing(tmp_path):
    from robozoo.common import parse_config
    from robozoo.recipes import rlpd

    out = tmp_path / "run"
    args = ["--smoke", "--out", str(out), "--total-env-steps", "60", "--warmup-steps", "20", "--checkpoint-every", "50",
            "--eval-every", "60", "--eval-episodes", "1", "--final-eval-episodes", "1", "--demos", "2", "--hidden", "32"]
    rlpd.main(parse_config(rlpd.Config, args))
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.warns(UserWarning, match="changed options"), pytest.raises(ValueError) as err:
        rlpd.main(parse_config(rlpd.Config, [*args[:-1], "48", "--resume", "--total-env-steps", "100"]))
    assert "does not fit" in str(err.value) and "--hidden 32 -> 48" in str(err.value)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before  # config.json still says 32


def test_an_output_folder_that_cannot_be_written_is_named_before_any_work(tmp_path):
    from robozoo.common import RunConfig, RunOutputs

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(OSError, match=r"cannot write the run folder .*pass --out"):
        RunOutputs(blocker / "run", RunConfig(), total_env_steps=10)


def test_a_ray_address_that_does_not_answer_is_named_at_once():
    import socket

    from robozoo.common.cluster import check_ray_address

    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConnectionError, match=r"no Ray cluster answers at '127.0.0.1:\d+'.*ray start --head"):
        check_ray_address(f"127.0.0.1:{port}", timeout=2.0)


def test_an_empty_replay_buffer_is_named_at_every_sampling_entry_point():
    from robozoo.replay import make_offline_buffer
    from robozoo.replay.mixing import SymmetricSampler, make_online_buffer
    from robozoo.replay.prioritized import make_prioritized_buffer

    with pytest.raises(RuntimeError, match="online buffer is empty.*collect some env steps"):
        SymmetricSampler(None, make_online_buffer(100), batch_size=8, offline_ratio=0.0)()
    with pytest.raises(ValueError, match="got no episodes"):
        make_offline_buffer([], batch_size=8)
    empty = make_prioritized_buffer(100, None, alpha=0.6, beta0=0.4, beta_steps=10, demo_bonus=1.0, batch_size=8)
    with pytest.raises(RuntimeError, match="empty buffer.*preload demos"):
        empty.sample()
