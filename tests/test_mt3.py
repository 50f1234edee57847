"""MT3 on zoo:tabletop: the demo library file, MT3Policy and its BC variants, the recipe, bad input."""

import json
import shutil

import h5py
import numpy as np
import pytest
import torch

from robozoo.collectors.retrieval.evaluation import failure, pose_error
from robozoo.collectors.retrieval.library import build_library, read_library, write_library
from robozoo.collectors.retrieval.policy import CloudEncoder, MT3Policy, make_policy
from robozoo.envs import make_env
from robozoo.envs.tabletop import TabletopTask
from robozoo.replay import DatasetError

from robozoo.envs.tabletop import spread_tasks

#: One xdist worker runs this file, so the library below is recorded once (make test: --dist loadgroup).
pytestmark = pytest.mark.xdist_group("mt3_library")

TASKS = spread_tasks(5)  # one task of each skill: pick/box/0, push/box/0/left, insert, place, open/drawer/0


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    path = tmp_path_factory.mktemp("mt3") / "library.hdf5"
    return write_library(path, build_library(TASKS, 1, seed=0))


def _episode(env, policy):
    td = env.reset()
    for _ in range(env.max_steps):
        td = env.step(policy(td))["next"]
        if td["done"].item():
            break
    return td


def test_library_round_trip_keeps_the_demo_and_its_bottleneck(library):
    demos = read_library(library)
    assert [d.meta["task_id"] for d in demos] == [t.id for t in TASKS]
    for d in demos:
        b = d.meta["bottleneck_index"]
        np.testing.assert_allclose(d.bottleneck, d.meta["target_poses"][b])
        np.testing.assert_allclose(d.interaction_targets(d.bottleneck)[-1], d.meta["target_poses"][-1], atol=1e-9)
        assert len(d.cloud) > 50 and len(d.meta["actions"]) == len(d.meta["observations"])


def test_a_library_without_clouds_or_not_a_library_is_named(library, tmp_path):
    broken = tmp_path / "no_clouds.hdf5"
    shutil.copy(library, broken)
    with h5py.File(broken, "a") as f:
        del f["data/demo_1/mt3/cloud"]
    with pytest.raises(DatasetError, match="demo_1.*mt3/cloud.*no point clouds"):
        read_library(broken)
    other = tmp_path / "other.hdf5"
    with h5py.File(other, "w") as f:
        f.create_group("data")
    with pytest.raises(DatasetError, match="not an MT3 demo library"):
        read_library(other)
    with pytest.raises(DatasetError, match="not found"):
        read_library(tmp_path / "missing.hdf5")


def test_ret_ret_solves_a_new_pose_and_refuses_bad_input(library):
    demos = read_library(library)
    policy = MT3Policy(demos, CloudEncoder("d2"))
    env = make_env("zoo:tabletop", task=TASKS[0])
    env.set_seed(123)  # not the library's pose
    policy.task = TASKS[0].name
    td = _episode(env, policy)
    assert td["success"].item() and policy.info["demo_task_id"] == "pick/box/0"
    assert policy.info["rmse"] < 0.005 and policy.info["seconds"] < 5
    reset = env.reset()
    picks_only = MT3Policy(demos[:1], CloudEncoder("d2"))
    picks_only.task = "insert the peg into the hole"
    with pytest.raises(LookupError, match="no demo for skill 'insert'"):
        picks_only(reset)
    policy.task = "open the box"
    with pytest.raises(LookupError, match="no demo for skill 'open' on a 'box'"):
        policy(reset)
    policy.task = "pick up the box"
    blind = reset.clone().set("cloud_valid", torch.zeros_like(reset["cloud_valid"]))
    with pytest.raises(ValueError, match="out of the camera's view"):
        policy(blind)
    tiny = reset.clone().set("cloud_valid", torch.arange(len(reset["cloud_valid"])) < 3)
    with pytest.raises(ValueError, match="out of the camera's view"):
        policy(tiny)
    env.close()


@pytest.mark.parametrize("method", ["bc-bc", "mono-bc"])
def test_bc_variants_train_and_act_within_bounds(library, method):
    policy = make_policy(method, read_library(library), encoder="d2", bc_steps=20)
    env = make_env("zoo:tabletop", task=TASKS[1], max_steps=30)
    policy.task = TASKS[1].name
    td = env.reset()
    for _ in range(30):
        td = policy(td)
        assert td["action"].shape == (5,) and td["action"].abs().max() <= 1.0
        td = env.step(td)["next"]
    env.close()


def test_pose_error_and_failure_categories_by_hand():
    task = TabletopTask.parse("pick/mug/0")
    demo, live = np.eye(4), np.eye(4)  # object poses: z up
    demo[:3, 3], live[:3, 3] = [0.5, 0.0, 0.0], [0.55, 0.1, 0.0]
    live[:3, :3] = [[np.cos(0.5), -np.sin(0.5), 0], [np.sin(0.5), np.cos(0.5), 0], [0, 0, 1]]
    true = live @ np.linalg.inv(demo)
    assert pose_error(task, true, demo, live) == pytest.approx((0.0, 0.0), abs=1e-9)
    off = true.copy()
    off[0, 3] += 0.003
    assert pose_error(task, off, demo, live)[0] == pytest.approx(3.0)
    ep = dict(task="pick/mug/0", success=False, demo_task_id="pick/mug/3", pose_error_mm=1, pose_error_deg=1,
              alignment_error_mm=2)
    assert failure(ep, "seen") == "wrong retrieval" and failure(ep, "unseen") == "interaction failure"
    assert failure({**ep, "pose_error_mm": 20}, "unseen") == "pose error"
    assert failure({**ep, "alignment_error_mm": 30}, "unseen") == "alignment failure"
    assert failure({**ep, "success": True}, "seen") is None


def test_mt3_recipe_smoke(library, tmp_path):
    from robozoo.recipes.mt3 import Config, main

    summary = main(Config(smoke=True, tasks=5, splits="seen", encoder="d2", library=str(library),
                          out=str(tmp_path / "run")))  # the library the scripted expert recorded above
    seen = summary["seen"]
    assert seen["episodes"] == 5 and set(seen["per_skill"]) == {"pick", "push", "insert", "place", "open"}
    assert seen["success"] >= 0.6 and seen["seconds"]["max"] < 5
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    assert saved["seen"]["success"] == seen["success"]
    again = main(Config(smoke=True, tasks=5, splits="seen", encoder="d2", library=str(library), out=str(tmp_path / "again")))
    untimed = lambda r: {k: v for k, v in r.items() if k != "seconds"}  # noqa: E731  (determinism: all but wall time)
    assert untimed(again["seen"]) == untimed(seen)
