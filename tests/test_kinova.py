"""zoo:kinova-reach: mink IK tracking, obstacles and collisions, rewards, specs, reset_to, the expert."""

import numpy as np
import pytest
import torch
from torchrl.data import Bounded, OneHot
from torchrl.envs.utils import check_env_specs

from robozoo.collectors import collect_demos, evaluate, make_expert
from robozoo.envs import EnvOptionError, make_env
from robozoo.envs.kinova import (
    ARM_CLEARANCE, CLEARANCE, DIRECTIONS, RADIUS_RANGE, REWARD_COLLISION, REWARD_STEP, REWARD_SUCCESS, WRIST_COLUMN,
    KinovaReachEnv,
)
from robozoo.envs.zoo_arm import ZooReachEnv

PLUS_Y = 2  # index of +y in DIRECTIONS


def one_hot(k: int) -> torch.Tensor:
    return torch.nn.functional.one_hot(torch.tensor(k), len(DIRECTIONS))


def with_scene(env, *, target=None, centres=None, radii=None):
    """reset_to the current joints with a new target/obstacles; returns the observation TensorDict."""
    n, s = env.n_obstacles, env.get_state()
    if target is not None:
        s[7:10] = target
    if centres is not None:
        s[10 : 10 + 3 * n] = np.asarray(centres, dtype=np.float64).ravel()
    if radii is not None:
        s[10 + 3 * n :] = radii
    return env.reset_to(s)


def far_obstacles(env):
    n = env.n_obstacles
    return dict(centres=np.tile([2.0, 2.0, 2.0], (n, 1)) + np.arange(n)[:, None], radii=np.full(n, 0.03))


def test_ik_tracks_cartesian_commands_in_free_space():
    """One mink QP solve per step puts the flange within 1.5 mm of the command, orientation held."""
    env = make_env("zoo:kinova-reach", actions="continuous")
    env.set_seed(0)
    env.reset()
    td = with_scene(env, **far_obstacles(env))
    R0 = td["eef_pose"][0, :3, :3].double()
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = torch.from_numpy(rng.uniform(-1, 1, 3).astype(np.float32))
        command = td["observation"][:3].double() + a.double() * env.step_size
        td = env.step(td.set("action", a))["next"]
        assert (td["observation"][:3].double() - command).norm() < 1.5e-3
        assert td["reward"].item() == REWARD_STEP and not td["done"]  # free space: no collision
        cos = ((R0.T @ td["eef_pose"][0, :3, :3].double()).trace() - 1) / 2
        assert cos > np.cos(np.radians(10))
    # a fixed point 2 cm away, commanded step after step: the residual shrinks below 0.5 mm
    goal = td["observation"][:3] + torch.tensor([0.0, 0.012, -0.016])
    for _ in range(3):
        a = (goal - td["observation"][:3]) / env.step_size
        td = env.step(td.set("action", a))["next"]
    assert (td["observation"][:3] - goal).norm() < 5e-4


def test_commands_are_clipped_to_the_workspace():
    from robozoo.envs.kinova import WORKSPACE

    env = make_env("zoo:kinova-reach", n_obstacles=0)
    env.set_seed(0)
    td = env.reset()
    for _ in range(40):  # +z far past the workspace's top (at most 23 steps of 2 cm from the lowest start)
        td = env.step(td.set("action", one_hot(4)))["next"]
    # the IK leaves 0.7-1.5 mm at the top (12 seeds: z = 0.5985-0.5993); 30 steps once stopped 2.03 mm short
    assert td["observation"][2].item() == pytest.approx(WORKSPACE[1][2], abs=3e-3)


@pytest.mark.parametrize("seed", range(4))
def test_obstacles_are_placed_by_the_rule(seed):
    env = make_env("zoo:kinova-reach", n_obstacles=4)
    env.set_seed(seed)
    td = env.reset()
    s = td["state"].numpy()
    start, target = td["observation"][:3].double().numpy(), s[7:10]
    centres, radii = s[10:22].reshape(4, 3), s[22:]
    assert ((RADIUS_RANGE[0] <= radii) & (radii <= RADIUS_RANGE[1])).all()
    for i, (c, r) in enumerate(zip(centres, radii)):
        for point in (start, target):
            h = np.clip(c[2] - point[2], 0, WRIST_COLUMN)
            assert np.linalg.norm(c - point - [0, 0, h]) - r >= CLEARANCE - 1e-9
        for j in range(i):
            assert np.linalg.norm(c - centres[j]) > r + radii[j]
    assert np.sign(start[1]) == -np.sign(target[1])  # opposite sides of the robot
    assert env.arm_clearance() >= ARM_CLEARANCE and not env.in_collision()
    # object_poses and the observation's nearest obstacle agree with the state
    assert torch.allclose(td["object_poses"][1:, :3, 3].double(), torch.from_numpy(centres), atol=1e-6)
    assert torch.allclose(td["object_poses"][0, :3, 3].double(), torch.from_numpy(target), atol=1e-6)
    k = np.argmin(np.linalg.norm(centres - start, axis=1) - radii)
    np.testing.assert_allclose(td["observation"][6:10].numpy(), np.r_[centres[k] - start, radii[k]], atol=1e-6)


