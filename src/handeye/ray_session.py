"""One Ray session for whoever needs one: the fleet, parallel evaluations and the pipelines
that run them in turn (the loop, reproduce).

A session is started only when Ray is not running yet, and stopped only by the call that
started it, so nested users share the outermost one (the loop's rounds share one session;
the fleet inside uses it). Ray is imported when a session is asked for, not with this
module.
"""

from __future__ import annotations

import contextlib
import logging
import re
import socket
from collections.abc import Iterator
from typing import Any

from handeye.errors import HandeyeError

#: how long a cluster's address gets to answer before it is refused (seconds)
CONNECT_TIMEOUT = 5.0


class RayAddressError(RuntimeError, HandeyeError):
    """``--ray-address`` names no running cluster."""


class RayVersionError(RuntimeError, HandeyeError):
    """The cluster at ``--ray-address`` runs another Ray or Python version than this
    process."""


#: Ray's own words when a driver's Ray or Python version differs from the cluster's
#: (``ray._private.utils.check_version_info``): the cluster's versions, then this process's
_MISMATCH = re.compile(
    r"Version mismatch:.*?Ray: (?P<ray>\S+)\s+Python: (?P<python>\S+)"
    r".*?Ray: (?P<my_ray>\S+)\s+Python: (?P<my_python>\S+)",
    re.DOTALL,
)


def version_mismatch(address: str, error: Exception) -> RayVersionError | None:
    """Ray's multi-line version mismatch as one line naming both sides' versions; None
    for any other error."""
    m = _MISMATCH.search(str(error))
    if m is None:
        return None
    return RayVersionError(
        f"--ray-address {address}: the cluster runs Ray {m['ray']} on Python {m['python']}, "
        f"this process Ray {m['my_ray']} on Python {m['my_python']}; install the same Ray "
        "and Python on every node and where handeye runs"
    )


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
        # Ray's INFO lines on connecting ("Connecting to existing Ray cluster ...") would
        # precede a refusal's one line
        kwargs.update(address=address, logging_level=logging.WARNING)
    elif num_cpus is not None:
        kwargs["num_cpus"] = num_cpus
    try:
        ray.init(**kwargs)
    except RuntimeError as e:
        mismatch = None if address is None else version_mismatch(address, e)
        if mismatch is None:
            raise
        ray.shutdown()  # the half-made connection
        raise mismatch from None
    try:
        yield True
    finally:
        ray.shutdown()
