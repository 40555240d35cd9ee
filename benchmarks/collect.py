"""Collection throughput of the fleet on this machine; prints one JSON line at the end.

For 1 and 2 robot workers (Ray actors, one CPU each, the default ``cpu`` cell, random
policy, T = ``--steps``), ``--per-worker`` attempts per worker through :func:`collect`
into a fresh directory:

- ``attempts_per_s``: steady state, from each robot's first reply (its start-up, a new
  process building its cell, left out) to the last reply; ``overall_attempts_per_s``
  includes the start-up.
- ``scaling``: attempts/s with 2 workers over 1 (ideal 2.0). Ray runs its workers at
  nice 15, so on a machine where other jobs hold the cores this falls short of 2.0
  without any fault of the fleet; hence also:
- ``attempts_per_cpu_s``: attempts per CPU second of the robot workers (steady state),
  and ``cpu_scaling`` = 2 x that of 2 workers over that of 1: the scaling with two free
  cores, if the fleet adds no per-attempt cost (2.0 when it adds none).
- ``bytes_per_attempt``: shard bytes on disk per attempt (PNG frames and metadata).

Cases run ``--rounds`` times, interleaved (other processes on the machine add noise); the
best round of each is reported, with the load average before and after.

    .venv/bin/python benchmarks/collect.py [--per-worker 30] [--steps 5] [--rounds 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import ray

from handeye.collect import AttemptSummary, collect, collect_config


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux: /proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_case(workers: int, per_worker: int, steps: int, root: Path) -> dict[str, float]:
    times: list[float] = []
    seen: set[int] = set()
    first_round: list[int] = []  # index of the last robot start-up reply
    cpu: dict[int, list[float]] = {}  # worker pid -> (CPU s at its first reply, at its last)
    counts: dict[int, int] = {}

    def on_attempt(reply: AttemptSummary) -> None:
        times.append(time.perf_counter())
        if reply.robot_id not in seen:
            seen.add(reply.robot_id)
            first_round.append(len(times))
        now = cpu_seconds(reply.pid)
        cpu.setdefault(reply.pid, [now, now])[1] = now
        counts[reply.pid] = counts.get(reply.pid, 0) + 1

    config = collect_config(workers * per_worker, robots=workers, steps=steps, cpus_per_robot=1.0)
    out = Path(tempfile.mkdtemp(prefix=f"w{workers}-", dir=root))
    summary = collect(config, out, progress=False, on_attempt=on_attempt)
    k = first_round[-1]  # steady state: after every robot's first attempt
    steady = sum(n - 1 for n in counts.values())
    return {
        "attempts_per_s": (len(times) - k) / (times[-1] - times[k - 1]),
        "attempts_per_cpu_s": steady / sum(b - a for a, b in cpu.values()),
        "overall_attempts_per_s": summary.attempts_per_second,
        "bytes_per_attempt": summary.bytes_per_attempt,
        "success_rate": summary.success_rate,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-worker", type=int, default=30, help="attempts per worker per case")
    ap.add_argument("--steps", type=int, default=5, help="T")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()

    load_before = os.getloadavg()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    results: dict[int, list[dict[str, float]]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for workers in (1, 2):
                res = run_case(workers, args.per_worker, args.steps, Path(tmp))
                results[workers].append(res)
                print(f"round {r} workers {workers}: {json.dumps(res)}", flush=True)
    ray.shutdown()
    best = {w: max(rs, key=lambda x: x["attempts_per_s"]) for w, rs in results.items()}
    out = {
        "benchmark": "collect",
        "when": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": f"{platform.machine()} {os.cpu_count()} CPUs",
        "load_before": [round(x, 2) for x in load_before],
        "load_after": [round(x, 2) for x in os.getloadavg()],
        "steps": args.steps,
        "per_worker": args.per_worker,
        "attempts_per_s_1": round(best[1]["attempts_per_s"], 3),
        "attempts_per_s_2": round(best[2]["attempts_per_s"], 3),
        "overall_attempts_per_s_1": round(best[1]["overall_attempts_per_s"], 3),
        "overall_attempts_per_s_2": round(best[2]["overall_attempts_per_s"], 3),
        "scaling": round(best[2]["attempts_per_s"] / best[1]["attempts_per_s"], 3),
        "attempts_per_cpu_s_1": round(best[1]["attempts_per_cpu_s"], 3),
        "attempts_per_cpu_s_2": round(best[2]["attempts_per_cpu_s"], 3),
        "cpu_scaling": round(2 * best[2]["attempts_per_cpu_s"] / best[1]["attempts_per_cpu_s"], 3),
        "bytes_per_attempt": round(best[2]["bytes_per_attempt"]),
        "success_rate": round(best[2]["success_rate"], 3),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