def test_obstacles_block_the_straight_path():
    """A greedy policy that ignores the spheres collides in most episodes; the expert does not."""
    from robozoo.collectors.experts.kinova import KinovaReachExpert

    env = make_env("zoo:kinova-reach")
    env.set_seed(3)
    greedy = KinovaReachExpert(env.step_size, True, k_rep=0.0, k_up=0.0)
    eps = evaluate(env, greedy, 10)
    assert eps["success_rate"] <= 0.3


def test_collision_is_detected_and_terminates():
    env = make_env("zoo:kinova-reach", n_obstacles=1)
    env.set_seed(0)
    env.reset()
    eef = env.eef_position
    # a sphere on the wrist, 10 cm above the flange: contact right away
    with_scene(env, centres=[eef + [0, 0, 0.1]], radii=[0.04])
    assert env.in_collision() and env.arm_clearance() < 0
    # a sphere 5 cm beside the bracelet's side (+y): free now, hit by moving +y
    td = with_scene(env, target=eef + [0, -0.3, 0], centres=[eef + [0, 0.14, 0.03]], radii=[0.04])
    assert not env.in_collision() and env.arm_clearance() > 0.02
    for k in range(6):
        td = env.step(td.set("action", one_hot(PLUS_Y)))["next"]
        if td["done"]:
            break
        assert td["reward"].item() == REWARD_STEP
    assert k in (1, 2, 3), k  # the gap was 3-5 cm, the step 2 cm
    assert env.in_collision() and env.arm_clearance() <= 0
    assert td["reward"].item() == REWARD_COLLISION
    assert td["terminated"] and td["done"] and not td["truncated"] and not td["success"]
    names = {env.model.geom(g).name for pair in env.data.contact.geom[: env.data.ncon] for g in pair}
    assert "obstacle_0" in names and names & {"b_collision", "w2_collision", "w1_collision"}


def test_reaching_the_target_rewards_and_terminates():
    env = make_env("zoo:kinova-reach", max_steps=3)
    env.set_seed(0)
    env.reset()
    eef = env.eef_position
    # target 3 cm along +y: one 2 cm step leaves 1 cm < tolerance (2 cm)
    td = with_scene(env, target=eef + [0, 0.03, 0], **far_obstacles(env))
    assert not td["success"]
    nxt = env.step(td.set("action", one_hot(PLUS_Y)))["next"]
    assert nxt["reward"].item() == REWARD_SUCCESS and nxt["success"] and nxt["subtask_signals"]
    assert nxt["terminated"] and nxt["done"] and not nxt["truncated"]
    # away from the target: -1 per step, truncated at max_steps
    td = with_scene(env, target=eef + [0, 0.3, 0], **far_obstacles(env))
    for t in range(3):
        td = env.step(td.set("action", one_hot(PLUS_Y + 1)))["next"]
        assert td["reward"].item() == REWARD_STEP and not td["terminated"]
        assert bool(td["truncated"]) == (t == 2) and bool(td["done"]) == (t == 2)


def test_action_variants_and_specs():
    env = make_env("zoo:kinova-reach")
    assert isinstance(env.action_spec, OneHot) and env.action_spec.shape == (6,)
    assert env.action_spec.dtype == torch.int64
    cont = make_env("zoo:kinova-reach", actions="continuous")
    assert isinstance(cont.action_spec, Bounded) and cont.action_spec.shape == (3,)
    assert cont.action_spec.dtype == torch.float32
    assert (cont.action_spec.space.low == -1).all() and (cont.action_spec.space.high == 1).all()
    for e in (env, cont, make_env("zoo:kinova-reach", n_obstacles=0)):
        check_env_specs(e)
        td = e.rollout(3)
        assert td["observation"].shape == (3, 10) and td["observation"].dtype == torch.float32
        assert td["state"].shape == (3, 10 + 4 * e.n_obstacles) and td["state"].dtype == torch.float64
        assert td["object_poses"].shape == (3, 1 + e.n_obstacles, 4, 4) and td["eef_pose"].shape == (3, 1, 4, 4)
        assert torch.allclose(td["observation"][:, :3], td["eef_pose"][:, 0, :3, 3])
        assert torch.allclose(td["observation"][:, 3:6], td["object_poses"][:, 0, :3, 3])
    assert env.object_names == ("target", "obstacle_0", "obstacle_1", "obstacle_2")
    batched = make_env("zoo:kinova-reach", actions="continuous", num_envs=2)
    assert tuple(batched.batch_size) == (2,) and batched.spec == "zoo:kinova-reach"
    check_env_specs(batched)
    assert batched.options["num_envs"] == 2
    assert batched.dataset_meta()["env_args"]["env_kwargs"]["actions"] == "continuous"


