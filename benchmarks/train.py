"""Training and scoring speed of g(I_t, v_t); prints one JSON line at the end.

- ``pipeline_images_per_s``: training steps of the ``cpu`` preset through the real input
  pipeline (synthetic attempts written as shards at the preset's image size, read by
  ``GraspSamples`` through a ``DataLoader``, random crops, normalisation, Adam step),
  with the decoded cache the trainer uses for datasets under ``cache_mb``, against
  ``raw_images_per_s``: the same steps on random tensors already in memory.
  ``streamed_images_per_s``: the same without the cache (datasets over ``cache_mb``).
Each training case runs ``--rounds`` times interleaved; the best round is reported.

- ``crop_sizes``: raw images/s at other crop sizes (the measurement behind the preset).
- ``score_ms_64``: ``GraspPredictor.score`` latency for one image pair, 64 candidates.
- ``paper``: GFLOPs per image of the paper preset (forward, and forward+backward; from
  ``torch.utils.flop_counter.FlopCounterMode``) and its measured CPU throughput.

    .venv/bin/python benchmarks/train.py [--steps 12] [--batch 32] [--workers 0]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from torch.utils.flop_counter import FlopCounterMode

from handeye.data.dataset import GraspSamples
from handeye.data.shards import ShardWriter
from handeye.data.synthetic import make_records
from handeye.model import (
    Batch,
    GraspNet,
    GraspPredictor,
    ModelConfig,
    Objective,
    build_model,
    make_batch,
    save_checkpoint,
)
from handeye.pipelines.recipes import train_config
from handeye.train.trainer import ResumableSampler, train_step


def raw_rate(config: ModelConfig, batch: int, steps: int) -> float:
    """Images/s of forward+backward+Adam on random inputs (no data pipeline)."""
    torch.manual_seed(0)
    model = build_model(config).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    c = config.crop_size
    b = Batch(
        torch.randn(batch, 6, c, c),
        torch.randn(batch, 5),
        torch.randint(0, 2, (batch,)).float(),
        torch.rand(batch, 2) * 2 - 1,  # p_T's pixel, for a network that locates it
        torch.zeros(batch, 0, 2),
        torch.zeros(batch, 0),
    )
    train_step(model.loss, opt, b, Objective())  # warm-up
    t = time.perf_counter()
    for _ in range(steps):
        train_step(model.loss, opt, b, Objective())
    return batch * steps / (time.perf_counter() - t)


def _pipeline_rate(
    config: ModelConfig, data: Path, batch: int, steps: int, workers: int, cache: bool
) -> float:
    """Images/s of the trainer's step fed by GraspSamples + DataLoader + random crops."""
    torch.manual_seed(0)
    model = build_model(config).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    samples = GraspSamples(data, cache=cache, pixels=model.locates)
    sampler = ResumableSampler(len(samples), seed=0)
    loader = DataLoader(samples, batch_size=batch, sampler=sampler, num_workers=workers)
    rng = torch.Generator().manual_seed(0)
    dev = torch.device("cpu")
    done, t = -1, 0.0
    while done < steps:
        for b in loader:
            if done == 0:
                t = time.perf_counter()  # after one warm-up step (and worker start-up)
            train_step(model.loss, opt, make_batch(b, config.crop_size, dev, rng), Objective())
            done += 1
            if done == steps:
                break
    return batch * steps / (time.perf_counter() - t)


