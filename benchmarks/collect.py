"""Collection throughput of the fleet on this machine, and where its time goes; prints
one JSON line at the end.

For 2 robot workers (robots 0 and 1) and for each of them alone (Ray actors, one CPU
each, the default ``cpu`` cell, random policy, T = ``--steps``): ``--per-worker``
attempts per robot through :func:`collect` into a fresh directory, with
``queued_calls`` = ``--queued`` (each value in turn: calls queued per robot, 1 being the
fleet before the queue). A robot alone makes the very attempts it made beside the
other (the same ids, seeds and order): the other robot's shards of the paired run are
copied into its directory first, so that the fleet resumes only its own.

- ``attempts_per_s``: steady state, from each robot's first reply (its start-up, a new
  process building its cell, left out) to the first robot's last reply (after it, fewer
  robots than workers are left: the round's tail, reported apart); ``overall_attempts_per_s``
  includes the start-up and the tail.
- ``scaling``: attempts/s of the 2 workers over the mean of the two robots' alone
  (ideal 2.0). The two differ in cost (robot 1 draws shadows, robot 0 does not), so
  robot 0 alone would credit the fleet with robot 1's cost: ``scaling_robot0``, over
  robot 0's alone (this benchmark's figure before 2026-12-18, then over the attempts of
  a 1-robot round).
  Ray runs its workers at nice 15, so on a machine where other jobs hold the cores this
  falls short of 2.0 without any fault of the fleet; hence also:
- ``attempts_per_cpu_s``: attempts per CPU second of the robot workers (steady state),
  and ``cpu_scaling`` = 2 x that of 2 workers over the mean of the robots' alone: the
  scaling with two free cores, if the fleet adds no per-attempt cost (2.0 when it adds
  none).
- ``where``: the machine's CPU time in the steady state (cores x seconds) split by who
  used it, from ``/proc``: ``attempts`` (the robots inside their attempt calls, of which
  ``writing`` encodes and writes shards), ``robots_outside_calls`` (the robot processes'
  other threads and their idle loop), ``driver`` (this process), ``ray`` (the rest of the
  Ray session it started: raylet, GCS, the dashboard and log processes), ``other``
  (everything else on the machine, kernel included) and ``idle``; and ``robot_waits_s``,
  the time robots spent between the end of one call and the start of the next (the
  driver's round trip), per attempt.
- ``tail_s``: seconds from the first robot's last reply to the last one's, and
  ``scaling_to_last_reply``: the scaling with the steady state running to the last reply
  (this benchmark's window before 2026-12-17 19:30), tail included: a robot that is done
  waits for the others, as at the end of every round (seconds in a long collection).
- ``bytes_per_attempt``: shard bytes on disk per attempt (PNG frames and metadata).

Cases run ``--rounds`` times, interleaved; each figure is the median over rounds, each
ratio taken within a round (the machine's speed drifts between rounds), with the load
average before and after.

    .venv/bin/python benchmarks/collect.py [--per-worker 30] [--steps 5] [--rounds 2]
        [--queued 1 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import ray

from handeye.collect import AttemptSummary, collect, collect_config
from handeye.collect.fleet import shard_prefix

TICK = os.sysconf("SC_CLK_TCK")


def header(benchmark: str, load_before: tuple[float, ...]) -> dict[str, Any]:
    """What every fleet benchmark's JSON starts with: its name, when, the machine, and the
    load average before and after it ran."""
    return {
        "benchmark": benchmark,
        "when": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": f"{platform.machine()} {os.cpu_count()} CPUs",
        "load_before": [round(x, 2) for x in load_before],
        "load_after": [round(x, 2) for x in os.getloadavg()],
    }


def stat_fields(pid: int) -> list[str] | None:
    """The fields of /proc/PID/stat after the command name (Linux); None once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process; 0 once it is gone."""
    fields = stat_fields(pid)
    return 0.0 if fields is None else (int(fields[11]) + int(fields[12])) / TICK


def session_processes() -> set[int]:
    """This process's descendants: the Ray session it started (GCS, raylet, dashboard and
    log processes, workers), not another Ray session on the machine."""
    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and (fields := stat_fields(int(d.name))) is not None:
            parent[int(d.name)] = int(fields[1])
    mine, grew = {os.getpid()}, True
    while grew:
        more = {p for p, pp in parent.items() if pp in mine} - mine
        mine |= more
        grew = bool(more)
    return mine - {os.getpid()}


def machine_seconds() -> tuple[float, float]:
    """(busy, idle) CPU seconds of the whole machine since boot (/proc/stat)."""
    v = [int(x) for x in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    idle = v[3] + v[4]  # idle + iowait
    return (sum(v[:8]) - idle) / TICK, idle / TICK


class Window:
    """CPU use by process group between two snapshots (the steady state)."""

    def __init__(self) -> None:
        self.procs = session_processes()
        self.cpu = {pid: cpu_seconds(pid) for pid in self.procs | {os.getpid()}}
        self.machine = machine_seconds()
        self.t = time.perf_counter()

    def split(self, end: Window, robots: set[int]) -> dict[str, float]:
        used = {pid: end.cpu.get(pid, 0.0) - c for pid, c in self.cpu.items() if pid in end.cpu}
        me = os.getpid()
        ray_pids = self.procs - robots
        groups = {
            "robots": sum(used.get(p, 0.0) for p in robots),
            "driver": used.get(me, 0.0),
            "ray": sum(used[p] for p in ray_pids if p in used),
        }
        busy = end.machine[0] - self.machine[0]
        groups["other"] = busy - sum(groups.values())
        groups["idle"] = end.machine[1] - self.machine[1]
        return groups


def run_case(
    alone: int | None, queued: int, per_worker: int, steps: int, root: Path, pair: Path | None
) -> tuple[dict[str, Any], Path]:
    """Robots 0 and 1 (``alone`` None), or robot ``alone`` only, on the attempts it made
    in the paired run whose directory is ``pair``; returns the figures and the directory."""
    replies: list[tuple[float, AttemptSummary]] = []
    marks: dict[str, Window] = {}
    robots = [0, 1] if alone is None else [alone]
    left = {k: per_worker for k in robots}
    out = Path(tempfile.mkdtemp(prefix=f"r{''.join(map(str, robots))}-q{queued}-", dir=root))
    if alone is not None and pair is not None:
        for shard in pair.glob(f"{shard_prefix(0, 1 - alone)}-*"):
            shutil.copy(shard, out)  # the other robot's attempts: done already

    def on_attempt(reply: AttemptSummary) -> None:
        replies.append((time.perf_counter(), reply))
        left[reply.robot_id] -= 1
        if "start" not in marks and len({r.robot_id for _, r in replies}) == len(robots):
            marks["start"] = Window()  # every robot has started
        if "start" in marks and "end" not in marks and left[reply.robot_id] == 0:
            marks["end"] = Window()  # the first robot is done

    config = collect_config(
        2 * per_worker, robots=2, steps=steps, cpus_per_robot=1.0, queued_calls=queued
    )
    summary = collect(config, out, progress=False, on_attempt=on_attempt)
    if summary.new != len(robots) * per_worker:  # alone: the other robot's were copied in
        raise SystemExit(f"{out}: {summary.new} new attempts, {len(robots) * per_worker} expected")
    start, end = marks.get("start"), marks.get("end")
    steady = [r for t, r in replies if start and end and start.t < t <= end.t]
    if start is None or end is None or not steady:
        raise SystemExit(f"--per-worker {per_worker}: too few to see every robot at work")
    seconds = end.t - start.t
    where = start.split(end, {r.pid for _, r in replies})
    capacity = sum(where.values())
    in_calls = sum(r.cpu_seconds for r in steady)
    shares = {
        "attempts": in_calls,
        "writing": sum(r.write_seconds for r in steady),  # wall seconds, inside attempts
        "robots_outside_calls": where["robots"] - in_calls,
        **{k: where[k] for k in ("driver", "ray", "other", "idle")},
    }
    to_last = [t for t, _ in replies if t > start.t]
    figures = {
        "attempts_per_s": len(steady) / seconds,
        "attempts_per_s_to_last_reply": len(to_last) / (to_last[-1] - start.t),
        "attempts_per_cpu_s": len(steady) / where["robots"],
        "overall_attempts_per_s": summary.attempts_per_second,
        "where": {k: round(v / capacity, 4) for k, v in shares.items()},
        "robot_waits_s": _waits(replies, start.t, end.t) / len(steady),
        "tail_s": max(0.0, replies[-1][0] - end.t),
        "bytes_per_attempt": summary.bytes_per_attempt,
        "success_rate": summary.success_rate,
    }
    return figures, out


def _waits(replies: list[tuple[float, AttemptSummary]], t0: float, t1: float) -> float:
    """Seconds robots waited between calls in (t0, t1]: the time between two replies of a
    robot less the second call's own time (what a queued call removes)."""
    last: dict[int, float] = {}
    total = 0.0
    for t, r in replies:
        if r.robot_id in last and t0 < t <= t1:
            total += max(0.0, t - last[r.robot_id] - r.seconds)
        last[r.robot_id] = t
    return total


