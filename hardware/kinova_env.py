"""``real:kinova``: ``zoo:kinova-reach`` on a Kinova Gen3, with the sim as the twin that plans and guards each step.

    make_env("real:kinova", ip="192.168.1.10", actions="discrete", n_obstacles=3, ...)

The task, observation, action and reward are ``zoo:kinova-reach``'s (:mod:`robozoo.envs.kinova`),
so agents trained on the sim (ADQN, DDPG, RLPD) and its scripted expert run on the arm unchanged.
The sim model is the arm's twin; a step goes:

1. the twin holds the joints the arm last reported; the action's Cartesian step becomes joint
   angles by the sim's own differential IK (mink) from there;
2. **the obstacles are virtual**: spheres in the twin only (the arm's real workspace is assumed
   clear). A pose whose arm touches one in the twin is **never sent**: the step ends the episode
   with the sim's −10, as the collision would have;
3. otherwise the angles go to the arm through its safety layer (:class:`~.kinova.KinovaGen3`:
   joint ranges, at most ``max_relative_target`` rad per joint per command, the workspace box by
   the arm's own kinematics, the rate limit, the watchdog), and the twin is set to the joints the
   arm reports after the move; the observation, reward and success are computed on those.

At reset the twin draws the episode as the sim does (start, target, obstacles), then the arm is
driven to the start joints in steps the safety layer accepts (each at most 95 % of its maximum
step, no faster than its rate limit), and the twin takes the joints it reaches. The obstacles are
the episode's: they are checked from its first step on, not on the way to its start (the sim
places the arm there directly). ``replayable`` is False: a resumed run must not
drive the arm through its past (the Trainer and the MBRL loop start new episodes instead).
"""

from __future__ import annotations

import time
from typing import Any

import mujoco
import numpy as np

from ..envs.base import EnvOptionError
from ..envs.kinova import KinovaReachEnv
from .base import HardwareError
from .kinova import JOINTS, KinovaGen3
from .safety import SafeRobot, SafetyLimits

__all__ = ["RealKinovaReachEnv", "make_kinova_env"]

_KEYS = tuple(f"{j}.pos" for j in JOINTS)


