"""Small fake grasp attempts with a learnable signal, for tests across the project.

The scene is a top-down view of a square workspace (``WORKSPACE_HALF`` metres each side
of the robot's origin in x and y): a dark, noisy bin with one bright yellow blob (the
object). Frames I_t (t >= 1) also show the gripper as a blue square at p_t. An attempt
succeeds (label 1) when its final pose p_T lies within ``BLOB_RADIUS`` of the blob's
centre, so g(I_t, I_0, v_t) is learnable: the blob and the gripper are visible and
v_t = p_T - p_t says where the gripper will close. About half the attempts end near the
blob. Everything is deterministic given ``seed``; record ``i`` depends only on
``(seed, i)``, so ``make_records(10)`` starts with ``make_records(5)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from handeye.data.schema import EpisodeRecord

WORKSPACE_HALF = 0.25  # metres
TABLE_Z = 0.02
START_Z = 0.3
BLOB_RADIUS = 0.05  # metres
OBJECTS = tuple(f"synthetic/obj_{k}" for k in range(6))
CAMERA_HEIGHT = 0.7  # depth of the table, metres


def calibration(size: int) -> dict[str, object]:
    """A pinhole camera above the origin looking down whose pixels at the table height
    are :func:`to_pixel`'s, as record ``extra`` keys (see ``Calibration.to_extra``)."""
    view = np.diag([1.0, 1.0, -1.0, 1.0])  # x right, y down the image, depth downwards
    view[2, 3] = CAMERA_HEIGHT
    f = (CAMERA_HEIGHT - TABLE_Z) * size / (2 * WORKSPACE_HALF)
    k = [[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]]
    return {"camera_T_base": view.tolist(), "intrinsics": k, "image_size": [size, size]}


def to_pixel(xy: NDArray[np.float64], size: int) -> NDArray[np.float64]:
    """Robot-frame x, y ``(..., 2)`` to pixel column, row ``(..., 2)`` of the top view."""
    return (np.asarray(xy) + WORKSPACE_HALF) / (2 * WORKSPACE_HALF) * size


def _disk(size: int, centre: NDArray[np.float64], radius: float) -> NDArray[np.bool_]:
    rows, cols = np.mgrid[0:size, 0:size] + 0.5
    return (cols - centre[0]) ** 2 + (rows - centre[1]) ** 2 <= radius**2


def make_record(
    i: int, steps: int = 3, size: int = 32, seed: int = 0, robots: int = 2
) -> EpisodeRecord:
    """Fake attempt number ``i`` (see the module docstring)."""
    rng = np.random.default_rng([seed, i])
    blob = rng.uniform(-0.7 * WORKSPACE_HALF, 0.7 * WORKSPACE_HALF, size=2)
    if rng.random() < 0.5:  # aim at the blob
        r, a = 0.8 * BLOB_RADIUS * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
        final_xy = blob + r * np.array([np.cos(a), np.sin(a)])
    else:
        final_xy = rng.uniform(-WORKSPACE_HALF, WORKSPACE_HALF, size=2)
    label = int(np.linalg.norm(final_xy - blob) < BLOB_RADIUS)
    start_xy = rng.uniform(-WORKSPACE_HALF, WORKSPACE_HALF, size=2)

    frac = np.arange(1, steps + 1) / steps  # 1 at p_T
    xy = start_xy + frac[:, None] * (final_xy - start_xy)
    xy[:-1] += rng.normal(0.0, 0.01, size=(steps - 1, 2))
    z = START_Z + frac * (TABLE_Z - START_Z)
    yaw = np.full(steps, rng.uniform(-np.pi, np.pi))
    poses = np.column_stack([xy, z, yaw])

    base = rng.integers(0, 40, size=(size, size, 3), dtype=np.uint8)
    obj = _disk(size, to_pixel(blob, size), BLOB_RADIUS / (2 * WORKSPACE_HALF) * size)
    base[obj] = (240, 220, 60)
    depth = np.full((size, size), CAMERA_HEIGHT, np.float32)
    depth[obj] = CAMERA_HEIGHT - 0.05
    images = [base]
    half = max(1, size // 16)
    for p in poses:
        im = base.copy()
        c, r = np.clip(to_pixel(p[:2], size).astype(int), 0, size - 1)
        im[max(r - half, 0) : r + half + 1, max(c - half, 0) : c + half + 1] = (40, 80, 255)
        images.append(im)

    objects = sorted(rng.choice(OBJECTS, size=int(rng.integers(1, 3)), replace=False).tolist())
    return EpisodeRecord(
        episode_id=f"synthetic-{seed}-{i:06d}",
        robot_id=i % robots,
        attempt=i // robots,
        round=0,
        seed=int(rng.integers(0, 2**31 - 1)),
        policy="random",
        steps=steps,
        images=images,
        depths=[depth.copy() for _ in images],
        poses=poses,
        commanded=poses.copy(),
        label=label,
        gripper_opening=0.03 if label else 0.0,
        drop_difference=0.2 if label else 0.0,
        lifted_truth=bool(label),
        objects=objects,
        variation={"robot": i % robots, "synthetic": True},
        started_at=float(i),
        finished_at=float(i) + 0.5,
        extra={
            "blob_xy": blob.tolist(),
            "truth": {"objects_at_image": [{"blob": [*blob.tolist(), TABLE_Z]}] * (steps + 1)},
            **calibration(size),
        },
    )


def make_records(
    n: int, steps: int = 3, size: int = 32, seed: int = 0, robots: int = 2
) -> list[EpisodeRecord]:
    """``n`` fake attempts of ``steps`` steps with ``(size, size)`` images on ``robots``
    robots (robot = i mod robots, attempt = i div robots, started_at = i)."""
    if n < 0 or steps < 1 or size < 8 or robots < 1:
        raise ValueError(
            f"make_records: expected n >= 0, steps >= 1, size >= 8, robots >= 1; "
            f"got n={n}, steps={steps}, size={size}, robots={robots}"
        )
    return [make_record(i, steps, size, seed, robots) for i in range(n)]
