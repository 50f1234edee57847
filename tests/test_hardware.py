"""hardware/: the Braccio protocol end to end against the fake board on a pty, and every safety limit."""

import logging
import sys
import threading
import time

import numpy as np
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
        deadline = time.monotonic() + 10.0  # a loaded CI machine: poll, not a fixed sleep
        while not (robot.stopped_by_watchdog and fake.received[-1].startswith("M")) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # more silence: the watchdog fires once per silence, not again
        assert robot.stopped_by_watchdog == 1 and "watchdog" in robot.violations[0]
        assert fake.received[-1].startswith("M 100 80 100 95 90 40")  # the stop: hold where it is
        robot.send_action({f"{j}.pos": float(v) for j, v in TARGET.items()})  # a command re-arms it
        deadline = time.monotonic() + 10.0
        while robot.stopped_by_watchdog < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert robot.stopped_by_watchdog == 2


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


def _board_scene(tmp_path, board):
    import cv2
    import mujoco

    cv2.imwrite(str(tmp_path / "board.png"), board.generateImage((1050, 750), marginSize=0))
    spec = mujoco.MjSpec()
    spec.worldbody.add_light(pos=[0, 0, 2], dir=[0, 0, -1])
    spec.add_texture(name="board", type=mujoco.mjtTexture.mjTEXTURE_2D, file=str(tmp_path / "board.png"))
    spec.add_material(name="board").textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "board"
    # 7 x 5 squares of 3 cm on a box's top face; MuJoCo maps the image's top row to the face's +y edge, so
    # the board's frame (OpenCV: origin at the image's top-left corner, x right, y down) is T_WORLD_BOARD
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.105, 0.075, 0.001], pos=[0, 0, 0.001],
                            material="board")
    spec.worldbody.add_camera(name="cam", pos=[0.0, -0.25, 0.45], xyaxes=[1, 0, 0, 0, 0.87, 0.5])
    return spec.compile()


def test_calibration_recovers_the_simulated_cameras_intrinsics_and_extrinsic(tmp_path):
    import mujoco
    import numpy as np
    from scipy.spatial.transform import Rotation

    from robozoo.envs.camera import MujocoRGBDCamera, camera_intrinsics, camera_pose
    from robozoo.hardware.calibration import (board_pose, calibrate_intrinsics, charuco_board, load_calibration,
                                              pose_error, save_calibration)

    board = charuco_board((7, 5), 0.03, 0.022)
    model = _board_scene(tmp_path, board)
    data = mujoco.MjData(model)
    cam = MujocoRGBDCamera(model, "cam", 640, 480)
    rng, views = np.random.default_rng(0), []
    for _ in range(10):  # views from around the board, each looking at it
        pos = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.3, -0.15), rng.uniform(0.35, 0.5)])
        z = pos - [rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0]
        z /= np.linalg.norm(z)
        x = np.cross([0, 0, 1], z)
        x /= np.linalg.norm(x)
        q = Rotation.from_matrix(np.stack([x, np.cross(z, x), z], 1)).as_quat()
        model.cam_pos[0], model.cam_quat[0] = pos, [q[3], q[0], q[1], q[2]]
        mujoco.mj_forward(model, data)
        views.append(cam.render(data).rgb)
    K, dist, rms = calibrate_intrinsics(views, board, distortion=False)
    K_true = camera_intrinsics(model, "cam", 640, 480)
    assert rms < 0.5 and abs(K[0, 0] / K_true[0, 0] - 1) < 0.02 and np.abs(K[:2, 2] - K_true[:2, 2]).max() < 5
    T_world_board = np.array([[1, 0, 0, -0.105], [0, -1, 0, 0.075], [0, 0, -1, 0.002], [0, 0, 0, 1.0]])
    true = camera_pose(model, data, "cam")
    mm, deg = pose_error(T_world_board @ np.linalg.inv(board_pose(views[-1], board, K_true)), true)
    assert mm <= 5 and deg <= 1  # the extrinsic, with the camera's own intrinsics (as an OAK-D reports them)
    path = save_calibration(tmp_path / "calib.json", K=K, dist=dist, T_base_cam=true)
    np.testing.assert_allclose(load_calibration(path)["T_base_cam"], true)
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(HardwareError, match="not a robozoo calibration file"):
        load_calibration(tmp_path / "bad.json")
    cam.close()


