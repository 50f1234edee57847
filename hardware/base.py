"""The two interfaces every hardware driver implements, in LeRobot's convention (its ``Robot`` and
``Camera`` base classes): connect / disconnect (and a context manager), named features, one
observation read and one action write that returns what was actually sent.

Drivers raise :class:`HardwareError` (a port that does not exist, a device that answers garbage
or nothing, a camera without a frame) with the cause and the fix in the message.
"""

from __future__ import annotations

import abc
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["HardwareError", "Robot", "Camera", "CameraFrame"]


class HardwareError(RuntimeError):
    """A device is missing, silent, or answered something the driver cannot use."""


class _Connected:
    """``with device:`` connects on entry and disconnects on exit (both interfaces share it)."""

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc) -> Any:
        self.disconnect()


class Robot(_Connected, abc.ABC):
    """An arm: ``observation_features`` / ``action_features`` name the entries of
    :meth:`get_observation` and :meth:`send_action` (``{name: unit}``)."""

    name: str = "robot"

    @property
    @abc.abstractmethod
    def observation_features(self) -> dict[str, str]: ...

    @property
    @abc.abstractmethod
    def action_features(self) -> dict[str, str]: ...

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool: ...

    @abc.abstractmethod
    def connect(self) -> None: ...

    @abc.abstractmethod
    def disconnect(self) -> None: ...

    @abc.abstractmethod
    def get_observation(self) -> dict[str, float]: ...

    @abc.abstractmethod
    def send_action(self, action: dict[str, float]) -> dict[str, float]:
        """Command the arm; returns the action actually sent (after any clamping)."""

    def stop(self) -> None:
        """Hold where it is (the safe stop); drivers override it where the device has a faster way."""
        if self.is_connected:
            self.send_action(self.get_observation())


@dataclass
class CameraFrame:
    """One frame: ``rgb`` ``[H, W, 3]`` uint8, ``depth`` ``[H, W]`` metres (or ``None``), the pinhole
    ``K`` ``[3, 3]`` and the time it was captured (``time.monotonic()``)."""

    rgb: np.ndarray
    depth: np.ndarray | None
    K: np.ndarray
    stamp: float


class Camera(_Connected, abc.ABC):
    """A camera: :meth:`read` blocks for a new frame; :meth:`async_read` returns the latest one a
    background thread keeps, refusing one older than ``max_age_s``."""

    def __init__(self) -> None:
        self._latest: CameraFrame | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool: ...

    @abc.abstractmethod
    def connect(self) -> None: ...

    @abc.abstractmethod
    def _grab(self) -> CameraFrame: ...

    def read(self) -> CameraFrame:
        if not self.is_connected:
            raise HardwareError(f"{type(self).__name__}.read: not connected; call connect() first")
        return self._grab()

    def async_read(self, max_age_s: float = 0.2) -> CameraFrame:
        """The latest frame from the background reader (started on first use), at most ``max_age_s`` old."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._loop, daemon=True)
            self._thread.start()
        deadline = time.monotonic() + max(max_age_s, 0.05) + 1.0
        while time.monotonic() < deadline:
            frame = self._latest
            if frame is not None and time.monotonic() - frame.stamp <= max_age_s:
                return frame
            time.sleep(0.005)
        raise HardwareError(f"{type(self).__name__}.async_read: no frame newer than {max_age_s} s; is the camera "
                            "still streaming (cable, exposure, another process holding it)?")

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._latest = self._grab()
            except HardwareError:
                time.sleep(0.01)

    def disconnect(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
