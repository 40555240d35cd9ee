"""What a controller decides, as the episode runner sees it: the :class:`Policy` protocol,
its :class:`Action` and the neutral :class:`Decision` record every policy returns (the
servo's and the baselines' diagnostics extend it), and the two policies that need no
network: random motor commands and the ε-greedy mix used during collection (paper §6).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handeye.geometry import FloatArray, Workspace, apply_motion, as_pose, wrap_angle
from handeye.robot import Robot


@dataclass(frozen=True)
class Decision:
    """One decision of a policy, as recorded in an attempt (``Attempt.decisions``).

    ``step``: 0-based index in the attempt; ``branch``: what was chosen (``"close"``,
    ``"move"``, ``"random"``, or a policy's own, e.g. the servo's ``"raise"``); ``pose``:
    (4,) gripper pose when I_t was taken; ``target``: (4,) the commanded pose (for a close:
    where the gripper closes). Policies with more to say subclass it.
    """

    step: int
    branch: str
    pose: FloatArray
    target: FloatArray


@dataclass(frozen=True)
class Action:
    """What a policy decides: go to ``target`` (4,) (an absolute pose in the robot's frame),
    or, when ``close``, move to ``target`` and close the gripper there."""

    target: FloatArray
    close: bool
    info: Decision


@runtime_checkable
class Policy(Protocol):
    """Chooses the next command of a grasp attempt.

    ``i0``/``it``: (H, W, 3) uint8 images before the attempt and now; ``step``: 0-based
    index in the attempt. The policy only reads the robot (pose, workspace, table height);
    the caller executes the returned :class:`Action`.
    """

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action: ...


def sees_depth(policy: object) -> bool:
    """Whether ``policy`` reads RGB-D frames (:func:`handeye.data.dataset.rgbd`, (H, W, 4))
    in place of RGB images, as a network with ``model.image_channels: rgbd`` does: the
    runner then gives it those. A policy says so with a ``sees_depth`` attribute; one
    that wraps another passes on the wrapped one's."""
    return bool(getattr(policy, "sees_depth", False))


def closing_pose(pose: ArrayLike, workspace: Workspace, table_height: float) -> FloatArray:
    """``pose`` (4,) moved straight down to the table height, clipped into the workspace
    (a measured pose may lie a little outside it after actuation error or contact)."""
    out = workspace.clip(as_pose(pose))
    out[2] = np.clip(table_height, workspace.low[2], workspace.high[2])
    return out


@dataclass
class RandomPolicy:
    """Random motor commands. Never closes by itself; the attempt closes at its last step.

    ``approach`` = 0 (the default): every target is drawn uniformly in the workspace
    (position and yaw), so consecutive poses are unrelated.

    ``approach`` = a in (0, 1]: the first decision draws a grasp point uniformly on the
    table (position and yaw); every move then goes the fraction a of the way from the
    current pose to it, plus a horizontal jitter uniform in +-``jitter`` metres. The
    attempt still ends on a random point, but its later steps are short moves near it,
    like a servo's.

    ``goal``: where the grasp point comes from instead of uniformly on the table, e.g. an
    object found in a depth image (:func:`handeye.baselines.policies.object_goal`); it
    returns a pose (4,) or None (then uniform). Only with ``approach`` > 0.
    """

    approach: float = 0.0
    jitter: float = 0.02
    goal: Callable[[Robot, np.random.Generator], FloatArray | None] | None = None
    _goal: FloatArray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.approach <= 1.0:
            raise ValueError(f"RandomPolicy.approach: expected [0, 1], got {self.approach}")
        if self.jitter < 0.0:
            raise ValueError(f"RandomPolicy.jitter: expected >= 0 metres, got {self.jitter}")
        if self.goal is not None and self.approach == 0.0:
            raise ValueError("RandomPolicy.goal: needs approach > 0 (moves that close in on it)")

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action:
        pose, ws = robot.pose(), robot.workspace
        if self.approach == 0.0:
            target = ws.sample(rng)
        else:
            if step == 0 or self._goal is None:
                chosen = None if self.goal is None else self.goal(robot, rng)
                goal = ws.sample(rng) if chosen is None else chosen
                self._goal = closing_pose(goal, ws, robot.table_height)
            start = pose if self.goal is None else robot.pose()  # a goal may move the arm
            move = self._goal - start
            move[3] = wrap_angle(move[3])
            move[:2] += rng.uniform(-self.jitter, self.jitter, size=2)
            target = ws.clip(apply_motion(start, self.approach * move))
        return Action(target, False, Decision(step, "random", pose, target))


@dataclass
class EpsilonGreedy:
    """With probability ``epsilon`` a step's command comes from ``explore`` instead of
    ``policy`` (paper §6: ε = 0.1 during data collection)."""

    policy: Policy
    epsilon: float = 0.1
    explore: Policy = field(default_factory=RandomPolicy)

    def __post_init__(self) -> None:
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(
                f"EpsilonGreedy.epsilon: expected a value in [0, 1], got {self.epsilon}"
            )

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
        chosen = self.explore if rng.random() < self.epsilon else self.policy
        return chosen.act(robot, i0, it, step, rng)
