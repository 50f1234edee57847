"""TwoArmTransport: the scripted expert's phases on hand-made scenes (no simulator), and the task spec.

The scene is the env's layout (two opposed Pandas at y = -/+0.81, tables at y = -/+0.45); the
expert's targets are read back from its actions through the same controller frames.
"""

import os

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from robozoo.collectors.experts.transport import (LID, PAYLOAD, START_BIN, TARGET_BIN, TRASH, TRASH_BIN,
                                                  TwoArmTransportExpert)
from robozoo.collectors.mimicgen import MULTI_ARM_TASKS
from robozoo.collectors.mimicgen.poses import ControllerFrame, target_from_action

# the env's controller frames (robosuite 1.5.2, opposed: bases turned by +-90 degrees)
FRAMES = [{"pose": [0, 6], "gripper": [6, 7], "base_rotation": [[0, -1, 0], [1, 0, 0], [0, 0, 1]], "pos_scale": 0.05,
           "rot_scale": 0.5},
          {"pose": [7, 13], "gripper": [13, 14], "base_rotation": [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], "pos_scale": 0.05,
           "rot_scale": 0.5}]
DOWN = np.diag([1.0, -1.0, -1.0])


def _pose(p, R=DOWN):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _scene(eef0=(0.0, -0.35, 1.01), eef1=(0.0, 0.35, 1.0), lid=(0.2, -0.45, 0.971), hammer=(0.2, -0.45, 0.826),
           trash=(-0.2, 0.45, 0.831), signals=(), opening0=0.08):
    hammer_R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # lying, its z axis (the handle, towards the head) along -y
    objects = [_pose(hammer, hammer_R), _pose(trash, np.eye(3)), _pose((0.2, -0.45, 0.806), np.eye(3)),
               _pose((-0.2, 0.45, 0.806), np.eye(3)), _pose((0.2, 0.45, 0.806), np.eye(3)), _pose(lid, np.eye(3))]
    sig = np.zeros(8, dtype=bool)
    sig[list(signals)] = True
    return TensorDict({"eef_pose": torch.tensor(np.stack([_pose(eef0), _pose(eef1)]), dtype=torch.float32),
                       "object_poses": torch.tensor(np.stack(objects), dtype=torch.float32),
                       "subtask_signals": torch.tensor(sig),
                       "gripper": torch.tensor([[opening0 / 2, -opening0 / 2], [0.04, -0.04]])}, [])


def _targets(td):
    """Each arm's commanded target position and gripper command, read back from the expert's action."""
    out = TwoArmTransportExpert(FRAMES)(td)
    a = out["action"].double().numpy()
    eef = td["eef_pose"].double().numpy()
    res = []
    for k, f in enumerate(FRAMES):
        frame = ControllerFrame.from_dict(f)
        res.append((target_from_action(eef[k], a[f["pose"][0]:f["pose"][1]], frame)[:3, 3], a[f["gripper"][0]]))
    return res


def test_the_object_order_matches_the_env():
    assert (PAYLOAD, TRASH, START_BIN, TARGET_BIN, TRASH_BIN, LID) == tuple(range(6))


def test_each_arm_starts_on_its_own_object_with_open_fingers():
    (p0, g0), (p1, g1) = _targets(_scene())
    assert g0 == -1.0 and g1 == -1.0
    assert p0[0] > 0.0 and p0[1] < -0.35  # arm 0 heads for the lid on the start bin (+x, towards its table)
    assert p1[0] < 0.0 and p1[1] > 0.35  # arm 1 for the trash in the target bin (-x)


def test_a_held_object_inside_a_bin_goes_straight_up_before_any_sideways_move():
    # arm 1 holds the trash low in the target bin: its step is vertical, not towards the trash bin
    td = _scene(eef1=(-0.2, 0.45, 0.831), signals=[2])
    (_, _), (p1, g1) = _targets(td)
    assert g1 == 1.0
    assert abs(p1[0] + 0.2) < 1e-3 and abs(p1[1] - 0.45) < 1e-3 and p1[2] > 0.831 + 0.01


