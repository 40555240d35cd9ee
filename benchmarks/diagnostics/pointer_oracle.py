"""Diagnostic: is the pointer network limited by where it points or by what it sees there?

Scores a pointer network's moving steps (t < T) twice on the same samples: with the
success head reading I_0 at the pixel its forward model predicts (what the servo uses),
and at the true pixel of p_T from the recorded calibration (an oracle forward model).
If the oracle's AUC is much higher, a better forward model is the next step; if not, the
success head is. Also the AUC with the patch at a random other sample's true pixel (the
head's reading of the scene alone), and where the forward model errs: its error's
quantiles (pixels of the crop), both AUCs by error band and by the motion's length (in
thirds) and by whether the gripper at I_t lies inside the crop, the AUC with the true
pixel given only to the worst tenth of the errors, and the AUC with every error scaled by
0, 0.25, ..., 1 (the pixel moved that fraction of the way from the true one to the
predicted one: what a forward model that errs less would give with the same head), and
the AUC of the head's probability averaged over the predicted pixel and its 8
neighbours r = 2, 3, 4 pixels away (a test-time average over where the pointer may err).
The last steps (t = T, the close: v is "no move", so the pixel is the forward model's q,
the gripper's place in I_T) are scored apart the same way (``final_step``: their
``auc_final`` at the predicted and at the true pixel, and the pixel's error).
Prints one JSON document.

    .venv/bin/python benchmarks/diagnostics/pointer_oracle.py DATA --checkpoint RUN
"""

from __future__ import annotations

import argparse
import itertools
import json

import numpy as np
import torch
from torch.utils.data import DataLoader

