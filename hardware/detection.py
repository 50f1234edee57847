"""Detection and 3-D: find the object in the image, then put it in the world with its depth.

A detector maps an RGB image to :class:`Detection` s (a box, a mask, a score); the default is
:class:`ColorDetector` (an HSV threshold, OpenCV), which needs no weights. :func:`deproject`
takes the *median* depth over the detection's mask (robust to edge pixels that fall on the
background) and back-projects the mask's pixel centroid at that depth:

    p_cam = z̃ · K⁻¹ [u + ½, v + ½, 1]ᵀ,   p_world = T_world_cam · p_cam

(the convention of :func:`robozoo.envs.camera.depth_to_points`). A detection with no valid
depth is an error, never a guess.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .base import HardwareError

__all__ = ["Detection", "Detector", "ColorDetector", "deproject"]


@dataclass
class Detection:
    """``box`` (x0, y0, x1, y1) pixels, ``mask`` ``[H, W]`` bool, ``score``, ``label``."""

    box: tuple[int, int, int, int]
    mask: np.ndarray
    score: float = 1.0
    label: str = "object"


class Detector(Protocol):
    def __call__(self, rgb: np.ndarray) -> list[Detection]: ...


class ColorDetector:
    """Pixels whose HSV lies in ``[low, high]`` (OpenCV's ranges: H 0–179), the largest connected blob."""

    def __init__(self, low=(0, 120, 70), high=(10, 255, 255), *, min_pixels: int = 20, label: str = "object"):
        self.low, self.high = np.array(low, np.uint8), np.array(high, np.uint8)
        self.min_pixels, self.label = min_pixels, label

    def __call__(self, rgb: np.ndarray) -> list[Detection]:
        import cv2

        hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
        mask = cv2.inRange(hsv, self.low, self.high) > 0
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8))
        if n <= 1:
            return []
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[k, cv2.CC_STAT_AREA] < self.min_pixels:
            return []
        x, y, w, h = (int(v) for v in stats[k, :4])
        return [Detection((x, y, x + w, y + h), labels == k, float(stats[k, cv2.CC_STAT_AREA]), self.label)]


def deproject(detection: Detection, depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray | None = None,
              *, max_depth: float = 10.0, behind: float = 0.0) -> np.ndarray:
    """The detection's 3-D position ``[3]`` (camera frame, or world with ``T_world_cam``).

    ``behind``: move the point this far further along its viewing ray — the camera sees an
    object's near surface, so an object of known size has its centre about its half-size behind.
    """
    mask = detection.mask & np.isfinite(depth) & (depth > 0) & (depth < max_depth)
    if not mask.any():
        raise HardwareError(f"deproject: the detection {detection.label!r} at {detection.box} has no valid depth "
                            "(out of the depth camera's range, or its depth pixels were dropped)")
    z = float(np.median(depth[mask]))
    v, u = np.nonzero(detection.mask)
    ray = np.linalg.solve(K, np.array([u.mean() + 0.5, v.mean() + 0.5, 1.0]))
    p = z * ray
    if behind:
        p = p + behind * ray / np.linalg.norm(ray)
    if T_world_cam is None:
        return p
    return T_world_cam[:3, :3] @ p + T_world_cam[:3, 3]
