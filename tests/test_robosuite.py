"""Tests of the ``robosuite:`` env family (robozoo.envs.robosuite_env) and the Lift expert.

robosuite envs take about a second to build (several for the first, which compiles with
numba), so the envs are module-scoped fixtures shared by the tests.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
import torch
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from robozoo.collectors.experts.lift import LiftExpert
from robozoo.envs import EnvOptionError, make_env
from robozoo.envs.robosuite_env import RobosuiteEnv

HORIZON = 60  # the expert lifts the cube in about 35 steps


@pytest.fixture(scope="module")
def lift() -> RobosuiteEnv:
    return make_env("robosuite:Lift", horizon=HORIZON, seed=0)


@pytest.fixture(scope="module")
def two_arm_lift() -> RobosuiteEnv:
    return make_env("robosuite:TwoArmLift", robots=["Panda", "Panda"], horizon=5)


def test_check_env_specs(lift):
    check_env_specs(lift)
    assert isinstance(lift, RobosuiteEnv), f"make_env must return the bare RobosuiteEnv, got {type(lift).__name__}"
    assert lift.spec == "robosuite:Lift" and lift.language == "lift the cube", (lift.spec, lift.language)
    rebuilt = lift.env_args()
    assert rebuilt["env_name"] == "robosuite:Lift" and rebuilt["env_kwargs"]["horizon"] == HORIZON, rebuilt


def test_keys_dtypes_shapes(lift):
    td = lift.rollout(HORIZON + 5)  # random actions until the horizon
    # state = [time, qpos (Panda 9 + cube free joint 7), qvel (9 + 6)]
    T, D, S = HORIZON, lift.observation_layout[-1][1].stop, 1 + (9 + 7) + (9 + 6)
    assert td.batch_size == torch.Size([T]), f"horizon={HORIZON} should give {HORIZON} steps, got {td.batch_size}"
    expected = {
        "observation": (torch.float32, (T, D)),
        "eef_pose": (torch.float32, (T, 1, 4, 4)),
        "object_poses": (torch.float32, (T, 1, 4, 4)),
        "gripper": (torch.float32, (T, 1, 2)),
        "subtask_signals": (torch.bool, (T, 1)),
        "state": (torch.float64, (T, S)),
        "success": (torch.bool, (T, 1)),
        "action": (torch.float32, (T, 7)),
        ("next", "reward"): (torch.float32, (T, 1)),
        ("next", "done"): (torch.bool, (T, 1)),
        ("next", "terminated"): (torch.bool, (T, 1)),
        ("next", "truncated"): (torch.bool, (T, 1)),
        ("next", "success"): (torch.bool, (T, 1)),
    }
    for key, (dtype, shape) in expected.items():
        got = td.get(key)
        assert got.dtype == dtype and tuple(got.shape) == shape, (
            f"{key}: expected {dtype} {shape}, got {got.dtype} {tuple(got.shape)}"
        )
    names = [n for n, _ in lift.observation_layout]
    assert D == 60 and names[-3:] == ["cube_pos", "cube_quat", "gripper_to_cube_pos"], lift.observation_layout
    assert lift.arm_names == ("robot0_right",) and lift.object_names == ("cube",) and lift.subtask_names == ("grasp",)
    # the poses are rigid transforms, and agree with robosuite's own observables
    for key in ("eef_pose", "object_poses"):
        rot = td[key][..., :3, :3]
        eye = torch.eye(3).expand_as(rot)
        assert torch.allclose(rot @ rot.transpose(-1, -2), eye, atol=1e-5), f"{key} rotation is not orthonormal"
        assert torch.equal(td[key][..., 3, :], torch.tensor([0.0, 0.0, 0.0, 1.0]).expand_as(td[key][..., 3, :])), key
    layout = dict(lift.observation_layout)
    # robosuite's own eef_pos observable is read one physics substep (2 ms) behind the state; eef_pose
    # is brought up to it (the pose the controller plans the next step from): equal at reset, ~1 mm apart after
    eef, observed = td["eef_pose"][:, 0, :3, 3], td["observation"][:, layout["robot0_eef_pos"]]
    assert torch.allclose(eef[0], observed[0], atol=1e-6) and torch.allclose(eef, observed, atol=3e-3)
    cube, observed = td["object_poses"][:, 0, :3, 3], td["observation"][:, layout["cube_pos"]]  # the same lag
    assert torch.allclose(cube[0], observed[0], atol=1e-6) and torch.allclose(cube, observed, atol=3e-3)
    assert torch.allclose(td["gripper"][:, 0], td["observation"][:, layout["robot0_gripper_qpos"]], atol=1e-6)
    # robosuite tasks never terminate; truncation at the horizon only
    assert not td["next", "terminated"].any(), "Lift must not terminate"
    assert td["next", "truncated"][:, 0].tolist() == [False] * (T - 1) + [True], "truncated only at the horizon"
    assert torch.equal(td["next", "done"], td["next", "truncated"]), "done must equal terminated | truncated"
    # the root state of step t+1 is the next state of step t
    assert torch.equal(td["state"][1:], td["next", "state"][:-1]), "state must chain through the rollout"


def test_seed_makes_resets_reproducible(lift):
    lift.set_seed(7)
    first = lift.reset()["state"]
    lift.set_seed(7)
    again = lift.reset()["state"]
    lift.set_seed(8)
    other = lift.reset()["state"]
    assert torch.equal(first, again), "the same seed must give the same initial state"
    assert not torch.equal(first, other), "another seed must give another initial state"


def test_expert_solves_lift_and_grasp_comes_first(lift):
    expert = LiftExpert()
    for seed in (0, 1):
        lift.set_seed(seed)
        td = lift.rollout(HORIZON, expert)
        success, grasp = td["next", "success"][:, 0], td["next", "subtask_signals"][:, 0]
        assert success.any(), f"seed {seed}: the expert did not lift the cube in {HORIZON} steps"
        first_success = int(success.float().argmax())
        assert grasp[: first_success + 1].any(), f"seed {seed}: success at step {first_success} before any grasp"
        assert td["next", "reward"][first_success].item() == 1.0, "sparse reward must be 1 on success"


def test_nan_and_misshaped_actions_are_refused_before_stepping(lift):
    td = lift.reset()
    before = lift.robosuite_env.sim.get_state().flatten().copy()
    for action, message in ((torch.full((7,), float("nan")), "non-finite entries"),
                            (torch.zeros(1, 7), r"the action has shape \(1, 7\), expected \(7,\)")):
        td["action"] = action
        with pytest.raises(ValueError, match=message):
            lift.step(td)
    np.testing.assert_array_equal(lift.robosuite_env.sim.get_state().flatten(), before)  # nothing stepped


def test_reset_to_restores_the_recorded_step(lift):
    lift.set_seed(3)
    td = lift.rollout(30, LiftExpert())
    k = 25  # cube grasped
    restored = lift.reset_to(td["state"][k])
    assert torch.equal(restored["state"], td["state"][k]), "reset_to must restore the flat state exactly"
    for key in ("object_poses", "gripper", "subtask_signals", "success"):
        assert torch.equal(restored[key], td[key][k]), f"{key} differs after reset_to"
    # robosuite's lite physics reads sites before the last half-step's integration: ~1e-4 m
    assert torch.allclose(restored["eef_pose"], td["eef_pose"][k], atol=1e-3), "eef_pose differs after reset_to"
    with pytest.raises(ValueError, match="reset_to got a state of 3 entries"):
        lift.reset_to(np.zeros(3))


def test_serial_env():
    env = SerialEnv(2, lambda: make_env("robosuite:Lift", horizon=4))
    try:
        td = env.rollout(6)
        assert td.batch_size == torch.Size([2, 4]), f"expected [2, 4] steps, got {td.batch_size}"
        assert td["next", "truncated"][:, -1].all(), "both envs must truncate at the horizon"
    finally:
        env.close()


def test_two_arm_task_exposes_both_arms(two_arm_lift):
    env = two_arm_lift
    check_env_specs(env)
    td = env.rollout(3)
    assert env.arm_names == ("robot0_right", "robot1_right"), env.arm_names
    assert tuple(td["eef_pose"].shape) == (3, 2, 4, 4) and tuple(td["gripper"].shape) == (3, 2, 2), (
        td["eef_pose"].shape,
        td["gripper"].shape,
    )
    assert env.action_spec.shape == torch.Size([14]), env.action_spec.shape
    assert env.subtask_names == ("arm0_grasp_handle0", "arm1_grasp_handle1") and env.object_names == ("pot",)
    distance = (td["eef_pose"][0, 0, :3, 3] - td["eef_pose"][0, 1, :3, 3]).norm()
    assert distance > 0.1, f"the two grippers should be apart (about 0.2 m at reset), got {distance:.3f} m"


@pytest.mark.parametrize(
    "spec, options, message",
    [
        ("robosuite:Lfit", {}, r"unknown robosuite env 'Lfit': expected one of \[.*'Lift'.*'TwoArmTransport'"),
        ("robosuite:Lift", {"robots": "Pandaa"}, r"unknown robosuite robot\(s\) \['Pandaa'\].*'Panda'.*'Sawyer'"),
        ("robosuite:Lift", {"controller": "OSC"}, r"unknown arm controller 'OSC': expected one of \[.*'OSC_POSE'"),
        ("robosuite:Lift", {"controller": "JOINT_VELOCITY"}, r"does not build in robosuite .*one of \[.*'OSC_POSE'"),
        ("robosuite:TwoArmLift", {"robots": "Panda"}, r"two-arm task: got the single one-arm robot \['Panda'\]"),
        ("robosuite:Lift", {"robots": ["Panda", "Panda"]}, r"one-robot task: got 2 robots"),
        ("robosuite:TwoArmLift", {"env_configuration": "sideways"}, r"must be 'opposed', 'parallel' or None"),
        ("robosuite:Lift", {"horizon": 0}, r"horizon must be a positive integer, got 0"),
        ("robosuite:Lift", {"fps": 10}, r"unknown option\(s\) \['fps'\].*'controller'"),
        ("robosuite:Lift", {"init_qpos": [[0.0] * 7, None]}, r"init_qpos gives 2 configuration\(s\) for 1 robot"),
        ("robosuite:Lift", {"init_qpos": [[0.0] * 6]}, r"init_qpos for Panda must be 7 finite joint angles"),
        ("robosuite:Lift", {"base_offset": [[0.1, 0.0]]}, r"base_offset for Panda must be 3 finite numbers"),
        ("robosuite:Lift", {"base_offset": [[0.1, 0, 0]], "hard_reset": True}, r"hard_reset=True rebuilds"),
        ("robosuite:Lift", {"object_rotation": [1.0, 0.0]}, r"object_rotation must be \(low, high\).*low <= high"),
    ],
)
def test_error_messages(spec, options, message):
    with pytest.raises(EnvOptionError, match=message):
        make_env(spec, **options)


def test_start_pose_base_offset_and_object_rotation_take_effect_at_every_reset():
    q = [0.0, 0.3, 0.0, -2.2, 0.0, 2.5, 0.785]
    env = make_env("robosuite:Lift", init_qpos=[q], base_offset=[[0.05, 0.0, 0.0]], object_rotation=[0.3, 0.3], seed=0)
    rs = env.robosuite_env
    base = rs.sim.data.body_xpos[rs.sim.model.body_name2id(rs.robots[0].robot_model.root_body)].copy()
    plain = make_env("robosuite:Lift", seed=0).robosuite_env
    base0 = plain.sim.data.body_xpos[plain.sim.model.body_name2id(plain.robots[0].robot_model.root_body)]
    np.testing.assert_allclose(base - base0, [0.05, 0.0, 0.0], atol=1e-9)
    for _ in range(2):
        td = env.reset()
        joints = rs.sim.data.qpos[rs.robots[0]._ref_joint_pos_indexes]
        assert np.abs(joints - q).max() < 0.05  # robosuite's initialization noise is 0.02 rad
        R = td["object_poses"][0, :3, :3].double().numpy()
        assert abs(np.arctan2(R[1, 0], R[0, 0]) - 0.3) < 1e-4  # the cube's yaw: the whole range is 0.3
    assert env.env_args()["env_kwargs"]["init_qpos"] == [q]  # kept for the dataset's env_args


def test_mink_ik_drives_humanoid_arms_with_osc_pose_deltas():
    """GR1's arms by robozoo's mink IK: zero holds still, a servo on action_from_target converges, per-arm frames."""
    from robozoo.collectors.mimicgen.poses import ControllerFrame, action_from_target

    env = make_env("robosuite:TwoArmLift", robots="GR1ArmsOnly", controller="MINK_IK", horizon=40)
    assert env.arm_names == ("robot0_right", "robot0_left") and env.action_spec.shape == torch.Size([24])
    frames = env.controller_frames()
    assert [f["pose"] for f in frames] == [[0, 6], [6, 12]] and [f["gripper"] for f in frames] == [[12, 18], [18, 24]]
    check_env_specs(env)
    td = env.reset()
    start = td["eef_pose"].double().numpy()
    for _ in range(10):
        td["action"] = torch.zeros(24)
        td = env.step(td)["next"]
    assert np.abs(td["eef_pose"].double().numpy()[:, :3, 3] - start[:, :3, 3]).max() < 1e-3  # holds within 1 mm
    goal = start.copy()
    goal[0, :3, 3] += [0.05, 0.03, -0.08]  # the right hand 10 cm away, the left one stays
    cf = [ControllerFrame.from_dict(f) for f in frames]
    for _ in range(25):
        eef = td["eef_pose"].double().numpy()
        a = np.zeros(24)
        for k in range(2):
            a[6 * k:6 * k + 6] = np.clip(action_from_target(eef[k], goal[k], cf[k]), -1, 1)
        td["action"] = torch.as_tensor(a, dtype=torch.float32)
        td = env.step(td)["next"]
    err = np.linalg.norm(td["eef_pose"].double().numpy()[:, :3, 3] - goal[:, :3, 3], axis=-1)
    assert (err < 5e-3).all(), f"grip sites {err * 1000} mm from their goals"


def test_camera_pixels():
    env = make_env("robosuite:Lift", camera_obs=True, camera_size=32, horizon=3)
    td = env.rollout(3)
    assert td["pixels"].dtype == torch.uint8 and tuple(td["pixels"].shape) == (3, 3, 32, 32), td["pixels"].shape
    assert td["pixels"].float().std() > 5, "pixels look blank: is offscreen (EGL) rendering working?"
    frame = env.render_frame(height=32, width=32)
    assert np.array_equal(frame, td["next", "pixels"][-1].permute(1, 2, 0).numpy()), "render_frame and pixels disagree"
    # upright: agentview looks over the (bright) table from the front, the floor and robot are at the top
    assert frame[-8:].mean() > frame[:8].mean(), "the image looks upside-down"
    with pytest.raises(EnvOptionError, match=r"unknown camera\(s\) \['nocam'\].*'agentview'"):
        make_env("robosuite:Lift", camera_obs=True, camera_names="nocam")
