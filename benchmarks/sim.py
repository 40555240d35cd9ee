"""Speed of the simulated cell: grasp attempts per second on one core; prints one JSON
line at the end.

One process, one cell at a time (robot 0 unless ``--robots``, five training objects, the
CPU preset's camera), random motor commands with T time steps (rendering I_0..I_T, the
drop test's two images and depth included), the cell's upkeep between attempts; with
``--checkpoint``, the servo of Algorithm 1 on that network instead (the loop's servo
rounds: ε-greedy, ε = 0.1). Reports attempts/s by CPU time (``time.process_time``, i.e.
per core) and by wall time, physics steps per attempt (``SimCell.physics_steps``), and
how the time splits between physics, rendering (the cell's probe, ``SimCell.probe``),
the network's calls and the rest of the servo's decisions (CEM's sampling and refits),
and the rest (IK, Python).

With ``--against KEY=VALUE ...`` every robot also runs a baseline cell (the default cell
with those overrides, e.g. the cell before a change) on the same seeds, in the order
baseline, new, new, baseline (the machine's speed drifts), and the line adds the ratio
new / baseline of the mean rates, their success rates and how the images differ: the
share of pixels of I_0..I_T that differ, and differ by more than 16 levels, over the
attempts whose physics steps are the same in both (the same trajectory). With
``--baseline-src DIR`` the baseline is the code of another checkout (e.g. ``git worktree
add /tmp/old COMMIT``), run in a child process that imports ``DIR/src/handeye``.

Reference: PyBullet's ``KukaDiverseObjectEnv`` takes about 1.08 s per random 8-step
episode at 48x48 on one core.

    .venv/bin/python benchmarks/sim.py [--attempts 50] [--warmup 5] [--steps 5]
        [--robots 0 [1 ...]] [--checkpoint models/handeye-cpu.pt]
        [--set control.solver_iterations=10 ...]
        [--against control.solver_iterations=20 ...] [--baseline-src /tmp/old]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pickle
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from handeye.config import parse_overrides
from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.rollout.policy import EpsilonGreedy, Policy, RandomPolicy
from handeye.sim.cell import Probe, SimCell
from handeye.sim.config import CellConfig

try:
    from handeye.pipelines.recipes import cell_config
except ImportError:  # a --baseline-src checkout from before the recipes (ba9f425)
    from handeye.sim.config import cell_config  # type: ignore[attr-defined,no-redef]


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


PHASES = ("physics", "render", "network", "decide")


@dataclass
class Pass:
    """One cell's timed attempts: CPU and wall seconds, physics steps and labels per
    attempt, the probe's totals, the images of each attempt."""

    cpu: float = 0.0
    wall: float = 0.0
    steps: list[int] = field(default_factory=list)
    labels: list[int] = field(default_factory=list)
    totals: dict[str, float] = field(default_factory=lambda: dict.fromkeys(PHASES, 0.0))
    images: list[list[NDArray[np.uint8]]] = field(default_factory=list)
    shadow: bool = False


@dataclass
class TimedScorer:
    """A grasp scorer whose calls add their CPU time to ``totals["network"]``."""

    scorer: Any
    totals: dict[str, float]

    def score(self, i0: NDArray[np.uint8], it: NDArray[np.uint8], motions: Any) -> Any:
        t = time.process_time()
        try:
            return self.scorer.score(i0, it, motions)
        finally:
            self.totals["network"] += time.process_time() - t


@dataclass
class TimedPolicy:
    """A policy whose decisions add their CPU time, less the network's, to
    ``totals["decide"]``."""

    policy: Policy
    totals: dict[str, float]

    def act(self, *args: Any) -> Any:
        t, network = time.process_time(), self.totals["network"]
        try:
            return self.policy.act(*args)
        finally:
            spent = time.process_time() - t
            self.totals["decide"] += spent - (self.totals["network"] - network)


def make_policy(checkpoint: str | None, totals: dict[str, float]) -> Policy:
    """Random motor commands, or the loop's ε-greedy servo on ``checkpoint``, timed."""
    if checkpoint is None:
        return RandomPolicy()
    import torch

    from handeye.model.predictor import GraspPredictor
    from handeye.servo.servo import ServoPolicy

    torch.set_num_threads(1)  # as in a robot actor of one CPU (Ray's OMP_NUM_THREADS)

    scorer = TimedScorer(GraspPredictor.from_checkpoint(checkpoint), totals)
    return TimedPolicy(EpsilonGreedy(ServoPolicy(scorer), 0.1), totals)


def run_pass(robot: int, config: CellConfig, a: argparse.Namespace) -> Pass:
    """``a.warmup`` then ``a.attempts`` attempts on a fresh cell of ``robot``."""
    cell = SimCell(robot, config)
    rng = np.random.default_rng(robot)
    out = Pass(shadow=cell.variation.shadow)
    attempt, policy = AttemptConfig(steps=a.steps), make_policy(a.checkpoint, out.totals)
    cell.probe = _timer(out.totals)
    for _ in range(a.warmup):
        run_attempt(cell, policy, rng, attempt)
        cell.maintain()
    out.totals.update(dict.fromkeys(PHASES, 0.0))
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for _ in range(a.attempts):
        steps0 = cell.physics_steps
        done = run_attempt(cell, policy, rng, attempt)
        cell.maintain()
        out.steps.append(cell.physics_steps - steps0)
        out.labels.append(int(done.detection.success))
        out.images.append(done.images)
    out.cpu, out.wall = time.process_time() - cpu0, time.perf_counter() - wall0
    cell.close()
    return out


