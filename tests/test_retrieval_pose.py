"""MT3's geometry: depth -> world cloud against MuJoCo's ground truth, pose estimation, the alignment transfer."""

import mujoco
import numpy as np
import pytest

from robozoo.collectors.retrieval import estimate_pose, kabsch, transfer_pose, voxel_downsample, yaw_transform
from robozoo.envs.camera import MujocoRGBDCamera, depth_to_points

SCENE = """<mujoco><visual><global offwidth="320" offheight="240"/></visual><worldbody>
<light pos="0 0 2"/><geom name="floor" type="plane" size="1 1 .01"/>
<body name="obj" mocap="true" pos="0.1 -0.05 0"><geom name="a" type="box" size="0.06 0.02 0.03" pos="0 0 0.03"/>
<geom name="b" type="box" size="0.02 0.04 0.03" pos="0.04 0.06 0.03"/></body>
<camera name="cam" pos="0.45 -0.45 0.55" xyaxes="0.707 0.707 0 -0.45 0.45 0.77"/></worldbody></mujoco>"""


@pytest.fixture(scope="module")
def scene():
    model = mujoco.MjModel.from_xml_string(SCENE)
    return model, mujoco.MjData(model), MujocoRGBDCamera(model, "cam")


def _box_distance(points, data, model, gid):
    """Unsigned distance of world points to the surface of box geom ``gid``."""
    R, c, h = data.geom_xmat[gid].reshape(3, 3), data.geom_xpos[gid], model.geom_size[gid]
    q = np.abs((points - c) @ R)
    inside = (q <= h).all(1)
    return np.where(inside, (h - q).min(1), np.linalg.norm(np.maximum(q - h, 0), axis=1))


def _render_cloud(scene, T):
    model, data, cam = scene
    data.mocap_pos[0] = T[:3, 3]
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, T[:3, :3].reshape(-1))
    data.mocap_quat[0] = quat
    mujoco.mj_forward(model, data)
    geoms = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("a", "b")]
    return cam.render(data).points(geoms), geoms


def test_depth_to_cloud_lies_on_the_simulated_geometry(scene):
    """Back-projected masked depth lands on the boxes' true surfaces (float32 depth: ~1e-7 m)."""
    model, data, _ = scene
    points, geoms = _render_cloud(scene, yaw_transform(0.4, (0.1, -0.05, 0.0)))
    assert len(points) > 500
    dist = np.minimum(*(_box_distance(points, data, model, g) for g in geoms))
    assert dist.max() < 1e-4, dist.max()


def test_depth_to_points_camera_frame_and_bad_input():
    K = np.array([[100.0, 0, 2], [0, 100.0, 2], [0, 0, 1]])
    depth = np.full((4, 4), 2.0)
    depth[0, 0], depth[1, 1] = 0.0, np.nan  # no return / invalid: dropped
    p = depth_to_points(depth, K)
    assert p.shape == (14, 3) and np.allclose(p[:, 2], 2.0)
    # pixel (u=2, v=2) has its centre at (2.5, 2.5): x = y = 0.5 / 100 * 2
    assert np.allclose(p[(np.abs(p[:, 0] - 0.01) < 1e-9) & (np.abs(p[:, 1] - 0.01) < 1e-9)], [0.01, 0.01, 2.0])
    with pytest.raises(ValueError, match="mask"):
        depth_to_points(depth, K, mask=np.ones((3, 3), bool))


