"""Camera calibration: intrinsics from a ChArUco board, camera-to-robot extrinsics, a calibration file.

- :func:`detect_board` finds a ChArUco board's inner corners (OpenCV's ``CharucoDetector``).
- :func:`calibrate_intrinsics`: ``K`` and distortion from several views (``cv2.calibrateCamera``).
- :func:`board_pose`: the board's pose in the camera (``cv2.solvePnP``), ``T_cam_board``.
- :func:`eye_to_hand`: ``T_base_cam`` for a fixed camera watching a board held by the gripper,
  from gripper poses and board detections (``cv2.calibrateHandEye`` with the base-to-gripper
  inverses, OpenCV's recipe for the eye-to-hand case).
- :func:`save_calibration` / :func:`load_calibration`: JSON, written atomically.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from .base import HardwareError

__all__ = ["charuco_board", "detect_board", "calibrate_intrinsics", "board_pose", "eye_to_hand",
           "save_calibration", "load_calibration", "pose_error"]


def charuco_board(squares=(5, 4), square: float = 0.04, marker: float = 0.03):
    """A ChArUco board (4x4 ArUco markers), ``squares`` (columns, rows) of ``square`` metres."""
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    return cv2.aruco.CharucoBoard(tuple(squares), square, marker, dictionary)


def detect_board(rgb: np.ndarray, board) -> tuple[np.ndarray, np.ndarray]:
    """``(object points [N, 3] in the board's frame, image points [N, 2])`` of the detected corners."""
    import cv2

    gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    if corners is None or len(corners) < 6:
        raise HardwareError(f"detect_board: {0 if corners is None else len(corners)} ChArUco corners found, need "
                            ">= 6; is the board in view, lit and in focus?")
    obj, img = board.matchImagePoints(corners, ids)
    return obj.reshape(-1, 3), img.reshape(-1, 2)


def calibrate_intrinsics(images: Sequence[np.ndarray], board, *, distortion: bool = True
                         ) -> tuple[np.ndarray, np.ndarray, float]:
    """``(K [3, 3], distortion, RMS reprojection error in pixels)`` from views of the board
    (``distortion=False``: a pinhole model, e.g. for a simulated camera, which has none)."""
    import cv2

    obj, img = zip(*(detect_board(im, board) for im in images))
    h, w = images[0].shape[:2]
    flags = 0 if distortion else (cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)
    rms, K, dist, _, _ = cv2.calibrateCamera([o.astype(np.float32) for o in obj], [i.astype(np.float32) for i in img],
                                             (w, h), None, None, flags=flags)
    return K, dist.reshape(-1), float(rms)


def _to_T(rvec, tvec) -> np.ndarray:
    import cv2

    T = np.eye(4)
    T[:3, :3], T[:3, 3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0], np.asarray(tvec).reshape(3)
    return T


def board_pose(rgb: np.ndarray, board, K: np.ndarray, dist: np.ndarray | None = None) -> np.ndarray:
    """``T_cam_board`` ``[4, 4]`` (OpenCV camera axes)."""
    import cv2

    obj, img = detect_board(rgb, board)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist if dist is not None else np.zeros(5))
    if not ok:
        raise HardwareError("board_pose: solvePnP failed on the detected corners")
    return _to_T(rvec, tvec)


def eye_to_hand(T_base_gripper: Sequence[np.ndarray], T_cam_board: Sequence[np.ndarray]) -> np.ndarray:
    """``T_base_cam`` of a fixed camera, from ≥ 3 gripper poses (base frame) holding a board and the
    board's pose in the camera at each (Tsai-Lenz). The inverses of the gripper poses are passed as
    OpenCV's "gripper to base", which turns its eye-in-hand solver into the eye-to-hand one."""
    import cv2

    if len(T_base_gripper) < 3 or len(T_base_gripper) != len(T_cam_board):
        raise ValueError(f"eye_to_hand: need >= 3 paired poses, got {len(T_base_gripper)} and {len(T_cam_board)}")
    inv = [np.linalg.inv(T) for T in T_base_gripper]
    R, t = cv2.calibrateHandEye([T[:3, :3] for T in inv], [T[:3, 3] for T in inv],
                                [T[:3, :3] for T in T_cam_board], [T[:3, 3] for T in T_cam_board])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t.reshape(3)
    return T


def pose_error(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(mm, degrees) between two poses."""
    dR = A[:3, :3].T @ B[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0)))
    return 1000 * float(np.linalg.norm(A[:3, 3] - B[:3, 3])), float(angle)


def save_calibration(path: str | os.PathLike, *, K: np.ndarray, dist: np.ndarray, T_base_cam: np.ndarray,
                     **extra) -> Path:
    """Write ``K``, ``dist``, ``T_base_cam`` (and ``extra``) to JSON atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = dict(K=np.asarray(K).tolist(), dist=np.asarray(dist).tolist(), T_base_cam=np.asarray(T_base_cam).tolist(),
                **extra)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(body, f, indent=1)
    os.replace(tmp, path)
    return path


def load_calibration(path: str | os.PathLike) -> dict:
    """The calibration file's arrays; a clear error when it is missing or malformed."""
    path = Path(path)
    try:
        body = json.loads(path.read_text())
        out = {k: np.asarray(body[k], dtype=np.float64) for k in ("K", "dist", "T_base_cam")}
    except FileNotFoundError as e:
        raise HardwareError(f"{path}: no calibration file; run the calibration first (hardware.calibration)") from e
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise HardwareError(f"{path}: not a robozoo calibration file ({e}); re-run the calibration") from e
    if out["K"].shape != (3, 3) or out["T_base_cam"].shape != (4, 4):
        raise HardwareError(f"{path}: K must be 3x3 and T_base_cam 4x4, got {out['K'].shape}, {out['T_base_cam'].shape}")
    return {**body, **out}