def run_pass_from(src: Path | None, robot: int, config: CellConfig, a: argparse.Namespace) -> Pass:
    """:func:`run_pass` here, or with ``src``: in a child process on that checkout's code."""
    if src is None:
        return run_pass(robot, config, a)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "pass.pkl"
        argv = [sys.executable, __file__, *sys.argv[1:], "--emit-pass", str(robot), str(out)]
        env = {**os.environ, "PYTHONPATH": str(src / "src")}
        subprocess.run(argv, env=env, check=True, stdout=subprocess.DEVNULL)
        with out.open("rb") as f:
            result: Pass = pickle.load(f)
        return result


def summary(passes: list[Pass], attempts: int) -> dict[str, object]:
    """Rates and splits of one config's passes on one robot (or several)."""
    cpu = sum(x.cpu for x in passes)
    n = attempts * len(passes)
    spent = {k: sum(x.totals[k] for x in passes) for k in PHASES}
    split = {k: round(v / cpu, 3) for k, v in spent.items()}
    return {
        "attempts_per_s_cpu": round(n / cpu, 3),
        "attempts_per_s_wall": round(n / sum(x.wall for x in passes), 3),
        "s_per_attempt_cpu": round(cpu / n, 4),
        "physics_steps_per_attempt": round(float(np.mean([x.steps for x in passes])), 1),
        "time_split": {**split, "other": round(1 - sum(spent.values()) / cpu, 3)},
        "success_rate": round(float(np.mean([x.labels for x in passes])), 3),
    }


def mean_rate(passes: list[Pass], attempts: int) -> float:
    """The mean over passes (robots) of their attempts per CPU second."""
    return float(np.mean([attempts / x.cpu for x in passes]))


def image_difference(a: Pass, b: Pass) -> dict[str, float | int]:
    """How the images of the attempts with the same physics steps in both passes differ."""
    same = [k for k, (x, y) in enumerate(zip(a.steps, b.steps, strict=True)) if x == y]
    diffs = [
        np.abs(x.astype(np.int16) - y.astype(np.int16)).max(axis=-1)
        for k in same
        for x, y in zip(a.images[k], b.images[k], strict=True)
    ]
    if not diffs:
        return {"attempts_compared": 0}
    return {
        "attempts_compared": len(same),
        "pixels_differing": round(float(np.mean([(d > 0).mean() for d in diffs])), 4),
        "pixels_differing_over_16": round(float(np.mean([(d > 16).mean() for d in diffs])), 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--attempts", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--steps", type=int, default=5, help="T, time steps per attempt")
    ap.add_argument("--size", type=int, default=None, help="camera side (default: preset)")
    ap.add_argument(
        "--checkpoint", default=None, help="the servo on this network (default: random commands)"
    )
    ap.add_argument("--robots", type=int, nargs="+", default=[0], help="robot ids")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a cell config override, e.g. control.solver_iterations=10 (repeatable)",
    )
    ap.add_argument(
        "--against",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="run a baseline cell with this override too, e.g. control.cone_friction=true",
    )
    ap.add_argument(
        "--baseline-src",
        type=Path,
        default=None,
        metavar="DIR",
        help="run the baseline on this checkout's code (a source tree with src/handeye)",
    )
    ap.add_argument("--emit-pass", nargs=2, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()

    overrides = parse_overrides(a.set)
    if a.size is not None:
        overrides["camera.width"] = overrides["camera.height"] = a.size
    config = cell_config("cpu", **overrides)
    baseline = cell_config("cpu", **{**overrides, **parse_overrides(a.against)})
    if a.emit_pass:  # the child of run_pass_from: one baseline pass, pickled
        robot, path = int(a.emit_pass[0]), Path(a.emit_pass[1])
        with path.open("wb") as f:
            pickle.dump(run_pass(robot, baseline, a), f)
        return
    compared = bool(a.against) or a.baseline_src is not None
    per_robot: dict[str, object] = {}
    new_passes: list[Pass] = []
    old_passes: list[Pass] = []
    for robot in a.robots:
        if not compared:
            new_passes.append(run_pass(robot, config, a))
            per_robot[str(robot)] = {"shadow": new_passes[-1].shadow,
                                     **summary(new_passes[-1:], a.attempts)}  # fmt: skip
            continue
        old1, new1, new2, old2 = (
            run_pass_from(src, robot, c, a)
            for src, c in ((a.baseline_src, baseline), (None, config), (None, config),
                           (a.baseline_src, baseline))
        )  # fmt: skip
        new_passes += [new1, new2]
        old_passes += [old1, old2]
        new, old = summary([new1, new2], a.attempts), summary([old1, old2], a.attempts)
        per_robot[str(robot)] = {
            "shadow": new1.shadow,
            "new": new,
            "baseline": old,
            "ratio": round(new["attempts_per_s_cpu"] / old["attempts_per_s_cpu"], 3),  # type: ignore[operator]
            "images": image_difference(old1, new1),
        }
    result: dict[str, object] = {
        "benchmark": "sim",
        "attempts": a.attempts,
        "T": a.steps,
        "policy": "random" if a.checkpoint is None else f"servo ({a.checkpoint})",
        "robots": a.robots,
        "overrides": overrides,
        "image": [config.camera.width, config.camera.height],
        **summary(new_passes, a.attempts),
    }
    if compared:
        result["baseline"] = {"overrides": parse_overrides(a.against),
                              "src": str(a.baseline_src) if a.baseline_src else None,
                              **summary(old_passes, a.attempts)}  # fmt: skip
        new_rate, old_rate = mean_rate(new_passes, a.attempts), mean_rate(old_passes, a.attempts)
        result["mean_rate_cpu"] = round(new_rate, 3)
        result["baseline_mean_rate_cpu"] = round(old_rate, 3)
        result["ratio"] = round(new_rate / old_rate, 3)
    result["per_robot"] = per_robot
    result["python"] = platform.python_version()
    result["machine"] = platform.machine()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
