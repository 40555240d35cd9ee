"""The simulator's ground truth kept with a record (``extra["truth"]``): what the outcome
of an attempt depends on, for diagnostics and training aids only, never a network input.

``extra["truth"]["objects_at_image"]`` lists, for each frame I_0..I_T, every object's
position (x, y, z) in the robot's frame by name (:func:`handeye.rollout.episode.run_attempt`).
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
