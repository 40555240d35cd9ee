"""Where a random attempt's physics steps go: steps and CPU ms per attempt, by the Robot
call that made them (move_to, lift, move_out_of_view, close/open_gripper, wait, upkeep),
over all attempts and for the successes and the failures apart.

One cell (robot 0 unless ``--robot``), random commands with T time steps (with
``--checkpoint``, the loop's ε-greedy servo on that network instead), the cell's upkeep
between attempts; each batch of physics steps (seen by the cell's probe,
``SimCell.probe``) is attributed to the nearest such call on the stack.

    .venv/bin/python benchmarks/sim_phases.py [--attempts 20] [--steps 5] [--robot 0]
        [--checkpoint models/handeye-cpu.pt]
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import inspect
import json
import time
from collections.abc import Iterator

import numpy as np

from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.rollout.policy import EpsilonGreedy, Policy, RandomPolicy
from handeye.sim.cell import SimCell
from handeye.sim.config import CellConfig

CALLS = ("move_to", "lift", "move_out_of_view", "close_gripper", "open_gripper", "wait",
         "settle", "fill", "maintain", "repair")  # fmt: skip
#: the frames between a physics step's caller and the probe: left out of the search
_PLUMBING = ("counted", "__enter__", "helper", "step")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--attempts", type=int, default=20)
    ap.add_argument("--steps", type=int, default=5, help="T, time steps per attempt")
    ap.add_argument("--robot", type=int, default=0)
    ap.add_argument("--checkpoint", help="the servo on this network instead of random commands")
    a = ap.parse_args()
    policy: Policy = RandomPolicy()
    if a.checkpoint:
        import torch

        from handeye.model.predictor import GraspPredictor
        from handeye.servo.servo import ServoPolicy

        torch.set_num_threads(1)  # as in a robot actor
        policy = EpsilonGreedy(ServoPolicy(GraspPredictor.from_checkpoint(a.checkpoint)), 0.1)

    cell = SimCell(a.robot, CellConfig())
    steps: collections.Counter[str] = collections.Counter()
    cpu: collections.Counter[str] = collections.Counter()

    @contextlib.contextmanager
    def counted(phase: str, n: int) -> Iterator[None]:
        if phase != "physics":
            yield
            return
        # frames: this probe, contextmanager's __enter__ plumbing, Physics.step, callers
        names = [f.function for f in inspect.stack() if f.function not in _PLUMBING][:11]
        call = next((x for x in names if x in CALLS), "other")
        if call == "move_out_of_view":
            call += " (after the close)" if "close_lift_and_detect" in names else " (for I_0)"
        t = time.process_time()
        yield
        cpu[call] += time.process_time() - t
        steps[call] += n

    cell.probe = counted
    rng = np.random.default_rng(0)
    by_label: dict[int, collections.Counter[str]] = {
        0: collections.Counter(),
        1: collections.Counter(),
    }
    attempts = {0: 0, 1: 0}
    for _ in range(a.attempts):
        before = steps.copy()
        label = run_attempt(cell, policy, rng, AttemptConfig(steps=a.steps), cell.held_object).label
        cell.maintain()
        by_label[label].update(steps - before)
        attempts[label] += 1
    for call, n in steps.most_common():
        print(f"{call:36s} {n / a.attempts:7.1f} steps  {1000 * cpu[call] / a.attempts:6.1f} ms")
    result = {
        "benchmark": "sim_phases",
        "attempts": a.attempts,
        "T": a.steps,
        "robot": a.robot,
        "policy": f"servo ({a.checkpoint})" if a.checkpoint else "random",
        "steps_per_attempt": {k: round(v / a.attempts, 1) for k, v in steps.most_common()},
        "total_steps_per_attempt": round(sum(steps.values()) / a.attempts, 1),
        "successes": attempts[1],
        # the same per attempt, successes and failures apart (the detector's waits differ)
        **{
            f"steps_per_{name}": {
                k: round(v / attempts[label], 1) for k, v in by_label[label].most_common()
            }
            for label, name in ((1, "success"), (0, "failure"))
            if attempts[label]
        },
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
