"""The safety layer between every agent and every motor, real or fake.

:class:`SafeRobot` wraps any :class:`~.base.Robot`; every :meth:`~SafeRobot.send_action` goes through,
in order:

1. **finite** — a NaN/inf command is refused (the arm holds);
2. **joint limits** — each joint clamped into ``joint_limits``;
3. **maximum step** — each joint moved at most ``max_relative_target`` from where it is
   (LeRobot's name), the rest of the way left to later commands;
4. **workspace box** — with a forward-kinematics function ``fk(joints) -> xyz``, a command whose
   end effector leaves ``workspace`` is refused (the arm holds);
5. **rate limit** — commands closer than ``min_period`` s to the previous one are refused.

A clamp or refusal is logged with its reason and counted in ``violations``; nothing is passed
through unchecked. A **watchdog** thread stops the arm (:meth:`~.base.Robot.stop`) when no command
has arrived for ``watchdog_s`` (once per silence: the next command re-arms it); an error inside the wrapped robot's ``send_action`` also stops it
before the error propagates, and :meth:`disconnect` stops it first.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .base import Robot

__all__ = ["SafetyLimits", "SafeRobot"]

log = logging.getLogger(__name__)


@dataclass
class SafetyLimits:
    """``joint_limits``: ``{feature: (lo, hi)}``; ``max_relative_target``: largest step per command
    (feature units); ``workspace``: ``(low xyz, high xyz)`` with ``fk``; ``min_period`` (s);
    ``watchdog_s`` (s, ``None``: off)."""

    joint_limits: dict[str, tuple[float, float]]
    max_relative_target: float | None = None
    workspace: tuple[Sequence[float], Sequence[float]] | None = None
    fk: Callable[[dict[str, float]], np.ndarray] | None = None
    min_period: float = 0.0
    watchdog_s: float | None = None
    violations: list[str] = field(default_factory=list)


class SafeRobot(Robot):
    """``robot`` behind ``limits`` (see the module docstring)."""

    def __init__(self, robot: Robot, limits: SafetyLimits):
        if limits.workspace is not None and limits.fk is None:
            raise ValueError("SafetyLimits: a workspace box needs fk (joint angles -> end-effector xyz)")
        self.robot, self.limits = robot, limits
        self.name = f"safe_{robot.name}"
        self._last = -math.inf  # the last command sent or refused (rate limit)
        self._heard = time.monotonic()  # the last command that arrived (watchdog)
        self._lock = threading.Lock()
        self._watchdog: threading.Thread | None = None
        self._stop = threading.Event()
        self.stopped_by_watchdog = 0
        self._watchdog_fired = False

    @property
    def observation_features(self):
        return self.robot.observation_features

    @property
    def action_features(self):
        return self.robot.action_features

    @property
    def is_connected(self) -> bool:
        return self.robot.is_connected

    @property
    def violations(self) -> list[str]:
        return self.limits.violations

    def _violation(self, reason: str) -> None:
        self.limits.violations.append(reason)
        log.warning("safety: %s", reason)

    def connect(self) -> None:
        self.robot.connect()
        self._last, self._heard, self._watchdog_fired = -math.inf, time.monotonic(), False
        if self.limits.watchdog_s:
            self._stop.clear()
            self._watchdog = threading.Thread(target=self._watch, daemon=True)
            self._watchdog.start()

    def _watch(self) -> None:
        while not self._stop.wait(self.limits.watchdog_s / 4):
            if time.monotonic() - self._heard > self.limits.watchdog_s:
                with self._lock:
                    # once per silence: the stopped arm holds; the next command re-arms the watchdog
                    if not self._watchdog_fired and time.monotonic() - self._heard > self.limits.watchdog_s:
                        self._violation(f"watchdog: no command for {self.limits.watchdog_s} s; stopping the arm")
                        self.robot.stop()
                        self.stopped_by_watchdog += 1
                        self._watchdog_fired = True

    def disconnect(self) -> None:
        self._stop.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=1.0)
            self._watchdog = None
        if self.robot.is_connected:
            try:
                self.robot.stop()
            finally:
                self.robot.disconnect()

    def get_observation(self) -> dict[str, float]:
        return self.robot.get_observation()

    def check(self, action: dict[str, float], current: dict[str, float]) -> dict[str, float] | None:
        """The command that may be sent for ``action`` from ``current`` (clamped), or ``None`` (refused)."""
        lim = self.limits
        missing = [k for k in lim.joint_limits if k not in action]
        if missing:
            self._violation(f"refused: the command lacks {missing}")
            return None
        if not all(math.isfinite(float(action[k])) for k in lim.joint_limits):
            self._violation(f"refused: non-finite command {action}")
            return None
        out = {}
        for k, (lo, hi) in lim.joint_limits.items():
            v = float(action[k])
            if not lo <= v <= hi:
                self._violation(f"clamped {k}={v:.2f} into the joint limits [{lo}, {hi}]")
                v = min(max(v, lo), hi)
            step = lim.max_relative_target
            if step is not None and abs(v - current[k]) > step:
                self._violation(f"clamped {k}: a step of {v - current[k]:+.2f} exceeds max_relative_target {step}")
                v = current[k] + math.copysign(step, v - current[k])
            out[k] = v
        if lim.workspace is not None:
            xyz = np.asarray(lim.fk(out), dtype=float)
            low, high = (np.asarray(b, dtype=float) for b in lim.workspace)
            if not ((xyz >= low) & (xyz <= high)).all():
                self._violation(f"refused: the end effector would be at {np.round(xyz, 3).tolist()}, outside the "
                                f"workspace {low.tolist()}..{high.tolist()}")
                return None
        return out

    def send_action(self, action: dict[str, float]) -> dict[str, float]:
        """Send the checked command; returns what was sent (the current pose when refused)."""
        with self._lock:
            now = self._heard = time.monotonic()
            self._watchdog_fired = False
            current = self.robot.get_observation()
            if now - self._last < self.limits.min_period:
                self._violation(f"refused: {now - self._last:.3f} s since the last command, under min_period "
                                f"{self.limits.min_period} s")
                return current
            cmd = self.check(action, current)
            self._last = now
            if cmd is None:
                return current
            try:
                return self.robot.send_action(cmd)
            except Exception:
                self._violation("the robot failed while commanding; stopping it")
                try:
                    self.robot.stop()
                finally:
                    raise
