"""The grasp-attempt record: what one attempt leaves for every later stage.

One record per attempt (one Parquet row). Images are stored PNG-encoded; in memory they
are numpy arrays. Bump :data:`SCHEMA_VERSION` on any change of fields or meaning.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from handeye.geometry import FloatArray

#: 2 added ``closing_pose``; a version-1 shard reads as records without one.
SCHEMA_VERSION = 2
SUPPORTED_SCHEMA_VERSIONS = (1, 2)


@dataclass
class EpisodeRecord:
    """One grasp attempt with T time steps.

    images: T+1 RGB frames (H, W, 3) uint8: index 0 is I_0 (arm out of view), index t
        (1..T) is I_t, taken at step t before the command of that step.
    depths: T+1 depth frames (H, W) float32 metres, aligned with ``images``.
    poses: (T, 4) the gripper pose p_t at which I_t was taken, t = 1..T (x, y, z, yaw;
        robot frame).
    commanded: (T, 4) the target commanded at step t, after I_t (the last is where the
        gripper closes: p_T, or ``closing_pose``).
    closing_pose: (4,) the pose at which the gripper closed, when no image was taken
        there (the real Google data: its last image is one move before closing); None
        when the gripper closed at ``poses[-1]`` without moving (the simulator's
        records). See :attr:`final_pose`.
    label: 1 success, 0 failure, from the success detector (never ground truth).
    extra: an open JSON object, as a user's own data or an importer fills it (the Google
        importer keeps its provenance there). Two groups of its keys are read, each in one
        place: the camera calibration (``camera_T_base``, ``intrinsics``, ``image_size``:
        :class:`handeye.data.dataset.RecordCamera`) and the simulator's ground truth
        (``truth``: :mod:`handeye.data.truth`); both are training aids and diagnostics,
        never network inputs.
    """

    episode_id: str
    robot_id: int
    attempt: int
    round: int
    seed: int
    policy: str
    steps: int
    images: list[NDArray[np.uint8]]
    depths: list[NDArray[np.float32]]
    poses: FloatArray
    commanded: FloatArray
    label: int
    gripper_opening: float
    drop_difference: float
    lifted_truth: bool
    objects: list[str]
    variation: dict[str, object]
    model_version: str | None = None
    epsilon: float = 0.0
    started_at: float = 0.0
    finished_at: float = 0.0
    extra: dict[str, object] = field(default_factory=dict)
    closing_pose: FloatArray | None = None

    def __post_init__(self) -> None:
        t = self.steps
        if t < 1:
            raise ValueError(f"{self.episode_id}: steps must be >= 1, got {t}")
        if len(self.images) != t + 1 or len(self.depths) != t + 1:
            raise ValueError(
                f"{self.episode_id}: expected {t + 1} images and depths (I_0..I_T), "
                f"got {len(self.images)} and {len(self.depths)}"
            )
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4)
        self.commanded = np.asarray(self.commanded, dtype=np.float64).reshape(-1, 4)
        if self.poses.shape[0] != t or self.commanded.shape[0] != t:
            raise ValueError(
                f"{self.episode_id}: expected poses and commanded of shape ({t}, 4), "
                f"got {self.poses.shape} and {self.commanded.shape}"
            )
        if self.closing_pose is not None:
            self.closing_pose = np.asarray(self.closing_pose, dtype=np.float64)
            if self.closing_pose.shape != (4,):
                raise ValueError(
                    f"{self.episode_id}: closing_pose: expected shape (4,) or None, "
                    f"got {self.closing_pose.shape}"
                )
        if self.label not in (0, 1):
            raise ValueError(f"{self.episode_id}: label must be 0 or 1, got {self.label}")

    @property
    def final_pose(self) -> FloatArray:
        """(4,) p_T, the pose at which the gripper closed: ``closing_pose`` if set, else
        ``poses[-1]``. The paper's v_t = final_pose - poses[t-1]."""
        return self.poses[-1] if self.closing_pose is None else self.closing_pose
