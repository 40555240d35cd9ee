"""Pure-python stand-ins for the Robot protocol, reusable by any test.

:class:`FakeRobot` is kinematic: it moves exactly where it is told (checking the
workspace), keeps the gripper state, and renders a flat synthetic image (grey table, the
gripper as a dark square where the calibration projects it). Every command is logged in
``history`` so tests can assert on what a controller did.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from handeye.geometry import FloatArray, Workspace, as_pose, project, wrap_angle
from handeye.robot import Calibration, Observation

OUT_OF_VIEW = np.array([0.0, -0.6, 0.6, 0.0])


def look_down_calibration(
    width: int = 64,
    height: int = 64,
    eye: tuple[float, float, float] = (0.5, -0.45, 0.75),
    target: tuple[float, float, float] = (0.5, 0.0, 0.0),
    fov_deg: float = 60.0,
) -> Calibration:
    """A pinhole camera at ``eye`` looking at ``target`` (OpenCV axes, robot frame)."""
    c, t = np.asarray(eye, float), np.asarray(target, float)
    z = (t - c) / np.linalg.norm(t - c)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    view = np.eye(4)
    view[:3, :3] = np.stack([x, y, z])
    view[:3, 3] = -view[:3, :3] @ c
    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
    k = np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    return Calibration(view=view, intrinsics=k, width=width, height=height)


@dataclass
class FakeRobot:
    """A kinematic robot implementing :class:`handeye.robot.Robot`."""

    workspace: Workspace = field(
        default_factory=lambda: Workspace(low=(0.3, -0.2, 0.0), high=(0.7, 0.2, 0.3))
    )
    table_height: float = 0.0
    robot_id: int = 0
    camera: Calibration = field(default_factory=look_down_calibration)
    open_width: float = 0.08
    object_width: float = 0.0
    """What the gripper reads after closing (0: nothing between the fingers)."""
    current: FloatArray = field(default_factory=lambda: OUT_OF_VIEW.copy())
    gripper_open: bool = True
    history: list[tuple[str, FloatArray | None]] = field(default_factory=list)

    def observe(self, depth: bool = False) -> Observation:
        cal = self.camera
        rgb = np.full((cal.height, cal.width, 3), 128, np.uint8)
        uv, front = project(self.current[None, :3], cal.view, cal.intrinsics)
        iu, iv = int(uv[0, 0]), int(uv[0, 1])
        if front[0] and 0 <= iu < cal.width and 0 <= iv < cal.height:
            rgb[max(iv - 2, 0) : iv + 3, max(iu - 2, 0) : iu + 3] = 20
        d = np.full((cal.height, cal.width), 0.8, np.float32) if depth else None
        return Observation(rgb=rgb, depth=d)

    def pose(self) -> FloatArray:
        return self.current.copy()

    def move_to(self, target: ArrayLike) -> FloatArray:
        p = self.workspace.check(target).copy()
        p[3] = wrap_angle(p[3])
        self.current = p
        self.history.append(("move_to", p.copy()))
        return self.pose()

    def move_by(self, motion: ArrayLike) -> FloatArray:
        return self.move_to(self.current + as_pose(motion, "motion"))

    def open_gripper(self) -> None:
        self.gripper_open = True
        self.history.append(("open", None))

    def close_gripper(self) -> None:
        self.gripper_open = False
        self.history.append(("close", self.current.copy()))

    def gripper_opening(self) -> float:
        return self.open_width if self.gripper_open else self.object_width

    def wait(self, seconds: float) -> None:
        self.history.append(("wait", None))

    def lift(self, height: float) -> FloatArray:
        self.current = self.current + np.array([0.0, 0.0, height, 0.0])
        self.history.append(("lift", self.current.copy()))
        return self.pose()

    def move_out_of_view(self) -> None:
        self.current = OUT_OF_VIEW.copy()
        self.history.append(("out_of_view", self.current.copy()))

    def calibration(self) -> Calibration:
        return self.camera
