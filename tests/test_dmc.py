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


# -- natively batched (num_envs=K): K suite envs, one mujoco.rollout call per step ------------------------------


def _unbatched_like(name: str, num_envs: int, seed: int, **options) -> list[DMCEnv]:
    """K unbatched envs seeded as SerialEnv (and the batched env) seed theirs: TorchRL's seed chain."""
    from torchrl._utils import seed_generator

    envs = []
    for _ in range(num_envs):
        env = make_env(f"dmc:{name}", **options)
        env.set_seed(seed)
        seed = seed_generator(seed)
        envs.append(env)
    return envs


def _run_batched_and_unbatched(name: str, steps: int, num_envs: int = 3, seed: int = 5, **options):
    """The same random actions through a batched env and K unbatched ones (auto-reset on)."""
    batched = make_env(f"dmc:{name}", num_envs=num_envs, **options)
    singles = _unbatched_like(name, num_envs, seed, **options)
    assert batched.set_seed(seed) is not None
    td_b, tds = batched.reset(), [env.reset() for env in singles]
    gen = torch.Generator().manual_seed(0)
    low, high = batched.action_spec.space.low, batched.action_spec.space.high
    out_b, out_s = [], []
    for _ in range(steps):
        action = low + (high - low) * torch.rand(low.shape, generator=gen)
        cur, td_b = batched.step_and_maybe_reset(td_b.set("action", action))
        out_b.append(cur)
        row = []
        for i, env in enumerate(singles):
            cur_i, tds[i] = env.step_and_maybe_reset(tds[i].set("action", action[i].clone()))
            row.append(cur_i)
        out_s.append(torch.stack(row))
    return batched, torch.stack(out_b, 1), torch.stack(out_s, 1)


def _max_diff(a, b) -> float:
    worst = 0.0
    for key in a.keys(True, True):
        x, y = a.get(key), b.get(key)
        assert (x.dtype, x.shape) == (y.dtype, y.shape), f"{key}: {x.dtype} {tuple(x.shape)} vs {y.dtype} {tuple(y.shape)}"
        if x.numel():
            worst = max(worst, (x.double() - y.double()).abs().max().item())
    return worst


