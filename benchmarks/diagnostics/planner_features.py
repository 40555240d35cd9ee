"""Diagnostic: how well what the hand-engineered planner perceives ranks a dataset's grasps.

Reads a dataset whose records carry the simulator's truth, their I_0 depth and the camera's
calibration (any ``handeye collect`` or ``scripts/collect_counterfactual.py``). Per attempt
the planner's perception (:func:`handeye.baselines.handeng.graspable_objects`) segments
I_0's depth, and the graspable object whose centre lies nearest the gripper's true closing
pose gives five features: that distance, whether it is the highest graspable object (the
one the planner would take), its height above the table, the closing yaw's error from the
yaw the planner would grasp it at, and its footprint's short side. Prints one JSON
document: each feature's AUC for the attempts' success (signed so that above 0.5 means
the planner's preference: nearer, highest, higher, better aligned, narrower), and the
success rate of the closes within ``--near`` of such a centre and ``--aligned`` of its yaw,
against the rest. The cell of each robot (its workspace and table) is built once.

    .venv/bin/python benchmarks/diagnostics/planner_features.py DATA [--near 0.02]
        [--aligned 20]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import rankdata

from handeye.baselines.handeng import HandEngConfig, grasp_pose, graspable_objects
from handeye.data.shards import read_records
from handeye.errors import HandeyeError
from handeye.geometry import Workspace, wrap_angle
from handeye.robot import Calibration
from handeye.train.metrics import roc_auc

#: feature name -> the sign that makes a larger value the planner's preference
FEATURES = {
    "distance": -1.0,
    "highest": 1.0,
    "height": 1.0,
    "yaw_error": -1.0,
    "short_side": -1.0,
}


def robot_frame(robot: int) -> tuple[Workspace, float]:
    """A robot's workspace and table height, from its cell (the default one)."""
    from handeye.sim.cell import SimCell

    cell = SimCell(robot)
    try:
        return cell.workspace, cell.table_height
    finally:
        cell.close()


def features(data: Path) -> tuple[dict[str, list[float]], list[int]]:
    """Each attempt's features (in record order) and success labels."""
    config = HandEngConfig()
    frames: dict[int, tuple[Workspace, float]] = {}
    out: dict[str, list[float]] = {k: [] for k in FEATURES}
    labels: list[int] = []
    for r in read_records(data, columns=["depths"]):
        truth = r.extra.get("truth", {})
        if "gripper_at_image" not in truth or "camera_T_base" not in r.extra:
            raise HandeyeError(
                f"{data}: episode {r.episode_id} has no simulator truth "
                "(extra.truth.gripper_at_image) or no calibration (extra.camera_T_base)"
            )
        if r.robot_id not in frames:
            frames[r.robot_id] = robot_frame(r.robot_id)
        ws, table = frames[r.robot_id]
        e = r.extra
        cal = Calibration(np.array(e["camera_T_base"]), np.array(e["intrinsics"]), *e["image_size"])
        objects = graspable_objects(r.depths[0], cal, ws, table, config)
        close = np.asarray(truth["gripper_at_image"][-1], dtype=np.float64)
        if objects:
            d = [float(np.linalg.norm(o.centre[:2] - close[:2])) for o in objects]
            o = objects[int(np.argmin(d))]
            yaw = grasp_pose(o, ws, table, config)[3]
            row = [
                min(d),
                float(o.top == max(x.top for x in objects)),
                o.top - table,
                abs(float(wrap_angle(2 * (close[3] - yaw)))) / 2,
                o.width,
            ]
        else:  # nothing graspable seen: the planner's least preferred on every feature
            row = [math.inf, 0.0, 0.0, math.pi / 2, math.inf]
        for k, v in zip(FEATURES, row, strict=True):
            out[k].append(v)
        labels.append(r.label)
    if not labels:
        raise HandeyeError(f"{data}: no attempts")
    return out, labels


def planner_features(data: Path, near: float, aligned_deg: float) -> dict[str, Any]:
    values, labels = features(data)
    y = np.asarray(labels)
    doc: dict[str, Any] = {"attempts": len(y), "success": float(y.mean()), "auc": {}}
    for k, sign in FEATURES.items():
        x = np.nan_to_num(sign * np.asarray(values[k]), posinf=1e9, neginf=-1e9)
        ranks = (rankdata(x) - 1) / max(len(x) - 1, 1)  # in [0, 1], as roc_auc takes
        doc["auc"][k] = roc_auc(ranks, y) if 0 < y.sum() < len(y) else None
    chosen = (np.asarray(values["distance"]) < near) & (
        np.asarray(values["yaw_error"]) < math.radians(aligned_deg)
    )
    for name, m in (("near_and_aligned", chosen), ("the_rest", ~chosen)):
        doc[name] = {
            "attempts": int(m.sum()),
            "success": float(y[m].mean()) if m.any() else None,
        }
    return doc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--near", type=float, default=0.02, help="metres from a centre")
    ap.add_argument("--aligned", type=float, default=20.0, help="degrees off its grasp yaw")
    a = ap.parse_args()
    try:
        doc = planner_features(a.data, a.near, a.aligned)
    except HandeyeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
