"""Controller rate of the learned servo: one decision of Algorithm 1 per call; prints one
JSON line at the end.

A decision is :func:`handeye.servo.servo.servo_step` with a real
:class:`~handeye.model.predictor.GraspPredictor` around an untrained
:class:`~handeye.model.network.GraspNet` (weights do not change the cost; ``--checkpoint``
loads trained ones, which do change how far apart the two predictors' scores lie): the
trunk on a new image pair, CEM's 3 iterations x 64 candidates through the heads, then
the "close now" score. No simulator: images are random uint8 of the preset's ``image_size``, a new
I_t per decision (the predictor caches the trunk per pair, as in a real attempt), and the
workspace is robot 0's of the default cell.

Two predictors on the same weights, taking turns decision by decision: ``reference``
(the training module in eval mode) and ``fast``, the predictor's ``--inference`` path
(default ``auto``: bfloat16 where the CPU has it natively, else fp32 with batch norm
folded; see :mod:`handeye.model.predictor`). Reports, per model preset and predictor, the
median milliseconds per decision and the rate in Hz (wall clock and CPU time of this
process, which sums all torch threads), the split of the wall time: the trunk (one image
pair), the heads (the network on the 3 x 64 + 1 candidates) and the rest (sampling,
rejection, refits; measured with a free scorer); then the speedup (reference / fast wall
time) and the largest |p_fast - p_reference| over the fast decisions' candidates. The
paper's GPU controller ran at 2-5 Hz; the ``cpu`` preset's target is 20 Hz on 2 cores.
On a busy machine ``--threads 1`` can beat two threads: torch's threads wait on each
other at every op.

    .venv/bin/python benchmarks/servo.py [--presets cpu,paper] [--decisions 50]
        [--paper-decisions 3] [--warmup 3] [--threads N] [--device cpu]
        [--inference auto|fp32|bf16|reference] [--checkpoint runs/RUN] [--model KEY=VALUE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TypeVar, get_args

import numpy as np
import torch
from numpy.typing import NDArray

from handeye.config import ConfigError, config_over, parse_overrides
from handeye.geometry import Workspace, encode_motion
from handeye.model import (
    GraspModel,
    GraspPredictor,
    ModelConfig,
    build_model,
    load_checkpoint,
)
from handeye.model.checkpoint import resolve_checkpoint
from handeye.model.predictor import Inference
from handeye.pipelines.recipes import RECIPES, train_config
from handeye.servo.cem import to_table_height
from handeye.servo.servo import CLOSE_NOW, GraspScorer, ServoConfig, ServoStep, servo_step

# Robot 0's workspace in the default cell (rounded), the table at its bottom.
WORKSPACE = Workspace(low=(0.531, -0.149, -0.246), high=(0.826, 0.290, 0.054))
TABLE_HEIGHT = WORKSPACE.low[2]
START_POSE = np.array([0.68, 0.07, -0.05, 0.0])

Row = dict[str, object]
T = TypeVar("T")


class _FreeScorer:
    """Constant scores: what a decision costs without the network."""

    def score(
        self, i0: NDArray[np.uint8], it: NDArray[np.uint8], motions: NDArray[np.float32]
    ) -> NDArray[np.float32]:
        return np.full(len(motions), 0.5, dtype=np.float32)


def _median_ms(samples: list[float]) -> float:
    return 1000.0 * statistics.median(samples)


def _timed(fn: Callable[[], T]) -> tuple[float, float, T]:
    """(wall s, CPU s, result) of one call; CUDA work is waited for."""
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    return time.perf_counter() - w, time.process_time() - c, out


def _rates(wall: list[float], cpu: list[float], trunk: list[float], rest_ms: float) -> Row:
    total_ms, cpu_ms, trunk_ms = _median_ms(wall), _median_ms(cpu), _median_ms(trunk)
    return {
        "ms_per_decision": round(total_ms, 2),
        "hz": round(1000.0 / total_ms, 2),
        "cpu_ms_per_decision": round(cpu_ms, 2),
        "hz_by_cpu_time": round(1000.0 / cpu_ms, 2),
        "ms_min": round(1000.0 * min(wall), 2),
        "split_ms": {
            "trunk": round(trunk_ms, 2),
            "heads": round(max(total_ms - trunk_ms - rest_ms, 0.0), 2),
            "cem_rest": round(rest_ms, 3),
        },
    }


def bench_preset(
    net: GraspModel, version: str, decisions: int, warmup: int, device: str, inference: Inference
) -> dict[str, object]:
    """The reference predictor and the ``inference`` one on the same weights, decision by
    decision in turn, so that the machine's load weighs on both alike; and how far apart
    their scores are on the fast decisions' CEM candidates (at table height, as scored)."""
    config = net.config
    predictors = {
        "reference": GraspPredictor(net, version, device, "reference"),
        "fast": GraspPredictor(net, version, device, inference),
    }
    size = config.image_size
    rng = np.random.default_rng(0)
    i0 = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    servo = ServoConfig()

    def new_it() -> NDArray[np.uint8]:
        return rng.integers(0, 256, (size, size, 3), dtype=np.uint8)

    def decide(scorer: GraspScorer, it: NDArray[np.uint8]) -> ServoStep:
        return servo_step(scorer, i0, it, START_POSE, WORKSPACE, TABLE_HEIGHT, rng, servo)

    for _ in range(warmup):
        it = new_it()
        for p in predictors.values():
            decide(p, it)

    free = _FreeScorer()
    wall: dict[str, list[float]] = {k: [] for k in predictors}
    cpu: dict[str, list[float]] = {k: [] for k in predictors}
    trunk: dict[str, list[float]] = {k: [] for k in predictors}
    rest, diff = [], 0.0
    for _ in range(decisions):
        it, other = new_it(), new_it()
        steps: dict[str, ServoStep] = {}
        for k, p in predictors.items():
            w, c, steps[k] = _timed(partial(decide, p, it))
            wall[k].append(w)
            cpu[k].append(c)
            trunk[k].append(_timed(partial(p.features, i0, other))[0])
        cem = steps["fast"].cem
        assert cem is not None
        flat = to_table_height(cem.samples.reshape(-1, 4), START_POSE, TABLE_HEIGHT)
        motions = np.concatenate([encode_motion(flat), CLOSE_NOW])
        ref, fast = (p.score(i0, it, motions) for p in predictors.values())
        diff = max(diff, float(np.abs(fast - ref).max()))
        rest.append(_timed(partial(decide, free, it))[0])

    rest_ms = _median_ms(rest)
    rows = {k: _rates(wall[k], cpu[k], trunk[k], rest_ms) for k in predictors}
    return {
        "image": [size, size],
        "crop": config.crop_size,
        "decisions": decisions,
        "inference": predictors["fast"].inference,
        **rows,
        "speedup": round(_median_ms(wall["reference"]) / _median_ms(wall["fast"]), 2),
        "max_abs_diff_p": float(f"{diff:.3g}"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="cpu,paper", help="comma list of model presets")
    ap.add_argument("--decisions", type=int, default=50, help="timed decisions, cpu preset")
    ap.add_argument("--paper-decisions", type=int, default=3, help="timed decisions, paper")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: cores)")
    ap.add_argument("--device", default="cpu", help="torch device, e.g. cuda")
    ap.add_argument(
        "--inference", default="auto", choices=get_args(Inference), help="the fast predictor's path"
    )
    ap.add_argument(
        "--checkpoint",
        default=None,
        help="trained weights (file or run directory) instead of untrained ones; runs the "
        "preset whose config the checkpoint has, whatever --presets says",
    )
    ap.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a model config key set on every preset (repeatable), e.g. forward_model=mlp; "
        "the result's name says which",
    )
    a = ap.parse_args()
    try:
        changes = parse_overrides(a.model)
    except ConfigError as e:
        ap.error(f"--model: {e}")

    # each recipe's network, and the cpu recipe's Fig. 3 variant (benchmarks/recipes/)
    networks = {name: train_config(name).model for name in RECIPES}
    fig3 = Path(__file__).parent / "recipes" / "cpu-fig3.yaml"
    networks["cpu-fig3"] = train_config("cpu", fig3).model
    presets = [p.strip() for p in a.presets.split(",") if p.strip()]
    unknown = [p for p in presets if p not in networks]
    if unknown:
        ap.error(f"--presets: unknown {unknown}; expected some of {sorted(networks)}")
    nets: dict[str, tuple[GraspModel, str]] = {}
    if a.checkpoint:
        ckpt = load_checkpoint(resolve_checkpoint(a.checkpoint))
        names = [n for n, c in networks.items() if c == ckpt.config]
        if not names:
            ap.error(f"--checkpoint {a.checkpoint}: its model config is no preset: {ckpt.config}")
        nets[names[0]] = (ckpt.model, ckpt.version)
    else:
        for name in presets:
            torch.manual_seed(0)
            try:
                cfg = config_over(ModelConfig, networks[name].model_dump(), None, changes)
            except ConfigError as e:
                ap.error(f"--model: {e}")
            label = "+".join([name, *a.model])
            nets[label] = (build_model(cfg), f"untrained-{label}")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    threads = a.threads or cores or 1
    torch.set_num_threads(threads)

    results: dict[str, object] = {}
    for name, (net, version) in nets.items():
        paper = name.startswith("paper")
        n = a.paper_decisions if paper else a.decisions
        warmup = min(a.warmup, 1) if paper else a.warmup
        results[name] = bench_preset(net, version, n, warmup, a.device, a.inference)
        print(f"{name}: {json.dumps(results[name])}", flush=True)

    cem = ServoConfig().cem
    print(
        json.dumps(
            {
                "benchmark": "servo",
                "cem": [cem.iterations, cem.num_samples, cem.num_elites],
                "device": a.device,
                "torch_threads": threads,
                "cores": cores,
                "load_1min": round(os.getloadavg()[0], 2),
                "presets": results,
                "torch": torch.__version__,
                "python": platform.python_version(),
                "machine": platform.machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
