"""zoo:reach-<N>dof: kinematics against MuJoCo, IK, the task definition, batching, errors."""

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from robozoo.collectors import Episode, evaluate, make_expert, random_policy
from robozoo.envs import EnvOptionError, make_env
from robozoo.envs.zoo_arm import ARMS

NAMES = list(ARMS)


@pytest.mark.parametrize("name", NAMES)
def test_fk_matches_mujoco_site(name):
    env = make_env(f"zoo:{name}")
    arm, d = env.arm, mujoco.MjData(env.model)
    rng = np.random.default_rng(0)
    for q in rng.uniform(arm.low, arm.high, size=(25, arm.dof)):
        d.qpos[:] = q
        mujoco.mj_kinematics(env.model, d)
        T = arm.fk(q)
        np.testing.assert_allclose(T[:3, 3], d.site_xpos[0], atol=1e-12)
        np.testing.assert_allclose(T[:3, :3], d.site_xmat[0].reshape(3, 3), atol=1e-12)


def test_documented_link_lengths():
    """The table in the module docstring: 2-DoF outstretched reach is 0.25 m, 4-DoF 0.35 m above the base."""
    assert np.allclose(ARMS["reach-2dof"].fk(np.zeros(2))[:3, 3], [0, 0.25, 0])
    assert np.allclose(ARMS["reach-4dof"].fk(np.zeros(4))[:3, 3], [0, 0.35, 0.07])


@pytest.mark.parametrize("name", NAMES)
def test_ik_reaches_reachable_targets(name):
    arm = ARMS[name]
    rng = np.random.default_rng(1)
    q0 = rng.uniform(arm.low, arm.high, size=(300, arm.dof))
    target = arm.fk(rng.uniform(arm.low, arm.high, size=(300, arm.dof)))[:, :3, 3]
    q = arm.ik(target, q0)
    err = np.linalg.norm(arm.fk(q)[:, :3, 3] - target, axis=-1)
    assert ((q >= arm.low - 1e-9) & (q <= arm.high + 1e-9)).all()
    # 2/3-DoF: closed form, exact. 4-DoF: the 4-degree sweep of the last link's angle leaves
    # sub-millimetre errors on the few targets whose valid window is narrower than a step.
    assert np.quantile(err, 0.95) < 1e-9 and err.max() < (1e-3 if arm.dof == 4 else 1e-9)


@pytest.mark.parametrize("num_envs", [None, 5])
def test_specs_and_keys(num_envs):
    env = make_env("zoo:reach-3dof", num_envs=num_envs)
    check_env_specs(env)
    td = env.rollout(4, break_when_any_done=False)
    B = () if num_envs is None else (num_envs,)
    assert td["observation"].shape == (*B, 4, 3 + 6) and td["observation"].dtype == torch.float32
    assert td["eef_pose"].shape == (*B, 4, 1, 4, 4) and td["object_poses"].shape == (*B, 4, 1, 4, 4)
    assert td["next", "success"].dtype == torch.bool and td["next", "done"].shape == (*B, 4, 1)
    # observation = [q, eef, target] and eef_pose/object_poses agree with it
    obs = td["next", "observation"]
    assert torch.allclose(obs[..., 3:6], td["next", "eef_pose"][..., 0, :3, 3], atol=1e-6)
    assert torch.allclose(obs[..., 6:9], td["next", "object_poses"][..., 0, :3, 3], atol=1e-6)


def test_success_reward_and_termination():
    env = make_env("zoo:reach-2dof", num_envs=16, sparse=True)
    env.set_seed(0)
    td = env.rollout(50, make_expert(env), break_when_any_done=False)
    nxt = td["next"]
    dist = (nxt["observation"][..., 2:5] - nxt["observation"][..., 5:8]).norm(dim=-1, keepdim=True)
    assert torch.equal(nxt["success"], dist < env.tolerance)
    assert torch.equal(nxt["reward"], nxt["success"].float())  # sparse reward = 1[success]
    assert torch.equal(nxt["terminated"], nxt["success"])  # terminate_on_success
    assert torch.equal(nxt["done"], nxt["terminated"] | nxt["truncated"])


