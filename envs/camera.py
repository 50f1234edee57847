"""RGB-D cameras: MuJoCo rendering of colour, depth and instance masks, and depth -> world points.

The frame convention is OpenCV's (x right, y down, z forward, as a real depth camera reports):
``T_world_cam`` maps camera-frame points to the world, and ``K`` is the pinhole matrix, so

    p_cam = depth(u, v) * K⁻¹ [u + ½, v + ½, 1]ᵀ,    p_world = T_world_cam · p_cam

(pixel centres at half-integers; MuJoCo's depth is the distance along the optical axis,
i.e. ``z_cam``, not the ray length). A MuJoCo camera looks down its own −z with y up, so its
OpenCV frame is the MuJoCo frame turned by π about x. :func:`depth_to_points` is the one
back-projection: :class:`MujocoRGBDCamera` here and a real camera driver (``hardware/``)
both hand it a depth image, ``K`` and ``T_world_cam``.
"""

from __future__ import annotations

import atexit
import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from .zoo_arm import _close_renderer

__all__ = ["MujocoRGBDCamera", "RGBDFrame", "camera_intrinsics", "camera_pose", "depth_to_points"]

_CV_FROM_MJ = np.diag([1.0, -1.0, -1.0])  # a MuJoCo camera frame (y up, looks along −z) -> OpenCV's


def camera_intrinsics(model: mujoco.MjModel, camera: int | str, width: int, height: int) -> np.ndarray:
    """``K`` ``[3, 3]`` of a MuJoCo camera rendered at ``width`` × ``height`` (from its vertical ``fovy``)."""
    cam = _camera_id(model, camera)
    f = 0.5 * height / np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


def camera_pose(model: mujoco.MjModel, data: mujoco.MjData, camera: int | str) -> np.ndarray:
    """``T_world_cam`` ``[4, 4]`` in the OpenCV convention, from ``data`` (after ``mj_kinematics``)."""
    cam = _camera_id(model, camera)
    T = np.eye(4)
    T[:3, :3] = data.cam_xmat[cam].reshape(3, 3) @ _CV_FROM_MJ
    T[:3, 3] = data.cam_xpos[cam]
    return T


def depth_to_points(depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray | None = None,
                    mask: np.ndarray | None = None, *, max_depth: float | None = None) -> np.ndarray:
    """Back-project a depth image ``[H, W]`` (metres along the optical axis) to points ``[N, 3]``.

    Args:
        depth: ``[H, W]`` depth in metres; 0, non-finite and ``> max_depth`` pixels are dropped.
        K: ``[3, 3]`` pinhole intrinsics.
        T_world_cam: ``[4, 4]`` camera-to-world (OpenCV axes); ``None`` keeps camera coordinates.
        mask: optional ``[H, W]`` bool, the pixels to keep (e.g. one object's instance mask).
        max_depth: drop pixels farther than this (the far plane / background).

    Returns:
        ``[N, 3]`` float64 points, in the world frame when ``T_world_cam`` is given.
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth_to_points: depth must be [H, W], got shape {depth.shape}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"depth_to_points: K must be [3, 3], got shape {K.shape}")
    keep = np.isfinite(depth) & (depth > 0)
    if max_depth is not None:
        keep &= depth <= max_depth
    if mask is not None:
        if mask.shape != depth.shape:
            raise ValueError(f"depth_to_points: mask {mask.shape} and depth {depth.shape} differ in shape")
        keep &= mask.astype(bool)
    v, u = np.nonzero(keep)
    z = depth[v, u]
    rays = np.linalg.solve(K, np.stack([u + 0.5, v + 0.5, np.ones_like(z)]))  # [3, N] with z = 1
    points = (rays * z).T
    if T_world_cam is not None:
        T = np.asarray(T_world_cam, dtype=np.float64)
        points = points @ T[:3, :3].T + T[:3, 3]
    return points


@dataclass
class RGBDFrame:
    """One RGB-D observation: ``rgb`` ``[H, W, 3]`` uint8, ``depth`` ``[H, W]`` m, ``segmentation``
    ``[H, W]`` geom id (−1: background), ``K`` and ``T_world_cam``."""

    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray

    def points(self, geoms: np.ndarray | list[int] | None = None, max_depth: float | None = None) -> np.ndarray:
        """World points ``[N, 3]`` of the given geom ids (all visible geometry when ``None``)."""
        mask = None if geoms is None else np.isin(self.segmentation, np.asarray(list(geoms)))
        return depth_to_points(self.depth, self.K, self.T_world_cam, mask, max_depth=max_depth)


class MujocoRGBDCamera:
    """Colour, depth and geom-id masks of one camera of a MuJoCo model (offscreen, ``MUJOCO_GL=egl``).

    Args:
        model: the compiled model.
        camera: a camera name or id.
        width, height: image size in pixels (the model's offscreen buffer must be at least as
            large: ``<visual><global offwidth=.. offheight=..>``).
    """

    def __init__(self, model: mujoco.MjModel, camera: int | str, width: int = 320, height: int = 240) -> None:
        self.model, self.camera = model, _camera_id(model, camera)
        self.width, self.height = width, height
        self.K = camera_intrinsics(model, self.camera, width, height)
        self._renderer = mujoco.Renderer(model, height, width)
        self._at_exit = functools.partial(_close_renderer, self._renderer)  # one per camera, to unregister
        atexit.register(self._at_exit)

    def render(self, data: mujoco.MjData) -> RGBDFrame:
        """Render ``data`` (kinematics must be current: ``mj_forward`` or ``mj_kinematics``)."""
        r = self._renderer
        r.update_scene(data, camera=self.camera)
        rgb = r.render().copy()
        r.enable_depth_rendering()
        depth = r.render().astype(np.float64)
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
        return RGBDFrame(rgb, depth, geom, self.K.copy(), camera_pose(self.model, data, self.camera))

    def close(self) -> None:
        """Free the GL context and drop the renderer (and with it the model it holds)."""
        if self._renderer is not None:
            atexit.unregister(self._at_exit)  # else atexit keeps the renderer and its model alive
            self._renderer.close()
            self._renderer = None


def _camera_id(model: mujoco.MjModel, camera: int | str) -> int:
    if isinstance(camera, str):
        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam < 0:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
            raise ValueError(f"no camera {camera!r} in the model; its cameras are {names}")
        return cam
    if not 0 <= camera < model.ncam:
        raise ValueError(f"camera id {camera} out of range: the model has {model.ncam} cameras")
    return int(camera)