def _score_ms(config: ModelConfig, tmp: Path, candidates: int = 64, reps: int = 20) -> float:
    path = save_checkpoint(tmp / "bench" / "score.pt", build_model(config).eval())
    pred = GraspPredictor.from_checkpoint(path)
    rng = np.random.default_rng(0)
    s = config.image_size
    i0, it = (rng.integers(0, 256, (s, s, 3), dtype=np.uint8) for _ in range(2))
    motions = rng.normal(size=(candidates, 5)).astype(np.float32)
    pred.score(i0, it, motions)
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        pred.score(i0, it, motions)
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def _paper(iters: int, batch: int) -> dict[str, float]:
    config = train_config("paper").model
    model = GraspNet(config).train()
    c = config.crop_size
    x, v = torch.randn(1, 6, c, c), torch.randn(1, 5)
    with FlopCounterMode(display=False) as fc:
        model(x, v)
    forward = fc.get_total_flops()
    with FlopCounterMode(display=False) as fc:
        model(x, v).sum().backward()
    both = fc.get_total_flops()
    rate = raw_rate(config, batch, iters)
    model.eval()
    xb, vb = torch.randn(batch, 6, c, c), torch.randn(batch, 5)
    with torch.inference_mode():
        model(xb, vb)
        t = time.perf_counter()
        for _ in range(iters):
            model(xb, vb)
        infer = batch * iters / (time.perf_counter() - t)
    return {
        "gflops_forward_per_image": forward / 1e9,
        "gflops_train_per_image": both / 1e9,
        "train_images_per_s": rate,
        "inference_images_per_s": infer,
        "params": float(sum(p.numel() for p in model.parameters())),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=12, help="timed training steps per case")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--workers", type=int, default=0, help="DataLoader workers (pipeline)")
    ap.add_argument("--records", type=int, default=96, help="synthetic attempts (3 steps each)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved repetitions")
    ap.add_argument("--paper-iters", type=int, default=2)
    ap.add_argument("--paper-batch", type=int, default=2)
    a = ap.parse_args()

    config = train_config("cpu").model
    out: dict[str, object] = {
        "benchmark": "train",
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": f"{platform.machine()} {os.cpu_count()} CPUs, torch {torch.__version__}",
        "threads": torch.get_num_threads(),
        "load_avg_1m": os.getloadavg()[0],
        "preset": "cpu",
        "image_size": config.image_size,
        "crop_size": config.crop_size,
        "batch": a.batch,
    }
    with tempfile.TemporaryDirectory() as tmp_:
        tmp = Path(tmp_)
        with ShardWriter(tmp / "data", {"benchmark": True}, records_per_shard=32) as w:
            for r in make_records(a.records, steps=3, size=config.image_size, robots=4):
                w.write(r)
        # interleaved rounds, best of each: other load on a shared machine only slows
        # a case down, so the maximum is the least disturbed measurement
        rates: dict[str, list[float]] = {"raw": [], "streamed": [], "cached": []}
        for _ in range(a.rounds):
            rates["raw"].append(raw_rate(config, a.batch, a.steps))
            for name, cache in (("streamed", False), ("cached", True)):
                rates[name].append(
                    _pipeline_rate(config, tmp / "data", a.batch, a.steps, a.workers, cache)
                )
        raw, streamed, cached = (max(rates[k]) for k in ("raw", "streamed", "cached"))
        out |= {
            "raw_images_per_s": raw,
            "pipeline_images_per_s": cached,  # the trainer caches data under cache_mb
            "pipeline_fraction_of_raw": cached / raw,
            "streamed_images_per_s": streamed,  # datasets over cache_mb
            "streamed_fraction_of_raw": streamed / raw,
            "workers": a.workers,
            "rounds": a.rounds,
        }
        print(
            f"cpu preset: raw {raw:.1f} img/s, pipeline {cached:.1f} ({cached / raw:.0%}), "
            f"streamed {streamed:.1f} ({streamed / raw:.0%})"
        )
        sizes = {}
        for crop in (72, 96):
            c = ModelConfig(image_size=crop + 8, crop_size=crop, pool_strides=(2, 2, 2))
            sizes[str(crop)] = raw_rate(c, a.batch, max(4, a.steps // 2))
        sizes[str(config.crop_size)] = raw
        out["crop_sizes_raw_images_per_s"] = sizes
        out["score_ms_64_candidates"] = _score_ms(config, tmp)
        print(f"score 64 candidates: {out['score_ms_64_candidates']:.1f} ms")
    out["paper"] = _paper(a.paper_iters, a.paper_batch)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
