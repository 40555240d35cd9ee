"""Diagnostic: how predictable an attempt's outcome is from the simulator's ground truth.

The ceiling a grasp network works under: gradient boosting on the offsets of the 3
objects nearest the closing pose, in the gripper's frame, in the last frame
(:func:`handeye.data.truth.closing_offsets`), 5-fold cross-validated AUC; and the AUC of
the nearest object's horizontal distance alone, and that distance to where the objects
lay in I_0 (what an image taken before the arm moved can show), and in each later frame
I_k (over the attempts that have one: when the arm pushes them). Needs records collected
with ground truth (every simulated collection keeps it). Prints one JSON document.

    .venv/bin/python benchmarks/diagnostics/ceiling.py DATA [--folds 5]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.model_selection import StratifiedKFold, cross_val_predict

from handeye.data.shards import read_records
from handeye.data.truth import closing_offsets, nearest_object_distances, true_poses
from handeye.train.metrics import roc_auc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", help="dataset directory")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    features, labels, before = [], [], []
    by_frame: dict[int, tuple[list[float], list[int]]] = {}
    skipped = 0
    for record in read_records(a.data, columns=[]):
        closing = true_poses(record.poses, record.extra)[-1]  # where it truly closed
        x = closing_offsets(closing, record.extra)
        if x is None:
            skipped += 1
            continue
        features.append(x)
        labels.append(record.label)
        at_i0 = nearest_object_distances(closing[None, :2], record.extra, frame=0)
        before.append(np.nan if at_i0 is None else at_i0[0])
        for k in range(len(record.extra["truth"]["objects_at_image"])):
            at = nearest_object_distances(closing[None, :2], record.extra, frame=k)
            if at is not None:
                by_frame.setdefault(k, ([], []))[0].append(float(at[0]))
                by_frame[k][1].append(record.label)
    if len(set(labels)) < 2 or min(np.bincount(labels)) < a.folds:
        print(
            f"{a.data}: too few attempts with ground truth of each outcome ({len(labels)} "
            f"with truth, {skipped} without)",
            file=sys.stderr,
        )
        return 2
    x, y = np.array(features), np.array(labels)
    folds = StratifiedKFold(a.folds, shuffle=True, random_state=a.seed)
    model = HistGradientBoostingClassifier(max_iter=200, learning_rate=0.05, random_state=a.seed)
    p = cross_val_predict(model, x, y, cv=folds, method="predict_proba")[:, 1]
    result = {
        "benchmark": "ceiling",
        "data": a.data,
        "attempts": len(y),
        "without_truth": skipped,
        "success_rate": float(y.mean()),
        "auc_boosting_3_nearest": roc_auc(p, y.astype(float)),
        "auc_nearest_distance": roc_auc(np.exp(-np.linalg.norm(x[:, :2], axis=1)), y.astype(float)),
        # the same distance with the objects where I_0 shows them, before the arm moved any
        "auc_nearest_distance_at_i0": roc_auc(np.exp(-np.array(before)), y.astype(float)),
        # ... where each frame I_k shows them (the attempts with a frame k)
        "auc_nearest_distance_at_frame": {
            str(k): round(roc_auc(np.exp(-np.array(d)), np.array(ys, float)), 4)
            for k, (d, ys) in sorted(by_frame.items())
            if 0 < sum(ys) < len(ys)
        },
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
