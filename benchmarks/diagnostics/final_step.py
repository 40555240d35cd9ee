"""Diagnostic: can the network tell success from the last image pair alone?

Trains the ``cpu`` preset on the last step of every attempt (t = T: the gripper on the
table, v_T = "close now", so only I_0 and I_T carry the answer), with the trainer's own
split (held-out robot and objects), and prints the validation AUC per epoch and one JSON
line at the end. ``--positive-repeat K`` lists every success K times in the training set
(oversampling).
``--from-end K`` takes the step K before the last instead (K = 1: the last move, t = T - 1,
where v_t says where on the table the gripper will close).

    .venv/bin/python benchmarks/diagnostics/final_step.py DATA --out RUN [--epochs 8]
        [--positive-repeat 1] [--from-end 0]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from torch.utils.data import Subset

from handeye.data.dataset import GraspSamples
from handeye.data.shards import read_index
from handeye.model.build import network_class
from handeye.pipelines.recipes import train_config
from handeye.train.trainer import fit, train_val_split


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--out", required=True)
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--positive-repeat", type=int, default=1)
    ap.add_argument("--from-end", type=int, default=0, help="0: t = T, 1: t = T - 1, ...")
    a = ap.parse_args()
    config = train_config("cpu", epochs=a.epochs)
    index = read_index(a.data)
    if min(index.column("steps").to_pylist()) <= a.from_end:
        raise SystemExit(f"{a.data}: --from-end {a.from_end} needs attempts of more steps")
    train_ids, val_ids, _ = train_val_split(index, config, None)
    pixels = network_class(config.model).locates  # the labels the trainer gives it
    train = GraspSamples(
        a.data, attempts=train_ids, cache=True, pixels=pixels, dense=config.dense_points
    )
    val = GraspSamples(a.data, attempts=val_ids, cache=True, pixels=pixels)
    last = np.flatnonzero(train.final_step()) - a.from_end  # samples of an attempt are in t order
    success = train.labels()[last] == 1
    picked = last[~success].tolist() + last[success].tolist() * a.positive_repeat
    result = fit(
        config,
        Subset(train, picked),
        Subset(val, (np.flatnonzero(val.final_step()) - a.from_end).tolist()),
        a.out,
        progress=False,
    )
    aucs = [round(h["val/auc"], 4) for h in result.history]
    summary = {
        "data": a.data,
        "train_samples": len(picked),
        "train_successes": int(success.sum()),
        "positive_repeat": a.positive_repeat,
        "from_end": a.from_end,
        "val_auc_per_epoch": aucs,
        "val_loss_per_epoch": [round(h["val/loss"], 4) for h in result.history],
        "val_base_loss": round(result.history[-1]["val/base_loss"], 4),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
