"""Diagnostic: how often the arm's own moves push the object it closes on, and at what cost.

Reads a dataset whose records carry the simulator's truth (any ``handeye collect``). Per
attempt it takes the object nearest the true closing point in the last image I_T, and how
far that object moved horizontally before the last decision (I_0 to I_{T-1}) and during
the final move down to the table (I_{T-1} to I_T). Prints one JSON document: for each
group of the distance it moved from I_0 to I_T (``groups``: under 0.5 cm, 0.5-1, 1-2, over 2 cm)
the attempts, their success rate and the median distance from the closing point to that
object's centre in I_0 and in I_T; and per phase the share of attempts whose object moved
over 1 cm and over 2 cm.

    .venv/bin/python benchmarks/diagnostics/pushes.py DATA
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from handeye.data.shards import read_records
from handeye.data.truth import true_poses

#: group edges of the distance the object moved (metres)
EDGES = (0.0, 0.005, 0.01, 0.02, float("inf"))


def pushes(data: Path) -> dict[str, Any]:
    """The figures of the module docstring for the dataset ``data``."""
    rows = []  # label, moved before, in the descent, in all, distance at I_0, at I_T
    for r in read_records(data, columns=()):
        frames = (r.extra.get("truth") or {}).get("objects_at_image")
        if not frames or not frames[0] or len(frames) < 3:
            continue
        names = list(frames[0])
        track = np.array([[f.get(n, frames[0][n])[:2] for n in names] for f in frames])
        closing = true_poses(r.poses, r.extra)[-1, :2]
        nearest = int(np.linalg.norm(track[-1] - closing, axis=1).argmin())
        path = track[:, nearest]
        step = np.linalg.norm(np.diff(path, axis=0), axis=1)
        rows.append(
            (
                r.label,
                float(np.linalg.norm(path[-2] - path[0])),
                float(step[-1]),
                float(np.linalg.norm(path[-1] - path[0])),
                float(np.linalg.norm(path[0] - closing)),
                float(np.linalg.norm(path[-1] - closing)),
            )
        )
    if not rows:
        raise SystemExit(f"{data}: no record carries the simulator's truth (extra.truth)")
    a = np.array(rows)
    moved = a[:, 3]
    groups = []
    for lo, hi in itertools.pairwise(EDGES):
        g = a[(moved >= lo) & (moved < hi)]
        groups.append(
            {
                "moved_cm": [100 * lo, None if hi == float("inf") else 100 * hi],
                "attempts": len(g),
                "success": float(g[:, 0].mean()) if len(g) else None,
                "distance_i0_cm": float(100 * np.median(g[:, 4])) if len(g) else None,
                "distance_iT_cm": float(100 * np.median(g[:, 5])) if len(g) else None,
            }
        )
    phases = {
        name: {
            "over_1cm": float((a[:, k] > 0.01).mean()),
            "over_2cm": float((a[:, k] > 0.02).mean()),
        }
        for name, k in (("before_the_last_decision", 1), ("final_descent", 2))
    }
    return {
        "data": str(data),
        "attempts": len(a),
        "success": float(a[:, 0].mean()),
        "groups": groups,
        "phases": phases,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    a = ap.parse_args()
    json.dump(pushes(a.data), sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
