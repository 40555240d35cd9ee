"""Diagnostic: where a dataset's attempts closed, how often that succeeded, and what a
network said there.

Reads a dataset whose records carry the simulator's truth (any ``handeye collect``, e.g.
a servo's own attempts). Per attempt it takes the horizontal distance from where the
gripper truly closed to the nearest object's centre, with the objects as the last image
I_T shows them and as they lay in I_0. Prints one JSON document: for each group of the
distance at I_T (``groups``: under 1.5 cm, 1.5-3, 3-5, over 5 cm) the attempts, their
success rate, the share whose nearest object at I_0 lay over 5 cm away too (nothing was
ever there), and with ``--checkpoint`` the network's mean success probability on the
attempt's last sample (the one ``handeye score`` calls ``auc_final``) and, for a pointer
network, the median distance in crop pixels from its forward model's pixel of the close
to the true one; the same for the attempts that used every time step the data allows
(``at_the_step_cap``: a servo that never chose to close, closed by the rollout) and the
others. With ``--checkpoint`` also ``auc_final`` and, for a pointer network,
``auc_final_true_pixel``: the AUC of its head read at the true pixel of the close
instead of its forward model's (whether pointing or reading limits the ranking).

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
from handeye.train.metrics import roc_auc

#: group edges of the closing distance at I_T (metres)
EDGES = (0.0, 0.015, 0.03, 0.05, float("inf"))
#: nothing lay within this of the closing point (metres)
EMPTY = 0.05


def final_scores(checkpoint: str | Path, data: Path) -> dict[str, NDArray[np.float64]]:
    """On each attempt's last sample, in record order: ``p``, the network's success
    probability; for a pointer network also ``pixel_error`` (crop pixels, NaN where the
    data has no calibration) and ``p_true_pixel``, its head read at the true pixel."""
    model = load_checkpoint(resolve_checkpoint(checkpoint)).model.eval()
    samples = GraspSamples(data, cache=True, pixels=model.locates)
    last = Subset(samples, np.flatnonzero(samples.final_step()).tolist())
    out: dict[str, list[NDArray[np.float64]]] = {"p": [], "pixel_error": [], "p_true_pixel": []}
    with torch.inference_mode():
        for items in DataLoader(last, batch_size=256, shuffle=False):
            batch = make_batch(items, model.config.crop_size, torch.device("cpu"), None)
            out["p"].append(torch.sigmoid(model(batch.images, batch.motions).float()).numpy())
            if model.locates:
                out["pixel_error"].append(
                    model.estimate_errors(batch)["pixel_error"].float().numpy()
                )
                told = model(batch.images, batch.motions, batch.pixels)
                out["p_true_pixel"].append(torch.sigmoid(told.logits.float()).numpy())
    return {k: np.concatenate(v).astype(np.float64) for k, v in out.items() if v}


def _group(
    a: NDArray[np.float64], mask: NDArray[np.bool_], scores: dict[str, NDArray[np.float64]]
) -> dict[str, Any]:
    n = int(mask.sum())
    out: dict[str, Any] = {
        "attempts": n,
        "success": float(a[mask, 0].mean()) if n else None,
        "nothing_there_at_i0": float((a[mask, 3] > EMPTY).mean()) if n else None,
    }
    if "p" in scores:
        out["p_mean"] = float(scores["p"][mask].mean()) if n else None
    if "pixel_error" in scores:
        out["pixel_error_median"] = float(np.nanmedian(scores["pixel_error"][mask])) if n else None
    return out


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
    scores = {} if checkpoint is None else final_scores(checkpoint, data)
    if scores and len(scores["p"]) != len(a):
        raise SystemExit(f"{data}: {len(scores['p'])} last samples for {len(a)} records")
    distance, cap = a[:, 2], a[:, 1] == a[:, 1].max()
    doc: dict[str, Any] = {
        "data": str(data),
        "attempts": len(a),
        "success": float(a[:, 0].mean()),
        "groups": [
            {"distance_cm": [100 * lo, None if hi == float("inf") else 100 * hi]}
            | _group(a, (distance >= lo) & (distance < hi), scores)
            for lo, hi in itertools.pairwise(EDGES)
        ],
        "step_cap": int(a[:, 1].max()),
        "at_the_step_cap": _group(a, cap, scores),
        "before_it": _group(a, ~cap, scores),
    }
    if checkpoint is not None:
        doc["checkpoint"] = str(checkpoint)
        for key, name in (("p", "auc_final"), ("p_true_pixel", "auc_final_true_pixel")):
            if key in scores and 0 < a[:, 0].sum() < len(a):
                doc[name] = roc_auc(scores[key], a[:, 0])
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