def test_eye_to_hand_recovers_a_known_camera_pose():
    import numpy as np
    from scipy.spatial.transform import Rotation

    from robozoo.hardware.calibration import eye_to_hand, pose_error

    rng = np.random.default_rng(1)

    def pose(rotvec, t):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = Rotation.from_rotvec(rotvec).as_matrix(), t
        return T

    T_base_cam = pose([2.2, 0.1, -0.3], [0.6, 0.1, 0.5])
    T_gripper_board = pose([0.1, -0.2, 0.3], [0.0, 0.02, 0.05])
    grippers = [pose(rng.normal(0, 0.5, 3), rng.uniform([0.2, -0.2, 0.1], [0.4, 0.2, 0.3])) for _ in range(8)]
    boards = [np.linalg.inv(T_base_cam) @ G @ T_gripper_board for G in grippers]
    mm, deg = pose_error(eye_to_hand(grippers, boards), T_base_cam)
    assert mm < 1 and deg < 0.1
    with pytest.raises(ValueError, match=">= 3 paired poses"):
        eye_to_hand(grippers[:2], boards[:2])


@pytest.fixture(scope="module")
def twin():
    from robozoo.envs import make_env

    env = make_env("twin:braccio", tolerance=0.02)
    env.set_seed(0)
    yield env
    env.close()


def test_the_twin_calibrates_its_camera_and_detects_the_object_in_3d(twin):
    import numpy as np

    from robozoo.hardware.calibration import pose_error

    mm, deg = pose_error(twin.T_base_cam, twin.camera.T_world_cam)
    assert mm <= 5 and deg <= 1  # T_base_cam from one view of the table's ChArUco board
    errors = []
    for _ in range(3):
        td = twin.reset()
        obs = td["observation"][0].double().numpy()
        np.testing.assert_allclose(obs[7:], twin._target)  # the observed target is the detected one
        errors.append(np.linalg.norm(obs[7:] - twin.approach - twin.twin.object_position))  # the pre-grasp point
    assert max(errors) < 0.015, errors  # the thesis' camera: ~9.45 mm


def test_the_twin_steps_through_the_driver_with_whole_degree_servos(twin):
    import numpy as np
    import torch

    from robozoo.hardware.twin import servo_to_q

    td = twin.reset()
    q0 = td["observation"][0, :4].double().numpy()
    n = len(twin._fake.received)
    td["action"] = torch.tensor([[1.0, -0.5, 0.0, 0.25]])
    out = twin.step(td)["next"]
    q1 = out["observation"][0, :4].double().numpy()
    sent = twin._fake.received[n:]
    assert sent[0] == "R" and sent[1].startswith("M ")  # the safety layer reads the arm, then the move goes out
    step = np.degrees(q1 - q0)
    expected = np.degrees(np.clip(q0 + np.array([1.0, -0.5, 0.0, 0.25]) * 0.15, twin.arm.low, twin.arm.high) - q0)
    assert np.abs(step - expected).max() <= 0.5 + 1e-9  # whole degrees: within half a degree of the command
    np.testing.assert_allclose(servo_to_q(twin._angles), q1, atol=1e-6)
    np.testing.assert_allclose(out["observation"][0, 4:7].double().numpy(), twin.twin.tip, atol=1e-6)  # FK = twin
    with pytest.raises(ValueError, match="non-finite entries.*nothing was sent"):
        td["action"] = torch.tensor([[float("nan"), 0.0, 0.0, 0.0]])
        twin.step(td)
    assert len(twin._fake.received) == n + 2  # the NaN command never reached the board


def test_the_model_learns_what_the_arm_did_not_what_the_safety_layer_refused(twin):
    """applied_action is (q' - q) / max_delta, so a refused command (the tip pushed under the table) is 0 there,
    and trainers.model_rows gives the dynamics model that action instead of the command."""
    import torch

    from robozoo.trainers import model_rows

    td = twin.reset()
    command = torch.tensor([[0.0, -1.0, -1.0, -1.0]])  # fold the arm down onto the table
    refused = 0
    for _ in range(30):
        before = len(twin.robot.violations)
        td["action"] = command
        td = twin.step(td)
        nxt = td["next"]
        applied = (nxt["observation"][0, :4] - td["observation"][0, :4]) / twin.max_delta
        assert torch.allclose(nxt["applied_action"][0], applied, atol=1e-5)
        if len(twin.robot.violations) > before:
            refused += 1
            assert not torch.allclose(nxt["applied_action"], command)  # the arm did not do what was asked
            rows = model_rows(td)
            assert torch.equal(rows["action"], nxt["applied_action"].reshape(1, 4))
        if nxt["done"].any():
            break
        td = nxt
    assert refused > 0  # the safety layer stepped in at least once