def test_actuation_noise_is_bounded_fraction_of_step():
    """Executed joint steps stay within (1 +- noise) of the commanded step."""
    for noise in (0.0, 0.2):
        env = make_env("zoo:reach-2dof", num_envs=256, noise=noise, max_delta=0.05)
        env.set_seed(0)
        td = env.reset()
        q = env.arm.low + 0.5 * (env.arm.high - env.arm.low)  # mid-range: no clipping
        td = env.reset_to(np.concatenate([[0.0], q, [0.0, 0.0], [0.1, 0.1, 0.1]]))
        td["action"] = torch.ones(256, 2)
        moved = env.step(td)["next", "observation"][:, :2].numpy() - q
        ratio = moved / 0.05  # [arms, joints]
        spread = (ratio.max(0) - ratio.min(0)) / ratio.mean(0)  # per joint, across arms
        if noise == 0:
            assert (spread < 1e-9).all()
        else:  # servo tracking scales each joint's step by a constant; the noise spreads it by up to 40 %
            assert ((0.3 < spread) & (spread < 0.41)).all(), spread


def test_partial_reset_only_resets_done_arms():
    env = make_env("zoo:reach-2dof", num_envs=4)
    env.set_seed(0)
    td = env.reset()
    before = td["observation"].clone()
    mask = torch.tensor([[True], [False], [True], [False]])
    after = env.reset(td.set("_reset", mask))["observation"]
    assert torch.equal(after[1], before[1]) and torch.equal(after[3], before[3])
    assert not torch.equal(after[0], before[0])


def test_seed_determinism():
    runs = []
    for _ in range(2):
        env = make_env("zoo:reach-4dof", num_envs=3, noise=0.1)
        env.set_seed(7)
        runs.append(env.rollout(10, make_expert(env), break_when_any_done=False))
    assert torch.equal(runs[0]["next", "observation"], runs[1]["next", "observation"])


def test_expert_beats_random():
    env = make_env("zoo:reach-2dof", num_envs=16)
    env.set_seed(0)
    expert = evaluate(env, make_expert(env), 32)
    rand = evaluate(env, random_policy(env), 32)
    assert expert["success_rate"] == 1.0 and rand["success_rate"] < 0.5


def test_torchrl_batched_envs():
    env = SerialEnv(2, lambda: make_env("zoo:reach-2dof"))
    # break_when_any_done=False: with 6 random arms one may reach its target within 5 steps
    assert env.rollout(5, break_when_any_done=False).shape == (2, 5)
    penv = ParallelEnv(2, lambda: make_env("zoo:reach-2dof", num_envs=3))
    try:
        assert penv.rollout(5, break_when_any_done=False).shape == (2, 3, 5)
    finally:
        penv.close()


def test_collector():
    from torchrl.collectors import Collector

    collector = Collector(lambda: make_env("zoo:reach-2dof", num_envs=8), None, frames_per_batch=64, total_frames=128)
    sizes = [batch.numel() for batch in collector]
    collector.shutdown()
    assert sum(sizes) == 128


def test_bad_options_name_valid_choices():
    with pytest.raises(EnvOptionError, match=r"valid zoo tasks are \['zoo:reach-2dof'"):
        make_env("zoo:reach-7dof")
    with pytest.raises(EnvOptionError, match=r"noise must be in \[0, 0.2\]"):
        make_env("zoo:reach-2dof", noise=0.5)
    with pytest.raises(EnvOptionError, match=r"unknown option\(s\) \['nois'\].*'noise'"):
        make_env("zoo:reach-2dof", nois=0.1)
    with pytest.raises(EnvOptionError, match=r"family one of \['dmc', 'real', 'robosuite', 'twin', 'zoo'\]"):
        make_env("gym:reach")
    with pytest.raises(EnvOptionError, match="num_envs must be a positive int"):
        make_env("zoo:reach-2dof", num_envs=0)
    if not torch.cuda.is_available():
        with pytest.raises(EnvOptionError, match="no CUDA device; use device='cpu'"):
            make_env("zoo:reach-2dof", device="cuda")
    with pytest.raises(EnvOptionError, match="not a torch device"):
        make_env("dmc:reacher-easy", device="gpu0")


