"""Cost of a physics step while the gripper presses on the bin's objects; prints one
JSON line per setting.

One cell (robot 0), the gripper sent to the workspace's centre 1 cm above the table
height, where the objects lie, so that it rests on them; then ``--steps`` physics steps
are timed (CPU time), with the deepest arm-object penetration and the number of the
arm's contact points. Each ``--set`` group is one setting (cell config overrides,
comma-separated); the settings are timed in turn ``--repeats`` times.

    .venv/bin/python benchmarks/diagnostics/contact_step.py [--set control.arm_force=100 ...]
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from handeye.config import parse_overrides
from handeye.pipelines.recipes import cell_config
from handeye.sim.cell import SimCell


def measure(overrides: dict[str, Any], steps: int) -> dict[str, Any]:
    cell = SimCell(0, cell_config("cpu", **overrides))
    ws = cell.workspace
    centre = np.mean([ws.low, ws.high], axis=0)
    cell.move_to(np.array([centre[0], centre[1], cell.table_height + 0.01, 0.3]))
    client = cell.client
    start = time.process_time()
    for _ in range(steps):
        client.stepSimulation()
    ms = (time.process_time() - start) / steps * 1e3
    contacts = client.getContactPoints(cell.arm.body)
    deepest = min((c[8] for c in contacts), default=0.0)
    cell.close()
    return {"ms_per_step": round(ms, 3), "deepest_m": round(-deepest, 4), "contacts": len(contacts)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE[,...]")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args()
    settings = ["", *a.set]  # the cell as configured first
    for _ in range(a.repeats):
        for group in settings:
            result = measure(parse_overrides(filter(None, group.split(","))), a.steps)
            print(json.dumps({"benchmark": "contact_step", "set": group or "-", **result}))


if __name__ == "__main__":
    main()
