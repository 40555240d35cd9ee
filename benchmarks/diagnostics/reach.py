"""How well random attempts reach their commands over a long run; prints one JSON line.

One cell (robot 3 unless ``--robot``), random commands with T time steps, the cell's
upkeep between attempts. For each block of attempts it counts the moves whose reached
gripper position is off the commanded one by more than ``--miss`` metres in x-y (the
recorded pose is the reached one, so a miss does not mislabel data, but a command the
arm cannot follow is one the network learns nothing from), and the attempts that
lifted an object (the simulator's ground truth).

    .venv/bin/python benchmarks/diagnostics/reach.py [--attempts 200] [--block 50] [--robot 3]
        [--set K=V]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from handeye.config import parse_overrides
from handeye.pipelines.recipes import cell_config
from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.rollout.policy import RandomPolicy
from handeye.sim.cell import SimCell


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--attempts", type=int, default=200)
    ap.add_argument("--block", type=int, default=50, help="attempts per reported block")
    ap.add_argument("--steps", type=int, default=5, help="T, time steps per attempt")
    ap.add_argument("--robot", type=int, default=3)
    ap.add_argument("--miss", type=float, default=0.03, help="x-y miss threshold (m)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="cell config override"
    )
    a = ap.parse_args()
    if a.attempts % a.block:
        ap.error(f"--attempts ({a.attempts}) must be a multiple of --block ({a.block})")

    overrides = parse_overrides(a.set)
    cell = SimCell(a.robot, cell_config("cpu", **overrides))
    rng = np.random.default_rng(a.seed)
    config = AttemptConfig(steps=a.steps)
    misses, lifted, worst = [], [], 0.0
    for _ in range(a.attempts):
        attempt = run_attempt(cell, RandomPolicy(), rng, config, held_object=cell.held_object)
        cell.maintain()
        # move k was commanded to commanded[k] and ended at poses[k + 1]
        off = np.linalg.norm(attempt.poses[1:, :2] - attempt.commanded[:-1, :2], axis=1)
        misses.append(int((off > a.miss).sum()))
        lifted.append(bool(attempt.detection.lifted_truth))
        worst = max(worst, float(off.max()))
    cell.close()
    blocks = np.arange(a.attempts) // a.block
    print(
        json.dumps(
            {
                "benchmark": "reach",
                "robot": a.robot,
                "overrides": overrides,
                "attempts": a.attempts,
                "moves_per_attempt": a.steps - 1,
                "misses_per_block": [
                    int(np.sum(np.array(misses)[blocks == b])) for b in range(blocks[-1] + 1)
                ],
                "lifted_per_block": [
                    round(float(np.mean(np.array(lifted)[blocks == b])), 3)
                    for b in range(blocks[-1] + 1)
                ],
                "worst_miss_m": round(worst, 3),
            }
        )
    )


if __name__ == "__main__":
    main()
