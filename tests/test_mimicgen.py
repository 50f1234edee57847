"""MimicGen's segmentation, source selection and policy on hand-made sources (no simulator)."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from robozoo.collectors.mimicgen import (
    MimicGenPolicy,
    SourceDemo,
    SourceError,
    Subtask,
    TaskSpec,
    subtask_ends,
    task_spec,
)

SPEC = TaskSpec("robosuite:Stack", (Subtask("a", "grasp", (0, 0)), Subtask("b")))
FRAME = {"pose": [0, 6], "gripper": [6, 7], "base_rotation": np.eye(3).tolist(), "pos_scale": 0.05, "rot_scale": 0.5}


def _pose(x, y=0.0, z=0.0):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _source(name, obj_a_x, T=10, grasp_at=4):
    """A straight-line demo along x; object a at x = obj_a_x, b at x = 1; grasp on from step grasp_at."""
    eef = np.stack([_pose(0.01 * t) for t in range(T)])[:, None]
    target = np.stack([_pose(0.01 * (t + 1)) for t in range(T)])[:, None]
    objects = np.stack([np.stack([_pose(obj_a_x), _pose(1.0)])] * T)
    grip = np.where(np.arange(T) >= grasp_at, 1.0, -1.0).reshape(T, 1, 1)
    sig = (np.arange(T) >= grasp_at).reshape(T, 1)
    return SourceDemo(name, eef, target, objects, grip, np.zeros(3), np.zeros((T, 7)),
                      subtask_ends(sig, ["grasp"], SPEC, demo=name))


def test_subtask_ends_at_the_first_rising_edge_after_the_previous_end():
    spec = TaskSpec("x", (Subtask("a", "s1"), Subtask("a", "s2"), Subtask("a")))
    #            t: 0  1  2  3  4  5  6  7  8  9
    s1 = np.array([0, 0, 1, 1, 0, 1, 0, 0, 0, 0])
    s2 = np.array([1, 0, 0, 0, 0, 0, 0, 1, 1, 0])  # on at t = 0 (before subtask 2 starts): ignored
    ends = subtask_ends(np.stack([s1, s2], 1), ["s1", "s2"], spec)
    assert ends.tolist() == [3, 8, 10]  # s1 rises at 2 -> ends after 2; s2 rises at 7 -> after 7; last at T


def test_a_signal_that_never_fires_names_the_demo_and_the_subtask():
    sig = np.zeros((10, 1))
    with pytest.raises(SourceError, match=r"demo_7.*'grasp' of subtask 0 never turns on"):
        subtask_ends(sig, ["grasp"], SPEC, demo="demo_7")


def test_offsets_move_each_boundary_within_the_range_but_not_the_last():
    src = _source("d", 0.2)
    spec = TaskSpec("x", (Subtask("a", "grasp", (-2, 3)), Subtask("b")))
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(200):
        (s0, e0), (s1, e1) = src.bounds(spec, rng)
        assert s0 == 0 and e0 == s1 and e1 == src.T
        seen.add(e0 - src.ends[0])
    assert seen == {-2, -1, 0, 1, 2, 3}


def test_task_spec_checks_names_and_the_last_subtask():
    with pytest.raises(ValueError, match="the last subtask ends with the demo"):
        TaskSpec("x", (Subtask("a", "grasp"),))
    with pytest.raises(ValueError, match="object 'cubeZ'.*cubeA"):
        TaskSpec("x", (Subtask("cubeZ", "grasp"), Subtask(None))).check_env(["cubeA"], ["grasp"], 1)
    with pytest.raises(KeyError, match="built-in specs exist for"):
        task_spec("Juggle")
    assert task_spec("robosuite:Stack", selection="random").subtasks[0].selection == "random"


def _policy(sources, selection, nn_k=1, seed=0):
    spec = TaskSpec("robosuite:Stack", (Subtask("a", "grasp", selection=selection, nn_k=nn_k, action_noise=0.0,
                                                num_interpolation_steps=2), Subtask("b", action_noise=0.0)))
    return MimicGenPolicy(sources, spec, ["a", "b"], [FRAME], 7, np.random.default_rng(seed))


def test_nearest_neighbor_object_picks_the_source_whose_object_was_nearest():
    sources = [_source("far", 0.5), _source("near", 0.21), _source("mid", 0.3)]
    p = _policy(sources, "nearest_neighbor_object")
    assert p.select(0, _pose(0), _pose(0.2)) == 1
    p3 = _policy(sources, "nearest_neighbor_object", nn_k=2)
    picks = {p3.select(0, _pose(0), _pose(0.2)) for _ in range(50)}
    assert picks == {1, 2}  # uniform among the 2 nearest, never the far one


def test_nearest_neighbor_robot_distance_picks_the_source_starting_nearest_the_eef():
    sources = [_source("a", 0.2), _source("b", 0.2)]
    sources[1].target_pose[:, :, 1, 3] += 0.5  # b's first target is 0.5 m off in y
    p = _policy(sources, "nearest_neighbor_robot_distance")
    assert p.select(0, _pose(0.01), _pose(0.2)) == 0


def test_policy_executes_the_retargeted_segment_then_the_next_subtask():
    """Object a moved +0.1 in x: the first segment's targets move +0.1; the bridge goes there first."""
    src = _source("d", 0.2)
    p = _policy([src], "random")
    objects = np.stack([_pose(0.3), _pose(1.0)])
    eef = _pose(0.0)
    td = TensorDict(eef_pose=torch.tensor(eef[None], dtype=torch.float32),
                    object_poses=torch.tensor(objects, dtype=torch.float32))
    a = p(td)["action"]
    # queue: 2 bridge waypoints (from the current eef to the first re-targeted target 0.01 + 0.1), then the segment
    assert len(p.queue) == 1 + src.ends[0]
    np.testing.assert_allclose(a[:3].numpy(), [1.0, 0, 0], atol=1e-6)  # half of 0.11 in one step: 1.1, clipped
    assert a[6] == -1.0  # the gripper held as the segment starts (open)
    targets = [w[0][0, 3] for w in p.queue]
    np.testing.assert_allclose(targets, [0.11] + [0.01 * (t + 1) + 0.1 for t in range(src.ends[0])], atol=1e-9)
    while p.queue:
        p(td)
    assert p.subtask == 1 and not p.finished
    p(td)  # subtask b (object b did not move): its targets are the source's own
    assert p.src_demo_inds == [0, 0]
    np.testing.assert_allclose([w[0][0, 3] for w in p.queue][-1], src.target_pose[-1, 0, 0, 3], atol=1e-9)


def test_settling_holds_the_last_waypoint_until_the_arm_is_there_before_the_gripper_changes():
    """settle_tolerance: the close command waits while the eef is > 1 cm from the previous waypoint (at most 3 steps)."""
    import dataclasses

    src = _source("d", 0.0)  # object a not moved: targets are the source's own
    p = _policy([src], "random")
    p.spec = dataclasses.replace(p.spec, settle_tolerance=0.01, max_settle_steps=3)
    objects = np.stack([_pose(0.0), _pose(1.0)])
    td = TensorDict(eef_pose=torch.tensor(_pose(0.0)[None], dtype=torch.float32),
                    object_poses=torch.tensor(objects, dtype=torch.float32))
    grips = [float(p(td)["action"][6]) for _ in range(12)]  # the eef never moves: always far from the waypoints
    first_close = grips.index(1.0)
    # bridge (2) + 4 open steps of the segment, then 3 held steps, then the close goes through
    assert first_close == 2 + 4 + 3 and grips[:first_close] == [-1.0] * first_close
    p.reset()
    p.spec = dataclasses.replace(p.spec, settle_tolerance=None)
    assert [float(p(td)["action"][6]) for _ in range(12)].index(1.0) == 2 + 4  # MimicGen's default: no wait
