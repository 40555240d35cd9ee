"""Conversion speed and bytes per attempt on synthetic Google-format attempts.

The figures quoted in docs/google-dataset.md come from ``benchmarks/google_import.py``,
which runs :func:`bench` below::

    .venv/bin/python benchmarks/google_import.py --attempts 8 --sizes 512 256 0 --noise 6

Synthetic attempts: K = 11 steps (the dataset's maximum), 640x512 JPEGs (quality 95) of
a smooth scene with 12 flat-coloured discs and Gaussian pixel noise (``--noise``, grey
levels), 24-bit depth PNGs with 1 mm noise. Real images compress differently: treat the
bytes as an estimate.
"""

from __future__ import annotations

import io
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from test_google import (
    CAMERA_T_BASE,
    INTRINSICS,
    bytes_feature,
    depth_png,
    example_bytes,
    float_feature,
    vec_quat,
    write_tfrecord,
)

from handeye.data.google import import_google
from handeye.data.shards import read_records

K = 11


def _scene(rng: np.random.Generator, n: int, noise: float) -> bytes:
    y, x = np.mgrid[0:512, 0:640]
    base = np.stack(
        [
            120 + 60 * np.sin(x / 57.0 + n),
            110 + 50 * np.cos(y / 43.0),
            90 + 40 * np.sin((x + y) / 71.0),
        ],
        -1,
    )
    for _ in range(12):
        cx, cy, r = rng.uniform(100, 540), rng.uniform(80, 430), rng.uniform(15, 45)
        base[(x - cx) ** 2 + (y - cy) ** 2 < r * r] = rng.uniform(0, 255, 3)
    a = np.clip(base + rng.normal(0, noise, base.shape), 0, 255).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="JPEG", quality=95)
    return buf.getvalue()


def _depth(rng: np.random.Generator, n: int) -> bytes:
    x = np.arange(640)[None, :]
    d = 0.75 + 0.05 * np.sin(x / 80.0) + 0.0005 * n + rng.normal(0, 0.001, (512, 640))
    return depth_png((d * 256_000).astype(np.uint32))


def synthetic_attempt(i: int, noise: float = 6.0) -> bytes:
    """One serialized Example with every key the converter reads (K steps)."""
    rng = np.random.default_rng(i)
    f = {
        "num_grasp_steps": bytes_feature(str(K).encode()),
        "grasp_success": float_feature([float(i % 2)]),
        "gripper/status": float_feature([0.3]),
        "robot/name": bytes_feature(b"kuka_%d" % (i % 7)),
        "grasp/image/encoded": bytes_feature(_scene(rng, -1, noise)),
        "grasp/depth_image/encoded": bytes_feature(_depth(rng, -1)),
        "camera/intrinsics/matrix33": float_feature(np.array(INTRINSICS).T.ravel().tolist()),
        "camera/transforms/camera_T_base/matrix44": float_feature(
            np.array(CAMERA_T_BASE).ravel().tolist()
        ),
    }
    for n in range(K):
        pose = vec_quat((0.1 + 0.01 * n, 0.2, 0.3 - 0.02 * n), 0.1 * n)
        f[f"grasp/{n}/image/encoded"] = bytes_feature(_scene(rng, n, noise))
        f[f"grasp/{n}/depth_image/encoded"] = bytes_feature(_depth(rng, n))
        f[f"grasp/{n}/reached_pose/transforms/base_T_endeffector/vec_quat_7"] = float_feature(pose)
        f[f"grasp/{n}/commanded_pose/transforms/base_T_endeffector/vec_quat_7"] = float_feature(
            pose
        )
        f[f"grasp/{n}/params"] = float_feature([0.0, 0.0, 0.0, 0.0, 1.0])
    return example_bytes(f)


def bench(work: Path, attempts: int, sizes: list[int | None], noise: float) -> list[dict]:
    """Write ``attempts`` synthetic attempts (8 distinct, repeated) and convert them at
    each size; returns attempts/s and bytes per attempt for each."""
    work.mkdir(parents=True, exist_ok=True)
    src = work / "grasping_dataset_999.tfrecord-00000-of-00001"
    distinct = [synthetic_attempt(i, noise) for i in range(min(attempts, 8))]
    write_tfrecord(src, [distinct[i % len(distinct)] for i in range(attempts)])
    results = []
    for size in sizes:
        out = work / f"out_{size}"
        shutil.rmtree(out, ignore_errors=True)
        start = time.perf_counter()
        report = import_google([src], out, size=size, progress=False)
        seconds = time.perf_counter() - start
        stored = sum(p.stat().st_size for p in out.glob("*.parquet"))
        results.append(
            {
                "size": size,
                "converted": report.converted,
                "attempts_per_s": report.converted / seconds,
                "input_bytes_per_attempt": src.stat().st_size / attempts,
                "bytes_per_attempt": stored / attempts,
            }
        )
    return results


@pytest.mark.slow
def test_bench_converts_full_size_attempts(tmp_path: Path) -> None:
    (r,) = bench(tmp_path, 2, [64], noise=6.0)
    assert r["converted"] == 2 and r["bytes_per_attempt"] > 0
    recs = list(read_records(tmp_path / "out_64"))
    assert [rec.steps for rec in recs] == [K - 1, K - 1]
    assert all(im.shape == (64, 64, 3) for im in recs[0].images)
