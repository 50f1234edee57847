"""DexMimicGen's scheduler and constraints on toy two-arm subtask lists (no env)."""

import os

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


class _KinematicTwoArms:
    """Two grip sites that go exactly where each arm's delta action sends them (base frames turned by
    ±90°, as TwoArmLift's opposed arms), one static object: the policy's logic without a simulator."""

    def __init__(self, frames, obj):
        import numpy as np

        from robozoo.collectors.mimicgen.poses import ControllerFrame

        self.frames, self.obj = frames, obj
        self.cf = [ControllerFrame.from_dict(f) for f in frames]
        self.eef = np.stack([np.eye(4), np.eye(4)])

    def td(self):
        import torch
        from tensordict import TensorDict

        return TensorDict(eef_pose=torch.as_tensor(self.eef, dtype=torch.float32),
                          object_poses=torch.as_tensor(self.obj[None], dtype=torch.float32))

    def step(self, action):
        a = action.double().numpy()
        for k, (f, cf) in enumerate(zip(self.frames, self.cf)):
            p0, p1 = f["pose"]
            self.eef[k, :3, 3] += cf.R @ a[p0:p0 + 3] * cf.pos_scale  # a_pos is R_b^T dp / s_pos


@pytest.mark.parametrize("fingers", [1, 6])  # a parallel gripper; a dexterous hand's 6 finger commands
def test_the_policy_runs_coordinated_segments_to_a_common_end_and_copies_grippers_bit_equal(fingers):
    import numpy as np

    from robozoo.collectors.mimicgen.multiarm import MultiArmPolicy
    from robozoo.collectors.mimicgen.source import SourceDemo

    F = fingers
    frames = [dict(pose=[0, 6], gripper=[6, 6 + F], base_rotation=[[0, -1, 0], [1, 0, 0], [0, 0, 1]], pos_scale=0.05,
                   rot_scale=0.5),
              dict(pose=[6 + F, 12 + F], gripper=[12 + F, 12 + 2 * F], base_rotation=[[0, 1, 0], [-1, 0, 0], [0, 0, 1]],
                   pos_scale=0.05, rot_scale=0.5)]
    T, A = 30, 12 + 2 * F
    target = np.tile(np.eye(4), (T, 2, 1, 1))
    target[:, 0, 0, 3] = np.linspace(0, 0.3, T)  # arm 0 moves along +x, arm 1 along +y, 1 cm a step
    target[:, 1, 1, 3] = np.linspace(0, 0.3, T)
    phase = np.arange(T)[:, None] + 0.37 * np.arange(F)[None]  # distinct values per step and finger
    grip = np.stack([np.sin(phase), np.cos(phase)], 1)  # [T, 2 arms, F]
    src = SourceDemo("demo_0", target.copy(), target, np.tile(np.eye(4), (T, 1, 1, 1)), grip, np.zeros(1),
                     np.zeros((T, A)), np.zeros(2, int))
    quiet = dict(action_noise=0.0, num_interpolation_steps=0)
    arm0 = (Subtask("obj", "s0", **quiet), Subtask("obj", **quiet))
    arm1 = (Subtask("obj", "s1", **quiet), Subtask("obj", **quiet))
    spec = MultiArmSpec("fake", (arm0, arm1), coordination=(Coordination((0, 1), (1, 1), "replay"),))
    views = []
    for ends in ([10, T], [20, T]):  # arm 0's first subtask ends at 10, arm 1's at 20
        views.append([SourceDemo(**{**src.__dict__, "ends": np.array(ends)})])
    env = _KinematicTwoArms(frames, np.eye(4))
    policy = MultiArmPolicy(views, spec, ["obj"], frames, A, np.random.default_rng(0))
    grips, steps = [], 0
    while not policy.finished and steps < 100:
        td = policy(env.td())
        a = td["action"].double().numpy()
        grips.append(np.stack([a[6:6 + F], a[12 + F:12 + 2 * F]]))
        env.step(td["action"])
        steps += 1
    # arm 0 is ready at 10 and waits for arm 1 (ready at 20); the pair starts at 20, arm 0's 20-step lift
    # first, arm 1's 10-step one padded by 10 holds: both end on step 40
    assert steps == 40
    grips = np.array(grips)  # [steps, 2 arms, F]
    f32 = lambda x: np.asarray(x, dtype=np.float32)  # noqa: E731
    np.testing.assert_array_equal(grips[:10, 0], f32(grip[:10, 0]))  # every finger copied from the source, bit for bit
    np.testing.assert_array_equal(grips[10:20, 0], np.broadcast_to(f32(grip[9, 0]), (10, F)))  # holding while it waits
    np.testing.assert_array_equal(grips[20:, 0], f32(grip[10:, 0]))
    np.testing.assert_array_equal(grips[:20, 1], f32(grip[:20, 1]))
    np.testing.assert_array_equal(grips[20:30, 1], np.broadcast_to(f32(grip[19, 1]), (10, F)))  # the padding holds
    np.testing.assert_array_equal(grips[30:, 1], f32(grip[20:, 1]))
    np.testing.assert_allclose(env.eef[:, :3, 3], target[-1][:, :3, 3], atol=1e-6)  # per-arm frames: both arrive


