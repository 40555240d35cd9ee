"""The perturbation condition beyond the paper that wraps a policy: objects pushed
during the grasp (the paper showed it qualitatively), a Policy wrapper, so that the Robot
protocol stays free of it, the push being the simulator's
(:meth:`handeye.sim.cell.SimCell.push_object`). The other conditions change the cell's
config (:meth:`handeye.evaluate.config.EvaluationConfig.cell_config`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handeye.evaluate.config import PushConfig
from handeye.geometry import FloatArray
from handeye.robot import Robot
from handeye.rollout.policy import Action, Policy, sees_depth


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

    @property
    def sees_depth(self) -> bool:
        return sees_depth(self.policy)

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