def test_arm_1_waits_at_the_ready_point_until_arm_0_holds_the_hammer_at_the_hand_over():
    expert = TwoArmTransportExpert(FRAMES)
    trash_in = dict(trash=(0.2, 0.45, 0.831), signals=[3])
    # arm 0 still in its bin: arm 1 goes to (and stays at) the ready point, fingers open
    (_, _), (p1, g1) = _targets(_scene(eef1=tuple(expert.ready), **trash_in))
    np.testing.assert_allclose(p1, expert.ready, atol=2e-3)
    assert g1 == -1.0
    # arm 0 holds the hammer at the hand-over point, its free end towards arm 1: arm 1 moves in
    h = expert.handover
    td = _scene(eef0=tuple(h), eef1=tuple(expert.ready), hammer=(h[0], h[1] + 0.045, h[2]),
                trash=(0.2, 0.45, 0.831), signals=[1, 3])
    (_, _), (p1, _) = _targets(td)
    assert np.linalg.norm(p1 - expert.ready) > 0.01 and p1[1] < expert.ready[1]


def test_arm_0_lets_go_and_keeps_still_until_its_fingers_are_open():
    h = TwoArmTransportExpert(FRAMES).handover
    closed = _scene(eef0=tuple(h), hammer=(h[0], h[1] + 0.045, h[2]), signals=[1, 3, 4], opening0=0.02)
    (p0, g0), _ = _targets(closed)
    assert g0 == -1.0 and np.linalg.norm(p0 - h) < 1e-3
    opened = _scene(eef0=tuple(h), hammer=(h[0], h[1] + 0.045, h[2]), signals=[3, 4], opening0=0.08)
    (p0, _), _ = _targets(opened)
    assert p0[2] > h[2] + 0.01 and abs(p0[1] - h[1]) < 1e-3  # straight up off the handle first


def test_the_spec_has_all_three_kinds_and_names_the_envs_signals():
    spec = MULTI_ARM_TASKS["TwoArmTransport"]
    assert spec.coordination and spec.coordination[0].mode == "replay" and spec.ordering
    assert all(len(arm) >= 4 for arm in spec.arms) and spec.horizon >= 400
    objects = ("payload", "trash", "transport_start_bin", "transport_target_bin", "transport_trash_bin",
               "transport_start_bin_lid")
    signals = ("arm0_grasp_lid", "arm0_grasp_payload", "arm1_grasp_trash", "trash_in_trash_bin", "arm1_grasp_payload",
               "payload_in_target_bin", "arm0_lift_payload", "arm0_clear_payload")
    spec.check(objects, signals, 2)  # the env's names (tests/test_robosuite.py checks them against robosuite)
    with pytest.raises(ValueError):
        spec.check(objects, signals[:-1], 2)


@pytest.mark.skipif(not os.environ.get("ROBOZOO_SLOW_TESTS"),
                    reason="robosuite TwoArmTransport, ~60 s; set ROBOZOO_SLOW_TESTS=1 (make test's 10-minute budget)")
def test_the_env_names_and_the_expert_solve_transport():
    from robozoo.collectors import make_expert
    from robozoo.envs import make_env

    env = make_env("robosuite:TwoArmTransport", horizon=500)
    assert env.subtask_names == ("arm0_grasp_lid", "arm0_grasp_payload", "arm1_grasp_trash", "trash_in_trash_bin",
                                 "arm1_grasp_payload", "payload_in_target_bin", "arm0_lift_payload",
                                 "arm0_clear_payload")
    env.set_seed(1)
    expert, td = make_expert(env), env.reset()
    for _ in range(500):
        td = env.step(expert(td))["next"]
        if td["success"].item():
            break
    assert td["success"].item()
