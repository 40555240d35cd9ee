"""The baselines of the paper's §6.1 as :class:`handeye.rollout.policy.Policy` objects, so
the one episode runner (:func:`handeye.rollout.episode.run_attempt`) executes every method
with the same task-space controller.

The two planning baselines (hand-engineered, open loop) decide once, at the attempt's
first decision: step 0 goes to a pre-grasp pose above the planned grasp, step 1 descends
to the table and closes there; they never look again. When nothing can be planned they
close where they are (the protocol counts the failure) and say so in their
:class:`BaselineStep`. With T = 2 the runner lands the first move on the table, so
evaluate them with T >= 3.

The hand-engineered baseline is the one policy that moves the arm itself before
deciding: it takes its depth image with the arm out of view (as I_0 is taken), since the
arm at the start pose would otherwise be segmented as the highest object.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from handeye.baselines.handeng import HandEngConfig, graspable_objects, plan_grasp, sensed_depth
from handeye.baselines.open_loop import OpenLoopConfig, best_candidate, candidate_grasps
from handeye.geometry import FloatArray, Workspace
from handeye.robot import Robot
from handeye.rollout.policy import (
    Action,
    Decision,
    Policy,
    RandomPolicy,
    closing_pose,
    sees_depth,
)
from handeye.servo.servo import GraspScorer, ServoConfig, ServoPolicy

Method = Literal["servo", "open-loop", "hand-engineered", "random"]
METHODS: tuple[Method, ...] = ("servo", "open-loop", "hand-engineered", "random")
NEEDS_NETWORK: frozenset[Method] = frozenset({"servo", "open-loop"})


@dataclass(frozen=True)
class BaselineStep(Decision):
    """A planning baseline's decision: ``found`` whether a grasp was planned; ``grasp``
    (4,) the planned grasp; ``scores`` (N,) the open-loop candidates' scores."""

    found: bool = True
    grasp: FloatArray | None = None
    scores: NDArray[np.float64] | None = None


def pregrasp_pose(grasp: FloatArray, workspace: Workspace, height: float) -> FloatArray:
    """The pose (4,) ``height`` above the grasp (4,) (same x, y, yaw), inside the workspace."""
    out = np.array(grasp, dtype=np.float64)
    out[2] = grasp[2] + height
    return workspace.clip(out)


def depth_out_of_view(robot: Robot, who: str) -> NDArray[np.float32]:
    """The arm moved out of view, then a depth image ``(H, W)`` of the bin (as I_0 is
    taken: the arm at the start pose would be segmented as the highest object)."""
    robot.move_out_of_view()
    depth = robot.observe(depth=True).depth
    if depth is None:
        raise ValueError(f"{who}: robot.observe(depth=True) gave no depth")
    return depth


@dataclass
class _PlanThenGrasp:
    """Plan at step 0 (:meth:`plan`), go above the grasp; at step 1 descend and close."""

    pregrasp_height: float = 0.10
    _grasp: FloatArray | None = field(default=None, init=False, repr=False)

    def plan(
        self, robot: Robot, i0: NDArray[np.uint8], it: NDArray[np.uint8], rng: np.random.Generator
    ) -> tuple[FloatArray | None, NDArray[np.float64] | None]:
        """The grasp pose (4,) (or None) and optional candidate scores."""
        raise NotImplementedError

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action:
        ws, table = robot.workspace, robot.table_height
        pose = robot.pose()  # where I_t was taken (planning may move the arm away)
        if step == 0:
            self._grasp, scores = self.plan(robot, i0, it, rng)
            if self._grasp is None:
                here = closing_pose(pose, ws, table)
                return Action(here, True, BaselineStep(0, "close", pose, here, found=False))
            above = pregrasp_pose(self._grasp, ws, self.pregrasp_height)
            info = BaselineStep(0, "move", pose, above, grasp=self._grasp, scores=scores)
            return Action(above, False, info)
        found = self._grasp is not None
        target = closing_pose(self._grasp if self._grasp is not None else pose, ws, table)
        return Action(target, True, BaselineStep(step, "close", pose, target, found=found))


