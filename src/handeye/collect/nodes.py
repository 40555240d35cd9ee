"""Where the shards go on a cluster: every robot writes its shards into the output
directory from its own node, so every node that can run a robot must see that directory
at the same path (a shared filesystem). :func:`nodes_not_seeing` asks each of them, and
the fleet refuses the cluster before any attempt runs if one does not. Ray is imported
when a check runs, not with this module.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

#: how long one node gets to answer the check (seconds); a worker starts there first
CHECK_TIMEOUT = 120.0

#: the marker's name in the output directory; hidden, so no reader takes it for a shard
MARKER_PREFIX = ".handeye-node-check-"


def read_marker(marker: str, token: str) -> str | None:
    """What a node finds at ``marker`` (a path the driver wrote ``token`` to): None when it
    reads the token back and may write beside it, else what is wrong (run on each node)."""
    path = Path(marker)
    try:
        found = path.read_text()
    except OSError as e:
        return f"cannot read it: {e.strerror or e}"
    if found != token:
        return "it holds another run's marker (a different directory at the same path)"
    if not os.access(path.parent, os.W_OK):
        return "the directory is not writable there"
    return None


def robot_nodes() -> list[dict[str, object]]:
    """The alive nodes that have CPUs (where Ray may place a robot), as ``ray.nodes()``
    gives them."""
    import ray

    return [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0)]


def nodes_not_seeing(out: Path) -> list[str]:
    """The nodes that can run robots but do not see ``out`` (an absolute path), each as
    ``node IP (id ID): what is wrong``: the driver writes a marker there and a task pinned
    to each such node reads it back. One node (a laptop's local Ray): nothing to check."""
    nodes = robot_nodes()
    if len(nodes) <= 1:
        return []
    import ray
    from ray.exceptions import GetTimeoutError, RayError
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    token = uuid.uuid4().hex
    marker = out / f"{MARKER_PREFIX}{token}"
    marker.write_text(token)
    try:
        check = ray.remote(num_cpus=0, max_retries=0)(read_marker)
        refs = {
            check.options(
                scheduling_strategy=NodeAffinitySchedulingStrategy(str(n["NodeID"]), soft=False)
            ).remote(str(marker), token): n
            for n in nodes
        }
        unseen = []
        for ref, node in refs.items():
            try:
                why = ray.get(ref, timeout=CHECK_TIMEOUT)
            except (RayError, GetTimeoutError) as e:
                why = f"its check did not run ({type(e).__name__})"
            if why is not None:
                unseen.append(f"node {node['NodeManagerAddress']} (id {node['NodeID']}): {why}")
        return unseen
    finally:
        marker.unlink(missing_ok=True)
