"""The Robot protocol: everything a controller, collector or baseline may ask of a robot.

A simulated cell (:mod:`handeye.sim`) implements it; so can a driver for a real arm.
Controllers never reach past this interface into a simulator. Poses are ``(4,)`` float
arrays (x, y, z, yaw) in the robot's base frame; see :mod:`handeye.geometry`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handeye.geometry import FloatArray, Workspace


@dataclass(frozen=True)
class Observation:
    """One camera frame. ``rgb``: (H, W, 3) uint8; ``depth``: (H, W) float32 metres or None."""

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32] | None = None


@dataclass(frozen=True)
class Calibration:
    """The camera's pose and intrinsics relative to the robot.

    The learned controller never sees this: only the calibrated baselines and drawing use it.
    ``view``: 4x4 robot-to-camera (OpenCV axes: x right, y down, z forward);
    ``intrinsics``: 3x3 pixel matrix; ``width``/``height`` in pixels.
    """

    view: FloatArray
    intrinsics: FloatArray
    width: int
    height: int

    def to_extra(self) -> dict[str, object]:
        """The calibration as record ``extra`` keys, named as the Google importer names
        them: a training aid (the pixel where a motion ends), never a network input."""
        return {
            "camera_T_base": np.asarray(self.view).tolist(),
            "intrinsics": np.asarray(self.intrinsics).tolist(),
            "image_size": [self.width, self.height],
        }


@runtime_checkable
class Robot(Protocol):
    """A 7-DoF arm with a parallel gripper doing vertical pinch grasps, and its camera."""

    @property
    def robot_id(self) -> int: ...

    @property
    def workspace(self) -> Workspace:
        """Where the gripper may go (set per robot, as the paper did by touching corners)."""
        ...

    @property
    def table_height(self) -> float:
        """The z of the bin floor in the robot's frame, where grasps end."""
        ...

    def observe(self, depth: bool = False) -> Observation:
        """Take a camera image (and a depth image when asked)."""
        ...

    def pose(self) -> FloatArray:
        """The gripper's current pose (4,) as measured by the robot."""
        ...

    def move_to(self, target: ArrayLike) -> FloatArray:
        """Move the gripper to ``target`` (4,); return the pose reached.

        Raises :class:`handeye.geometry.WorkspaceError` for a target outside the workspace.
        """
        ...

    def move_by(self, motion: ArrayLike) -> FloatArray:
        """Move the gripper by a task-space motion (4,); return the pose reached."""
        ...

    def open_gripper(self) -> None: ...

    def close_gripper(self) -> None: ...

    def gripper_opening(self) -> float:
        """The gripper's position reading: finger opening in metres (0 = fully closed)."""
        ...

    def wait(self, seconds: float) -> None:
        """Let the world run for a while (objects fall and settle)."""
        ...

    def lift(self, height: float) -> FloatArray:
        """Raise the gripper straight up by ``height`` metres (may leave the workspace box)."""
        ...

    def move_out_of_view(self) -> None:
        """Move the arm above the bin and out of the camera's view (for I_0 and drop tests)."""
        ...

    def calibration(self) -> Calibration:
        """The camera calibration (for baselines and visualisation only)."""
        ...


@runtime_checkable
class Bin(Protocol):
    """The objects in front of a robot: what an automated cell (or a person) manages.

    Separate from :class:`Robot` because a real deployment may do these by hand.
    """

    def object_names(self) -> list[str]:
        """Names of the objects currently in the bin."""
        ...

    def held_object(self) -> str | None:
        """Ground truth (simulation only): the object lifted in the gripper, if any."""
        ...

    def remove_object(self, name: str) -> None:
        """Take an object out of the cell (grasping without replacement)."""
        ...

    def fill(self, names: list[str], seed: int) -> None:
        """Empty the bin and drop these objects into it."""
        ...
