"""The perturbation conditions beyond the paper: objects pushed during the grasp (the
paper showed it qualitatively), a Policy wrapper, so that the Robot protocol stays free
of it, the push being the simulator's (:meth:`handeye.sim.cell.SimCell.push_object`);
and an arm whose pose reading is off by an error it cannot sense, a Robot wrapper
(:class:`UnsensedArm`), which works on any robot."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handeye.evaluate.config import PushConfig, UnsensedConfig
from handeye.geometry import FloatArray, Workspace, as_pose, wrap_angle
from handeye.robot import Calibration, Observation, Robot
from handeye.rollout.policy import Action, Policy


class Pushable(Protocol):
    """What the push needs of a simulated bin."""

    def object_names(self) -> list[str]: ...

    def object_position(self, name: str) -> FloatArray: ...

    def push_object(self, name: str, velocity: ArrayLike) -> None: ...


def choose_pushed(
    names: list[str],
    positions: FloatArray,
    gripper_xy: FloatArray,
    how: str,
    rng: np.random.Generator,
) -> str:
    """The object to push: the nearest to the gripper (x, y) or a random one.

    ``positions``: (N, 3) object positions in the order of ``names``.
    """
    if how == "nearest":
        d = np.linalg.norm(positions[:, :2] - gripper_xy[None, :2], axis=1)
        return names[int(np.argmin(d))]
    return names[int(rng.integers(len(names)))]


@dataclass
class PushDuringGrasp:
    """Before decision ``config.at_step`` of every attempt, push an object, then decide.

    An attempt that closes at an earlier decision is pushed after that decision, before
    its close executes, so that every attempt of every method meets one push: a method
    that closes early does not escape it (nor can it react to it)."""

    policy: Policy
    bin: Pushable
    config: PushConfig

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action:
        if step == self.config.at_step:
            self._push(robot, rng)
        action = self.policy.act(robot, i0, it, step, rng)
        if action.close and step < self.config.at_step:
            self._push(robot, rng)
        return action

    def _push(self, robot: Robot, rng: np.random.Generator) -> None:
        """Push the chosen object in a random horizontal direction."""
        names = self.bin.object_names()
        if not names:
            return
        positions = np.array([self.bin.object_position(n) for n in names])
        name = choose_pushed(names, positions, robot.pose()[:2], self.config.target, rng)
        angle = rng.uniform(0.0, 2 * np.pi)
        v = self.config.speed * np.array([np.cos(angle), np.sin(angle), 0.0])
        self.bin.push_object(name, v)


class UnsensedArm:
    """A :class:`~handeye.robot.Robot` whose pose reading is off by the smooth field
    ``e(x, y)`` of :class:`~handeye.evaluate.config.UnsensedConfig`: it reports
    ``true - e(true)`` and, asked for ``goal``, reaches ``goal + e(goal)``. The camera,
    and so every image, sees the true gripper. The robot's id draws its field."""

    def __init__(self, robot: Robot, config: UnsensedConfig) -> None:
        self.robot, self.amplitude = robot, config.amplitude
        rng = np.random.default_rng(10_000 + robot.robot_id)
        angles = rng.uniform(0, 2 * np.pi, 2)
        self.waves = 2 * np.pi / config.wavelength * np.stack([np.cos(angles), np.sin(angles)], 1)
        self.phases = rng.uniform(0, 2 * np.pi, 2)

    def error(self, xy: ArrayLike) -> NDArray[np.float64]:
        """``e`` at ``xy`` (2,): the reported position's offset from the true one."""
        out: NDArray[np.float64] = self.amplitude * np.sin(
            self.waves @ np.asarray(xy, np.float64)[:2] + self.phases
        )
        return out

    def true_pose(self) -> FloatArray:
        """Where the gripper truly is (what the camera sees)."""
        return self.robot.pose()

    @property
    def robot_id(self) -> int:
        return self.robot.robot_id

    @property
    def workspace(self) -> Workspace:
        return self.robot.workspace

    @property
    def table_height(self) -> float:
        return self.robot.table_height

    def observe(self, depth: bool = False) -> Observation:
        return self.robot.observe(depth)

    def pose(self) -> FloatArray:
        out = np.array(self.robot.pose(), dtype=np.float64)
        out[:2] -= self.error(out[:2])
        return out

    def move_to(self, target: ArrayLike) -> FloatArray:
        goal = self.robot.workspace.check(target, "move_to target").copy()  # as asked
        goal[:2] += self.error(goal[:2])
        # the error may carry a goal at the box's edge just outside it: the arm stops there
        self.robot.move_to(self.robot.workspace.clip(goal))
        return self.pose()

    def move_by(self, motion: ArrayLike) -> FloatArray:
        goal = self.pose() + as_pose(motion, "move_by motion")
        goal[3] = wrap_angle(goal[3])
        return self.move_to(goal)

    def open_gripper(self) -> None:
        self.robot.open_gripper()

    def close_gripper(self) -> None:
        self.robot.close_gripper()

    def gripper_opening(self) -> float:
        return self.robot.gripper_opening()

    def wait(self, seconds: float) -> None:
        self.robot.wait(seconds)

    def lift(self, height: float) -> FloatArray:
        self.robot.lift(height)
        return self.pose()

    def move_out_of_view(self) -> None:
        self.robot.move_out_of_view()

    def calibration(self) -> Calibration:
        return self.robot.calibration()