@dataclass
class HandEngineeredPolicy(_PlanThenGrasp):
    """The depth-based hand-engineered grasp planner (paper App. C) with a known camera
    calibration: :func:`handeye.baselines.handeng.plan_grasp` on one depth image."""

    config: HandEngConfig = field(default_factory=HandEngConfig)

    def plan(
        self, robot: Robot, i0: NDArray[np.uint8], it: NDArray[np.uint8], rng: np.random.Generator
    ) -> tuple[FloatArray | None, NDArray[np.float64] | None]:
        depth = depth_out_of_view(robot, "HandEngineeredPolicy")
        if self.config.sensor is not None:
            depth = sensed_depth(depth, self.config.sensor, rng)
        g = plan_grasp(depth, robot.calibration(), robot.workspace, robot.table_height, self.config)
        return (None if g is None else g.pose), None


def object_goal(
    config: HandEngConfig | None = None,
) -> Callable[[Robot, np.random.Generator], FloatArray | None]:
    """A grasp point for :class:`~handeye.rollout.policy.RandomPolicy`'s ``goal``: the
    centre of one graspable object, drawn uniformly among those the hand-engineered
    planner's perception finds in a depth image taken with the arm out of view, with a
    uniform yaw; None when it finds none.

    Collection only (exploration aimed at objects, as a real cell with a depth camera can
    do): the network never sees the depth, and the grasp's offset from the centre comes
    from the random policy's jitter."""
    cfg = config or HandEngConfig()

    def goal(robot: Robot, rng: np.random.Generator) -> FloatArray | None:
        depth = depth_out_of_view(robot, "object_goal")
        ws, table = robot.workspace, robot.table_height
        objects = graspable_objects(depth, robot.calibration(), ws, table, cfg)
        if not objects:
            return None
        chosen = objects[int(rng.integers(len(objects)))]
        yaw = rng.uniform(-np.pi, np.pi)
        return ws.clip(np.array([chosen.centre[0], chosen.centre[1], table, yaw]))

    return goal


@dataclass
class OpenLoopPolicy(_PlanThenGrasp):
    """The open-loop baseline: the best of ``config.candidates`` grasps scored by the
    network from the first image pair (I_0, I_1) only; later images are ignored."""

    scorer: GraspScorer | None = None
    config: OpenLoopConfig = field(default_factory=OpenLoopConfig)

    def __post_init__(self) -> None:
        if self.scorer is None:
            raise ValueError("OpenLoopPolicy: a scorer (the trained network) is required")

    @property
    def sees_depth(self) -> bool:
        return sees_depth(self.scorer)

    def plan(
        self, robot: Robot, i0: NDArray[np.uint8], it: NDArray[np.uint8], rng: np.random.Generator
    ) -> tuple[FloatArray | None, NDArray[np.float64] | None]:
        assert self.scorer is not None
        cands = candidate_grasps(robot.workspace, robot.table_height, rng, self.config.candidates)
        best, scores = best_candidate(self.scorer, i0, it, robot.pose(), cands)
        return cands[best], scores


def make_policy(
    method: Method,
    scorer: GraspScorer | None = None,
    *,
    servo: ServoConfig | None = None,
    open_loop: OpenLoopConfig | None = None,
    hand_engineered: HandEngConfig | None = None,
    pregrasp_height: float = 0.10,
) -> Policy:
    """The policy of a named method; ``servo`` and ``open-loop`` need the network."""
    if method in NEEDS_NETWORK and scorer is None:
        raise ValueError(f"method {method!r} needs a trained network (a checkpoint)")
    if method == "servo":
        assert scorer is not None
        return ServoPolicy(scorer, servo or ServoConfig())
    if method == "open-loop":
        return OpenLoopPolicy(pregrasp_height, scorer, open_loop or OpenLoopConfig())
    if method == "hand-engineered":
        return HandEngineeredPolicy(pregrasp_height, hand_engineered or HandEngConfig())
    if method == "random":
        return RandomPolicy()
    raise ValueError(f"method: expected one of {list(METHODS)}, got {method!r}")
