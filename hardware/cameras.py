"""Cameras behind :class:`~.base.Camera`: OpenCV (RGB), the simulated RGB-D twin, and lazy OAK-D /
RealSense adapters.

- :class:`OpenCVCamera`: ``cv2.VideoCapture`` (a webcam or a video file), RGB only.
- :class:`SimRGBDCamera`: renders a MuJoCo model's camera under EGL
  (:class:`~robozoo.envs.camera.MujocoRGBDCamera`): RGB, depth in metres along the optical axis,
  the same ``K`` a real driver reports, and an optional depth noise model (Gaussian, σ growing
  with the square of the distance as a stereo camera's does, plus dropped pixels).
- :class:`OakDCamera`: a Luxonis OAK-D through ``depthai`` v3: the colour camera (CAM_A) and the
  on-device stereo depth aligned to it, paired by a ``Sync`` node; ``K`` from the device's own
  calibration at the output size.
- :class:`RealSenseCamera`: an Intel RealSense (D4xx) through ``pyrealsense2``: colour and z16
  depth streams, depth aligned to colour (``rs.align``) and scaled by the sensor's depth unit;
  ``K`` from the colour stream's intrinsics.
- :func:`make_camera` ``("opencv" | "sim" | "oakd" | "realsense", ...)``: the OAK-D (``depthai``)
  and RealSense (``pyrealsense2``) SDKs are imported only when chosen; a missing one is a
  :class:`~.base.HardwareError` naming the package to install.

Both SDK adapters return depth in metres with 0 where the sensor has none (what
:func:`~.detection.deproject` skips). Their SDK calls were checked against depthai 3.12 and
pyrealsense2 2.59 (tests/test_hardware.py runs them against fakes of those calls, and
against the real modules' names where the SDK is installed); no device was attached here.
"""

from __future__ import annotations

import importlib
import time

import numpy as np

from .base import Camera, CameraFrame, HardwareError

__all__ = ["OpenCVCamera", "SimRGBDCamera", "OakDCamera", "RealSenseCamera", "DepthNoise", "make_camera", "SDKS"]

#: camera kind -> (module, pip package) of its optional SDK.
SDKS = {"oakd": ("depthai", "depthai"), "realsense": ("pyrealsense2", "pyrealsense2")}


class OpenCVCamera(Camera):
    """``cv2.VideoCapture(index_or_path)``; ``K`` from ``fx`` (default: a 60° horizontal field of view)."""

    def __init__(self, source: int | str = 0, *, fx: float | None = None):
        super().__init__()
        self.source, self.fx, self._cap = source, fx, None

    @property
    def is_connected(self) -> bool:
        return self._cap is not None

    def connect(self) -> None:
        import cv2

        cap = cv2.VideoCapture(self.source)
        if not cap.isOpened():
            raise HardwareError(f"OpenCVCamera: cannot open {self.source!r}; check the device index "
                                "(ls /dev/video*) or the file path, and that no other program holds it")
        self._cap = cap

    def _grab(self) -> CameraFrame:
        import cv2

        ok, bgr = self._cap.read()
        if not ok or bgr is None:
            raise HardwareError(f"OpenCVCamera {self.source!r}: no frame (end of stream or the camera stopped)")
        h, w = bgr.shape[:2]
        fx = self.fx or w / (2 * np.tan(np.radians(30)))
        K = np.array([[fx, 0, w / 2], [0, fx, h / 2], [0, 0, 1.0]])
        return CameraFrame(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), None, K, time.monotonic())

    def disconnect(self) -> None:
        super().disconnect()
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class DepthNoise:
    """Depth noise of a stereo camera: ``z + N(0, (sigma_at_1m · z²)²)``, and a fraction ``dropout`` of
    pixels lost (0, as real cameras report no depth)."""

    def __init__(self, sigma_at_1m: float = 0.002, dropout: float = 0.0, seed: int = 0):
        self.sigma_at_1m, self.dropout = sigma_at_1m, dropout
        self.rng = np.random.default_rng(seed)

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        noisy = depth + self.rng.standard_normal(depth.shape) * self.sigma_at_1m * depth ** 2
        if self.dropout:
            noisy[self.rng.random(depth.shape) < self.dropout] = 0.0
        return np.where(depth > 0, noisy, 0.0)