def test_place_2d_matches_the_thesis_placing_study():
    """zoo:place-2d: fixed target (500, 500) mm, carriage steps of at most 30 mm per axis, the arms' obs layout."""
    import numpy as np

    from robozoo.collectors import evaluate, make_expert
    from robozoo.envs import make_env
    from robozoo.envs.zoo_arm import ARMS, GantryKinematics

    env = make_env("zoo:place-2d", num_envs=8)
    env.set_seed(0)
    td = env.reset()
    obs = td["observation"]
    assert obs.shape == (8, 8) and isinstance(env.arm, GantryKinematics) and env.max_delta == 0.03
    torch.testing.assert_close(obs[:, 5:7], torch.full((8, 2), 0.5))  # the fixed target
    torch.testing.assert_close(obs[:, 2:4], obs[:, :2])  # the object rides on the carriage
    td["action"] = torch.ones(8, 2) * torch.tensor([1.0, -1.0])
    nxt = env.step(td)["next"]["observation"]
    moved = (nxt[:, :2] - obs[:, :2]).abs()
    free = ((obs[:, :2] > 0.05) & (obs[:, :2] < 0.95)).all(-1)  # away from the travel limits
    assert ((moved[free] > 0.02) & (moved[free] <= 0.0301)).all(), moved  # servo lag: 80-100 % of 30 mm
    assert np.allclose(ARMS["place-2d"].ik(np.array([0.3, 0.7, 0.02]), np.zeros(2)), [0.3, 0.7])
    env.set_seed(1)
    assert evaluate(env, make_expert(env), 40)["success_rate"] == 1.0


def test_fast_kinematics_are_bit_equal_to_fk():
    """The env's per-step FK (_fk_rows for a batch, _fk_one for one arm) gives fk's bits, signed zeros included."""
    from robozoo.envs.zoo_arm import _max, _min

    rng = np.random.default_rng(3)
    for name, arm in ARMS.items():
        q = rng.uniform(arm.low - 1.0, arm.high + 1.0, size=(4000, arm.dof))
        q[:10], q[10:20] = 0.0, -0.0
        bits = lambda x: np.asarray(x, dtype=np.float64).view(np.int64)  # noqa: E731
        ref = arm.fk(q)
        assert np.array_equal(bits(arm._fk_rows(q)), bits(ref)), name
        assert np.array_equal(bits([arm._fk_one(row) for row in q.tolist()]), bits(ref.reshape(-1, 16))), name
    values = [-1.5, -1.0, -0.0, 0.0, 0.3, 1.0, 2.0, float("nan"), float("inf")]
    for x in values:
        for y in values[:-2]:
            for ours, theirs in ((_max, np.maximum), (_min, np.minimum)):
                assert bits([ours(x, y)]) == bits([theirs(np.float64(x), np.float64(y))]), (ours.__name__, x, y)


@pytest.mark.parametrize("name, options", [("reach-2dof", {}), ("reach-4dof", {"sparse": True}), ("place-2d", {})])
def test_batch_of_one_matches_batched_rollout(name, options):
    """One arm steps with mj_step and Python floats; a batch with one rollout call: the same bits."""
    one, unbatched, many = (make_env(f"zoo:{name}", num_envs=n, max_steps=8, **options) for n in (1, None, 3))
    many.set_seed(0)
    start = many.reset()["state"][0]
    tds = [env.reset_to(start) for env in (one, unbatched, many)]
    gen = torch.Generator().manual_seed(1)
    envs = (one, unbatched, many)
    for t in range(12):
        action = torch.rand(one.arm.dof, generator=gen) * 2.4 - 1.2  # beyond [-1, 1]: clipped
        tds = [env.step(td.set("action", action.expand(*env.batch_size, -1).clone())) for env, td in zip(envs, tds)]
        outs = [td["next"] for td in tds]
        for key in outs[0].keys():
            a, b, c = outs[0][key][0], outs[1][key], outs[2][key][0]
            assert a.dtype == b.dtype == c.dtype and a.shape == b.shape == c.shape, key
            if a.is_floating_point():  # the same bits, signed zeros included
                a, b, c = (x.view(torch.int32 if x.dtype == torch.float32 else torch.int64) for x in (a, b, c))
            assert torch.equal(a, c) and torch.equal(b, c), (t, key)
        tds = [step_mdp(td) for td in tds]
