"""Pure geometry: gripper poses, motions, the network's 5-value encoding, workspaces.

A gripper pose is a float array ``(..., 4)``: x, y, z in metres and yaw (rotation about
the vertical axis) in radians, all in the robot's base frame. Nothing here knows about
cameras except :func:`project`, which is for drawing only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handeye.errors import HandeyeError

FloatArray = NDArray[np.float64]

POSE_DIM = 4
MOTION_DIM = 5


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Map angles to [-pi, pi)."""
    a = np.asarray(angle, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def as_pose(pose: ArrayLike, name: str = "pose") -> FloatArray:
    """Validate a pose (or a batch of poses): shape ``(..., 4)``, finite."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape[-1:] != (POSE_DIM,):
        raise ValueError(f"{name}: expected shape (..., 4) = x, y, z, yaw; got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: expected finite values, got {p}")
    return p


def motion(p_from: ArrayLike, p_to: ArrayLike) -> FloatArray:
    """The paper's v = p_to - p_from: ``(..., 4)`` translation and wrapped yaw change.

    Expressed in the robot's frame (never the camera's), as in §3.1 of the paper.
    """
    a, b = as_pose(p_from, "p_from"), as_pose(p_to, "p_to")
    v = b - a
    v[..., 3] = wrap_angle(v[..., 3])
    return v


def apply_motion(pose: ArrayLike, v: ArrayLike) -> FloatArray:
    """The pose reached by executing motion ``v`` (``(..., 4)``) from ``pose``."""
    out = as_pose(pose) + as_pose(v, "motion")
    out[..., 3] = wrap_angle(out[..., 3])
    return out


def encode_motion(v: ArrayLike) -> NDArray[np.float32]:
    """The network's motor-command encoding: ``(..., 4) -> (..., 5)`` float32.

    dx, dy, dz, sin(dyaw), cos(dyaw). The "close now" command (no motion) encodes as
    (0, 0, 0, 0, 1).
    """
    m = as_pose(v, "motion")
    return np.concatenate([m[..., :3], np.sin(m[..., 3:4]), np.cos(m[..., 3:4])], axis=-1).astype(
        np.float32
    )


def decode_motion(e: ArrayLike) -> FloatArray:
    """Inverse of :func:`encode_motion`: ``(..., 5) -> (..., 4)``."""
    x = np.asarray(e, dtype=np.float64)
    if x.shape[-1:] != (MOTION_DIM,):
        raise ValueError(f"encoded motion: expected shape (..., 5), got {x.shape}")
    return np.concatenate([x[..., :3], np.arctan2(x[..., 3:4], x[..., 4:5])], axis=-1)


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned box of allowed gripper positions, in the robot's frame (metres)."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def __post_init__(self) -> None:
        if len(self.low) != 3 or len(self.high) != 3:
            raise ValueError(f"Workspace: low and high need 3 values, got {self.low}, {self.high}")
        if any(lo >= hi for lo, hi in zip(self.low, self.high, strict=True)):
            raise ValueError(f"Workspace: expected low < high per axis: {self.low}, {self.high}")

    def contains(self, poses: ArrayLike, tol: float = 1e-9) -> NDArray[np.bool_]:
        """Whether each pose's position lies in the box: ``(..., 4) -> (...)``."""
        p = as_pose(poses)[..., :3]
        lo, hi = np.asarray(self.low), np.asarray(self.high)
        return np.all((p >= lo - tol) & (p <= hi + tol), axis=-1)

    def clip(self, poses: ArrayLike) -> FloatArray:
        """The nearest poses inside the box (yaw untouched)."""
        p = as_pose(poses).copy()
        p[..., :3] = np.clip(p[..., :3], self.low, self.high)
        return p

    def sample(self, rng: np.random.Generator, n: int | None = None) -> FloatArray:
        """Uniform positions in the box with uniform yaw in [-pi, pi): ``(4,)`` or ``(n, 4)``."""
        shape = () if n is None else (n,)
        xyz = rng.uniform(self.low, self.high, size=(*shape, 3))
        yaw = rng.uniform(-np.pi, np.pi, size=(*shape, 1))
        return np.concatenate([xyz, yaw], axis=-1)

    def check(self, pose: ArrayLike, name: str = "target") -> FloatArray:
        """Raise :class:`WorkspaceError` unless ``pose`` lies inside the box."""
        p = as_pose(pose, name)
        if not bool(np.all(self.contains(p))):
            raise WorkspaceError(
                f"{name} {np.round(p, 4).tolist()} lies outside the workspace "
                f"low={list(self.low)} high={list(self.high)}"
            )
        return p


class WorkspaceError(ValueError, HandeyeError):
    """A commanded pose outside the robot's workspace."""


def project(
    points: ArrayLike, view: ArrayLike, intrinsics: ArrayLike
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Project robot-frame points ``(N, 3)`` to pixels ``(N, 2)`` (u right, v down).

    ``view`` is the 4x4 robot-to-camera transform in the OpenCV convention (z forward,
    y down); ``intrinsics`` the 3x3 matrix. Returns pixels and whether each point lies in
    front of the camera. For visualisation and the calibrated baselines only.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    v, k = np.asarray(view, dtype=np.float64), np.asarray(intrinsics, dtype=np.float64)
    cam = pts @ v[:3, :3].T + v[:3, 3]
    front = cam[:, 2] > 1e-6
    z = np.where(front, cam[:, 2], 1.0)
    uv = (cam[:, :2] / z[:, None]) @ k[:2, :2].T + k[:2, 2]
    return uv, front


def pixels_to_plane(
    pixels: ArrayLike, view: ArrayLike, intrinsics: ArrayLike, z: float
) -> FloatArray:
    """Pixels ``(N, 2)`` (u right, v down, :func:`project`'s) back to the robot-frame
    points ``(N, 3)`` where their rays meet the horizontal plane at height ``z``; NaN for
    a ray parallel to it or meeting it behind the camera. The inverse of :func:`project`
    on that plane."""
    uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    v, k = np.asarray(view, dtype=np.float64), np.asarray(intrinsics, dtype=np.float64)
    rays_cam = np.column_stack(
        [(uv[:, 0] - k[0, 2]) / k[0, 0], (uv[:, 1] - k[1, 2]) / k[1, 1], np.ones(len(uv))]
    )
    rot = v[:3, :3]
    centre = -rot.T @ v[:3, 3]
    rays = rays_cam @ rot  # rot.T @ ray for each row
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (z - centre[2]) / rays[:, 2]
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
    return centre + depth[:, None] * rays


def unproject(depth: ArrayLike, view: ArrayLike, intrinsics: ArrayLike) -> FloatArray:
    """Back-project a depth image ``(H, W)`` (metres along the optical axis) to robot-frame
    points ``(H*W, 3)``; pixels with non-finite or non-positive depth give NaN."""
    d = np.asarray(depth, dtype=np.float64)
    h, w = d.shape
    k = np.asarray(intrinsics, dtype=np.float64)
    u, v_ = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    valid = np.isfinite(d) & (d > 0)
    z = np.where(valid, d, np.nan)
    x = (u - k[0, 2]) / k[0, 0] * z
    y = (v_ - k[1, 2]) / k[1, 1] * z
    cam = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    t = np.asarray(view, dtype=np.float64)
    r, p = t[:3, :3], t[:3, 3]
    return (cam - p) @ r  # inverse of a rigid transform: R^T (x - p)
