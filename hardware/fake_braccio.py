"""A fake Braccio board on a pseudo-terminal: the sketch's protocol, limits and timing, no hardware.

``with FakeBraccio() as fake: BraccioDriver(fake.port)`` — the driver opens ``fake.port`` (the
pty's slave path) with pyserial exactly as it opens ``/dev/ttyACM0``; a thread on the master end
answers as ``hardware/firmware/braccio_serial/braccio_serial.ino`` does: ``READY`` after the
"reset" (each time the port is opened... here once, at start, and again after :meth:`reset`),
``OK``/``A``/``ERR`` lines, servos moving one degree per ``step_delay`` ms (scaled by
``time_scale`` so tests run fast). Faults for tests: ``silent`` (no replies), ``garbage``
(replies that are not the protocol).
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty

from .braccio import JOINTS, LIMITS, STEP_DELAY

__all__ = ["FakeBraccio", "HOME"]

HOME = {"base": 90, "shoulder": 90, "elbow": 90, "wrist": 90, "roll": 90, "gripper": 73}


class FakeBraccio:
    """The emulated board (see the module docstring)."""

    def __init__(self, *, time_scale: float = 0.05, reset_delay: float = 0.05):
        self.time_scale, self.reset_delay = time_scale, reset_delay
        self.angles = {j: float(v) for j, v in HOME.items()}
        self.silent = self.garbage = False
        self.received: list[str] = []
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "FakeBraccio":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def reset(self) -> None:
        """The board resets (as an Uno does when the port is opened): READY again."""
        time.sleep(self.reset_delay)
        self._send("READY")

    def _send(self, line: str) -> None:
        if not self.silent:
            os.write(self._master, ((("#%&garbage" if self.garbage else line)) + "\n").encode("ascii"))

    def _run(self) -> None:
        self.reset()
        buf = b""
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.02)
                if not ready:
                    continue
                buf += os.read(self._master, 1024)
            except OSError:
                return
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                self._handle(line.decode("ascii", "replace").strip())

    def _handle(self, line: str) -> None:
        self.received.append(line)
        parts = line.split()
        if parts == ["R"]:
            self._send("A " + " ".join(str(int(self.angles[j])) for j in JOINTS))
            return
        if len(parts) != 8 or parts[0] != "M" or not all(p.lstrip("-").isdigit() for p in parts[1:]):
            self._send("ERR malformed: expected 'M <6 angles> <step_delay>' or 'R'")
            return
        target = dict(zip(JOINTS, (int(p) for p in parts[1:7])))
        delay = int(parts[7])
        bad = [j for j in JOINTS if not LIMITS[j][0] <= target[j] <= LIMITS[j][1]]
        if bad or not STEP_DELAY[0] <= delay <= STEP_DELAY[1]:
            self._send(f"ERR out of range: {' '.join(bad) or 'step_delay'}")
            return
        # the servos step one degree per step_delay ms together, as Braccio.ServoMovement does
        steps = int(max(abs(target[j] - self.angles[j]) for j in JOINTS))
        for _ in range(steps):
            for j in JOINTS:
                d = target[j] - self.angles[j]
                self.angles[j] += max(-1.0, min(1.0, d))
            time.sleep(delay / 1000.0 * self.time_scale)
        self._send("OK " + " ".join(str(int(self.angles[j])) for j in JOINTS))
