"""Collection on two Ray nodes of 1 CPU each against one node of 2 CPUs, on this machine
(``ray.cluster_utils.Cluster``, real raylets), in one run: the same robots (one CPU
each), attempts, ids and seeds into a fresh directory per case. Prints a Markdown table
and one JSON line.

- ``steady``: attempts per second from the last robot's first reply (every robot
  started) to the first robot's last reply (none done yet); ``overall``: the
  collection's own figure (:attr:`CollectSummary.attempts_per_second`: robots starting,
  the node check and the tail included; Ray's start not).
- What the second node costs: its raylet and the processes it starts before any work
  (Ray's dashboard agent and runtime-env agent), read from ``/proc`` (Linux): resident
  memory at the end of the collection and CPU seconds during it, also as a share of one
  core over the collection's wall time. The head node's processes (GCS, its raylet and
  agents, the monitors) are the same in both cases and reported apart.

Cases run ``--rounds`` times, interleaved (1 node, 2 nodes, ...); each figure is the
median over rounds. Every Ray file goes to a private RAY_TMPDIR, so that no other Ray
instance on the machine meets these clusters.

    .venv/bin/python benchmarks/cluster.py [--robots 2] [--attempts 40] [--steps 5]
        [--rounds 1]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from collect import TICK, header, stat_fields  # benchmarks/collect.py, beside this script

PAGE = os.sysconf("SC_PAGE_SIZE")


def cpu_seconds(pids: list[int]) -> float:
    """User + system CPU seconds of these processes (0 for one that is gone)."""
    fields = [stat_fields(p) for p in pids]
    return sum((int(f[11]) + int(f[12])) / TICK for f in fields if f)


def rss_mb(pids: list[int]) -> float:
    """Resident memory of these processes, MB (statm; 0 for one that is gone)."""
    total = 0
    for p in pids:
        with contextlib.suppress(OSError):
            total += int(Path(f"/proc/{p}/statm").read_text().split()[1]) * PAGE
    return total / 1e6


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid``."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(stat.parent.name))
        except (OSError, IndexError, ValueError):
            pass
    return out


def is_worker(pid: int) -> bool:
    """Whether a raylet's child is a worker process (idle or running a task), not an agent."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return cmdline.startswith(b"ray::IDLE") or b"default_worker.py" in cmdline


def node_processes(node: Any) -> list[int]:
    """A Ray node's own processes: those it started (for a worker node, its raylet), and
    the raylet's children that are not workers (its agents)."""
    pids = [p.process.pid for procs in node.all_processes.values() for p in procs]
    raylet = node.all_processes["raylet"][0].process.pid
    return pids + [c for c in children(raylet) if not is_worker(c)]


