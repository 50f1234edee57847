"""--collector multiprocess|ray: torchrl's collectors step copies of the env with copies of the policy, and the
workers act with the learner's weights of the last sync (trainers/collection.py)."""

import functools
import os

import pytest
import torch

from robozoo.agents import make_actor
from robozoo.envs import make_env
from robozoo.trainers import Collection


@pytest.fixture
def ray_cleanup():
    yield
    import ray

    ray.shutdown()


@pytest.mark.parametrize("kind", ["multiprocess", pytest.param("ray", marks=pytest.mark.skipif(
    not os.environ.get("ROBOZOO_SLOW_TESTS"), reason="Ray start-up, ~40 s on a slow day; set ROBOZOO_SLOW_TESTS=1 "
    "(make test's 10-minute budget: the Ray collector's weight sync is then checked only on request)"))])
def test_workers_act_with_the_weights_of_the_last_sync(kind, request):
    if kind == "ray":
        request.getfixturevalue("ray_cleanup")
    env = make_env("zoo:reach-2dof", max_steps=25)
    actor = make_actor(env.observation_spec["observation"].shape[-1], env.action_spec, hidden=(16, 16))
    last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    coll = Collection(kind, functools.partial(make_env, "zoo:reach-2dof", max_steps=25), actor, workers=2, steps=8)
    try:
        locs = []
        for i, batch in enumerate(coll):
            assert batch.batch_size == (2, 8)  # [workers, steps]: each worker's steps in time order
            assert torch.equal(batch["next", "observation"][:, :-1][~batch["next", "done"][:, :-1, 0]],
                               batch["observation"][:, 1:][~batch["next", "done"][:, :-1, 0]])
            locs.append(float(batch["loc"].mean()))
            with torch.no_grad():
                last.bias.add_(10.0)  # an "update": the mean action's pre-tanh location moves by +10 (half of it: loc)
            coll.sync()
            if i == 2:
                break
    finally:
        coll.shutdown()
    # each batch was acted with the weights synced after the previous one: loc = mean-head bias shifts by 10
    assert locs[1] - locs[0] == pytest.approx(10.0, abs=0.5) and locs[2] - locs[1] == pytest.approx(10.0, abs=0.5)


def test_rlpd_trains_on_multiprocess_collected_steps(tmp_path):
    from robozoo.common import parse_config
    from robozoo.recipes import rlpd

    out = tmp_path / "run"
    s = rlpd.main(parse_config(rlpd.Config, [
        "--smoke", "--out", str(out), "--total-env-steps", "300", "--eval-every", "150", "--eval-episodes", "2",
        "--final-eval-episodes", "2", "--demos", "5", "--hidden", "32", "--collector", "multiprocess", "--workers", "2",
        "--collect-steps", "10"]))
    assert s["env_steps"] == 300 and [h["env_steps"] for h in s["eval_history"]] == [0, 150, 300]
    state = torch.load(out / "checkpoint.pt", weights_only=True)["state"]
    assert state["online_buffer"]["_storage"]["_len"] == 300  # every collected transition stored once
    header = (out / "metrics.csv").read_text().splitlines()[0]
    assert "loss/critic" in header and "train/episode_return" in header
