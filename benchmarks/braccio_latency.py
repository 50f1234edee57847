"""Braccio driver round trips over the fake board's pty, against a bare pty echo in the same process.

    python benchmarks/braccio_latency.py [--n 300]

Prints JSON: median / p90 round-trip ms of the driver's ``R`` (read) and of a 1° ``M`` (move, with
the fake board's motion time scaled to ~0), the command rate a control loop gets through
``SafeRobot`` (read + checks + move per command), and the same numbers for a bare line echo on a
pty (the floor: two threads and a pseudo-terminal) — the ratio is what the driver and the
protocol cost. A real Braccio adds its servo motion (``step_delay`` ms per degree) and USB latency.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import threading
import time
import tty

import numpy as np

from robozoo.hardware import LIMITS, BraccioRobot, SafeRobot, SafetyLimits, braccio_fk
from robozoo.hardware.braccio import BraccioDriver
from robozoo.hardware.fake_braccio import FakeBraccio


def _stats(ms: list[float]) -> dict:
    return {"median_ms": round(float(np.median(ms)), 3), "p90_ms": round(float(np.percentile(ms, 90)), 3)}


def echo_round_trips(n: int) -> list[float]:
    """A thread echoing lines on a pty's master; the timed side writes and reads a line on the slave."""
    master, slave = os.openpty()
    tty.setraw(slave)
    stop = threading.Event()

    def echo():
        while not stop.is_set():
            if select.select([master], [], [], 0.02)[0]:
                os.write(master, os.read(master, 1024))

    t = threading.Thread(target=echo, daemon=True)
    t.start()
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        os.write(slave, b"R\n")
        buf = b""
        while not buf.endswith(b"\n"):
            buf += os.read(slave, 64)
        out.append(1000 * (time.perf_counter() - t0))
    stop.set()
    t.join()
    os.close(master), os.close(slave)
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=300)
    args = p.parse_args(argv)
    echo = echo_round_trips(args.n)
    with FakeBraccio(time_scale=1e-3) as board:
        drv = BraccioDriver(board.port)
        drv.connect()
        reads, moves = [], []
        for i in range(args.n):
            t0 = time.perf_counter()
            drv.read()
            reads.append(1000 * (time.perf_counter() - t0))
            angles = {**drv.angles, "base": 90 + (i % 2)}
            t0 = time.perf_counter()
            drv.move(angles, step_delay=10)
            moves.append(1000 * (time.perf_counter() - t0))
        drv.disconnect()
        limits = SafetyLimits({f"{j}.pos": lim for j, lim in LIMITS.items()}, max_relative_target=10,
                              workspace=([-0.5, -0.5, 0.005], [0.5, 0.5, 0.6]), fk=braccio_fk)
        threading.Timer(0.05, board.reset).start()  # re-opening the port resets the board: READY again
        with SafeRobot(BraccioRobot(board.port, step_delay=10), limits) as arm:
            obs = arm.get_observation()
            t0 = time.perf_counter()
            for i in range(args.n):
                arm.send_action({**obs, "base.pos": 90.0 + (i % 2)})
            rate = args.n / (time.perf_counter() - t0)
    result = {
        "pty_echo": _stats(echo), "driver_read": _stats(reads), "driver_move_1deg": _stats(moves),
        "read_over_echo": round(float(np.median(reads) / np.median(echo)), 2),
        "safe_robot_commands_per_s": round(rate, 1), "n": args.n,
    }
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
