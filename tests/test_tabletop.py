"""zoo:tabletop, MT3's task family: task ids, the family and its split, the scene, the expert."""

import numpy as np
import pytest
import torch

from robozoo.collectors.retrieval import parse_task
from robozoo.collectors.retrieval.demo import flip_gripper, interaction_deltas
from robozoo.envs import EnvOptionError, make_env
from robozoo.envs.tabletop import TabletopTask, action_towards, pose_yaw, spread_tasks, task_family, topdown_pose


def test_task_ids_round_trip_name_their_template_and_bad_ids_are_named():
    family = task_family(8)
    assert len(family) == 120 and len({t.id for t in family}) == 120
    for t in family:
        assert TabletopTask.parse(t.id) == t
        parsed = parse_task(t.name)
        assert (parsed.skill, parsed.object_class, parsed.other_class, parsed.direction) == (
            t.skill, t.obj, t.other, t.direction)
    for bad, match in (("pick/teapot/0", "takes \\(object, receptacle\\)"), ("push/box/0", "a push needs a direction"),
                       ("fly/box/0", "unknown skill 'fly'"), ("pick/box/x", "bad task id"),
                       ("push/box/0/up", "needs a direction")):
        with pytest.raises(EnvOptionError, match=match):
            TabletopTask.parse(bad)


def test_unseen_instances_are_held_out_and_receptacles_fit_their_objects():
    seen, unseen = task_family(8, "seen"), task_family(8, "unseen")
    assert len(unseen) == 120 and {t.seed for t in seen}.isdisjoint({t.seed for t in unseen})
    from robozoo.envs.objects import make_object
    for t in seen + unseen:
        if t.other == "hole":  # 4-8 mm of clearance around the peg
            gap = make_object("hole", t.other_seed).params["opening"] - make_object("peg", t.seed).params["width"]
            assert 0.004 <= gap <= 0.008
    assert {t.skill for t in spread_tasks(5)} == {"pick", "push", "insert", "place", "open"}
    with pytest.raises(EnvOptionError, match="split must be"):
        task_family(2, "test")


def test_action_towards_inverts_the_action_and_flip_keeps_the_motion():
    here, there = topdown_pose([0.4, 0.0, 0.3], 0.1), topdown_pose([0.41, -0.02, 0.29], 0.3)
    a = action_towards(here[:3, 3], pose_yaw(here), there, close=True)
    np.testing.assert_allclose(a, [1 / 3, -2 / 3, -1 / 3, 0.8, 1.0], atol=1e-6)
    assert np.isclose(pose_yaw(topdown_pose([0, 0, 0], 2.0)), 2.0)
    poses = np.stack([topdown_pose([0.5, 0.1 * k, 0.1], 2.5 + 0.1 * k) for k in range(3)])
    flipped = flip_gripper(poses)  # 2.5 rad is past pi/2: turned by pi, same positions, same relative motion
    np.testing.assert_allclose(flipped[:, :3, 3], poses[:, :3, 3])
    assert abs(pose_yaw(flipped[0])) < np.pi / 2
    np.testing.assert_allclose(flipped[1:, :3, 3] - flipped[:-1, :3, 3], poses[1:, :3, 3] - poses[:-1, :3, 3])
    assert np.allclose(interaction_deltas(flipped)[:, :3, :3], interaction_deltas(poses)[:, :3, :3])


def test_reset_renders_the_reference_cloud_on_the_object_and_reset_to_restores():
    env = make_env("zoo:tabletop", task="insert/peg/0/hole/2")
    env.set_seed(3)
    td = env.reset()
    cloud = td["cloud"][td["cloud_valid"]].numpy()
    hole = td["object_poses"][1].numpy()  # the receptacle is the reference of an insert
    assert len(cloud) > 100
    from robozoo.envs.objects import make_object
    half = make_object("hole", 2).params["opening"] / 2 + 0.04  # the blocks' outer half-width
    assert np.linalg.norm(cloud[:, :2] - hole[:2, 3], axis=1).max() < half * 2 ** 0.5 + 0.003  # on the hole
    assert cloud[:, 2].min() > -2e-3 and cloud[:, 2].max() < make_object("hole", 2).params["height"] + 2e-3
    peg = td["object_poses"][0].numpy()
    assert peg[2, 3] > 0.15  # held in the hand, 30 cm up
    state = td["state"].clone()
    for _ in range(3):
        td = env.step(td.set("action", torch.tensor([1.0, 0, 0, 0, 1.0])))["next"]
    back = env.reset_to(state)
    np.testing.assert_allclose(back["state"].numpy(), state.numpy())
    with pytest.raises(ValueError, match="state of"):
        env.reset_to(state[:-1])
    env.close()


def test_the_expert_imports_first_without_a_cycle():
    import subprocess
    import sys

    # make_expert(env) imports the expert before anything else of collectors.retrieval has loaded
    r = subprocess.run([sys.executable, "-c", "import robozoo.collectors.experts.tabletop"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-500:]