def test_analytic_ik_reaches_detected_objects_on_the_twin(tmp_path):
    from robozoo.recipes.mbrl_arm import Config, main

    result = main(Config(task="twin:braccio", model="ik", eval_episodes=3, smoke=True, out=str(tmp_path / "ik")))
    assert result["success_rate"] >= 0.8 and result["detection_error_mm_max"] < 15


def test_braccio_env_bad_options():
    from robozoo.envs import EnvOptionError, make_env

    with pytest.raises(HardwareError, match="cannot open serial port '/dev/nonexistent'"):
        make_env("real:braccio", port="/dev/nonexistent", target=(0.0, 0.25, 0.02))
    with pytest.raises(EnvOptionError, match="give target"):
        make_env("real:braccio", port="/dev/nonexistent")
    with pytest.raises(EnvOptionError, match="needs calibration=PATH"):
        make_env("real:braccio", camera="oakd")
    with pytest.raises(EnvOptionError, match="camera must be one of"):
        make_env("twin:braccio", camera="kinect")
    with pytest.raises(EnvOptionError, match="one arm: num_envs must be 1"):
        make_env("twin:braccio", camera="none", num_envs=4)


# -- the OAK-D and RealSense adapters, against fakes of exactly the SDK calls they make ---------------

class _Out:
    def __init__(self, log, name):
        self.log, self.name = log, name

    def link(self, inp):
        self.log.append(("link", self.name, inp))

    def createOutputQueue(self):
        return self.queue


class _Queue:
    def __init__(self, groups):
        self.groups = list(groups)

    def get(self, timeout):
        return self.groups.pop(0) if self.groups else None  # depthai: None once the timeout passes


class _Img:
    def __init__(self, a):
        self.a = a

    def getFrame(self):
        return self.a


def _fake_depthai(rgb, depth_mm, fail=None):
    import types

    log = []
    K = [[500.0, 0.0, 320.0], [0.0, 501.0, 200.0], [0.0, 0.0, 1.0]]

    class Camera:
        def build(self, socket):
            log.append(("camera", socket))
            return self

        def requestOutput(self, size, type, fps=None):
            log.append(("rgb_output", size, type))
            return _Out(log, "rgb")

    class StereoDepth:
        PresetMode = types.SimpleNamespace(ROBOTICS="ROBOTICS")

        def build(self, autoCreateCameras, presetMode, size, fps):
            log.append(("stereo", autoCreateCameras, presetMode, size))
            self.depth = _Out(log, "depth")
            return self

        def setDepthAlign(self, socket):
            log.append(("align", socket))

        def setOutputSize(self, w, h):
            log.append(("depth_size", (w, h)))

    class Sync:
        inputs = {"rgb": "sync.rgb", "depth": "sync.depth"}

        def __init__(self):
            self.out = _Out(log, "sync")
            self.out.queue = _Queue([{"rgb": _Img(rgb), "depth": _Img(depth_mm)}])

    class Pipeline:
        def __init__(self):
            if fail:
                raise RuntimeError(fail)

        def create(self, kind):
            return kind()

        def getDefaultDevice(self):
            calib = types.SimpleNamespace(getCameraIntrinsics=lambda socket, w, h: log.append(("K", socket, w, h)) or K)
            return types.SimpleNamespace(readCalibration=lambda: calib)

        def start(self):
            log.append(("start",))

        def stop(self):
            log.append(("stop",))

    dai = types.SimpleNamespace(Pipeline=Pipeline, node=types.SimpleNamespace(Camera=Camera, StereoDepth=StereoDepth,
                                                                              Sync=Sync),
                                CameraBoardSocket=types.SimpleNamespace(CAM_A="CAM_A"),
                                ImgFrame=types.SimpleNamespace(Type=types.SimpleNamespace(RGB888i="RGB888i")))
    return dai, log, np.array(K)


