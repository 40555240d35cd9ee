"""Speed of the simulated cell: random grasp attempts per second on one core; prints one
JSON line at the end.

One process, one cell (robot 0 unless ``--robot``, five training objects, the CPU
preset's camera), random motor commands with T time steps (rendering I_0..I_T, the drop
test's two images and depth included), the cell's upkeep between attempts. Reports
attempts/s by CPU time (``time.process_time``, i.e. per core) and by wall time, physics
steps per attempt (``SimCell.physics_steps``), and how the time splits between physics,
rendering and the rest (IK, Python), measured by the cell's probe (``SimCell.probe``).

Reference: PyBullet's ``KukaDiverseObjectEnv`` takes about 1.08 s per random 8-step
episode at 48x48 on one core.

    .venv/bin/python benchmarks/sim.py [--attempts 50] [--warmup 5] [--steps 5] [--robot 0]
        [--set control.solver_iterations=10 ...]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import time
from collections.abc import Iterator

import numpy as np

from handeye.config import parse_overrides
from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.rollout.policy import RandomPolicy
from handeye.sim.cell import Probe, SimCell
from handeye.sim.config import cell_config


def _timer(totals: dict[str, float]) -> Probe:
    """A cell probe that adds each call's CPU time to ``totals[phase]``."""

    @contextlib.contextmanager
    def probe(phase: str, n: int) -> Iterator[None]:
        t = time.process_time()
        try:
            yield
        finally:
            totals[phase] += time.process_time() - t

    return probe


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--attempts", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--steps", type=int, default=5, help="T, time steps per attempt")
    ap.add_argument("--size", type=int, default=None, help="camera side (default: preset)")
    ap.add_argument("--robot", type=int, default=0, help="robot id (its camera, lights, ...)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a cell config override, e.g. control.solver_iterations=10 (repeatable)",
    )
    a = ap.parse_args()

    overrides = parse_overrides(a.set)
    if a.size is not None:
        overrides["camera.width"] = overrides["camera.height"] = a.size
    config = cell_config("cpu", **overrides)
    cell = SimCell(a.robot, config)
    totals = {"physics": 0.0, "render": 0.0}
    cell.probe = _timer(totals)
    rng = np.random.default_rng(0)
    attempt = AttemptConfig(steps=a.steps)
    policy = RandomPolicy()

    def one() -> int:
        label = int(run_attempt(cell, policy, rng, attempt).detection.success)
        cell.maintain()
        return label

    for _ in range(a.warmup):
        one()
    totals.update(physics=0.0, render=0.0)
    steps0 = cell.physics_steps
    cpu0, wall0 = time.process_time(), time.perf_counter()
    labels = [one() for _ in range(a.attempts)]
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    cell.close()
    result = {
        "benchmark": "sim",
        "attempts": a.attempts,
        "T": a.steps,
        "robot": a.robot,
        "overrides": overrides,
        "shadows": cell.variation.shadow,
        "image": [config.camera.width, config.camera.height],
        "attempts_per_s_cpu": round(a.attempts / cpu, 3),
        "attempts_per_s_wall": round(a.attempts / wall, 3),
        "s_per_attempt_cpu": round(cpu / a.attempts, 4),
        "physics_steps_per_attempt": round((cell.physics_steps - steps0) / a.attempts, 1),
        "time_split": {
            "physics": round(totals["physics"] / cpu, 3),
            "render": round(totals["render"] / cpu, 3),
            "other": round(1 - (totals["physics"] + totals["render"]) / cpu, 3),
        },
        "success_rate": round(float(np.mean(labels)), 3),
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
