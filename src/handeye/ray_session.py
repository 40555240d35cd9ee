"""One Ray session for whoever needs one: the fleet, parallel evaluations and the pipelines
that run them in turn (the loop, reproduce).

A session is started only when Ray is not running yet, and stopped only by the call that
started it, so nested users share the outermost one (the loop's rounds share one session;
the fleet inside uses it). Ray is imported when a session is asked for, not with this
module.
"""

from __future__ import annotations

import contextlib
import socket
from collections.abc import Iterator
from typing import Any

from handeye.errors import HandeyeError

#: how long a cluster's address gets to answer before it is refused (seconds)
CONNECT_TIMEOUT = 5.0


class RayAddressError(RuntimeError, HandeyeError):
    """``--ray-address`` names no running cluster."""


def check_address(address: str, timeout: float = CONNECT_TIMEOUT) -> None:
    """Refuse at once an address ``HOST:PORT`` (or ``ray://HOST:PORT``) where nothing
    listens, instead of Ray's minutes of retries; ``auto`` is left to Ray."""
    if address == "auto":
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        raise RayAddressError(f"--ray-address {address!r}: expected HOST:PORT or 'auto'")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as e:
        raise RayAddressError(
            f"--ray-address {address}: no Ray cluster answers there ({e.strerror or e}); "
            "start one with `ray start --head --port PORT` and pass the address it prints"
        ) from None


@contextlib.contextmanager
def ray_session(
    address: str | None = None,
    *,
    num_cpus: int | None = None,
    log_to_driver: bool = False,
    needed: bool = True,
) -> Iterator[bool]:
    """Ray running inside the block; yields whether this call started it.

    ``address``: a running cluster to connect to (``--ray-address``); None starts a local
    one with ``num_cpus`` CPUs (None: Ray's count). ``log_to_driver``: the workers' output
    printed here. ``needed`` False: nothing is started (a stage that will be skipped).
    """
    if not needed:
        yield False
        return
    import ray

    if ray.is_initialized():
        yield False
        return
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": log_to_driver}
    if address is not None:
        check_address(address)
        kwargs["address"] = address
    elif num_cpus is not None:
        kwargs["num_cpus"] = num_cpus
    ray.init(**kwargs)
    try:
        yield True
    finally:
        ray.shutdown()