def test_oakd_adapter_pairs_aligned_depth_in_metres_with_rgb_and_the_devices_K(monkeypatch):
    from robozoo.hardware.cameras import make_camera

    rgb = np.random.default_rng(0).integers(0, 255, (400, 640, 3), dtype=np.uint8)
    depth_mm = np.full((400, 640), 1234, np.uint16)
    depth_mm[0, :10] = 0  # no stereo match there
    dai, log, K = _fake_depthai(rgb, depth_mm)
    monkeypatch.setitem(sys.modules, "depthai", dai)
    cam = make_camera("oakd", size=(640, 400), timeout_s=0.1)
    cam.connect()
    frame = cam.read()
    assert np.array_equal(frame.rgb, rgb) and frame.rgb.dtype == np.uint8
    assert frame.depth.dtype == np.float32 and np.allclose(frame.depth[1], 1.234) and (frame.depth[0, :10] == 0).all()
    assert np.array_equal(frame.K, K)
    assert ("align", "CAM_A") in log and ("K", "CAM_A", 640, 400) in log and ("depth_size", (640, 400)) in log
    assert ("link", "rgb", "sync.rgb") in log and ("link", "depth", "sync.depth") in log
    with pytest.raises(HardwareError, match="no frame pair in 0.1 s"):
        cam.read()  # the queue is empty: the timeout is an error that says what to check
    cam.disconnect()
    assert log[-1] == ("stop",) and not cam.is_connected
    dai, _, _ = _fake_depthai(rgb, depth_mm, fail="No available devices")
    monkeypatch.setitem(sys.modules, "depthai", dai)
    with pytest.raises(HardwareError, match="No available devices.*USB"):
        make_camera("oakd").connect()


def test_realsense_adapter_aligns_depth_to_colour_and_scales_it_by_the_depth_unit(monkeypatch):
    import types

    from robozoo.hardware.cameras import make_camera

    log = []
    rgb = np.random.default_rng(1).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    z16 = np.full((480, 640), 4000, np.uint16)
    z16[5, 5] = 0
    frameset = types.SimpleNamespace(get_color_frame=lambda: types.SimpleNamespace(get_data=lambda: rgb),
                                     get_depth_frame=lambda: types.SimpleNamespace(get_data=lambda: z16))
    intr = types.SimpleNamespace(fx=610.0, fy=611.0, ppx=321.0, ppy=239.0)
    stream = types.SimpleNamespace(color="color", depth="depth")
    fmt = types.SimpleNamespace(rgb8="rgb8", z16="z16")

    class Config:
        def enable_stream(self, *args):
            log.append(("stream", *args))

        def enable_device(self, serial):
            log.append(("device", serial))

    class Pipeline:
        sets = [(True, frameset), (False, None)]

        def start(self, config):
            sensor = types.SimpleNamespace(get_depth_scale=lambda: 0.00025)  # a D405's unit: 0.25 mm
            video = types.SimpleNamespace(get_intrinsics=lambda: intr)
            return types.SimpleNamespace(get_device=lambda: types.SimpleNamespace(first_depth_sensor=lambda: sensor),
                                         get_stream=lambda s: types.SimpleNamespace(as_video_stream_profile=lambda: video))

        def try_wait_for_frames(self, timeout_ms):
            return self.sets.pop(0)

        def stop(self):
            log.append(("stop",))

    class Align:
        def __init__(self, to):
            log.append(("align", to))

        def process(self, frames):
            return frames

    rs = types.SimpleNamespace(config=Config, pipeline=Pipeline, align=Align, stream=stream, format=fmt)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    cam = make_camera("realsense", serial="123", timeout_s=0.1)
    cam.connect()
    frame = cam.read()
    assert ("stream", "color", 640, 480, "rgb8", 30) in log and ("stream", "depth", 640, 480, "z16", 30) in log
    assert ("device", "123") in log and ("align", "color") in log
    assert np.array_equal(frame.rgb, rgb) and np.allclose(frame.depth[0, 0], 1.0) and frame.depth[5, 5] == 0
    assert np.array_equal(frame.K, [[610.0, 0, 321.0], [0, 611.0, 239.0], [0, 0, 1]])
    with pytest.raises(HardwareError, match="no frames in 0.1 s"):
        cam.read()
    cam.disconnect()
    assert log[-1] == ("stop",)