@pytest.mark.parametrize("name, options", [("reacher-easy", {"max_steps": 6}), ("cheetah-run", {"max_steps": 4})])
def test_batched_bit_equal_to_unbatched(name, options):
    """One MuJoCo step per env step: the rollout's physics, warm start included, is physics.step's, bit for bit."""
    batched, got, want = _run_batched_and_unbatched(name, 14, **options)
    assert isinstance(batched, DMCEnv) and batched.batch_size == torch.Size([3])
    episodes = 3 * (14 // options["max_steps"])
    assert got["next", "done"].sum() == want["next", "done"].sum() == episodes, "auto-reset at max_steps"
    assert sorted(got.keys(True, True), key=str) == sorted(want.keys(True, True), key=str)
    assert _max_diff(got, want) == 0.0, "batched and unbatched steps must be bit-equal"


@pytest.mark.parametrize("name, options", [("reacher-easy", {"max_steps": 5, "frame_skip": 3, "sparse": True}),
                                           ("walker-walk", {"max_steps": 5})])
def test_batched_within_solver_tolerance_of_unbatched(name, options):
    """Several MuJoCo steps per env step (frame_skip, or walker's 10 substeps): the rollout cannot return the
    solver's warm start for the next step, so it is estimated from the last velocity change. Only steps with an
    active constraint move, within the solver's tolerance: measured ~1e-14 (reacher, frame_skip 3) and ~1e-12
    (walker) over these steps; the documented bound is 1e-6. (On contact-rich walker and humanoid the same
    1e-9-level start grows chaotically over hundreds of steps; see the module docstring.)"""
    _, got, want = _run_batched_and_unbatched(name, 12, **options)
    for key in ("done", "terminated", "truncated", "success"):
        assert torch.equal(got["next", key], want["next", key]), key
    assert _max_diff(got, want) < 1e-6


def test_batched_keys_specs_and_metadata_as_serial_env():
    """num_envs=K keeps what the SerialEnv of K DMCEnvs gave: keys, dtypes, shapes, specs, env_args."""
    batched = make_env("dmc:reacher-easy", max_steps=5, num_envs=3)
    serial = SerialEnv(3, lambda: make_env("dmc:reacher-easy", max_steps=5))
    try:
        check_env_specs(batched)
        for spec in ("observation_spec", "action_spec", "reward_spec", "done_spec", "full_state_spec"):
            assert getattr(batched, spec) == getattr(serial, spec), spec
        got, want = batched.rollout(5), serial.rollout(5)
        assert sorted(got.keys(True, True), key=str) == sorted(want.keys(True, True), key=str)
        for key in want.keys(True, True):
            assert (got.get(key).dtype, got.get(key).shape) == (want.get(key).dtype, want.get(key).shape), key
        single = make_env("dmc:reacher-easy", max_steps=5)
        assert batched.env_args() == single.env_args(), "a demo written from a batched env replays on one env"
        assert batched.dataset_meta() == single.dataset_meta()
        assert batched.options == dict(single.options, num_envs=3)
        assert (batched.spec, batched.language, batched.object_names) == (single.spec, single.language, single.object_names)
    finally:
        serial.close()


def test_batched_rollout_seeds_and_expert():
    env = make_env("dmc:reacher-easy", max_steps=10, num_envs=2)
    env.set_seed(0)
    td = env.rollout(25, ReacherExpert(), break_when_any_done=False)
    assert td.batch_size == torch.Size([2, 25])
    assert td["next", "done"].sum().item() == 4, "each env truncates at steps 10 and 20"
    assert not torch.equal(td["observation"][0, 0], td["observation"][1, 0]), "envs must get different seeds"
    assert td["next", "success"].any(), "the expert reaches the target"
    assert torch.equal(td["next", "success"], td["next", "reward"] > 0)


def test_batched_partial_reset_state_and_reset_to():
    env = make_env("dmc:reacher-easy", max_steps=20, num_envs=3)
    env.set_seed(1)
    td = env.rollout(3, break_when_any_done=False)[:, -1]["next"].exclude("reward")
    before = td["state"].clone()
    mask = torch.tensor([[True], [False], [True]])
    after = env.reset(td.clone().set("_reset", mask))
    assert torch.equal(after["state"][1], before[1]), "an env not in the mask keeps its state"
    assert not torch.equal(after["state"][0], before[0]) and not after["done"].any()
    one = env.reset_to(before[1])  # [S]: every env
    assert one.batch_size == torch.Size([3]) and torch.equal(one["state"], before[1].expand(3, -1))
    each = env.reset_to(before)  # [K, S]: one per env
    assert torch.equal(each["state"], before) and torch.equal(each["object_poses"], td["object_poses"])
    assert torch.allclose(each["observation"], td["observation"])
    with pytest.raises(ValueError, match="7 floats"):
        env.reset_to(torch.zeros(2, 7))


def test_batched_pixels_match_unbatched():
    batched = make_env("dmc:reacher-easy", from_pixels=True, pixels_size=24, max_steps=3, num_envs=2)
    singles = _unbatched_like("reacher-easy", 2, 3, from_pixels=True, pixels_size=24, max_steps=3)
    batched.set_seed(3)
    got = batched.reset()["pixels"]
    assert got.dtype == torch.uint8 and got.shape == (2, 3, 24, 24)
    assert torch.equal(got, torch.stack([env.reset()["pixels"] for env in singles]))
    assert batched.render_frame(16, 20, index=1).shape == (16, 20, 3)


def test_batched_steps_past_the_end_like_the_suite():
    """Stepping on after an episode's end without a reset: the suite resets itself, batched as unbatched."""
    from torchrl.envs.utils import step_mdp

    batched = make_env("dmc:reacher-easy", frame_skip=100, num_envs=2)  # the suite's 1000 steps: 10 env steps
    singles = _unbatched_like("reacher-easy", 2, 2, frame_skip=100)
    batched.set_seed(2)
    td_b, tds = batched.reset(), [env.reset() for env in singles]
    for t in range(23):
        action = torch.full((2, 2), 0.5 if t % 3 else -0.5)
        td_b = batched.step(td_b.set("action", action))
        tds = [env.step(td.set("action", action[i])) for i, (env, td) in enumerate(zip(singles, tds))]
        want = torch.stack(tds)
        assert torch.equal(td_b["next", "done"], want["next", "done"]), t
        assert _max_diff(td_b["next"], want["next"]) < 1e-6, t
        td_b, tds = step_mdp(td_b), [step_mdp(td) for td in tds]
    assert batched.num_envs == 2