class SimRGBDCamera(Camera):
    """A MuJoCo camera as a depth camera: ``data_fn()`` returns the ``MjData`` to render (current kinematics).

    ``T_world_cam`` (OpenCV axes) is the camera's true pose, what a calibration should recover;
    ``frame.depth`` is in metres with ``noise`` applied.
    """

    def __init__(self, model, data_fn, camera: str, width: int = 320, height: int = 240,
                 noise: DepthNoise | None = None):
        super().__init__()
        self.model, self.data_fn, self.camera, self.size, self.noise = model, data_fn, camera, (width, height), noise
        self._cam = None
        self.last = None

    @property
    def is_connected(self) -> bool:
        return self._cam is not None

    def connect(self) -> None:
        from ..envs.camera import MujocoRGBDCamera

        self._cam = MujocoRGBDCamera(self.model, self.camera, *self.size)

    def _grab(self) -> CameraFrame:
        frame = self._cam.render(self.data_fn())
        self.last = frame  # geom masks and the true pose, for tests and ground truth
        depth = self.noise(frame.depth) if self.noise is not None else frame.depth
        return CameraFrame(frame.rgb, depth, frame.K, time.monotonic())

    @property
    def T_world_cam(self) -> np.ndarray:
        from ..envs.camera import camera_pose

        return camera_pose(self.model, self.data_fn(), self.camera)

    def disconnect(self) -> None:
        super().disconnect()
        if self._cam is not None:
            self._cam.close()
            self._cam = None


class OakDCamera(Camera):
    """A Luxonis OAK-D (depthai v3): RGB from CAM_A and stereo depth aligned to it, ``size`` ``(W, H)``."""

    def __init__(self, size: tuple[int, int] = (640, 400), fps: float = 30.0, timeout_s: float = 2.0):
        super().__init__()
        self.size, self.fps, self.timeout_s = (int(size[0]), int(size[1])), float(fps), float(timeout_s)
        self._pipeline = self._queue = self.K = None

    @property
    def is_connected(self) -> bool:
        return self._pipeline is not None

    def connect(self) -> None:
        dai = _sdk("oakd")
        try:
            pipeline = dai.Pipeline()  # opens the first OAK device found
            cam = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
            rgb = cam.requestOutput(self.size, dai.ImgFrame.Type.RGB888i, fps=self.fps)
            stereo = pipeline.create(dai.node.StereoDepth).build(
                autoCreateCameras=True, presetMode=dai.node.StereoDepth.PresetMode.ROBOTICS, size=self.size, fps=self.fps)
            stereo.setDepthAlign(dai.CameraBoardSocket.CAM_A)  # depth pixels on the colour camera's grid
            stereo.setOutputSize(*self.size)
            sync = pipeline.create(dai.node.Sync)
            rgb.link(sync.inputs["rgb"])
            stereo.depth.link(sync.inputs["depth"])
            queue = sync.out.createOutputQueue()
            calib = pipeline.getDefaultDevice().readCalibration()
            K = np.asarray(calib.getCameraIntrinsics(dai.CameraBoardSocket.CAM_A, *self.size), dtype=float)
            pipeline.start()
        except RuntimeError as e:  # depthai raises RuntimeError for "no device", "device busy", ...
            raise HardwareError(f"OakDCamera: could not start the OAK-D ({e}); check the USB cable (USB3), that no "
                                "other program holds the device, and the udev rules (Luxonis' install docs)") from e
        self._pipeline, self._queue, self.K = pipeline, queue, K

    def _grab(self) -> CameraFrame:
        from datetime import timedelta

        group = self._queue.get(timedelta(seconds=self.timeout_s))
        if group is None:
            raise HardwareError(f"OakDCamera: no frame pair in {self.timeout_s} s; the device stopped streaming "
                                "(check the cable and power) or the pipeline was stopped")
        rgb = np.ascontiguousarray(group["rgb"].getFrame()[..., :3], dtype=np.uint8)  # RGB888i: interleaved RGB
        depth = group["depth"].getFrame().astype(np.float32) / 1000.0  # uint16 mm -> m; 0 stays 0 (no depth)
        return CameraFrame(rgb, depth, self.K.copy(), time.monotonic())

    def disconnect(self) -> None:
        super().disconnect()
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = self._queue = None


