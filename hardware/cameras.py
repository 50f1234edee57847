"""Cameras behind :class:`~.base.Camera`: OpenCV (RGB), the simulated RGB-D twin, and lazy OAK-D /
RealSense adapters.

- :class:`OpenCVCamera`: ``cv2.VideoCapture`` (a webcam or a video file), RGB only.
- :class:`SimRGBDCamera`: renders a MuJoCo model's camera under EGL
  (:class:`~robozoo.envs.camera.MujocoRGBDCamera`): RGB, depth in metres along the optical axis,
  the same ``K`` a real driver reports, and an optional depth noise model (Gaussian, σ growing
  with the square of the distance as a stereo camera's does, plus dropped pixels).
- :func:`make_camera` ``("opencv" | "sim" | "oakd" | "realsense", ...)``: the OAK-D (``depthai``)
  and RealSense (``pyrealsense2``) SDKs are imported only when chosen; a missing one is a
  :class:`~.base.HardwareError` naming the package to install.
"""

from __future__ import annotations

import importlib
import time

import numpy as np

from .base import Camera, CameraFrame, HardwareError

__all__ = ["OpenCVCamera", "SimRGBDCamera", "DepthNoise", "make_camera", "SDKS"]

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
        _sdk(kind)  # a clear error when it is missing
        raise HardwareError(f"camera {kind!r}: the {SDKS[kind][0]} adapter is not written yet (issue 16); use "
                            "'opencv' or 'sim'")
    raise ValueError(f"make_camera: unknown kind {kind!r}; the kinds are opencv, sim, {', '.join(SDKS)}")