def run_case(nodes: int, args: argparse.Namespace, root: Path) -> dict[str, Any]:
    """One collection on ``nodes`` nodes of 2/``nodes`` CPUs each, timed and measured."""
    import ray
    from ray.cluster_utils import Cluster

    from handeye.collect import AttemptSummary, collect, collect_config

    cpus = 2 // nodes
    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": cpus, "include_dashboard": False},
        enable_token_auth=False,
    )
    try:
        second = cluster.add_node(num_cpus=cpus) if nodes == 2 else None
        cluster.wait_for_nodes()
        head_pids = node_processes(cluster.head_node)
        second_pids = node_processes(second) if second is not None else []
        ray.init(
            address=cluster.address,
            include_dashboard=False,
            log_to_driver=False,
            logging_level=logging.WARNING,
        )
        replies: list[tuple[float, AttemptSummary]] = []
        config = collect_config(args.attempts, robots=args.robots, steps=args.steps)
        cpu0 = (cpu_seconds(head_pids), cpu_seconds(second_pids))
        out = root / f"{nodes}-nodes-{time.monotonic_ns()}"
        summary = collect(
            config,
            out,
            progress=False,
            on_attempt=lambda r: replies.append((time.perf_counter(), r)),
        )
        head_cpu = cpu_seconds(head_pids) - cpu0[0]
        second_cpu = cpu_seconds(second_pids) - cpu0[1]
        head_rss, second_rss = rss_mb(head_pids), rss_mb(second_pids)
        robots_on = {r.robot_id: r.node for _, r in replies}
    finally:
        ray.shutdown()
        cluster.shutdown()
    first = {k: min(t for t, r in replies if r.robot_id == k) for k in robots_on}
    last = {k: max(t for t, r in replies if r.robot_id == k) for k in robots_on}
    start, end = max(first.values()), min(last.values())
    steady = sum(1 for t, _ in replies if start < t <= end) / (end - start)
    shutil.rmtree(out, ignore_errors=True)
    return {
        "nodes": nodes,
        "cpus_per_node": cpus,
        "nodes_used": len(set(robots_on.values())),
        "steady_attempts_per_s": steady,
        "overall_attempts_per_s": summary.attempts_per_second,
        "seconds": summary.seconds,
        "head_node_rss_mb": head_rss,
        "head_node_cpu_s": head_cpu,
        "second_node_rss_mb": second_rss,
        "second_node_cpu_s": second_cpu,
        "second_node_core_share": second_cpu / summary.seconds,
        "second_node_processes": len(second_pids),
    }


def median(results: list[dict[str, Any]], key: str) -> float:
    return float(statistics.median(r[key] for r in results))


def table(cases: dict[int, list[dict[str, Any]]]) -> str:
    rows = [
        "| cluster | steady attempts/s | overall attempts/s | second node: RSS, CPU s "
        "(share of a core) | head node: RSS, CPU s |",
        "|---|---|---|---|---|",
    ]
    for nodes, results in cases.items():
        name = "1 node, 2 CPUs" if nodes == 1 else "2 nodes, 1 CPU each"
        second = (
            f"{median(results, 'second_node_rss_mb'):.0f} MB, "
            f"{median(results, 'second_node_cpu_s'):.2f} s "
            f"({median(results, 'second_node_core_share'):.1%})"
            if nodes == 2
            else "-"
        )
        rows.append(
            f"| {name} | {median(results, 'steady_attempts_per_s'):.2f} | "
            f"{median(results, 'overall_attempts_per_s'):.2f} | {second} | "
            f"{median(results, 'head_node_rss_mb'):.0f} MB, "
            f"{median(results, 'head_node_cpu_s'):.2f} s |"
        )
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=2, help="robots, one CPU each (2)")
    ap.add_argument("--attempts", type=int, default=40, help="attempts per case (40)")
    ap.add_argument("--steps", type=int, default=5, help="T per attempt (5)")
    ap.add_argument("--rounds", type=int, default=1, help="interleaved rounds (1)")
    args = ap.parse_args()

    root = Path(tempfile.mkdtemp(prefix="hx", dir="/tmp"))  # short: socket paths
    os.environ["RAY_TMPDIR"] = str(root)
    load_before = os.getloadavg()
    cases: dict[int, list[dict[str, Any]]] = {1: [], 2: []}
    try:
        for r in range(args.rounds):
            for nodes in (1, 2):
                res = run_case(nodes, args, root)
                cases[nodes].append(res)
                print(f"round {r}, {nodes} node(s): {json.dumps(res)}", flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(table(cases))
    two, one = cases[2], cases[1]
    out = {
        **header("cluster", load_before),
        "robots": args.robots,
        "attempts": args.attempts,
        "steps": args.steps,
        "rounds": args.rounds,
        "steady_ratio_2_over_1": statistics.median(
            a["steady_attempts_per_s"] / b["steady_attempts_per_s"]
            for a, b in zip(two, one, strict=True)
        ),
        "second_node_rss_mb": median(two, "second_node_rss_mb"),
        "second_node_cpu_s": median(two, "second_node_cpu_s"),
        "cases": cases,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
