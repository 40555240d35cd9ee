"""The open-loop baseline (paper §6.1): one look before the grasp, then no feedback.

The paper's open-loop method scored image patches with the same network and training set
and moved to the best one with a known camera calibration. Ours uses the same network
g(I_0, I_1, v) from the first image pair only: candidate final grasp poses are sampled on
the table (uniform position in the workspace, uniform yaw), each is scored as the motion
v = candidate - current pose (the network's own action representation, in the robot's
frame, so no camera calibration is needed to express the candidates), and the best one is
executed without looking again (:class:`handeye.baselines.policies.OpenLoopPolicy`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field

from handeye.config import Config
from handeye.geometry import FloatArray, Workspace, as_pose, encode_motion, motion
from handeye.servo.servo import GraspScorer


class OpenLoopConfig(Config):
    """Settings of the open-loop baseline."""

    #: candidate final poses scored from the first image (the paper scored image patches)
    candidates: int = Field(512, ge=1, le=100_000)


def candidate_grasps(
    workspace: Workspace, table_height: float, rng: np.random.Generator, n: int
) -> FloatArray:
    """``n`` grasp poses ``(n, 4)`` on the table: uniform x, y in the workspace, uniform yaw."""
    poses = workspace.sample(rng, n)
    poses[:, 2] = np.clip(table_height, workspace.low[2], workspace.high[2])
    return poses


def score_candidates(
    scorer: GraspScorer,
    i0: NDArray[np.uint8],
    it: NDArray[np.uint8],
    pose: ArrayLike,
    candidates: ArrayLike,
) -> NDArray[np.float64]:
    """g(I_0, I_t, v) for v = candidate - ``pose``: candidates ``(N, 4)`` -> scores ``(N,)``.

    ``i0``/``it``: (H, W, 3) uint8; ``pose``: (4,) the gripper's pose when ``it`` was taken.
    """
    c = as_pose(candidates, "candidates")
    if c.ndim != 2:
        raise ValueError(f"candidates: expected shape (N, 4), got {c.shape}")
    v = motion(np.broadcast_to(as_pose(pose), c.shape), c)
    scores = np.asarray(scorer.score(i0, it, encode_motion(v)), dtype=np.float64).reshape(-1)
    if scores.shape != (len(c),):
        raise ValueError(f"scorer returned {scores.shape} scores for {len(c)} candidates")
    return scores


def best_candidate(
    scorer: GraspScorer,
    i0: NDArray[np.uint8],
    it: NDArray[np.uint8],
    pose: ArrayLike,
    candidates: ArrayLike,
) -> tuple[int, NDArray[np.float64]]:
    """The index of the highest-scored candidate ``(N, 4)`` and all scores ``(N,)``."""
    scores = score_candidates(scorer, i0, it, pose, candidates)
    return int(np.argmax(scores)), scores
