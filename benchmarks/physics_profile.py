"""Where a physics step's time goes, by PyBullet's own profiler; prints one JSON line.

One cell (robot 0), random attempts with T = 5 after ``--warmup`` untimed ones, logged
with ``STATE_LOGGING_PROFILE_TIMINGS`` (its buffer holds about a million events, some 5
attempts). Reports the share of ``stepSimulation``'s time in the constraint solver and in
collision detection, and per physics step the contact constraints and the
rolling-friction constraints set up (spinning and rolling friction add one each).

    .venv/bin/python benchmarks/physics_profile.py [--attempts 10] [--warmup 3]
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import tempfile
from pathlib import Path

import numpy as np
import pybullet as p

from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.rollout.policy import RandomPolicy
from handeye.sim.cell import SimCell
from handeye.sim.config import CellConfig


def totals(trace: Path) -> tuple[collections.Counter[str], collections.Counter[str]]:
    """Total microseconds and counts per event name (numbered suffixes dropped)."""
    events = json.loads(trace.read_text())["traceEvents"]
    time: collections.Counter[str] = collections.Counter()
    count: collections.Counter[str] = collections.Counter()
    open_at: dict[str, list[float]] = {}
    for ev in events:
        name = re.sub(r"\d+$", "", ev["name"])
        if ev["ph"] == "B":
            open_at.setdefault(name, []).append(ev["ts"])
        elif ev["ph"] == "E" and open_at.get(name):
            time[name] += ev["ts"] - open_at[name].pop()
            count[name] += 1
    return time, count


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--attempts", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=3)
    a = ap.parse_args()
    cell = SimCell(0, CellConfig())
    rng = np.random.default_rng(0)
    for _ in range(a.warmup):
        run_attempt(cell, RandomPolicy(), rng, AttemptConfig(steps=5))
        cell.maintain()
    with tempfile.TemporaryDirectory() as tmp:
        log = cell.client.startStateLogging(p.STATE_LOGGING_PROFILE_TIMINGS, f"{tmp}/prof.json")
        for _ in range(a.attempts):
            run_attempt(cell, RandomPolicy(), rng, AttemptConfig(steps=5))
            cell.maintain()
        cell.client.stopStateLogging(log)
        time, count = totals(next(Path(tmp).glob("prof.json*")))
    steps = count["internalSingleStepSimulation"]
    step_time = time["internalSingleStepSimulation"]
    result = {
        "benchmark": "physics_profile",
        "steps_logged": steps,
        "solver_share": round(time["processIslands"] / step_time, 3),
        "collision_share": round(time["performDiscreteCollisionDetection"] / step_time, 3),
        "contact_constraints_per_step": round(count["setupMultiBodyContactConstraint"] / steps, 1),
        "rolling_friction_constraints_per_step": round(
            count["setupMultiBodyRollingFrictionConstraint"] / steps, 1
        ),
        "ms_per_step": round(step_time / steps / 1000, 3),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
