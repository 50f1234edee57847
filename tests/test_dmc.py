"""Tests of the ``dmc:`` env family (robozoo.envs.dmc) and the reacher expert."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from robozoo.collectors.experts.reacher import ReacherExpert
from robozoo.envs import EnvOptionError, make_env
from robozoo.envs.dmc import DMCEnv


def _reacher(**options) -> DMCEnv:
    return make_env("dmc:reacher-easy", **options)


@pytest.mark.parametrize("name", ["reacher-easy", "cheetah-run"])
def test_check_env_specs(name):
    env = make_env(f"dmc:{name}", max_steps=20)
    check_env_specs(env)
    assert isinstance(env, DMCEnv), f"make_env must return the bare DMCEnv, got {type(env).__name__}"


@pytest.mark.parametrize(
    "name, obs_dim, act_dim, n_arms, n_obj, n_sig",
    [("reacher-easy", 6, 2, 1, 1, 1), ("cheetah-run", 17, 6, 0, 0, 0)],
)
def test_keys_dtypes_shapes(name, obs_dim, act_dim, n_arms, n_obj, n_sig):
    env = make_env(f"dmc:{name}", max_steps=5)
    td = env.rollout(10)
    T = 5
    assert td.batch_size == torch.Size([T]), f"max_steps=5 should give 5 steps, got {td.batch_size}"
    expected = {
        "observation": (torch.float32, (T, obs_dim)),
        "eef_pose": (torch.float32, (T, n_arms, 4, 4)),
        "object_poses": (torch.float32, (T, n_obj, 4, 4)),
        "subtask_signals": (torch.bool, (T, n_sig)),
        "state": (torch.float64, (T, env.observation_spec["state"].shape[-1])),
        "success": (torch.bool, (T, 1)),
        "action": (torch.float32, (T, act_dim)),
        ("next", "reward"): (torch.float32, (T, 1)),
        ("next", "done"): (torch.bool, (T, 1)),
        ("next", "terminated"): (torch.bool, (T, 1)),
        ("next", "truncated"): (torch.bool, (T, 1)),
        ("next", "success"): (torch.bool, (T, 1)),
        ("next", "observation"): (torch.float32, (T, obs_dim)),
    }
    for key, (dtype, shape) in expected.items():
        got = td.get(key)
        assert (got.dtype, tuple(got.shape)) == (dtype, shape), f"{key}: expected {dtype} {shape}, got {got.dtype} {tuple(got.shape)}"
    assert td["next", "truncated"][-1].item() and not td["next", "truncated"][:-1].any(), "truncated only at max_steps"
    assert not td["next", "terminated"].any(), "suite tasks do not terminate early"
    assert torch.equal(td["next", "done"], td["next", "terminated"] | td["next", "truncated"]), "done = term | trunc"
    assert env.env_args() == {"env_name": f"dmc:{name}", "type": "robozoo", "env_kwargs": env.options}
    assert env.has_success == (name == "reacher-easy")
    if n_arms:
        poses = torch.cat([td["eef_pose"], td["object_poses"]], 1)
        assert torch.allclose(poses[..., 3, :], torch.tensor([0.0, 0.0, 0.0, 1.0])), "homogeneous last row"
        # reacher's to_target observation is target - finger in the world xy plane
        to_target = td["object_poses"][:, 0, :2, 3] - td["eef_pose"][:, 0, :2, 3]
        assert torch.allclose(to_target, td["observation"][:, 2:4], atol=1e-6), "poses disagree with to_target"


def test_rebuild_from_env_args():
    env = make_env("dmc:cheetah-run", frame_skip=2, max_steps=7)
    args = env.env_args()
    env2 = make_env(args["env_name"], **args["env_kwargs"])
    assert (env2.frame_skip, env2.max_steps) == (2, 7)
    assert env2.rollout(20).shape == torch.Size([7]), "frame_skip must not be applied twice (FrameSkipTransform)"


def test_success_is_reward_positive_and_sparse():
    env, expert = _reacher(max_steps=40), ReacherExpert()
    env.set_seed(1)
    td = env.rollout(40, expert)
    success, reward = td["next", "success"], td["next", "reward"]
    assert success.any() and not success.all(), "the expert should start outside and reach the target"
    assert torch.equal(success, reward > 0), "success must be exactly reward > 0"
    assert torch.equal(td["next", "subtask_signals"], success), "'reached' == success on reacher"
    sparse = _reacher(max_steps=40, sparse=True)
    sparse.set_seed(1)
    td_sparse = sparse.rollout(40, expert)
    assert torch.equal(td_sparse["next", "reward"], success.float()), "sparse reward is float(success)"


def test_sparse_needs_success():
    with pytest.raises(EnvOptionError, match="reacher-easy"):
        make_env("dmc:cheetah-run", sparse=True)


def test_unknown_domain_task_option():
    with pytest.raises(EnvOptionError, match="cheetah") as err:
        make_env("dmc:cheeta-run")
    assert "reacher" in str(err.value) and "ball_in_cup" in str(err.value), err.value
    with pytest.raises(EnvOptionError, match="reacher-easy") as err:
        make_env("dmc:reacher-medium")
    assert "dmc:reacher-hard" in str(err.value), err.value
    with pytest.raises(EnvOptionError, match="pixel_size") as err:  # a typo of pixels_size
        make_env("dmc:reacher-easy", pixel_size=64)
    assert "pixels_size" in str(err.value) and "from_pixels" in str(err.value), err.value
    with pytest.raises(EnvOptionError, match="frame_skip"):
        make_env("dmc:reacher-easy", frame_skip=0)


def test_expert_beats_random():
    env, expert = _reacher(max_steps=60), ReacherExpert()
    ret = {"expert": 0.0, "random": 0.0}
    torch.manual_seed(0)  # the random policy draws from torch's global generator
    for seed in (0, 1, 3):  # seed 2 starts with the finger already in the target
        for name, policy in (("expert", expert), ("random", None)):
            env.set_seed(seed)
            td = env.rollout(60, policy)
            ret[name] += td["next", "reward"].sum().item()
            if name == "expert":
                assert td["next", "success"][-1].item(), f"expert must end inside the target (seed {seed})"
    assert ret["expert"] > 90 and ret["expert"] > 3 * ret["random"] + 30, ret


def test_expert_batched_and_bounded():
    expert = ReacherExpert()
    obs = torch.randn(4, 3, 6) * torch.tensor([3.0, 2.0, 0.2, 0.2, 5.0, 5.0])
    from tensordict import TensorDict

    action = expert(TensorDict(observation=obs, batch_size=[4, 3]))["action"]
    assert action.shape == (4, 3, 2) and action.dtype == torch.float32
    assert action.abs().max() <= 1.0, "actions must be clipped to [-1, 1]"
    assert torch.equal(action, expert.action(obs)), "deterministic"
    flat = expert.action(obs.reshape(12, 6)).reshape(4, 3, 2)
    assert torch.allclose(action, flat), "leading dims must not change the result"
    with pytest.raises(ValueError, match="reacher"):
        expert.action(torch.zeros(3, 17))


def test_serial_env_rollout():
    env = SerialEnv(2, lambda: make_env("dmc:reacher-easy", max_steps=10))
    env.set_seed(0)
    td = env.rollout(25, ReacherExpert(), break_when_any_done=False)
    assert td.batch_size == torch.Size([2, 25])
    assert td["next", "done"].sum().item() == 4, "each env truncates at steps 10 and 20"
    assert not torch.equal(td["observation"][0, 0], td["observation"][1, 0]), "workers must get different seeds"
    env.close()


def test_determinism_under_seed():
    env = make_env("dmc:cheetah-run", max_steps=10)
    outs = []
    for _ in range(2):
        env.set_seed(123)
        torch.manual_seed(0)
        outs.append(env.rollout(10, break_when_any_done=False))
    assert torch.equal(outs[0]["next", "observation"], outs[1]["next", "observation"])
    assert torch.equal(outs[0]["state"], outs[1]["state"])
    env.set_seed(124)
    assert not torch.equal(env.reset()["state"], outs[0]["state"][0]), "another seed, another start"


def test_pixels_and_render():
    env = _reacher(from_pixels=True, pixels_size=32, max_steps=3)
    td = env.rollout(3)
    assert td["pixels"].dtype == torch.uint8 and td["pixels"].shape == (3, 3, 32, 32)
    assert td["pixels"].float().std() > 0, "a blank image"
    frame = env.render_frame(48, 64)
    assert frame.shape == (48, 64, 3)


def test_reset_to_state():
    env = make_env("dmc:cheetah-run")  # the suite's own time limit: 1000 steps
    td = env.rollout(1000)
    assert td["next", "truncated"][-1].item(), "the suite's time limit must truncate"
    restored = env.reset_to(td["next", "state"][2])
    assert torch.allclose(restored["observation"], td["next", "observation"][2])
    step = env.step(restored.set("action", td["action"][3]))
    assert torch.allclose(step["next", "state"], td["next", "state"][3]), "stepping on from a restored state"
    with pytest.raises(ValueError, match="18 floats"):
        env.reset_to(torch.zeros(5))


def test_reset_to_restores_reacher_target():
    """reacher keeps its target in the model, so the state carries it and reset_to restores it."""
    env = make_env("dmc:reacher-easy", max_steps=20)
    env.set_seed(0)
    demo = env.rollout(20, ReacherExpert())
    env.set_seed(123)
    env.reset()  # another target
    restored = env.reset_to(demo["state"][5])
    assert torch.equal(restored["object_poses"], demo["object_poses"][5])
    assert torch.allclose(restored["observation"], demo["observation"][5])
