"""Diagnostic: what a small head can learn of a grasp's outcome from one image's patch at
the grasp, and how well that ranks other grasps (e.g. the servo's own closes).

Per attempt of datasets that carry the simulator's truth and the camera's calibration (any
``handeye collect`` or ``scripts/collect_counterfactual.py`` output): the ``--patch`` pixel
patch of one image (``--image 0``: I_0, the bin without the arm; ``-1``: the last image,
taken at the closing pose, the fingers around what they close on) centred at the gripper's
true closing pose projected with the calibration (a probe-time aid: no network of the
project is given the truth), with the closing yaw (cos 2y, sin 2y). Channels (``--channels``):
``rgb``; ``rgbd``, the depth image turned into height above the table (decimetres, clipped
to 0-2) as a fourth; ``d``, the height alone. The head: 3 conv layers of 32 channels and an
MLP (the shape of ``../shared/probes/probe_cf_head.py``), trained on ``--train`` with Adam;
the epoch is chosen by the AUC on a held-out tenth of the training attempts, and each
``--test`` set's AUC is reported there (and at every epoch). Labels: the simulator's truth
where recorded (``lifted_truth``), else the detector's. Prints one JSON document.

    .venv/bin/python benchmarks/diagnostics/patch_probe.py --train CF [MORE ...]
        --test NAME=DATA [NAME=DATA ...] [--image 0|-1] [--channels rgb rgbd d]
        [--epochs 8] [--patch 24] [--jitter 0] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from planner_features import robot_frame
from torch import Tensor, nn

from handeye.data.shards import read_records
from handeye.errors import HandeyeError
from handeye.geometry import project, unproject
from handeye.train.metrics import roc_auc

CHANNELS = {"rgb": [0, 1, 2], "rgbd": [0, 1, 2, 3], "d": [3]}
#: height above the table (metres) is clipped to this, then given in decimetres
MAX_HEIGHT = 0.2


@dataclass
class Grasps:
    """Patches ``x`` (N, 4, P, P), closing yaws ``yaw`` (N,) and labels (N,)."""

    x: Tensor
    yaw: Tensor
    labels: Tensor

    @classmethod
    def joined(cls, parts: list[Grasps]) -> Grasps:
        return cls(*(torch.cat([getattr(p, k) for p in parts]) for k in ("x", "yaw", "labels")))


def load(data: Path, image: int, size: int, jitter: float, seed: int) -> Grasps:
    """A dataset's grasps: each attempt's ``image`` patch at its true closing pixel, moved
    by N(0, ``jitter``) pixels."""
    images, pixels, yaws, labels = [], [], [], []
    tables: dict[int, float] = {}
    for r in read_records(data, columns=["images", "depths"]):
        e, truth = r.extra, r.extra.get("truth", {})
        if "gripper_at_image" not in truth or "camera_T_base" not in e:
            raise HandeyeError(
                f"{data}: episode {r.episode_id} has no simulator truth "
                "(extra.truth.gripper_at_image) or no calibration (extra.camera_T_base)"
            )
        if r.robot_id not in tables:
            tables[r.robot_id] = robot_frame(r.robot_id)[1]
        view, k = np.array(e["camera_T_base"]), np.array(e["intrinsics"])
        close = np.asarray(truth["gripper_at_image"][-1], dtype=np.float64)
        pixels.append(project(close[None, :3], view, k)[0][0])
        yaws.append(close[3])
        depth = r.depths[image]
        height = unproject(depth, view, k)[:, 2].reshape(depth.shape) - tables[r.robot_id]
        height = np.clip(np.nan_to_num(height), 0.0, MAX_HEIGHT) * 10.0
        rgb = r.images[image].astype(np.float32) / 255.0 - 0.5
        images.append(np.concatenate([rgb, height[..., None].astype(np.float32)], -1))
        truth_label = r.lifted_truth
        labels.append(float(r.label if truth_label is None else truth_label))
    if not labels:
        raise HandeyeError(f"{data}: no attempts")
    px = np.array(pixels) + np.random.default_rng(seed).normal(0.0, jitter, (len(pixels), 2))
    return Grasps(
        patches(np.array(images), px, size),
        torch.as_tensor(np.array(yaws), dtype=torch.float32),
        torch.as_tensor(np.array(labels, dtype=np.float32)),
    )


def patches(images: NDArray[np.float32], pixels: NDArray[np.float64], size: int) -> Tensor:
    """images (N, H, W, C), pixels (N, 2) (u right, v down) -> (N, C, size, size)."""
    x = torch.as_tensor(images).permute(0, 3, 1, 2)
    _, _, h, w = x.shape
    lin = torch.arange(size, dtype=torch.float32) - (size - 1) / 2
    gy, gx = torch.meshgrid(lin, lin, indexing="ij")
    p = torch.as_tensor(pixels, dtype=torch.float32)
    u = (p[:, 0, None, None] + gx) / w * 2 - 1
    v = (p[:, 1, None, None] + gy) / h * 2 - 1
    grid = torch.stack([u, v], -1)
    return F.grid_sample(x, grid, align_corners=False, padding_mode="border")


class Head(nn.Module):
    """3 conv layers and an MLP on a patch and the closing yaw -> a logit."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(channels, 32, 3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(32, 32, 3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(32, 32, 3, padding=1),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d(3),
        )
        self.mlp = nn.Sequential(nn.Linear(32 * 9 + 2, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, x: Tensor, yaw: Tensor) -> Tensor:
        f = self.conv(x).flatten(1)
        out: Tensor = self.mlp(
            torch.cat([f, torch.cos(2 * yaw)[:, None], torch.sin(2 * yaw)[:, None]], 1)
        )
        return out[:, 0]


def auc(head: Head, g: Grasps, idx: list[int], rows: Tensor | None = None) -> float | None:
    x, yaw, y = g.x, g.yaw, g.labels
    if rows is not None:
        x, yaw, y = x[rows], yaw[rows], y[rows]
    if not 0 < float(y.sum()) < len(y):
        return None
    with torch.no_grad():
        p = torch.sigmoid(head(x[:, idx], yaw)).numpy()
    return round(roc_auc(p, y.numpy().astype(int)), 4)


def probe(
    train: Grasps, tests: dict[str, Grasps], channels: str, epochs: int, seed: int
) -> dict[str, Any]:
    """Train one head on ``channels``; the test AUCs at the epoch the held-out tenth of
    the training attempts picks, and at every epoch."""
    torch.manual_seed(seed)
    idx = CHANNELS[channels]
    order = torch.randperm(len(train.labels), generator=torch.Generator().manual_seed(seed))
    held, fit = order[: max(1, len(order) // 10)], order[max(1, len(order) // 10) :]
    head = Head(len(idx))
    opt = torch.optim.Adam(head.parameters(), 1e-3)
    history: list[dict[str, Any]] = []
    for _ in range(epochs):
        head.train()
        perm = fit[torch.randperm(len(fit))]
        for b in range(0, len(perm), 64):
            i = perm[b : b + 64]
            logits = head(train.x[i][:, idx], train.yaw[i])
            loss = F.binary_cross_entropy_with_logits(logits, train.labels[i])
            opt.zero_grad()
            loss.backward()
            opt.step()
        head.eval()
        val = auc(head, train, idx, held)
        history.append({"val": val, **{n: auc(head, g, idx) for n, g in tests.items()}})
    best = max(range(epochs), key=lambda e: history[e]["val"] or 0.0)
    return {"epoch": best + 1, "at_epoch": history[best], "epochs": history}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", type=Path, nargs="+", required=True)
    ap.add_argument("--test", nargs="+", required=True, metavar="NAME=DATA")
    ap.add_argument("--image", type=int, choices=[0, -1], default=0, help="I_0, or the last")
    ap.add_argument("--channels", nargs="+", choices=list(CHANNELS), default=["rgb", "rgbd"])
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--patch", type=int, default=24, help="patch side (pixels)")
    ap.add_argument("--jitter", type=float, default=0.0, help="test pixels off by N(0, this) px")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    if a.epochs < 1 or a.patch < 4:
        ap.error("--epochs: expected >= 1; --patch: expected >= 4")
    if any("=" not in t for t in a.test):
        ap.error("--test: expected NAME=DATA")
    torch.set_num_threads(1)
    try:
        train = Grasps.joined([load(d, a.image, a.patch, 0.0, a.seed) for d in a.train])
        tests = {
            name: load(Path(path), a.image, a.patch, a.jitter, a.seed + 1)
            for name, path in (t.split("=", 1) for t in a.test)
        }
    except (HandeyeError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    doc: dict[str, Any] = {
        "image": a.image,
        "train_attempts": len(train.labels),
        "train_success": round(float(train.labels.mean()), 4),
        "tests": {n: [len(g.labels), round(float(g.labels.mean()), 4)] for n, g in tests.items()},
    }
    for ch in a.channels:
        doc[ch] = probe(train, tests, ch, a.epochs, a.seed)
        print(f"{ch}: test AUC {doc[ch]['at_epoch']}", file=sys.stderr, flush=True)
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
