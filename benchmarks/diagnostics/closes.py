"""Diagnostic: where a dataset's attempts closed, how often that succeeded, and what a
network said there.

Reads a dataset whose records carry the simulator's truth (any ``handeye collect``, e.g.
a servo's own attempts). Per attempt it takes the horizontal distance from where the
gripper truly closed to the nearest object's centre, with the objects as the last image
I_T shows them and as they lay in I_0. Prints one JSON document: for each group of the
distance at I_T (``groups``: under 1.5 cm, 1.5-3, 3-5, over 5 cm) the attempts, their
success rate, the share whose nearest object at I_0 lay over 5 cm away too (nothing was
ever there), and with ``--checkpoint`` the network's mean success probability on the
attempt's last sample (the one ``handeye score`` calls ``auc_final``); the same for the
attempts that used every time step the data allows (``at_the_step_cap``: a servo that
never chose to close, closed by the rollout) and the others.

    .venv/bin/python benchmarks/diagnostics/closes.py DATA [--checkpoint RUN_OR_FILE]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch.utils.data import DataLoader, Subset

from handeye.data.dataset import GraspSamples
from handeye.data.shards import read_records
from handeye.data.truth import closing_distance
from handeye.model.checkpoint import load_checkpoint, resolve_checkpoint
from handeye.model.objective import make_batch

#: group edges of the closing distance at I_T (metres)
EDGES = (0.0, 0.015, 0.03, 0.05, float("inf"))
#: nothing lay within this of the closing point (metres)
EMPTY = 0.05


def final_probabilities(checkpoint: str | Path, data: Path) -> NDArray[np.float64]:
    """The network's success probability on each attempt's last sample, in record order."""
    model = load_checkpoint(resolve_checkpoint(checkpoint)).model.eval()
    samples = GraspSamples(data, cache=True, pixels=model.locates)
    last = Subset(samples, np.flatnonzero(samples.final_step()).tolist())
    out = []
    with torch.inference_mode():
        for items in DataLoader(last, batch_size=256, shuffle=False):
            batch = make_batch(items, model.config.crop_size, torch.device("cpu"), None)
            out.append(torch.sigmoid(model(batch.images, batch.motions).float()).numpy())
    return np.concatenate(out).astype(np.float64)


def _group(
    a: NDArray[np.float64], mask: NDArray[np.bool_], p: NDArray[np.float64] | None
) -> dict[str, Any]:
    n = int(mask.sum())
    return {
        "attempts": n,
        "success": float(a[mask, 0].mean()) if n else None,
        "nothing_there_at_i0": float((a[mask, 3] > EMPTY).mean()) if n else None,
        **({"p_mean": float(p[mask].mean()) if n else None} if p is not None else {}),
    }


def closes(data: Path, checkpoint: str | Path | None = None) -> dict[str, Any]:
    """The figures of the module docstring for the dataset ``data``."""
    rows = []  # label, steps, distance at I_T, at I_0
    for r in read_records(data, columns=()):
        at_t = closing_distance(r.poses, r.extra, -1)
        at_0 = closing_distance(r.poses, r.extra, 0)
        rows.append((r.label, len(r.poses), at_t, at_0))
    known = [x for x in rows if x[2] is not None and x[3] is not None]
    if not known:
        raise SystemExit(f"{data}: no record carries the simulator's truth (extra.truth)")
    if len(known) < len(rows):
        raise SystemExit(f"{data}: {len(rows) - len(known)} records lack the simulator's truth")
    a = np.array(known, np.float64)
    p = None if checkpoint is None else final_probabilities(checkpoint, data)
    if p is not None and len(p) != len(a):
        raise SystemExit(f"{data}: {len(p)} last samples for {len(a)} records")
    distance, cap = a[:, 2], a[:, 1] == a[:, 1].max()
    doc: dict[str, Any] = {
        "data": str(data),
        "attempts": len(a),
        "success": float(a[:, 0].mean()),
        "groups": [
            {"distance_cm": [100 * lo, None if hi == float("inf") else 100 * hi]}
            | _group(a, (distance >= lo) & (distance < hi), p)
            for lo, hi in itertools.pairwise(EDGES)
        ],
        "step_cap": int(a[:, 1].max()),
        "at_the_step_cap": _group(a, cap, p),
        "before_it": _group(a, ~cap, p),
    }
    if checkpoint is not None:
        doc["checkpoint"] = str(checkpoint)
    return doc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--checkpoint", help="a run directory or checkpoint file: its p there")
    a = ap.parse_args()
    json.dump(closes(a.data, a.checkpoint), sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
