"""The one episode runner: a grasp attempt with any policy, as in the paper's §5.2.

Record I_0 with the arm out of view; move to a start pose; then for t = 1..T record I_t
and p_t and move where the policy says; the move before the last step ends on the table
(training sequences always end there); at step T, close without moving, lift, and let
the success detector label the attempt. A policy that decides to close early (the servo's
p > 0.9 branch) makes its step the last move: the next step is the closing one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from handeye.config import Config
from handeye.data.dataset import rgbd
from handeye.data.schema import EpisodeRecord
from handeye.geometry import FloatArray
from handeye.robot import Robot
from handeye.rollout.policy import Decision, Policy, sees_depth
from handeye.rollout.success import Detection, DetectorConfig, close_lift_and_detect


class AttemptConfig(Config):
    """One grasp attempt."""

    #: T: time steps (images I_1..I_T); the paper grew T from 2 to 10 during collection
    steps: int = Field(5, ge=2, le=50)
    #: the start pose's height as a fraction of the workspace height (low, high)
    start_height: tuple[float, float] = (0.5, 1.0)
    detector: DetectorConfig = DetectorConfig()


class GroundTruth(Protocol):
    """What a simulator knows beside the robot's readings (training aids, never inputs):
    :class:`handeye.sim.cell.SimCell` is one."""

    def object_positions(self) -> dict[str, list[float]]:
        """Every object's position (x, y, z) in the robot's frame, by name."""
        ...

    def true_pose(self) -> FloatArray:
        """Where the gripper truly is (4,), which the robot's own reading may miss."""
        ...


def start_pose(robot: Robot, rng: np.random.Generator, height: tuple[float, float]) -> FloatArray:
    """A random start pose in the upper part of the workspace, random yaw."""
    pose = robot.workspace.sample(rng)
    lo, hi = robot.workspace.low[2], robot.workspace.high[2]
    pose[2] = lo + (hi - lo) * rng.uniform(*height)
    return pose


def on_table(target: FloatArray, table_height: float) -> FloatArray:
    """``target`` (4,) lowered to the table height."""
    out = np.array(target, dtype=np.float64)
    out[2] = table_height
    return out


@dataclass
class Attempt:
    """What one attempt measured. ``images``/``depths``: T+1 frames (I_0..I_T);
    ``poses``/``commanded``: (T, 4), as the robot reads and commands them;
    ``decisions``: the policy's diagnostics per move; when asked for, ``truth``: the
    simulator's object positions at each frame I_0..I_T, and ``true_poses`` (T, 4):
    where the gripper truly was at I_1..I_T."""

    images: list[NDArray[np.uint8]]
    depths: list[NDArray[np.float32]]
    poses: FloatArray
    commanded: FloatArray
    decisions: list[Decision]
    detection: Detection
    closed_by: Literal["policy", "step_limit"]
    started_at: float
    finished_at: float
    truth: list[dict[str, list[float]]] | None = None
    true_poses: FloatArray | None = None

    @property
    def steps(self) -> int:
        return len(self.poses)

    @property
    def label(self) -> int:
        return int(self.detection.success)

    def record(
        self,
        *,
        episode_id: str,
        robot_id: int,
        attempt: int,
        round: int,
        seed: int,
        policy: str,
        objects: list[str],
        variation: dict[str, object],
        model_version: str | None = None,
        epsilon: float = 0.0,
        extra: dict[str, object] | None = None,
    ) -> EpisodeRecord:
        """The attempt as a dataset record, with its bookkeeping attached; the ground
        truth, if recorded, goes to ``extra["truth"]`` (a training aid, never an input)."""
        d = self.detection
        extra = dict(extra or {})
        if self.truth is not None:
            truth: dict[str, object] = {"objects_at_image": self.truth}
            if self.true_poses is not None:
                truth["gripper_at_image"] = self.true_poses.tolist()
            extra["truth"] = truth
        return EpisodeRecord(
            episode_id=episode_id,
            robot_id=robot_id,
            attempt=attempt,
            round=round,
            seed=seed,
            policy=policy,
            steps=self.steps,
            images=self.images,
            depths=self.depths,
            poses=self.poses,
            commanded=self.commanded,
            label=self.label,
            gripper_opening=d.opening,
            drop_difference=d.drop_difference,
            lifted_truth=bool(d.lifted_truth),
            objects=objects,
            variation=variation,
            model_version=model_version,
            epsilon=epsilon,
            started_at=self.started_at,
            finished_at=self.finished_at,
            extra=extra,
        )


def run_attempt(
    robot: Robot,
    policy: Policy,
    rng: np.random.Generator,
    config: AttemptConfig | None = None,
    held_object: Callable[[], str | None] | None = None,
    truth: GroundTruth | None = None,
) -> Attempt:
    """Run one attempt of at most ``config.steps`` time steps with ``policy``.

    ``held_object``: the simulator's ground truth, recorded beside the detector's label.
    ``truth``: the simulator's object positions and true gripper pose, taken with every
    frame. A policy that reads depth (:func:`~handeye.rollout.policy.sees_depth`) is given
    RGB-D frames (:func:`handeye.data.dataset.rgbd`) in place of I_0 and I_t; the attempt
    keeps the images and depths apart, as every record does.
    """
    cfg = config or AttemptConfig()
    depth_in = sees_depth(policy)

    def frame(rgb: NDArray[np.uint8], depth: NDArray[np.float32]) -> NDArray[np.uint8]:
        return rgbd(rgb, depth) if depth_in else rgb

    started = time.time()
    robot.open_gripper()
    robot.move_out_of_view()
    first = robot.observe(depth=True)
    images, depths = [first.rgb], [_depth(first.depth)]
    i0 = frame(images[0], depths[0])  # what the policy is given as I_0, once
    seen = [truth.object_positions()] if truth is not None else None
    poses: list[FloatArray] = []
    true_poses: list[FloatArray] = []
    commanded: list[FloatArray] = []
    decisions: list[Decision] = []
    robot.move_to(start_pose(robot, rng, cfg.start_height))
    last, closed_by = cfg.steps, "step_limit"
    for t in range(1, cfg.steps + 1):
        obs = robot.observe(depth=True)
        images.append(obs.rgb)
        depths.append(_depth(obs.depth))
        if seen is not None and truth is not None:
            seen.append(truth.object_positions())
            true_poses.append(truth.true_pose())
        poses.append(robot.pose())
        if t == last:
            commanded.append(poses[-1])  # close without moving
            break
        action = policy.act(robot, i0, frame(obs.rgb, depths[-1]), t - 1, rng)
        decisions.append(action.info)
        target = np.asarray(action.target, dtype=np.float64)
        if action.close or t == last - 1:
            target = on_table(target, robot.table_height)
            last = t + 1
            closed_by = "policy" if action.close else "step_limit"
        commanded.append(target)
        robot.move_to(robot.workspace.clip(target))
    detection = close_lift_and_detect(robot, cfg.detector, held_object)
    return Attempt(
        images=images,
        depths=depths,
        poses=np.array(poses),
        commanded=np.array(commanded),
        decisions=decisions,
        detection=detection,
        closed_by=closed_by,  # type: ignore[arg-type]
        started_at=started,
        finished_at=time.time(),
        truth=seen,
        true_poses=np.array(true_poses) if seen is not None else None,
    )


def _depth(depth: NDArray[np.float32] | None) -> NDArray[np.float32]:
    if depth is None:
        raise ValueError("robot.observe(depth=True) returned no depth image")
    return depth
