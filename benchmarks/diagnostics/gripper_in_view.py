"""Diagnostic: how often is the gripper inside the camera image at each step t?

Projects each recorded gripper pose p_t (the fingertips' centre, robot frame) of a
dataset with its robot's camera calibration (the cell rebuilt from the robot id) and
counts the poses whose pixel lies inside the image, per step t. Occlusion by the arm is
not counted, so these are upper bounds on what the network can see. Prints a table and
one JSON line at the end.

    .venv/bin/python benchmarks/diagnostics/gripper_in_view.py DATA [--margin 0]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pyarrow.parquet as pq

from handeye.data.shards import read_index
from handeye.geometry import project
from handeye.sim.cell import SimCell


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--margin", type=int, default=0, help="pixels inside the border required")
    a = ap.parse_args()
    index = read_index(a.data)
    robots = sorted(set(index.column("robot_id").to_pylist()))
    calib = {}
    for r in robots:
        cell = SimCell(r)
        calib[r] = cell.calibration()
        cell.close()
    inside: dict[int, list[bool]] = {}
    for shard in sorted(set(index.column("shard").to_pylist())):
        table = pq.read_table(shard, columns=["robot_id", "poses"]).to_pylist()
        for row in table:
            c = calib[row["robot_id"]]
            poses = np.asarray(row["poses"], dtype=np.float64).reshape(-1, 4)
            uv, front = project(poses[:, :3], c.view, c.intrinsics)
            m = a.margin
            ok = front & (uv[:, 0] >= m) & (uv[:, 0] < c.width - m)
            ok &= (uv[:, 1] >= m) & (uv[:, 1] < c.height - m)
            for t, v in enumerate(ok.tolist(), start=1):
                inside.setdefault(t, []).append(v)
    share = {t: float(np.mean(v)) for t, v in sorted(inside.items())}
    for t, f in share.items():
        print(f"t = {t}: gripper inside the image in {100 * f:.1f}% of {len(inside[t])} poses")
    print(json.dumps({"data": a.data, "margin": a.margin, "inside_by_t": share}))


if __name__ == "__main__":
    main()
