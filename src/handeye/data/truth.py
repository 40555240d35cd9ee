"""The simulator's ground truth kept with a record (``extra["truth"]``): what the outcome
of an attempt depends on, for diagnostics and training aids only, never a network input.

``extra["truth"]["objects_at_image"]`` lists, for each frame I_0..I_T, every object's
position (x, y, z) in the robot's frame by name (:func:`handeye.rollout.episode.run_attempt`);
``extra["truth"]["gripper_at_image"]``, for each frame I_1..I_T, the gripper's true pose
(4,), which the arm's own reading (the record's ``poses``) misses by its kinematic error.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray


def closing_offsets(
    final_pose: NDArray[np.float64], extra: dict[str, Any], nearest: int = 3
) -> NDArray[np.float64] | None:
    """The ``nearest`` objects closest to ``final_pose`` (4,) in the last frame, as offsets
    (dx, dy, dz) in the gripper's frame (x along the yaw), nearest first, flattened to
    ``(3 * nearest,)`` (missing objects padded with 1 m); None without ground truth."""
    frames = (extra.get("truth") or {}).get("objects_at_image")
    if not frames:
        return None
    positions = np.array(list(frames[-1].values()), np.float64).reshape(-1, 3)
    offsets = positions - final_pose[:3]
    c, s = np.cos(final_pose[3]), np.sin(final_pose[3])
    local = np.column_stack(
        [
            c * offsets[:, 0] + s * offsets[:, 1],
            -s * offsets[:, 0] + c * offsets[:, 1],
            offsets[:, 2],
        ]
    )
    local = local[np.argsort(np.linalg.norm(local[:, :2], axis=1))][:nearest]
    out = np.ones((nearest, 3))
    out[: len(local)] = local
    return out.ravel()


def nearest_object_distances(
    points: NDArray[np.float64], extra: dict[str, Any], frame: int = 0
) -> NDArray[np.float64] | None:
    """Horizontal distance (metres) from each point ``(N, >=2)`` (robot frame) to the
    nearest object's centre in image ``frame`` -> ``(N,)``; None without ground truth."""
    frames = (extra.get("truth") or {}).get("objects_at_image")
    if not frames or not frames[frame]:
        return None
    objects = np.array(list(frames[frame].values()), np.float64).reshape(-1, 3)[:, :2]
    offsets = np.asarray(points, np.float64)[:, None, :2] - objects[None]
    return np.asarray(np.linalg.norm(offsets, axis=2).min(axis=1))


def closing_distance(poses: NDArray[np.float64], extra: dict[str, Any], frame: int) -> float | None:
    """Horizontal distance (metres) from where the gripper truly was at the last image I_T
    (it closes straight below there) to the nearest object's centre as it lay in image
    ``frame`` (0: I_0; -1: I_T, after the arm's own moves); None without ground truth."""
    distances = nearest_object_distances(true_poses(poses, extra)[-1:], extra, frame)
    return None if distances is None else float(distances[0])


def true_poses(poses: NDArray[np.float64], extra: dict[str, Any]) -> NDArray[np.float64]:
    """Where the gripper truly was at I_1..I_T ``(T, 4)``: the ground truth a record keeps,
    else its readings ``poses`` (T, 4) (real data, or records without it)."""
    seen = (extra.get("truth") or {}).get("gripper_at_image")
    if seen is None:
        return poses
    out = np.asarray(seen, np.float64).reshape(-1, 4)
    if out.shape != poses.shape:
        raise ValueError(
            f"extra.truth.gripper_at_image: expected {poses.shape[0]} poses, one per image "
            f"I_1..I_T, got {out.shape[0]}"
        )
    return out