def _mug(rng, n=3000):
    th, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 0.09, n)
    wall = np.stack([0.04 * np.cos(th), 0.04 * np.sin(th), z], 1)
    handle = rng.uniform([0.04, -0.006, 0.02], [0.07, 0.006, 0.07], (n // 3, 3))
    return np.concatenate([wall, handle])


@pytest.mark.parametrize("dof", [4, 6])
def test_pose_estimation_recovers_a_known_transform(dof):
    """A mug-like cloud moved by a random yaw and translation (and, for 6-DoF, a tilt up to 15°), 1 mm noise."""
    rng = np.random.default_rng(dof)
    src = _mug(rng)
    for _ in range(3):
        T = yaw_transform(rng.uniform(-np.pi, np.pi), (*rng.uniform(-0.2, 0.2, 2), rng.uniform(0, 0.02)))
        if dof == 6:
            axis = np.array([*rng.normal(size=2), 0.0])
            axis /= np.linalg.norm(axis)
            angle = np.deg2rad(rng.uniform(5, 15))
            K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            T[:3, :3] = (np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K) @ T[:3, :3]
        live = src @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.001, src.shape)
        est = estimate_pose(src, live, dof=dof)
        rot_err = np.degrees(np.arccos(np.clip((np.trace(est.T[:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1)))
        assert np.linalg.norm(est.T[:3, 3] - T[:3, 3]) < 0.005 and rot_err < 3.0, (est, rot_err)


def test_pose_from_two_rendered_partial_views(scene):
    """The same object rendered at two poses by one camera: Δ moves the object's points within 5 mm."""
    T0, T1 = yaw_transform(0.3, (0.0, 0.0, 0.0)), yaw_transform(-0.5, (0.08, -0.06, 0.0))
    (c0, _), (c1, _) = _render_cloud(scene, T0), _render_cloud(scene, T1)
    est = estimate_pose(c0, c1)
    true = T1 @ np.linalg.inv(T0)
    moved_est, moved_true = c0 @ est.T[:3, :3].T + est.T[:3, 3], c0 @ true[:3, :3].T + true[:3, 3]
    assert np.linalg.norm(moved_est - moved_true, axis=1).mean() < 0.005


def test_kabsch_4dof_is_exact_on_paired_points():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(50, 3))
    T = yaw_transform(1.2, (0.3, -0.1, 0.05))
    assert np.allclose(kabsch(p, p @ T[:3, :3].T + T[:3, 3], dof=4), T)


def test_alignment_transfer_by_hand():
    """Object turned 90° about z and moved 10 cm in x: a bottleneck 5 cm in front of it (+x) moves to +y of the new pose."""
    delta = yaw_transform(np.pi / 2, (0.1, 0.0, 0.0))
    T_we = np.eye(4)
    T_we[:3, 3] = [0.05, 0.0, 0.2]
    live = transfer_pose(delta, T_we)
    assert np.allclose(live[:3, 3], [0.1, 0.05, 0.2]) and np.allclose(live[:3, :3], delta[:3, :3])


def test_an_empty_or_tiny_cloud_is_named():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="live_cloud is empty"):
        estimate_pose(_mug(rng), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="out of view"):
        estimate_pose(_mug(rng), rng.normal(0, 0.001, (30, 3)))  # 30 points in one or two voxels
    assert len(voxel_downsample(np.zeros((10, 3)), 0.005)) == 1


def test_interaction_deltas_follow_the_object_wherever_alignment_puts_the_hand():
    """Replaying a demo's end-effector-frame deltas from Δ·T_WE* gives exactly Δ times the demo's own poses."""
    from robozoo.collectors.retrieval import MT3Demo

    rng = np.random.default_rng(0)
    poses = np.stack([yaw_transform(0.1 * t, (0.3 + 0.01 * t, 0.02 * t, 0.2 - 0.01 * t)) for t in range(8)])
    demo = MT3Demo.from_trajectory("pick up the mug", rng.normal(size=(50, 3)), poses, np.r_[[-1.0] * 5, [1.0] * 3],
                                   bottleneck_index=3)
    assert np.allclose(demo.bottleneck, poses[3]) and demo.deltas.shape == (4, 4, 4) and len(demo.gripper) == 5
    assert np.allclose(demo.interaction_targets(demo.bottleneck), poses[3:])  # from its own bottleneck: itself
    delta = yaw_transform(-0.7, (0.05, -0.1, 0.0))
    live = demo.interaction_targets(transfer_pose(delta, demo.bottleneck))
    assert np.allclose(live, delta @ poses[3:])
    with pytest.raises(ValueError, match="bottleneck_index"):
        MT3Demo.from_trajectory("pick up the mug", np.zeros((5, 3)), poses, np.zeros(8), bottleneck_index=7)


def test_alignment_goes_above_the_bottleneck_then_straight_down():
    from robozoo.collectors.retrieval import alignment_waypoints

    start, goal = yaw_transform(0.0, (0.4, 0.0, 0.3)), yaw_transform(1.0, (0.5, 0.2, 0.05))
    path = alignment_waypoints(start, goal, approach_height=0.1, max_step=0.02)
    assert np.allclose(path[-1], goal)
    steps = np.linalg.norm(np.diff(np.concatenate([start[None], path])[:, :3, 3], axis=0), axis=1)
    assert steps.max() <= 0.02 + 1e-9
    down = path[:, :3, 3][np.isclose(path[:, 0, 3], 0.5) & np.isclose(path[:, 1, 3], 0.2)]
    assert np.isclose(down[:, 2].max(), 0.15) and len(down) >= 5  # the pre-approach pose, then the descent
