"""Tests of the pick-and-place experts (robozoo.collectors.experts.pick_place): Stack and PickPlaceCan.

The action logic is checked on hand-made TensorDicts (no simulator, milliseconds); one short
episode per task checks that the expert solves it and grasps before it succeeds.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch
from tensordict import TensorDict

from robozoo.collectors import EXPERTS
from robozoo.collectors.experts.pick_place import (
    PickPlaceExpert,
    StackExpert,
    gripper_down,
    make_pick_place_can_expert,
    make_stack_expert,
)

DOWN = torch.diag(torch.tensor([1.0, -1.0, -1.0]))  # grip site pointing down, finger axis on world x
OPEN, CLOSED = (0.04, -0.04), (0.02, -0.02)
CUBE_B = (0.1, 0.0, 0.825)  # resting on Stack's table (0.8 m), 5 cm cube
PLACE_Z = CUBE_B[2] + 0.05  # cube A's centre at release: 4.5 cm above cube B's plus 5 mm


def pose(xyz, rot=None) -> torch.Tensor:
    out = torch.eye(4)
    if rot is not None:
        out[:3, :3] = rot
    out[:3, 3] = torch.tensor(xyz, dtype=torch.float32)
    return out


def yaw_rot(yaw: float) -> torch.Tensor:
    c, s = math.cos(yaw), math.sin(yaw)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def stack_td(eef, cube_a, grasp, *, cube_b=CUBE_B, fingers=OPEN, eef_rot=DOWN, a_rot=None) -> TensorDict:
    """One Stack observation, batch [1]."""
    return TensorDict(
        eef_pose=pose(eef, eef_rot)[None, None],
        object_poses=torch.stack((pose(cube_a, a_rot), pose(cube_b)))[None],
        gripper=torch.tensor([[fingers]]),
        subtask_signals=torch.tensor([[grasp]]),
        batch_size=[1],
    )


def act(expert, td) -> torch.Tensor:
    return expert(td)["action"][0]


# -- action logic, no simulator -------------------------------------------------------------
def test_approach_moves_over_the_cube_with_the_fingers_open():
    a = act(StackExpert(), stack_td((-0.1, 0.0, 1.0), (0.0, 0.0, 0.82), False))
    assert a.shape == (7,) and a.dtype == torch.float32
    assert a[0] > 0.5 and abs(a[1]) < 1e-6, f"must head for cube A (+x), got {a}"
    assert a[6] == -1.0, f"fingers must stay open while approaching, got {a[6]}"
    assert (a.abs() <= 1.0).all(), a


def test_fingers_close_at_the_grasp_point_and_the_arm_holds_still():
    a = act(StackExpert(), stack_td((0.0, 0.0, 0.825), (0.0, 0.0, 0.82), False))
    assert a[6] == 1.0 and torch.equal(a[:6], torch.zeros(6)), f"at the cube: close in place, got {a}"


def test_half_open_fingers_keep_the_gripper_on_the_funnel_top():
    # centred over the cube but the fingers not yet open: stay at the hover height, do not descend
    a = act(StackExpert(), stack_td((0.0, 0.0, 0.9), (0.0, 0.0, 0.82), False, fingers=CLOSED))
    assert a[2] >= 0 and a[6] == -1.0, f"must not descend with closed fingers, got {a}"


def test_carry_rises_first_then_swings_over_the_target_cube():
    expert = StackExpert()
    low = act(expert, stack_td((0.0, 0.0, 0.84), (0.0, 0.0, 0.84), True, fingers=CLOSED))
    assert low[2] == 1.0 and low[:2].abs().max() < 1e-6 and low[6] == 1.0, f"just grasped: straight up, got {low}"
    high = act(expert, stack_td((-0.1, 0.0, 0.935), (-0.1, 0.0, 0.935), True, fingers=CLOSED))
    assert high[0] > 0.9 and abs(high[1]) < 1e-6 and high[6] == 1.0, f"at carry height: towards cube B, got {high}"


def test_carry_moves_the_object_not_the_grip_site():
    # the grip site is over cube B, but the cube hangs 1 cm off-centre in the hand: carry on in +x
    a = act(StackExpert(), stack_td((0.1, 0.0, PLACE_Z + 0.03), (0.09, 0.0, PLACE_Z + 0.028), True, fingers=CLOSED))
    assert a[0] > 0.1 and abs(a[1]) < 1e-6 and a[6] == 1.0, f"must bring the cube (not the hand) over cube B, got {a}"
    # the cube is over cube B with the hand off-centre: release
    a = act(StackExpert(), stack_td((0.11, 0.0, PLACE_Z + 0.002), (0.1, 0.0, PLACE_Z), True, fingers=CLOSED))
    assert torch.equal(a[:6], torch.zeros(6)) and a[6] == -1.0, f"the cube is at the place point: open, got {a}"


def test_release_then_retreat_over_the_placed_cube():
    expert = StackExpert()
    release = act(expert, stack_td((0.1, 0.0, PLACE_Z), (0.1, 0.0, PLACE_Z), True, fingers=CLOSED))
    assert torch.equal(release, torch.tensor([0.0] * 6 + [-1.0])), f"at the place point: open in place, got {release}"
    retreat = act(expert, stack_td((0.1, 0.0, PLACE_Z + 0.01), (0.1, 0.0, PLACE_Z - 0.005), False))
    assert retreat[2] == 1.0 and retreat[6] == -1.0 and retreat[:2].abs().max() < 1e-6, f"released: up, got {retreat}"


def test_a_dropped_cube_is_grasped_again():
    # not grasped and not on cube B (dropped on the table): back to the grasp funnel
    a = act(StackExpert(), stack_td((0.0, 0.0, 0.95), (0.05, 0.05, 0.82), False))
    assert a[0] > 0 and a[1] > 0 and a[6] == -1.0, f"must go back for cube A, got {a}"


def test_turns_to_the_nearest_cube_face():
    # cube A turned 20 degrees: the fingers turn 20 degrees (not 70) about world z, staying down
    expert = StackExpert()
    td = stack_td((0.0, 0.0, 0.95), (-0.1, 0.1, 0.82), False, a_rot=yaw_rot(math.radians(20)))  # cube B far
    a = act(expert, td)
    assert abs(a[5] - math.radians(20) / 0.5) < 1e-3 and a[3:5].abs().max() < 1e-4, f"turn +20 deg, got {a}"


def test_grasp_turns_away_from_a_cube_b_in_line_with_the_fingers():
    expert = StackExpert()
    eef, cube_a = pose((0.0, 0.0, 0.95), DOWN), pose((0.0, 0.0, 0.82))
    for b_xy, expect in (((0.07, 0.0), math.pi / 2), ((0.0, 0.07), 0.0), ((0.3, 0.0), 0.0)):
        objects = torch.stack((cube_a, pose((*b_xy, 0.825))))
        rot = expert.grasp_rotation(eef[:3, :3].double(), cube_a.double(), objects.double())
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        assert abs(math.remainder(yaw - expect, math.pi)) < 1e-6, f"cube B at {b_xy}: finger yaw {yaw}, want {expect}"
        assert torch.allclose(rot[:, 2], torch.tensor([0.0, 0.0, -1.0], dtype=rot.dtype)), "must point down"


def test_batched_inputs_match_one_by_one():
    expert = StackExpert()
    cases = [
        stack_td((-0.1, 0.0, 1.0), (0.0, 0.0, 0.82), False),
        stack_td((0.0, 0.0, 0.825), (0.0, 0.0, 0.82), False),
        stack_td((0.0, 0.0, 0.84), (0.0, 0.0, 0.84), True, fingers=CLOSED),
        stack_td((0.1, 0.0, PLACE_Z), (0.1, 0.0, PLACE_Z), True, fingers=CLOSED),
    ]
    one_by_one = torch.stack([act(expert, td.clone()) for td in cases])
    batch = torch.cat([td for td in cases]).reshape(2, 2)  # batch [2, 2]
    assert torch.equal(expert(batch)["action"].reshape(4, 7), one_by_one)


def test_can_expert_layout_without_an_env():
    expert = make_pick_place_can_expert()
    assert (expert.n_objects, expert.obj_index, expert.n_signals, expert.signal_index) == (8, 7, 4, 3)
    # bin 2 centre (0.1, 0.28) + inset, at the can's resting height (0.8 + 0.06) + 1 cm
    assert torch.allclose(expert.target_point, torch.tensor([0.155, 0.35, 0.87], dtype=torch.float64))
    assert expert.yaw_period is None, "a can is round: no turning to a face"


def test_can_expert_carries_into_the_bin():
    expert = make_pick_place_can_expert()
    objects = torch.eye(4).repeat(8, 1, 1)
    objects[:, :3, 3] = 10.0  # parked objects and the (ignored) visual markers
    objects[7] = pose((0.15, 0.0, 1.0), yaw_rot(2.0))  # the can, held at carry height over bin 1's wall
    td = TensorDict(
        eef_pose=pose((0.15, 0.0, 1.005), DOWN @ yaw_rot(-1.0))[None, None],
        object_poses=objects[None],
        gripper=torch.tensor([[CLOSED]]),
        subtask_signals=torch.tensor([[False, False, False, True]]),
        batch_size=[1],
    )
    a = act(expert, td)
    assert a[1] > 0.9 and a[6] == 1.0, f"must carry towards bin 2 (+y), fingers closed, got {a}"
    assert a[3:6].abs().max() < 1e-4, f"a level gripper keeps its yaw while carrying (round can), got {a}"


def test_wrong_object_poses_name_the_task():
    td = stack_td((0.0, 0.0, 1.0), (0.0, 0.0, 0.82), False)
    td["object_poses"] = td["object_poses"][:, :1]  # one object: a Lift env
    with pytest.raises(ValueError, match=r"object_poses \[\.\.\., 2, 4, 4\].*make_env\('robosuite:Stack'\)"):
        StackExpert()(td)
    td_can = td.clone().set("subtask_signals", torch.zeros(1, 4, dtype=torch.bool))  # still one object
    with pytest.raises(ValueError, match=r"object_poses \[\.\.\., 8, 4, 4\].*make_env\('robosuite:PickPlaceCan'\)"):
        make_pick_place_can_expert()(td_can)
    td = stack_td((0.0, 0.0, 1.0), (0.0, 0.0, 0.82), False)
    td["subtask_signals"] = torch.zeros(1, 4, dtype=torch.bool)
    with pytest.raises(ValueError, match=r"subtask_signals \[\.\.\., 1\].*robosuite:Stack"):
        StackExpert()(td)


def test_bad_options_and_envs():
    with pytest.raises(ValueError, match="exactly one of target_index"):
        PickPlaceExpert(task="t", n_objects=2, obj_index=0, n_signals=1, signal_index=0)
    with pytest.raises(ValueError, match="target_index 0 must be another"):
        PickPlaceExpert(task="t", n_objects=2, obj_index=0, n_signals=1, signal_index=0, target_index=0)
    with pytest.raises(ValueError, match="carry_height must be > 0"):
        StackExpert(carry_height=0.0)

    class Lift:
        object_names, subtask_names = ("cube",), ("grasp",)

    with pytest.raises(ValueError, match=r"\('cubeA', 'cubeB'\) of robosuite:Stack"):
        make_stack_expert(Lift())
    with pytest.raises(ValueError, match="'Can' and the signal 'grasp_Can'"):
        make_pick_place_can_expert(Lift())


def test_gripper_down_points_down():
    rot = gripper_down(torch.tensor([0.3, -2.0], dtype=torch.float64))
    assert torch.allclose(rot @ rot.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(2, 3, 3))
    assert torch.allclose(torch.linalg.det(rot), torch.ones(2, dtype=torch.float64))
    assert torch.allclose(rot[..., 2], torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))


def test_registered():
    assert {"robosuite:Stack", "robosuite:PickPlaceCan"} <= set(EXPERTS)


# -- one short episode per task ---------------------------------------------------------------
# (seed, horizon): the first placement after env.set_seed(seed) is stacked / binned well within
# the horizon (measured: first success at step 58 for Stack seed 5, 103 for PickPlaceCan seed 4).
EPISODES = {"robosuite:Stack": (5, 75), "robosuite:PickPlaceCan": (4, 125)}


@pytest.mark.parametrize("spec", sorted(EPISODES))
def test_expert_solves_the_task_and_grasps_first(spec):
    from robozoo.collectors import make_expert
    from robozoo.envs import make_env

    seed, horizon = EPISODES[spec]
    env = make_env(spec, horizon=horizon)
    try:
        expert = make_expert(env)
        assert type(expert).__name__ in ("StackExpert", "PickPlaceExpert"), type(expert)
        env.set_seed(seed)
        td = env.rollout(horizon, expert)
        success = td["next", "success"][:, 0]
        grasp = td["next", "subtask_signals"][:, expert.signal_index]
        assert success.any(), f"{spec} seed {seed}: no success in {horizon} steps"
        first = int(success.float().argmax())
        assert not td["subtask_signals"][0, expert.signal_index], "the grasp signal must start off"
        assert grasp[:first].any(), f"{spec} seed {seed}: success at step {first} before the grasp signal turned on"
    finally:
        env.close()
