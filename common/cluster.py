"""Ray start-up shared by everything that runs on Ray (demo generation, distributed collection)."""

from __future__ import annotations

import os
import socket
from typing import Any

__all__ = ["check_ray_address", "ray_init_options"]


def check_ray_address(address: str, timeout: float = 5.0) -> None:
    """A ConnectionError naming the fix when nothing answers at a Ray ``host:port`` (``ray.init`` would retry
    for minutes, printing only warnings); ``"auto"`` and addresses without a port are left to Ray."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as err:
        raise ConnectionError(f"no Ray cluster answers at {address!r} ({err}); start one there (ray start --head "
                              "--port PORT), fix --ray-address, or leave it out for a local Ray") from None


def ray_init_options(workers: int, address: str | None = None) -> dict[str, Any]:
    """``ray.init`` keywords: an existing cluster at ``address`` (checked first), else a local Ray with
    ``workers`` CPUs. Local Ray workers run at nice 0: Ray's default nice 15 starved them beside any busy
    process (a worker's ``import torch`` took 130 s beside two, 9 s at nice 0)."""
    if address:
        check_ray_address(address)
    os.environ.setdefault("RAY_worker_niceness", "0")
    where = {"address": address} if address else {"num_cpus": max(workers, 1)}
    return {**where, "include_dashboard": False, "log_to_driver": False}