@pytest.mark.skipif(not os.environ.get("ROBOZOO_SLOW_TESTS"),
                    reason="robosuite TwoArmLift end to end, ~35 s; set ROBOZOO_SLOW_TESTS=1 (make test's 10-minute budget)")
def test_dexmimicgen_recipe_smoke_on_two_arm_lift(tmp_path):
    """Parallel grasps then a coordinated lift, end to end on robosuite: sources, one attempt, the files."""
    import json

    from robozoo.recipes.dexmimicgen import Config, main

    import h5py

    summary = main(Config(smoke=True, sources="1", out=str(tmp_path / "run")))
    stats = json.loads((tmp_path / "run" / "stats.json").read_text())
    assert stats["task"] == "robosuite:TwoArmLift" and summary["attempts"] >= 1
    written = [f for f in ("demo.hdf5", "demo_failed.hdf5") if (tmp_path / "run" / f).exists()]
    with h5py.File(tmp_path / "run" / written[0], "r") as f:
        demo = f["data/demo_0"]
        assert sorted(demo["datagen_info/eef_pose"]) == ["robot0_right", "robot1_right"]  # one group per arm
        assert demo["src_demo_inds"].shape[0] == 2  # each arm's lane picked its sources


def test_per_arm_source_indices_of_unequal_subtask_counts_survive_the_chunk_log_and_the_file(tmp_path):
    """Transport's arms have 5 and 4 subtasks: the per-arm picks are stored [n_arms, S_max], -1 padded
    (the chunk log once cast each arm's list to int and crashed every multi-arm run)."""
    import h5py

    from robozoo.collectors.mimicgen.datagen import _ChunkLog, _write, src_inds_array

    assert src_inds_array([3, 1]).tolist() == [3, 1]
    ragged = [[0, 2, 2, 5, 5], [1, 1, 5, 7]]
    assert src_inds_array(ragged).tolist() == [[0, 2, 2, 5, 5], [1, 1, 5, 7, -1]]
    log = _ChunkLog(tmp_path / "run", resume=False, key={"job": 1})
    log.write(0, [(_two_arm_episode(), True, ragged, 1.5)], 1.5)
    [(ep, ok, inds, sec)] = log.read(0)
    assert ok and sec == 1.5 and inds == [[0, 2, 2, 5, 5], [1, 1, 5, 7, -1]]
    _write(tmp_path / "demo.hdf5", [ep], {"env_args": {}, "arm_names": ["robot0_right", "robot1_right"]}, [inds])
    with h5py.File(tmp_path / "demo.hdf5", "r") as f:
        assert f["data/demo_0/src_demo_inds"][()].tolist() == [[0, 2, 2, 5, 5], [1, 1, 5, 7, -1]]


@pytest.mark.parametrize("mode", ["transform", "translate", "replay"])
def test_the_coordination_delta_of_each_mode_on_a_moved_and_turned_object(mode):
    """transform: T_now T_src^-1; translate: the object's displacement p_now - p_src alone (it once kept
    T_now T_src^-1's translation, which swings p_src about the world origin when the object turned);
    replay: I."""
    from types import SimpleNamespace

    import numpy as np

    from robozoo.collectors.mimicgen.multiarm import MultiArmPolicy

    c, s = np.cos(0.5), np.sin(0.5)
    src, now = np.eye(4), np.eye(4)
    src[:3, 3] = [0.6, -0.4, 0.8]
    now[:3, :3], now[:3, 3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]], [0.62, -0.37, 0.8]
    poses = np.stack([np.eye(4)] * 3 + [src] * 3)[:, None]  # [T, n_obj = 1, 4, 4]: the segment starts at step 3
    lane = SimpleNamespace(object_index=[None, 0], bounds=[[(0, 3), (3, 6)]], sources=[SimpleNamespace(object_poses=poses)])
    delta = MultiArmPolicy._delta(SimpleNamespace(lanes=[lane]), Coordination((0, 1), (1, 1), mode), 0, now[None])
    expected = {"transform": now @ np.linalg.inv(src), "replay": np.eye(4)}.get(mode)
    if mode == "translate":
        expected = np.eye(4)
        expected[:3, 3] = [0.02, 0.03, 0.0]
    np.testing.assert_allclose(delta, expected, atol=1e-12)
