"""The Arduino Braccio arm over USB serial: a line protocol with acknowledgements.

The sketch (``hardware/firmware/braccio_serial/braccio_serial.ino``) speaks, one ASCII line each
way, ``\\n``-terminated, 115200 baud::

    -> M <base> <shoulder> <elbow> <wrist> <roll> <gripper> <step_delay_ms>   move (degrees, ints)
    <- OK <six angles>            after the servos arrive (the angles it holds)
    <- ERR <reason>               a malformed line or an angle outside the servo limits (nothing moves)
    -> R                          read
    <- A <six angles>
    <- READY                      once, after the board's reset (opening the port resets an Uno)

Servo limits (the Braccio library's): base 0–180°, shoulder 15–165°, elbow, wrist and roll
0–180°, gripper 10–73°; step delay 10–30 ms per degree. The driver refuses angles outside them
before anything is sent (the firmware refuses them again), waits for ``READY`` after opening the
port, and retries a command whose reply timed out (``retries``), then raises.
:mod:`.fake_braccio` emulates the board on a pseudo-terminal so all of this runs without one.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from .base import HardwareError, Robot

__all__ = ["BraccioDriver", "BraccioRobot", "JOINTS", "LIMITS", "STEP_DELAY", "parse_reply", "format_move", "braccio_fk"]

log = logging.getLogger(__name__)

JOINTS = ("base", "shoulder", "elbow", "wrist", "roll", "gripper")
LIMITS = {"base": (0, 180), "shoulder": (15, 165), "elbow": (0, 180), "wrist": (0, 180), "roll": (0, 180),
          "gripper": (10, 73)}
STEP_DELAY = (10, 30)  # ms per degree


#: Link lengths (m): base to shoulder axis, shoulder-elbow, elbow-wrist, wrist to the gripper's tip.
LINKS = (0.0715, 0.125, 0.125, 0.195)


def braccio_fk(joints: dict[str, float]) -> np.ndarray:
    """The gripper tip's position (m, base frame) for joint angles in degrees (``"<joint>.pos"`` or
    ``"<joint>"`` keys): base yaw, then a planar chain whose 90° servo angles are the straight-up arm
    (the Braccio's "upright" pose, 0.517 m tall). The twin's model, not a calibrated one."""
    a = {k.removesuffix(".pos"): float(v) for k, v in joints.items()}
    h0, l1, l2, l3 = LINKS
    phi1 = np.radians(a["shoulder"])  # from the horizontal
    phi2 = phi1 + np.radians(a["elbow"] - 90.0)
    phi3 = phi2 + np.radians(a["wrist"] - 90.0)
    r = l1 * np.cos(phi1) + l2 * np.cos(phi2) + l3 * np.cos(phi3)
    z = h0 + l1 * np.sin(phi1) + l2 * np.sin(phi2) + l3 * np.sin(phi3)
    yaw = np.radians(a["base"])
    return np.array([r * np.cos(yaw), r * np.sin(yaw), z])


def format_move(angles: dict[str, float], step_delay: int) -> str:
    """The move line for ``angles`` (rounded to whole degrees), after checking every limit."""
    bad = [f"{j}={angles[j]:.1f} (limits {LIMITS[j]})" for j in JOINTS
           if not LIMITS[j][0] <= round(angles[j]) <= LIMITS[j][1]]
    if bad:
        raise ValueError(f"Braccio: angles outside the servo limits: {', '.join(bad)}; nothing was sent")
    if not STEP_DELAY[0] <= step_delay <= STEP_DELAY[1]:
        raise ValueError(f"Braccio: step_delay must be in {STEP_DELAY} ms, got {step_delay}")
    return "M " + " ".join(str(int(round(angles[j]))) for j in JOINTS) + f" {int(step_delay)}"


def parse_reply(line: str, expect: str) -> dict[str, float]:
    """``OK``/``A`` + six angles -> ``{joint: degrees}``; ``ERR`` and anything else raise HardwareError."""
    parts = line.strip().split()
    if parts[:1] == ["ERR"]:
        raise HardwareError(f"Braccio refused the command: {' '.join(parts[1:]) or '(no reason)'}")
    if parts[:1] != [expect] or len(parts) != 7:
        raise HardwareError(f"Braccio: unexpected reply {line!r} (expected '{expect} <six angles>'): is this the "
                            "braccio_serial sketch at 115200 baud?")
    try:
        return {j: float(v) for j, v in zip(JOINTS, parts[1:])}
    except ValueError as e:
        raise HardwareError(f"Braccio: unexpected reply {line!r}: angles must be numbers") from e


class BraccioDriver:
    """The protocol over pyserial (``port``: a device such as ``/dev/ttyACM0``, or a pty's path).

    Args:
        timeout: seconds to wait for a reply line (a move's ``OK`` comes after the motion, so it
            is given ``timeout`` plus the motion's own time).
        retries: extra tries of a command whose reply timed out.
        ready_timeout: seconds to wait for ``READY`` after opening (the board resets).
    """

    def __init__(self, port: str, *, baudrate: int = 115200, timeout: float = 1.0, retries: int = 2,
                 ready_timeout: float = 5.0):
        self.port, self.baudrate, self.timeout, self.retries = port, baudrate, timeout, retries
        self.ready_timeout = ready_timeout
        self._serial = None
        self.angles: dict[str, float] | None = None

    @property
    def is_connected(self) -> bool:
        return self._serial is not None and self._serial.is_open

    def connect(self) -> None:
        try:
            import serial
        except ImportError as e:  # pragma: no cover - the Makefile installs it
            raise HardwareError("the Braccio driver needs pyserial: pip install pyserial==3.5") from e
        try:
            self._serial = serial.Serial(self.port, self.baudrate, timeout=self.timeout)
        except (serial.SerialException, OSError) as e:
            raise HardwareError(f"Braccio: cannot open serial port {self.port!r} ({e}); check the cable and the "
                                "port name (ls /dev/ttyACM* /dev/ttyUSB*) and that no other program holds it") from e
        deadline = time.monotonic() + self.ready_timeout
        while time.monotonic() < deadline:  # opening the port resets the board; it says READY when up
            line = self._readline()
            if line.strip() == "READY":
                break
        else:
            self.disconnect()
            raise HardwareError(f"Braccio on {self.port}: no READY within {self.ready_timeout} s after opening; is "
                                "the braccio_serial sketch flashed and the baud rate 115200?")
        self.angles = self.read()

    def disconnect(self) -> None:
        if self._serial is not None:
            try:
                self._serial.close()
            finally:
                self._serial = None

    def _readline(self) -> str:
        try:
            raw = self._serial.readline()
        except Exception as e:  # serial.SerialException, OSError: the device went away
            raise HardwareError(f"Braccio on {self.port}: the port failed while reading ({e})") from e
        try:
            return raw.decode("ascii")
        except UnicodeDecodeError as e:
            raise HardwareError(f"Braccio on {self.port}: a reply that is not text ({raw!r}); wrong baud rate?") from e

    def _command(self, line: str, expect: str, wait: float = 0.0) -> dict[str, float]:
        if not self.is_connected:
            raise HardwareError("Braccio: not connected; call connect() first")
        for attempt in range(self.retries + 1):
            self._serial.reset_input_buffer()
            self._serial.write((line + "\n").encode("ascii"))
            deadline = time.monotonic() + self.timeout + wait
            while time.monotonic() < deadline:
                reply = self._readline()
                if reply:
                    return parse_reply(reply, expect)
            log.warning("Braccio on %s: no reply to %r (try %d of %d)", self.port, line, attempt + 1, self.retries + 1)
        raise HardwareError(f"Braccio on {self.port}: no reply to {line!r} after {self.retries + 1} tries of "
                            f"{self.timeout} s; the board is silent (power, cable, sketch?)")

    def read(self) -> dict[str, float]:
        self.angles = self._command("R", "A")
        return dict(self.angles)

    def move(self, angles: dict[str, float], step_delay: int = 20) -> dict[str, float]:
        """Move and wait for the acknowledgement; returns the angles the board holds."""
        line = format_move(angles, step_delay)
        travel = max(abs(angles[j] - self.angles[j]) for j in JOINTS) if self.angles else 180.0
        self.angles = self._command(line, "OK", wait=travel * step_delay / 1000.0)
        return dict(self.angles)


class BraccioRobot(Robot):
    """A :class:`~.base.Robot` over :class:`BraccioDriver`: features are the six joints in degrees."""

    name = "braccio"

    def __init__(self, port: str, *, step_delay: int = 20, **driver_options):
        self.driver, self.step_delay = BraccioDriver(port, **driver_options), step_delay

    @property
    def observation_features(self) -> dict[str, str]:
        return {f"{j}.pos": "deg" for j in JOINTS}

    @property
    def action_features(self) -> dict[str, str]:
        return {f"{j}.pos": "deg" for j in JOINTS}

    @property
    def is_connected(self) -> bool:
        return self.driver.is_connected

    def connect(self) -> None:
        self.driver.connect()

    def disconnect(self) -> None:
        self.driver.disconnect()

    def get_observation(self) -> dict[str, float]:
        return {f"{j}.pos": v for j, v in self.driver.read().items()}

    def send_action(self, action: dict[str, float]) -> dict[str, float]:
        held = self.driver.move({j: action[f"{j}.pos"] for j in JOINTS}, self.step_delay)
        return {f"{j}.pos": v for j, v in held.items()}
