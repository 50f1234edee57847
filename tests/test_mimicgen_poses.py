"""MimicGen's pose algebra (collectors/mimicgen/poses.py), by hand and against robosuite's own controller."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from robozoo.collectors.mimicgen.poses import (
    ControllerFrame,
    action_from_target,
    interpolate_poses,
    pose_distance,
    pose_inv,
    target_from_action,
    transform_poses,
)


def _pose(rotvec, pos):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = pos
    return T


def _controller_goal_world(env, arm_index):
    """(p*, R*) of the arm's OSC goal after the last set_goal, in the world frame."""
    robots = [(r, a) for r in env.robosuite_env.robots for a in r.arms]
    robot, arm = robots[arm_index]
    ctrl = robot.composite_controller.part_controllers[arm]
    if ctrl.input_ref_frame == "base":  # goal_pos / goal_ori are kept in the base frame
        R_b, o = np.asarray(ctrl.origin_ori), np.asarray(ctrl.origin_pos)
        return o + R_b @ ctrl.goal_pos, R_b @ ctrl.goal_ori
    return np.asarray(ctrl.goal_pos), np.asarray(ctrl.goal_ori)


@pytest.mark.parametrize("task,options", [("Lift", {}), ("TwoArmLift", {"env_configuration": "opposed"})])
def test_target_from_action_is_the_controllers_goal_and_the_inverse_gives_the_action_back(task, options):
    """robosuite 1.5 reads deltas in each arm's base frame: the opposed TwoArmLift's second arm faces -x."""
    from robozoo.envs import make_env

    env = make_env(f"robosuite:{task}", horizon=20, **options)
    td = env.reset()
    frames = env.controller_frames()
    assert len(frames) == len(env.arm_names)
    if task == "TwoArmLift":  # the second robot is turned 180 degrees about z: not the identity
        assert not np.allclose(frames[1]["base_rotation"], np.eye(3))
    rng = np.random.default_rng(0)
    for _ in range(6):
        action = rng.uniform(-1.3, 1.3, size=env.action_spec.shape)  # some beyond the clip
        eef = td["eef_pose"].double().numpy()
        td = env.step(td.set("action", torch.as_tensor(action, dtype=torch.float32)))
        a32 = td["action"].double().numpy()
        for i, f in enumerate(frames):
            frame = ControllerFrame.from_dict(f)
            delta = a32[f["pose"][0] : f["pose"][1]]
            target = target_from_action(eef[i], delta, frame)
            p_goal, R_goal = _controller_goal_world(env, i)
            np.testing.assert_allclose(target[:3, 3], p_goal, atol=1e-5)
            np.testing.assert_allclose(target[:3, :3], R_goal, atol=1e-5)
            np.testing.assert_allclose(action_from_target(eef[i], target, frame), np.clip(delta, -1, 1), atol=1e-5)
        td = td["next"]


def test_target_from_action_by_hand_with_a_turned_base():
    """Base turned 90 degrees about z: a_pos = (1, 0, 0) moves +s_pos along world y."""
    Rz = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    frame = ControllerFrame(tuple(map(tuple, Rz)), pos_scale=0.05, rot_scale=0.5)
    eef = _pose([0, 0, 0], [0.1, 0.2, 0.3])
    target = target_from_action(eef, np.array([1.0, 0, 0, 0, 0, 1.0]), frame)
    np.testing.assert_allclose(target[:3, 3], [0.1, 0.25, 0.3], atol=1e-12)
    # a_rot = (0, 0, 1) in the base is 0.5 rad about the base z, which is the world z
    np.testing.assert_allclose(target[:3, :3], Rotation.from_euler("z", 0.5).as_matrix(), atol=1e-12)
    with pytest.raises(ValueError, match="rotation matrix"):
        ControllerFrame(((1.0, 0, 0), (0, 2.0, 0), (0, 0, 1.0)))


def test_transform_moves_every_waypoint_by_the_objects_motion():
    """Object moved by a known T (world frame): every waypoint of the segment moves by the same T."""
    rng = np.random.default_rng(1)
    obj_src = _pose(rng.normal(size=3), rng.normal(size=3))
    moved = _pose([0, 0, 0.7], [0.05, -0.1, 0.0])  # rotate 0.7 rad about z, then shift
    obj_now = moved @ obj_src
    poses = np.stack([_pose(rng.normal(size=3), rng.normal(size=3)) for _ in range(7)])
    out = transform_poses(poses, obj_src, obj_now)
    np.testing.assert_allclose(out, moved @ poses, atol=1e-12)
    # and each waypoint keeps its pose relative to the object
    np.testing.assert_allclose(pose_inv(obj_now) @ out, pose_inv(obj_src) @ poses, atol=1e-12)


def test_interpolation_is_linear_in_position_slerp_in_rotation_and_ends_on_the_target():
    a, b = _pose([0, 0, 0], [0, 0, 0]), _pose([0, 0, 1.0], [1.0, 2.0, -1.0])
    w = interpolate_poses(a, b, 4)
    assert w.shape == (4, 4, 4)
    np.testing.assert_allclose(w[:, :3, 3], [[0.25, 0.5, -0.25], [0.5, 1.0, -0.5], [0.75, 1.5, -0.75], [1, 2, -1]])
    np.testing.assert_allclose(Rotation.from_matrix(w[:, :3, :3]).as_rotvec()[:, 2], [0.25, 0.5, 0.75, 1.0])
    assert interpolate_poses(a, b, 0).shape == (0, 4, 4)


def test_pose_distance_adds_weighted_position_and_angle():
    a, b = _pose([0, 0, 0], [0, 0, 0]), _pose([0.3, 0, 0], [0.3, 0.4, 0])
    assert pose_distance(a, b) == pytest.approx(0.5 + 0.3)
    assert pose_distance(a, b, pos_weight=2.0, rot_weight=0.0) == pytest.approx(1.0)