@pytest.mark.parametrize("actions", ["discrete", "continuous"])
def test_reset_to_reproduces_a_state(actions):
    env = make_env("zoo:kinova-reach", actions=actions)
    env.set_seed(1)
    expert = make_expert(env)
    rollout = env.rollout(20, expert)
    k = 5
    td = env.reset_to(rollout["state"][k])
    for t in range(k, rollout.shape[0]):
        assert torch.equal(td["observation"], rollout["observation"][t])
        assert torch.equal(td["state"], rollout["state"][t])
        td = env.step(td.set("action", rollout["action"][t]))["next"]
        assert torch.equal(td["reward"], rollout["next", "reward"][t])
    with pytest.raises(ValueError, match="state of 22 floats"):
        env.reset_to(np.zeros(7))
    bad = rollout["state"][0].clone()
    bad[-1] = 0.1  # larger than the scene's compiled sphere
    with pytest.raises(ValueError, match=r"obstacle radii must be in \[0, 0.06\]"):
        env.reset_to(bad)


@pytest.mark.parametrize("actions", ["discrete", "continuous"])
def test_expert_succeeds(actions):
    env = make_env("zoo:kinova-reach", actions=actions)
    env.set_seed(0)
    result = evaluate(env, make_expert(env), 30)
    assert result["success_rate"] >= 0.9, result


def test_expert_on_batched_env():
    env = make_env("zoo:kinova-reach", num_envs=2, step_size=0.015)
    expert = make_expert(env)
    assert expert.step_size == 0.015 and expert.discrete
    env.set_seed(0)
    assert evaluate(env, expert, 4)["success_rate"] >= 0.75


def test_demos_record_through_hdf5(tmp_path):
    from robozoo.replay.hdf5 import read_demos, write_demos

    env = make_env("zoo:kinova-reach")
    env.set_seed(2)
    demos = collect_demos(env, make_expert(env), 2)
    path = write_demos(tmp_path / "kinova.hdf5", demos, env.dataset_meta())
    back, meta = read_demos(path)
    assert meta["object_names"] == list(env.object_names) and meta["env_args"]["env_name"] == "zoo:kinova-reach"
    for a, b in zip(demos, back):
        assert (a == b).all() and b["action"].dtype == torch.int64
    # a demo's first state restores its first observation
    assert torch.equal(env.reset_to(back[0]["state"][0])["observation"], back[0]["observation"][0])


def test_render_frame():
    env = make_env("zoo:kinova-reach", render_size=64)
    env.reset()
    frame = env.render_frame()
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8 and frame.std() > 0


def test_registry_dispatches_zoo_tasks_and_bad_options_name_the_fix():
    assert isinstance(make_env("zoo:kinova-reach", n_obstacles=0), KinovaReachEnv)
    assert isinstance(make_env("zoo:reach-2dof"), ZooReachEnv)
    assert isinstance(make_env("zoo:kinova-reach", num_envs=None), KinovaReachEnv)
    with pytest.raises(EnvOptionError, match=r"valid zoo tasks are \[.*'zoo:kinova-reach'"):
        make_env("zoo:kinova-rech")
    with pytest.raises(EnvOptionError, match=r"unknown option\(s\) \['noise'\] for 'zoo:kinova-reach'.*'actions'"):
        make_env("zoo:kinova-reach", noise=0.1)
    with pytest.raises(EnvOptionError, match="actions must be 'discrete' or 'continuous', got 'box'"):
        make_env("zoo:kinova-reach", actions="box")
    with pytest.raises(EnvOptionError, match=r"n_obstacles must be an int in \[0, 8\], got 9"):
        make_env("zoo:kinova-reach", n_obstacles=9)
    with pytest.raises(EnvOptionError, match=r"step_size must be in \(0, 0.1\]"):
        make_env("zoo:kinova-reach", step_size=0.0)
    with pytest.raises(EnvOptionError, match=r"tolerance must be in \(0, 0.1\]"):
        make_env("zoo:kinova-reach", tolerance=-1)
    with pytest.raises(EnvOptionError, match="num_envs must be a positive int"):
        make_env("zoo:kinova-reach", num_envs=0)
