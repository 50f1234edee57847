"""hardware/: the Braccio protocol end to end against the fake board on a pty, and every safety limit."""

import logging
import threading
import time

import pytest

from robozoo.hardware import LIMITS, BraccioDriver, BraccioRobot, HardwareError, SafeRobot, SafetyLimits, braccio_fk
from robozoo.hardware.braccio import format_move, parse_reply
from robozoo.hardware.fake_braccio import HOME, FakeBraccio

TARGET = {"base": 100, "shoulder": 80, "elbow": 100, "wrist": 95, "roll": 90, "gripper": 40}


@pytest.fixture
def fake():
    with FakeBraccio(time_scale=0.01) as board:
        yield board


def test_move_and_read_back_over_the_fake_board(fake):
    drv = BraccioDriver(fake.port, timeout=0.5)
    drv.connect()
    assert drv.angles == {j: float(v) for j, v in HOME.items()}
    assert drv.move(TARGET, step_delay=20) == {j: float(v) for j, v in TARGET.items()}
    assert drv.read() == {j: float(v) for j, v in TARGET.items()} and fake.angles == TARGET
    assert fake.received[-2:] == ["M 100 80 100 95 90 40 20", "R"]
    drv.disconnect()
    threading.Timer(0.1, fake.reset).start()  # re-opening the port resets the board: READY again
    drv.connect()
    assert drv.read()["gripper"] == 40.0
    drv.disconnect()


def test_error_replies_garbage_silence_and_a_missing_port(fake):
    drv = BraccioDriver(fake.port, timeout=0.1, retries=1)
    drv.connect()
    n = len(fake.received)
    with pytest.raises(ValueError, match="outside the servo limits: shoulder=170.0"):
        drv.move({**TARGET, "shoulder": 170})
    assert len(fake.received) == n  # refused before anything was sent
    with pytest.raises(HardwareError, match="refused the command: out of range"):
        drv._command("M 90 90 90 90 90 200 20", "OK")  # the board refuses it too
    with pytest.raises(HardwareError, match="refused the command: malformed"):
        drv._command("M 1 2", "OK")
    fake.garbage = True
    with pytest.raises(HardwareError, match="unexpected reply"):
        drv.read()
    fake.garbage, fake.silent = False, True
    t0 = time.monotonic()
    with pytest.raises(HardwareError, match="no reply to 'R' after 2 tries"):
        drv.read()
    assert time.monotonic() - t0 < 2.0
    drv.disconnect()
    with pytest.raises(HardwareError, match="cannot open serial port '/dev/no-such-port'"):
        BraccioDriver("/dev/no-such-port").connect()
    with pytest.raises(HardwareError, match="unexpected reply"):
        parse_reply("OK 1 2 3", "OK")
    assert format_move(HOME, 20) == "M 90 90 90 90 90 73 20"


def test_every_safety_limit_clamps_or_refuses_and_logs(fake, caplog):
    joints = {f"{j}.pos": lim for j, lim in LIMITS.items()}
    upright = braccio_fk({f"{j}.pos": 90 for j in LIMITS})
    limits = SafetyLimits(joints, max_relative_target=15, workspace=([-0.6, -0.6, 0.05], [0.6, 0.6, 0.6]),
                          fk=braccio_fk, min_period=0.05)
    robot = SafeRobot(BraccioRobot(fake.port, timeout=0.5), limits)
    with robot, caplog.at_level(logging.WARNING):
        home = robot.get_observation()
        sent = robot.send_action({**home, "shoulder.pos": 170.0})  # outside the joint range, and a 75 deg step
        assert sent["shoulder.pos"] == 105.0 and fake.angles["shoulder"] == 105
        assert any("joint limits" in v for v in limits.violations) and any("max_relative_target" in v
                                                                          for v in limits.violations)
        time.sleep(0.06)
        n = len(fake.received)
        low = {**robot.get_observation(), "shoulder.pos": 105.0, "elbow.pos": 0.0, "wrist.pos": 0.0}  # tip at 3.6 cm
        assert braccio_fk(low)[2] < 0.05
        robot.limits.max_relative_target = None
        assert robot.send_action(low) == robot.get_observation() and "refused" in limits.violations[-1]
        assert not [r for r in fake.received[n:] if r.startswith("M")]  # nothing reached the motors
        robot.send_action(robot.get_observation())
        assert "min_period" in limits.violations[-1]  # too fast after the last command
        time.sleep(0.06)
        robot.send_action({**home, "base.pos": float("nan")})
        assert "non-finite" in limits.violations[-1]
        assert any("safety:" in r.getMessage() for r in caplog.records)
    assert abs(upright[2] - 0.5165) < 1e-9  # the Braccio upright


