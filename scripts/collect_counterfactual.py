"""Counterfactual grasps: many grasps tried from one scene, each from the same saved state.

A simulator-only training aid (the learning issue's "counterfactual grasp labels from a
saved state"). Each scene is a fresh bin of ``--per-bin`` objects; I_0 is taken with the
arm out of view and the simulation saved. Each of ``--grasps`` grasps then starts from
that state: a grasp point near a drawn object (its centre + N(0, ``--jitter``) on the
table, a uniform yaw; with ``--aim planner`` an object the hand-engineered planner finds
graspable in I_0's depth, calibration known, drawn uniformly, at the planner's yaw +
N(0, ``--yaw-jitter``): labels that contrast the objects at their best grasps), the
gripper put at once (no physics) at a start pose above it (``--offset`` sideways,
``--height`` above the table, the yaw off by N(0, ``--yaw-offset``)), I_1 taken, the move to the
grasp point driven (physics), I_2 taken, the gripper closed and lifted ``--lift``. Its
label is the simulator's truth, an object held clear of the bin floor (no drop test: the
detector's images are not taken). Each grasp is written as a T = 2 attempt of the
project's schema (policy ``counterfactual``; the objects' positions at every image and
the gripper's true poses in ``extra["truth"]``, as ``handeye collect`` writes them), so
``handeye train`` reads it beside collected data.

    .venv/bin/python scripts/collect_counterfactual.py --robots 0 1 2 3 --scenes 100
        --grasps 16 --out runs/cf [--objects train] [--per-bin 15] [--seed 0] [--workers 2]
        [--aim objects|planner] [--yaw-jitter 0.2] [--yaw-offset 0.3] [--cell-config FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

from handeye.baselines.handeng import HandEngConfig, grasp_pose, graspable_objects
from handeye.collect.fleet import attempt_seed, episode_id, shard_prefix
from handeye.config import ConfigError, read_yaml
from handeye.data.shards import ShardWriter
from handeye.rollout.episode import Attempt
from handeye.rollout.success import Detection
from handeye.sim.cell import SimCell
from handeye.sim.config import CellConfig

#: the round number in episode ids and shard names: apart from a loop's rounds
ROUND = 90


def scene_grasps(cell: SimCell, rng: np.random.Generator, a: argparse.Namespace) -> list[Attempt]:
    """One scene (fill, I_0, save) and its grasps, each from the saved state."""
    cell.fill(cell.sample_object_names(rng), seed=int(rng.integers(2**31)))
    cell.open_gripper()
    cell.move_out_of_view()
    first = cell.observe(depth=True)
    seen0 = cell.object_positions()
    names = sorted(seen0)
    ws, table = cell.workspace, cell.table_height
    planned: list[np.ndarray] = []
    if a.aim == "planner" and first.depth is not None:
        he = HandEngConfig()
        found = graspable_objects(first.depth, cell.calibration(), ws, table, he)
        planned = [grasp_pose(o, ws, table, he) for o in found]
    state = cell.save_state()
    out: list[Attempt] = []
    try:
        for _ in range(a.grasps):
            started = time.time()
            cell.restore_state(state)
            if planned:  # a graspable object, at the planner's yaw
                chosen = planned[int(rng.integers(len(planned)))]
                centre, yaw = chosen[:2], chosen[3] + rng.normal(0.0, a.yaw_jitter)
            else:
                centre = np.asarray(seen0[names[int(rng.integers(len(names)))]])
                yaw = rng.uniform(-math.pi / 2, math.pi / 2)
            grasp = ws.clip(np.array([*(centre[:2] + rng.normal(0.0, a.jitter, 2)), table, yaw]))
            start = grasp.copy()
            start[:2] += rng.normal(0.0, a.offset, 2)
            start[2] = table + rng.uniform(*a.height)
            start[3] += rng.normal(0.0, a.yaw_offset)
            cell.place_gripper(ws.clip(start))
            images, depths = [first.rgb], [first.depth]
            seen, poses, true_poses = [seen0], [], []
            for target in (grasp, None):
                obs = cell.observe(depth=True)
                images.append(obs.rgb)
                depths.append(obs.depth)
                seen.append(cell.object_positions())
                true_poses.append(cell.true_pose())
                poses.append(cell.pose())
                if target is not None:
                    cell.move_to(target)
            commanded = [grasp, poses[-1]]  # the move, then close without moving
            cell.close_gripper()
            cell.lift(a.lift)
            held = cell.held_object()
            detection = Detection(
                held is not None, cell.gripper_opening(), float("nan"), held is not None, held
            )
            out.append(
                Attempt(
                    images=images,
                    depths=depths,  # type: ignore[arg-type]
                    poses=np.array(poses),
                    commanded=np.array(commanded),
                    decisions=[],
                    detection=detection,
                    closed_by="policy",
                    started_at=started,
                    finished_at=time.time(),
                    truth=seen,
                    true_poses=np.array(true_poses),
                )
            )
    finally:
        cell.forget_state(state)
    return out


def run_robot(job: tuple[int, argparse.Namespace, dict[str, object]]) -> dict[str, object]:
    """Every scene of one robot, written to its own shards."""
    robot, a, cell_dict = job
    config = CellConfig.model_validate(cell_dict)
    cell = SimCell(robot, config)
    meta = {
        "source": "scripts/collect_counterfactual.py",
        "cell": config.model_dump(mode="json"),
        "args": {k: v for k, v in vars(a).items() if k != "cell_config"},
    }
    labels: list[int] = []
    t0 = time.perf_counter()
    with ShardWriter(a.out, meta, prefix=shard_prefix(ROUND, robot)) as writer:
        for s in range(a.scenes):
            rng = np.random.default_rng(attempt_seed(a.seed, ROUND, robot, s))
            for k, attempt in enumerate(scene_grasps(cell, rng, a)):
                index = s * a.grasps + k
                writer.write(
                    attempt.record(
                        episode_id=episode_id(ROUND, robot, index, a.seed),
                        robot_id=robot,
                        attempt=index,
                        round=ROUND,
                        seed=a.seed,
                        policy="counterfactual",
                        objects=cell.object_names(),
                        variation=cell.variation.to_dict(),
                        extra=cell.calibration().to_extra(),
                    )
                )
                labels.append(attempt.label)
            if (s + 1) % 10 == 0:
                print(
                    f"robot {robot}: {s + 1}/{a.scenes} scenes, {np.mean(labels):.1%} held",
                    file=sys.stderr,
                    flush=True,
                )
    cell.close()
    seconds = time.perf_counter() - t0
    return {
        "robot": robot,
        "grasps": len(labels),
        "held": float(np.mean(labels)),
        "seconds": round(seconds, 1),
        "grasps_per_second": round(len(labels) / seconds, 2),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", required=True)
    ap.add_argument("--scenes", type=int, required=True, help="scenes per robot")
    ap.add_argument("--grasps", type=int, default=16, help="grasps per scene")
    ap.add_argument("--out", required=True, help="dataset directory (shards)")
    ap.add_argument("--objects", choices=["train", "novel"], default="train")
    ap.add_argument("--per-bin", type=int, default=15, help="objects per scene")
    ap.add_argument("--jitter", type=float, default=0.025, help="grasp point off the centre (m)")
    ap.add_argument(
        "--aim",
        choices=["objects", "planner"],
        default="objects",
        help="grasp near any object at a uniform yaw, or near an object the planner finds "
        "graspable at its yaw (where it finds none: any object)",
    )
    ap.add_argument(
        "--yaw-jitter", type=float, default=0.2, help="--aim planner: N(0, this) rad on its yaw"
    )
    ap.add_argument("--offset", type=float, default=0.03, help="start pose off the grasp (m)")
    ap.add_argument("--height", type=float, nargs=2, default=(0.04, 0.12),
                    help="start height above the table (m), uniform")  # fmt: skip
    ap.add_argument(
        "--yaw-offset", type=float, default=0.3, help="start yaw off the grasp's: N(0, this) rad"
    )
    ap.add_argument("--lift", type=float, default=0.1, help="lift after closing (m)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2, help="processes (one robot each)")
    ap.add_argument("--cell-config", default=None, help="YAML with CellConfig keys")
    a = ap.parse_args()
    if a.scenes < 1 or a.grasps < 1 or a.per_bin < 1 or a.workers < 1:
        ap.error("--scenes, --grasps, --per-bin and --workers: expected >= 1")
    try:
        cell = read_yaml(a.cell_config) if a.cell_config else {}
        objects = dict(cell.get("objects", {}))
        objects.update({"set": a.objects, "per_bin": a.per_bin, "swap_every": 0})
        cell["objects"] = objects
        CellConfig.model_validate(cell)
    except (ConfigError, ValueError) as e:
        print(f"error: --cell-config: {e}", file=sys.stderr)
        return 2
    Path(a.out).mkdir(parents=True, exist_ok=True)
    jobs = [(r, a, cell) for r in a.robots]
    with multiprocessing.get_context("spawn").Pool(min(a.workers, len(jobs))) as pool:
        for summary in pool.imap_unordered(run_robot, jobs):
            print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
