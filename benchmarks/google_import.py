"""Google grasping dataset import: conversion speed and bytes per attempt.

The figures quoted in docs/google-dataset.md come from here. Synthetic attempts: K = 11
steps (the dataset's maximum), 640x512 JPEGs (quality 95) of a smooth scene with 12
flat-coloured discs and Gaussian pixel noise (``--noise``, grey levels), 24-bit depth
PNGs with 1 mm noise, written as one TFRecord file (``--attempts`` attempts, 8 distinct
ones repeated) and converted at each ``--sizes`` (0 = native 640x512). Real images
compress differently: treat the bytes as an estimate. Prints one line per stored size and
a final JSON line.

    .venv/bin/python benchmarks/google_import.py --attempts 8 --sizes 512 256 0 --noise 6
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from handeye.data.google import example_bytes, import_google
from handeye.data.tfrecord import write_tfrecord

K = 11
#: the camera of tests/test_google.py's attempts (the converter reads, never checks them)
INTRINSICS = [[600.0, 0.0, 320.0], [0.0, 610.0, 256.0], [0.0, 0.0, 1.0]]
CAMERA_T_BASE = [
    [0.0, -1.0, 0.0, 0.1],
    [-1.0, 0.0, 0.0, 0.2],
    [0.0, 0.0, -1.0, 0.9],
    [0.0, 0.0, 0.0, 1.0],
]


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
    """24-bit depth (units of 1/256,000 m) as the dataset's RGB PNG."""
    x = np.arange(640)[None, :]
    d = 0.75 + 0.05 * np.sin(x / 80.0) + 0.0005 * n + rng.normal(0, 0.001, (512, 640))
    units = (d * 256_000).astype(np.uint32)
    rgb = np.stack([(units >> 16) & 255, (units >> 8) & 255, units & 255], -1).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return buf.getvalue()


def _vec_quat(xyz: tuple[float, float, float], yaw: float) -> list[float]:
    """A top-down gripper with yaw ``yaw``: quaternion (x, y, z, w) = (cos y/2, sin y/2, 0, 0)."""
    return [*xyz, float(np.cos(yaw / 2)), float(np.sin(yaw / 2)), 0.0, 0.0]


def synthetic_attempt(i: int, noise: float = 6.0) -> bytes:
    """One serialized Example with every key the converter reads (K steps)."""
    rng = np.random.default_rng(i)
    f: dict[str, bytes | list[float]] = {
        "num_grasp_steps": str(K).encode(),
        "grasp_success": [float(i % 2)],
        "gripper/status": [0.3],
        "robot/name": b"kuka_%d" % (i % 7),
        "grasp/image/encoded": _scene(rng, -1, noise),
        "grasp/depth_image/encoded": _depth(rng, -1),
        "camera/intrinsics/matrix33": np.array(INTRINSICS).T.ravel().tolist(),
        "camera/transforms/camera_T_base/matrix44": np.array(CAMERA_T_BASE).ravel().tolist(),
    }
    for n in range(K):
        pose = _vec_quat((0.1 + 0.01 * n, 0.2, 0.3 - 0.02 * n), 0.1 * n)
        f[f"grasp/{n}/image/encoded"] = _scene(rng, n, noise)
        f[f"grasp/{n}/depth_image/encoded"] = _depth(rng, n)
        f[f"grasp/{n}/reached_pose/transforms/base_T_endeffector/vec_quat_7"] = pose
        f[f"grasp/{n}/commanded_pose/transforms/base_T_endeffector/vec_quat_7"] = pose
        f[f"grasp/{n}/params"] = [0.0, 0.0, 0.0, 0.0, 1.0]
    return example_bytes(f)


def bench(work: Path, attempts: int, sizes: list[int | None], noise: float) -> list[dict[str, Any]]:
    """Write ``attempts`` synthetic attempts (8 distinct, repeated) and convert them at
    each size (into ``work/out_SIZE``); returns attempts/s and bytes per attempt for each."""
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--attempts", type=int, default=8)
    ap.add_argument("--sizes", type=int, nargs="+", default=[512], help="0 = native 640x512")
    ap.add_argument("--noise", type=float, default=6.0)
    ap.add_argument("--work", default="/tmp/handeye-google-bench")
    a = ap.parse_args()
    rows = bench(Path(a.work), a.attempts, [s or None for s in a.sizes], a.noise)
    for r in rows:
        print(
            f"size={r['size'] or 'native'}: {r['attempts_per_s']:.2f} attempts/s, "
            f"input {r['input_bytes_per_attempt'] / 1e6:.2f} MB/attempt, stored "
            f"{r['bytes_per_attempt'] / 1e6:.2f} MB/attempt -> "
            f"{r['bytes_per_attempt'] * 800_000 / 1e12:.2f} TB for 800,000 attempts"
        )
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