def test_the_watchdog_stops_the_arm_when_commands_stop(fake):
    robot = SafeRobot(BraccioRobot(fake.port, timeout=0.5), SafetyLimits(
        {f"{j}.pos": lim for j, lim in LIMITS.items()}, watchdog_s=0.2))
    with robot:
        robot.send_action({f"{j}.pos": float(v) for j, v in TARGET.items()})
        time.sleep(0.6)
        assert robot.stopped_by_watchdog >= 1 and "watchdog" in robot.violations[0]
        assert fake.received[-1].startswith("M 100 80 100 95 90 40")  # the stop: hold where it is


def test_deprojection_by_hand_and_without_depth():
    import numpy as np

    from robozoo.hardware.detection import Detection, deproject

    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    mask = np.zeros((80, 100), bool)
    mask[39, 59] = True
    depth = np.ones((80, 100))
    det = Detection((59, 39, 60, 40), mask)
    np.testing.assert_allclose(deproject(det, depth, K), [0.095, -0.005, 1.0])  # 1 m * K^-1 [59.5, 39.5, 1]
    T = np.eye(4)
    T[0, 3] = 1.0
    np.testing.assert_allclose(deproject(det, depth, K, T), [1.095, -0.005, 1.0])
    with pytest.raises(HardwareError, match="no valid depth"):
        deproject(det, np.zeros_like(depth), K)


def test_the_simulated_depth_camera_finds_a_red_box_in_3d():
    import mujoco
    import numpy as np

    from robozoo.hardware.cameras import DepthNoise, SimRGBDCamera
    from robozoo.hardware.detection import ColorDetector, deproject

    spec = mujoco.MjSpec()
    spec.worldbody.add_light(pos=[0, 0, 2], dir=[0, 0, -1])
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.01], rgba=[0.9, 0.9, 0.9, 1])
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.02, 0.02], pos=[0.1, -0.05, 0.02],
                            rgba=[0.9, 0.05, 0.05, 1])
    spec.worldbody.add_camera(name="cam", pos=[0.6, 0, 0.6], xyaxes=[0, 1, 0, -0.707, 0, 0.707])
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    errors = []
    for noise in (None, DepthNoise(0.005, dropout=0.1)):
        with SimRGBDCamera(model, lambda: data, "cam", noise=noise) as cam:
            frame = cam.read()
            (det,) = ColorDetector()(frame.rgb)
            errors.append(np.linalg.norm(deproject(det, frame.depth, frame.K, cam.T_world_cam) - [0.1, -0.05, 0.02]))
    assert errors[0] < 0.025 and errors[1] < 0.03  # the visible faces' points, within the box's half-size
    assert ColorDetector()(np.full((10, 10, 3), 200, np.uint8)) == []


def test_missing_sdks_cameras_and_frames_are_named(tmp_path):
    from robozoo.hardware.cameras import OpenCVCamera, make_camera

    pytest.importorskip("cv2")
    with pytest.raises(HardwareError, match="pip install depthai"):
        make_camera("oakd")
    with pytest.raises(HardwareError, match="cannot open"):
        OpenCVCamera(str(tmp_path / "no_such_video.mp4")).connect()
    with pytest.raises(ValueError, match="unknown kind"):
        make_camera("kinect")