from handeye.data.dataset import GraspSamples, pose_pixels
from handeye.data.shards import read_records
from handeye.data.truth import true_poses
from handeye.model.checkpoint import load_checkpoint, resolve_checkpoint
from handeye.model.objective import make_batch
from handeye.model.pointer import PointerGraspNet
from handeye.train.metrics import roc_auc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", help="dataset directory (calibrated simulated records)")
    ap.add_argument("--checkpoint", required=True, help="a pointer network's run or file")
    ap.add_argument("--seed", type=int, default=0, help="the random pixels' seed")
    a = ap.parse_args()
    model = load_checkpoint(resolve_checkpoint(a.checkpoint)).model
    if not isinstance(model, PointerGraspNet):
        ap.error(f"--checkpoint: {a.checkpoint} is not a pointer network")
    depth = model.config.image_channels == "rgbd"
    samples = GraspSamples(a.data, cache=True, pixels=True, depth=depth)
    moving = np.flatnonzero(~samples.final_step())
    crop = model.config.crop_size
    in_view = _gripper_in_crop(a.data, samples, crop)[moving]
    loader = DataLoader(torch.utils.data.Subset(samples, moving.tolist()), batch_size=256)
    rng = torch.Generator().manual_seed(a.seed)
    scales = (0.0, 0.25, 0.5, 0.75, 1.0)
    scores: dict[str, list[np.ndarray]] = {"predicted": [], "true": [], "other": []}
    scaled: dict[float, list[np.ndarray]] = {f: [] for f in scales}
    radii = (2, 3, 4)
    around: dict[int, list[np.ndarray]] = {r: [] for r in radii}
    grid = torch.tensor([[dx, dy] for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=torch.float32)
    labels, errors, lengths = [], [], []
    model.eval()
    with torch.inference_mode():
        for items in loader:
            batch = make_batch(items, crop, torch.device("cpu"), None)
            features = model.trunk(batch.images)
            v = batch.motions[:, None]
            known = batch.pixels.isfinite().all(1)
            truth = torch.where(known[:, None], batch.pixels, model.locate(features, v)[:, 0])
            other = truth[torch.randperm(len(truth), generator=rng)]
            predicted = model.locate(features, v)
            errors.append(((predicted[:, 0] - batch.pixels) * crop / 2).norm(dim=1).numpy())
            lengths.append(batch.motions[:, :3].norm(dim=1).numpy())
            for name, pixels in (
                ("predicted", predicted),
                ("true", truth[:, None]),
                ("other", other[:, None]),
            ):
                scores[name].append(torch.sigmoid(model.score(features, v, pixels)[:, 0]).numpy())
            for f in scales:
                pixels = truth[:, None] + f * (predicted - truth[:, None])
                scaled[f].append(torch.sigmoid(model.score(features, v, pixels)[:, 0]).numpy())
            for r in radii:
                pixels = predicted + grid * (2 * r / crop)  # (B, 9, 2): r pixels apart
                logits = model.score(features, v.expand(-1, len(grid), -1), pixels)
                around[r].append(torch.sigmoid(logits).mean(1).numpy())
            labels.append(batch.labels.numpy())
    y = np.concatenate(labels)
    p = {k: np.concatenate(v) for k, v in scores.items()}
    error, length = np.concatenate(errors), np.concatenate(lengths)
    known = np.isfinite(error)
    if not known.any():
        ap.error(f"{a.data}: no moving step with the calibration that gives its true pixel")

    def aucs(mask: np.ndarray) -> dict[str, float]:
        m = mask & known
        return {
            "share": round(float(m.mean()), 4),
            "pixel_error": round(float(error[m].mean()), 2),
            "auc_predicted_pixel": round(roc_auc(p["predicted"][m], y[m]), 4),
            "auc_true_pixel": round(roc_auc(p["true"][m], y[m]), 4),
        }

    bands = (0.0, 1.5, 3.0, 6.0, np.inf)
    thirds = np.quantile(length[known], [0, 1 / 3, 2 / 3, 1])
    worst = known & (error > np.quantile(error[known], 0.9))
    result = {
        "checkpoint": str(resolve_checkpoint(a.checkpoint)),
        "data": a.data,
        "moving_samples": len(y),
        **{f"auc_moving_{k}_pixel": roc_auc(v, y) for k, v in p.items()},
        "pixel_error_quantiles": {
            f"{q:g}": round(float(np.quantile(error[known], q)), 2) for q in (0.5, 0.9, 0.99)
        },
        "by_pixel_error": {
            f"{lo:g}-{hi:g} px": aucs((error >= lo) & (error < hi))
            for lo, hi in itertools.pairwise(bands)
        },
        "by_motion_length": {
            f"{lo:.2f}-{hi:.2f} m": aucs((length >= lo) & (length <= hi))
            for lo, hi in itertools.pairwise(thirds)
        },
        "by_gripper_at_i_t": {"inside the crop": aucs(in_view), "outside": aucs(~in_view)},
        "auc_moving_true_pixel_for_the_worst_tenth": roc_auc(
            np.where(worst, p["true"], p["predicted"]), y
        ),
        "auc_moving_error_scaled_by": {
            f"{f:g}": round(roc_auc(np.concatenate(scaled[f]), y), 4) for f in scales
        },
        "auc_moving_averaged_over_9_pixels_r_apart": {
            f"{r} px": round(roc_auc(np.concatenate(around[r]), y), 4) for r in radii
        },
    }
    result["final_step"] = final_step(model, samples)
    print(json.dumps(result, indent=2))
    return 0


def final_step(model: PointerGraspNet, samples: GraspSamples) -> dict[str, float | int]:
    """The last steps' AUC with the patch at the forward model's pixel (``auc_final``) and
    at the true one, and the pixel's error (crop pixels), where the calibration gives it."""
    crop = model.config.crop_size
    final = np.flatnonzero(samples.final_step()).tolist()
    predicted, true, labels, errors = [], [], [], []
    with torch.inference_mode():
        for items in DataLoader(torch.utils.data.Subset(samples, final), batch_size=256):
            batch = make_batch(items, crop, torch.device("cpu"), None)
            features = model.trunk(batch.images)
            v = batch.motions[:, None]
            pixels = model.locate(features, v)
            known = batch.pixels.isfinite().all(1)
            truth = torch.where(known[:, None], batch.pixels, pixels[:, 0])
            errors.append(((pixels[:, 0] - batch.pixels) * crop / 2).norm(dim=1).numpy())
            for out, at in ((predicted, pixels), (true, truth[:, None])):
                out.append(torch.sigmoid(model.score(features, v, at)[:, 0]).numpy())
            labels.append(batch.labels.numpy())
    y, error = np.concatenate(labels), np.concatenate(errors)
    return {
        "samples": len(y),
        "auc_final_predicted_pixel": round(roc_auc(np.concatenate(predicted), y), 4),
        "auc_final_true_pixel": round(roc_auc(np.concatenate(true), y), 4),
        "pixel_error_median": round(float(np.nanmedian(error)), 2),
        "pixel_error_mean": round(float(np.nanmean(error)), 2),
    }


def _gripper_in_crop(data: str, samples: GraspSamples, crop: int) -> np.ndarray:
    """Per sample, whether the gripper's pose at I_t projects inside the centre crop
    (from the recorded calibration; False where unknown)."""
    inside: dict[str, np.ndarray] = {}
    for record in read_records(data, columns=["images"]):
        h, w = record.images[0].shape[:2]
        uv = pose_pixels(true_poses(record.poses, record.extra), record.extra) * np.array([w, h])
        lo = np.array([w - crop, h - crop]) / 2
        inside[record.episode_id] = (uv >= lo).all(1) & (uv <= lo + crop).all(1)
    ids = samples.index.column("episode_id").to_pylist()
    steps = samples.index.column("steps").to_pylist()
    return np.concatenate([inside[e][:s] for e, s in zip(ids, steps, strict=True)])


if __name__ == "__main__":
    raise SystemExit(main())
