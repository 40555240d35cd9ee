"""The cpu preset's resolution: training speed against validation quality on one dataset
at several image sizes; prints one JSON line at the end.

DATA is collected at the largest image size; ``handeye.data.resize`` writes the smaller
copies into OUT (area-averaged, as a camera of that resolution would see it, less the
renderer's own aliasing). For each ``image:crop`` pair the cpu preset is trained with
only ``model.image_size`` and ``model.crop_size`` changed: the same attempts, split,
seed, epochs and optimizer. Reported per size: forward+backward images/s on random
tensors (as ``benchmarks/train.py``), the run's wall time, and per epoch the validation
loss, AUC, and AUC on held-out robots and novel objects, beside the base rate's loss.
Each finished size is appended to OUT/results.jsonl; a rerun skips it.

    .venv/bin/python benchmarks/diagnostics/resolution.py DATA --out DIR \\
        [--sizes 108:96,72:64,54:48] [--epochs 4]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import torch

from handeye.data.dataset import image_size
from handeye.data.resize import resize_dataset
from handeye.pipelines.recipes import train_config
from handeye.train import train

# the raw rate exactly as benchmarks/train.py measures it
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from train import raw_rate

KEYS = (
    "val/loss",
    "val/base_loss",
    "val/auc",
    "val/held_out_robots/auc",
    "val/novel_objects/auc",
    "val/accuracy",
)


def _sizes(text: str) -> list[tuple[int, int]]:
    try:
        pairs = [tuple(int(x) for x in s.split(":")) for s in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected IMAGE:CROP,..., got {text!r}") from None
    if any(len(p) != 2 for p in pairs):
        raise argparse.ArgumentTypeError(f"expected IMAGE:CROP,..., got {text!r}")
    return [(p[0], p[1]) for p in pairs]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path, help="dataset at the largest image size")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--sizes", type=_sizes, default=_sizes("108:96,72:64,54:48"))
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--batch", type=int, default=32)
    a = ap.parse_args()

    native = image_size(a.data)[0]
    a.out.mkdir(parents=True, exist_ok=True)
    log = a.out / "results.jsonl"
    done = {}
    if log.is_file():
        for line in log.read_text().splitlines():
            row = json.loads(line)
            done[(row["image_size"], row["crop_size"])] = row
    for image, crop in a.sizes:
        if (image, crop) in done:
            continue
        data = a.data
        if image != native:
            data = a.out / f"data{image}"
            resize_dataset(a.data, data, image, progress=True)
        overrides = {"model.image_size": image, "model.crop_size": crop, "epochs": a.epochs}
        config = train_config("cpu", **overrides)
        t = time.perf_counter()
        result = train(config, data, a.out / f"train{image}-{crop}")
        seconds = time.perf_counter() - t
        row = {
            "image_size": image,
            "crop_size": crop,
            "map_sizes": config.model.map_sizes(),
            "raw_train_images_per_s": raw_rate(config.model, a.batch, 8),
            "run_seconds": seconds,
            "epochs": [{k: h.get(k) for k in ("epoch", *KEYS)} for h in result.history],
        }
        with open(log, "a") as f:
            f.write(json.dumps(row) + "\n")
        done[(image, crop)] = row
    rows = [done[s] for s in a.sizes]
    for r in rows:
        best = min(r["epochs"], key=lambda e: e["val/loss"])
        print(
            f"{r['image_size']}/{r['crop_size']} px: {r['raw_train_images_per_s']:.0f} img/s "
            f"raw, run {r['run_seconds'] / 60:.1f} min; best epoch {best['epoch']:.0f}: "
            f"val loss {best['val/loss']:.4f} (base {best['val/base_loss']:.4f}), "
            f"AUC {best['val/auc']:.3f}"
        )
    print(
        json.dumps(
            {
                "benchmark": "resolution",
                "data": str(a.data),
                "machine": f"{platform.machine()} {os.cpu_count()} CPUs, torch {torch.__version__}",
                "threads": torch.get_num_threads(),
                "sizes": rows,
            }
        )
    )


if __name__ == "__main__":
    main()
