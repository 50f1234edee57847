"""MT3's procedural objects: every class builds, instances are reproducible and differ, clouds see them."""

import mujoco
import numpy as np
import pytest

from robozoo.envs.camera import MujocoRGBDCamera
from robozoo.envs.objects import OBJECT_CLASSES, add_object, make_object, object_geoms


def _scene(seed):
    spec = mujoco.MjSpec()
    spec.visual.global_.offwidth, spec.visual.global_.offheight = 320, 240
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.01])
    spec.worldbody.add_light(pos=[0, 0, 2])
    for i, c in enumerate(OBJECT_CLASSES):
        add_object(spec, make_object(c, seed), c, pos=(0.25 * (i % 3) - 0.25, 0.25 * (i // 3) - 0.12, 0.0), yaw=0.3)
    spec.worldbody.add_camera(name="cam", pos=[0, -0.8, 0.8], xyaxes=[1, 0, 0, 0, 0.7, 0.7])
    return spec.compile()


def test_instances_are_reproducible_within_their_ranges_and_differ_by_seed():
    for cls, ranges in OBJECT_CLASSES.items():
        a, b = make_object(cls, 0), make_object(cls, 1)
        assert a == make_object(cls, 0) and a.params != b.params
        assert all(lo <= a.params[k] <= hi for k, (lo, hi) in ranges.items())
    with pytest.raises(ValueError, match="unknown class 'teapot'"):
        make_object("teapot", 0)


def test_every_class_settles_is_seen_by_the_camera_and_the_drawer_slides():
    model = _scene(3)
    data = mujoco.MjData(model)
    for _ in range(200):
        mujoco.mj_step(model, data)
    frame = MujocoRGBDCamera(model, "cam").render(data)
    for i, cls in enumerate(OBJECT_CLASSES):
        pts = frame.points(object_geoms(model, cls))
        centre = np.array([0.25 * (i % 3) - 0.25, 0.25 * (i // 3) - 0.12])
        assert len(pts) > 30, cls
        assert np.abs(pts[:, :2].mean(0) - centre).max() < 0.08 and pts[:, 2].min() > -1e-3, cls  # on the floor, in place
    slide = model.joint("drawer/slide").id
    tray = model.body("drawer/tray").id
    x0 = data.xpos[tray].copy()
    data.qpos[model.jnt_qposadr[slide]] = 0.05
    mujoco.mj_forward(model, data)
    assert np.isclose(np.linalg.norm(data.xpos[tray] - x0), 0.05, atol=1e-6)  # opens along its own axis
    with pytest.raises(ValueError, match="no geom of an object"):
        object_geoms(model, "teapot")
