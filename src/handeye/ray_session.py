"""One Ray session for whoever needs one: the fleet, parallel evaluations and the pipelines
that run them in turn (the loop, reproduce).

A session is started only when Ray is not running yet, and stopped only by the call that
started it, so nested users share the outermost one (the loop's rounds share one session;
the fleet inside uses it). Ray is imported when a session is asked for, not with this
module.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any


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
        kwargs["address"] = address
    elif num_cpus is not None:
        kwargs["num_cpus"] = num_cpus
    ray.init(**kwargs)
    try:
        yield True
    finally:
        ray.shutdown()