def summarise(
    zeros: list[dict[str, Any]], ones: list[dict[str, Any]], twos: list[dict[str, Any]]
) -> dict[str, Any]:
    """Medians over rounds of robot 0 alone (``zeros``), robot 1 alone (``ones``) and the
    two together (``twos``); each ratio is taken within one round (a minute or two apart), as
    this machine's speed drifts by more than the effects measured."""

    def median(xs: list[float]) -> float:
        return round(float(np.median(xs)), 3)

    def by_round(key: str, scale: float = 1.0, robot0: bool = False) -> list[float]:
        return [
            scale * two[key] / (zero[key] if robot0 else (zero[key] + one[key]) / 2)
            for zero, one, two in zip(zeros, ones, twos, strict=True)
        ]

    return {
        "attempts_per_s_1": median([r["attempts_per_s"] for r in zeros + ones]),
        "attempts_per_s_1_robot0": median([r["attempts_per_s"] for r in zeros]),
        "attempts_per_s_1_robot1": median([r["attempts_per_s"] for r in ones]),
        "attempts_per_s_2": median([r["attempts_per_s"] for r in twos]),
        "scaling": median(by_round("attempts_per_s")),
        "scaling_by_round": [round(x, 3) for x in by_round("attempts_per_s")],
        "scaling_robot0": median(by_round("attempts_per_s", robot0=True)),
        "scaling_to_last_reply": median(by_round("attempts_per_s_to_last_reply")),
        "cpu_scaling": median(by_round("attempts_per_cpu_s", 2.0)),
        "where_2": {k: median([r["where"][k] for r in twos]) for k in twos[0]["where"]},
        "robot_waits_s_2": round(float(np.median([r["robot_waits_s"] for r in twos])), 4),
        "tail_s_2": median([r["tail_s"] for r in twos]),
        "bytes_per_attempt": round(twos[0]["bytes_per_attempt"]),
        "success_rate": round(twos[0]["success_rate"], 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-worker", type=int, default=30, help="attempts per worker per case")
    ap.add_argument("--steps", type=int, default=5, help="T")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--queued", type=int, nargs="+", default=[1, 2], help="queued_calls values")
    args = ap.parse_args()

    load_before = os.getloadavg()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    # per queued value: robots 0 and 1, then each alone on its attempts of that run
    results: dict[tuple[str, int], list[dict[str, Any]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for q in args.queued:
                pair: Path | None = None
                for alone in (None, 0, 1):
                    res, where = run_case(alone, q, args.per_worker, args.steps, Path(tmp), pair)
                    pair = pair or where
                    case = "robots 0, 1" if alone is None else f"robot {alone} alone"
                    results.setdefault((case, q), []).append(res)
                    print(f"round {r}, {case}, queued {q}: {json.dumps(res)}", flush=True)
    ray.shutdown()
    out: dict[str, Any] = {
        **header("collect", load_before),
        "steps": args.steps,
        "per_worker": args.per_worker,
    }
    for q in args.queued:
        out[f"queued_{q}"] = summarise(
            results["robot 0 alone", q], results["robot 1 alone", q], results["robots 0, 1", q]
        )
    default = collect_config(0).queued_calls  # the fleet's own setting
    if default in args.queued:
        out["scaling"] = out[f"queued_{default}"]["scaling"]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
