"""DexMimicGen's scheduler and constraints on toy two-arm subtask lists (no env)."""

import pytest

from robozoo.collectors.mimicgen.multiarm import Coordination, MultiArmSpec, Ordering, simulate_schedule
from robozoo.collectors.mimicgen.spec import Subtask


def test_parallel_queues_advance_independently():
    s = simulate_schedule([[3, 2], [5]])
    assert s == {(0, 0): (0, 3), (0, 1): (3, 5), (1, 0): (0, 5)}


def test_a_coordinated_pair_starts_together_and_ends_on_the_same_step():
    pair = Coordination((0, 1), (1, 1), "replay")
    s = simulate_schedule([[3, 4], [5, 2]], coordination=[pair])
    assert s[(0, 1)][1] == s[(1, 1)][1] == 9  # both end at 9: arm 1 was ready at 5, the shorter one is padded
    assert s[(0, 1)][0] == 5 and s[(1, 1)][0] == 7
    assert s[(0, 0)] == (0, 3) and s[(1, 0)] == (0, 5)


@pytest.mark.parametrize("gap", [0, 2])
def test_a_sequential_pair_never_overlaps(gap):
    s = simulate_schedule([[3, 4], [2, 2]], ordering=[Ordering((0, 0), (1, 1), gap)])
    assert s[(1, 1)][0] >= s[(0, 0)][1] + gap  # arm 1's second subtask waits for arm 0's first
    assert s[(1, 0)] == (0, 2) and s[(0, 1)] == (3, 7)  # the rest runs in parallel


def _spec(**kw):
    arm = (Subtask("a", "s0"), Subtask("b"))
    return MultiArmSpec("robosuite:TwoArmLift", (arm, arm), **kw)


def test_bad_constraints_are_refused_before_any_step():
    with pytest.raises(ValueError, match="subtask 5 of arm 0, which does not exist"):
        _spec(ordering=(Ordering((0, 5), (1, 0)),))
    with pytest.raises(ValueError, match="form a cycle"):
        _spec(ordering=(Ordering((0, 1), (1, 0)), Ordering((1, 1), (0, 0))))
    with pytest.raises(ValueError, match="form a cycle"):  # through a coordination
        _spec(coordination=(Coordination((0, 0), (1, 0)),), ordering=(Ordering((0, 1), (1, 0)),))
    with pytest.raises(ValueError, match="pairs two arms"):
        Coordination((0, 0), (0, 1))
    with pytest.raises(ValueError, match="2 arm\\(s\\) but the env has 1"):
        _spec().check(["a", "b"], ["s0"], n_arms=1)
    _spec(coordination=(Coordination((0, 1), (1, 1)),), ordering=(Ordering((0, 0), (1, 1)),)).check(
        ["a", "b"], ["s0"], n_arms=2)  # a valid spec passes


def _two_arm_episode(T=4):
    import torch
    from tensordict import TensorDict

    eef = torch.eye(4).repeat(T, 2, 1, 1)
    eef[:, 1, 0, 3] = torch.arange(T, dtype=torch.float32)  # the second arm moves along x
    return TensorDict({"observation": torch.zeros(T, 3), "action": torch.ones(T, 14), "eef_pose": eef,
                       "target_pose": eef + 0.5, "gripper": torch.zeros(T, 2, 2),
                       "next": {"observation": torch.ones(T, 3), "reward": torch.zeros(T, 1),
                                "done": torch.tensor([[False]] * (T - 1) + [[True]])}}, [T])


def test_per_arm_datagen_info_round_trips_and_reads_without_robozoo_keys(tmp_path):
    import h5py
    import torch

    from robozoo.replay import read_demos, write_demos

    ep = _two_arm_episode()
    path = write_demos(tmp_path / "two_arm.hdf5", [ep], {"env_args": {}, "arm_names": ["robot0_right", "robot1_right"]})
    with h5py.File(path, "r") as f:
        g = f["data/demo_0/datagen_info"]
        assert sorted(g["eef_pose"]) == sorted(g["target_pose"]) == sorted(g["gripper_action"]) == [
            "robot0_right", "robot1_right"]
        assert g["eef_pose/robot1_right"].shape == (4, 4, 4) and g["gripper_action/robot0_right"].shape == (4, 1)
    with h5py.File(path, "a") as f:
        del f["data/demo_0"].attrs["robozoo_keys"]  # as a file written by another tool
    episodes, meta = read_demos(path, obs_keys=[])
    back = episodes[0]
    assert torch.equal(back["eef_pose"], ep["eef_pose"]) and torch.equal(back["target_pose"], ep["target_pose"])
    assert meta["arm_names"] == ["robot0_right", "robot1_right"]


def test_per_arm_frames_turn_a_world_delta_into_opposite_actions_for_opposed_arms():
    import numpy as np

    from robozoo.collectors.mimicgen.poses import ControllerFrame, action_from_target

    # TwoArmLift's opposed Pandas: bases turned by +90 and -90 degrees about z (robosuite 1.5 base-frame deltas)
    arm0 = ControllerFrame(((0, -1, 0), (1, 0, 0), (0, 0, 1)))
    arm1 = ControllerFrame(((0, 1, 0), (-1, 0, 0), (0, 0, 1)))
    eef, target = np.eye(4), np.eye(4)
    target[0, 3] = 0.05  # one step of +x in the world
    a0, a1 = action_from_target(eef, target, arm0), action_from_target(eef, target, arm1)
    np.testing.assert_allclose(a0[:3], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(a1[:3], [0, 1, 0], atol=1e-12)