class RealKinovaReachEnv(KinovaReachEnv):
    """``zoo:kinova-reach`` whose joints are a real Gen3's (see the module docstring).

    Args:
        robot: the connected-or-not arm behind its safety layer (:class:`~.kinova.KinovaGen3`, or
            any :class:`~.safety.SafeRobot` over ``joint_1.pos`` .. ``joint_7.pos`` in radians).
        max_reset_commands: commands allowed to bring the arm to an episode's start.
        reset_tolerance: rad; the start is reached when every joint is this close.
        **task: ``zoo:kinova-reach``'s options (``actions``, ``n_obstacles``, ``step_size``, ...).
    """

    def __init__(self, robot: SafeRobot, *, max_reset_commands: int = 200, reset_tolerance: float = 1e-3,
                 **task: Any) -> None:
        super().__init__("kinova-reach", **task)
        self.spec, self.replayable = "real:kinova", False
        self.robot, self.max_reset_commands, self.reset_tolerance = robot, int(max_reset_commands), float(reset_tolerance)
        self.options = {**self.options, "max_reset_commands": max_reset_commands, "reset_tolerance": reset_tolerance}
        self.blocked = 0  # commands not sent: the twin's arm touched a virtual obstacle
        self.sent = 0
        self._driving = False
        self._last_command = -np.inf

    def _measured(self) -> np.ndarray:
        if not self.robot.is_connected:
            self.robot.connect()
        obs = self.robot.get_observation()
        return np.array([obs[k] for k in _KEYS], dtype=np.float64)

    def _mirror(self, q: np.ndarray) -> None:
        """The twin takes the arm's joints (kinematics and contacts recomputed)."""
        self.configuration.update(q)
        mujoco.mj_collision(self.model, self.data)

    def _command(self, q: np.ndarray) -> None:
        """Joint angles to the arm, keeping to the safety layer's rate limit (a command sooner than
        ``min_period`` after the last is refused)."""
        wait = (self.robot.limits.min_period or 0.0) - (time.monotonic() - self._last_command)
        if wait > 0:
            time.sleep(wait)
        self.robot.send_action({k: float(v) for k, v in zip(_KEYS, q)})
        # stamped after the call: the safety layer stamps the command inside it (after reading the arm),
        # so a stamp taken before would pace the next command early by that read's latency and be refused
        self._last_command = time.monotonic()

    def _drive_to(self, start: np.ndarray) -> None:
        """Bring the arm to ``start`` in steps the safety layer accepts; the twin takes the joints it reaches."""
        step, q = self.robot.limits.max_relative_target, self._measured()
        for _ in range(self.max_reset_commands):
            gap = start - q
            if np.abs(gap).max() <= self.reset_tolerance:
                break
            self._command(q + (gap if step is None else np.clip(gap, -0.95 * step, 0.95 * step)))
            q_now = self._measured()
            if np.abs(q_now - q).max() < 1e-6:
                raise HardwareError(f"real:kinova: the arm did not move towards the episode's start (the safety layer: "
                                    f"{self.robot.violations[-1:] or 'no refusal recorded'}); joints "
                                    f"{np.round(q_now, 3).tolist()}, start {np.round(start, 3).tolist()}")
            q = q_now
        if np.abs(start - q).max() > self.reset_tolerance:
            raise HardwareError(f"real:kinova: the start was not reached in {self.max_reset_commands} commands "
                                f"(largest gap {np.abs(start - q).max():.3f} rad); raise max_reset_commands")
        self._mirror(q)

    def _sample_episode(self) -> None:
        super()._sample_episode()  # the twin now stands at the drawn start, with target and obstacles
        self._drive_to(self.qpos)

    def reset_to(self, state):
        """A stored ``state`` (e.g. a demo's): its target and obstacles in the twin, its joints driven on the arm."""
        super().reset_to(state)
        self._drive_to(self.qpos)
        return self._wrap(self._observe(), reward=None)

    def _step(self, tensordict):
        self._driving = True  # move_to sends to the arm only here (the episode sampler's IK stays in the twin)
        try:
            return super()._step(tensordict)
        finally:
            self._driving = False

    def move_to(self, point: np.ndarray, iterations: int | None = None) -> None:
        """IK in the twin from the arm's joints; in a step, the angles go to the arm unless they touch a
        virtual obstacle (then the twin's arm stays in it, and the step scores the collision)."""
        super().move_to(point, iterations)
        if not self._driving:
            return
        if self.in_collision():
            self.blocked += 1
            return
        self._command(self.qpos)
        self.sent += 1
        self._mirror(self._measured())

    def close(self, *args, **kwargs) -> None:
        if self.robot.is_connected:
            self.robot.disconnect()
        super().close(*args, **kwargs)


def make_kinova_env(name: str = "kinova", *, ip: str = "192.168.1.10", port: int = 10000, username: str = "admin",
                    password: str = "admin", safety: SafetyLimits | None = None, robot: SafeRobot | None = None,
                    actions: str = "discrete", n_obstacles: int = 3, step_size: float = 0.02, tolerance: float = 0.02,
                    max_steps: int = 100, ik_iterations: int = 1, max_reset_commands: int = 200,
                    reset_tolerance: float = 1e-3, num_envs: int | None = None, device: Any = "cpu") -> RealKinovaReachEnv:
    """``real:kinova``: the Gen3 at ``ip:port`` (or the given ``robot``) behind ``safety`` (default
    :func:`~.kinova.gen3_limits`), with ``zoo:kinova-reach``'s task options (:class:`~robozoo.envs.kinova.KinovaReachEnv`)."""
    if num_envs not in (None, 1):
        raise EnvOptionError(f"real:kinova is one arm: num_envs must be None or 1, got {num_envs!r}")
    task = dict(actions=actions, n_obstacles=n_obstacles, step_size=step_size, tolerance=tolerance, max_steps=max_steps,
                ik_iterations=ik_iterations)
    if robot is None:  # not connected yet: the first reset connects
        robot = KinovaGen3(ip, port=port, username=username, password=password, safety=safety)
    return RealKinovaReachEnv(robot, max_reset_commands=max_reset_commands, reset_tolerance=reset_tolerance,
                              device=device, **task)
