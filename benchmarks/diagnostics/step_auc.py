"""Diagnostic: a trained run's validation AUC per step, counted from the end.

k = 0 is the last step (t = T, "close now": the image alone carries the answer); k = 1
the last move (t = T - 1); and so on. A network that reads where v_t leads scores well at
every k; one that only recognises a good closing image scores at k = 0 alone. Also the
AUC by the length of the remaining move |p_T - p_t| (horizontal), in quartiles, and the
same AUCs with v_t shuffled among the samples of each k: what the network gets from the
images alone (if shuffling costs nothing, it does not read v_t).

    .venv/bin/python benchmarks/diagnostics/step_auc.py RUN [--checkpoint best|last]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from handeye.data.dataset import GraspSamples
from handeye.model.checkpoint import load_checkpoint
from handeye.train.score import ShuffledMotions
from handeye.train.trainer import validation_metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--checkpoint", default="best", choices=["best", "last"])
    a = ap.parse_args()
    data = json.loads((a.run / "config.json").read_text())["data"]
    val_ids = json.loads((a.run / "splits.json").read_text())["val"]
    model = load_checkpoint(a.run / f"{a.checkpoint}.pt").model
    val = GraspSamples(data, attempts=val_ids, cache=True)
    steps = val.index.column("steps").to_numpy()
    from_end = np.concatenate([np.arange(s - 1, -1, -1) for s in steps])
    xy = np.linalg.norm(np.stack([val[i][2][:2].numpy() for i in range(len(val))]), axis=1)
    moving = from_end > 0
    edges = np.quantile(xy[moving], [0.25, 0.5, 0.75])
    quartile = np.digitize(xy, edges)
    groups = {f"k{k}": from_end == k for k in range(int(steps.max()))}
    groups |= {f"move_q{q}": moving & (quartile == q) for q in range(4)}
    m = validation_metrics(model, val, 256, torch.device("cpu"), groups=groups)
    rng, source = np.random.default_rng(0), np.arange(len(val))
    for k in range(int(steps.max())):
        where = np.flatnonzero(from_end == k)
        source[where] = rng.permutation(where)
    shuffled = validation_metrics(
        model, ShuffledMotions(val, source), 256, torch.device("cpu"), groups=groups
    )
    print(
        json.dumps(
            {
                "run": str(a.run),
                "checkpoint": a.checkpoint,
                "val_samples": len(val),
                "auc": round(m["auc"], 4),
                "auc_per_k_from_end": {g: round(m[f"{g}/auc"], 4) for g in groups if g[0] == "k"},
                "auc_per_k_v_shuffled": {
                    g: round(shuffled[f"{g}/auc"], 4) for g in groups if g[0] == "k"
                },
                "move_xy_quartile_edges_m": [round(float(e), 3) for e in edges],
                "auc_per_move_quartile": {
                    g: round(m[f"{g}/auc"], 4) for g in groups if g.startswith("move")
                },
            }
        )
    )


if __name__ == "__main__":
    main()