class RealSenseCamera(Camera):
    """An Intel RealSense (pyrealsense2): colour + depth aligned to colour, ``size`` ``(W, H)`` at ``fps``."""

    def __init__(self, size: tuple[int, int] = (640, 480), fps: int = 30, timeout_s: float = 2.0,
                 serial: str | None = None):
        super().__init__()
        self.size, self.fps, self.timeout_s, self.serial = (int(size[0]), int(size[1])), int(fps), float(timeout_s), serial
        self._pipeline = self._align = self.K = None
        self._depth_scale = 0.001

    @property
    def is_connected(self) -> bool:
        return self._pipeline is not None

    def connect(self) -> None:
        rs = _sdk("realsense")
        w, h = self.size
        config = rs.config()
        if self.serial:
            config.enable_device(self.serial)
        config.enable_stream(rs.stream.color, w, h, rs.format.rgb8, self.fps)
        config.enable_stream(rs.stream.depth, w, h, rs.format.z16, self.fps)
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(config)
        except RuntimeError as e:  # "No device connected", "Couldn't resolve requests", ...
            raise HardwareError(f"RealSenseCamera: could not start the camera ({e}); check the USB3 cable, the "
                                f"serial ({self.serial!r}) and that {w}x{h} at {self.fps} fps is a mode it has") from e
        self._depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())  # m per z16 unit
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.K = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
        self._pipeline, self._align = pipeline, rs.align(rs.stream.color)

    def _grab(self) -> CameraFrame:
        ok, frames = self._pipeline.try_wait_for_frames(int(self.timeout_s * 1000))
        if not ok:
            raise HardwareError(f"RealSenseCamera: no frames in {self.timeout_s} s; the camera stopped streaming "
                                "(check the cable and power)")
        frames = self._align.process(frames)  # depth resampled onto the colour camera's pixels
        color, depth = frames.get_color_frame(), frames.get_depth_frame()
        if not color or not depth:
            raise HardwareError("RealSenseCamera: a frame set without colour or depth; both streams must be enabled")
        rgb = np.asanyarray(color.get_data()).copy()
        depth_m = np.asanyarray(depth.get_data()).astype(np.float32) * self._depth_scale  # 0: no depth
        return CameraFrame(rgb, depth_m, self.K.copy(), time.monotonic())

    def disconnect(self) -> None:
        super().disconnect()
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = self._align = None


def _sdk(kind: str):
    module, package = SDKS[kind]
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise HardwareError(f"camera {kind!r} needs the {module} SDK, which is not installed: pip install {package} "
                            "(it is optional; robozoo does not install it)") from e


def make_camera(kind: str, **options) -> Camera:
    """A camera by kind: ``opencv`` (``source=``), ``sim`` (``model=, data_fn=, camera=``), ``oakd``, ``realsense``."""
    if kind == "opencv":
        return OpenCVCamera(**options)
    if kind == "sim":
        return SimRGBDCamera(**options)
    if kind in SDKS:
        _sdk(kind)  # a clear error when it is missing, before anything is built
        return (OakDCamera if kind == "oakd" else RealSenseCamera)(**options)
    raise ValueError(f"make_camera: unknown kind {kind!r}; the kinds are opencv, sim, {', '.join(SDKS)}")
