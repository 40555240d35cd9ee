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

import numpy as np
from pydantic import Field

from handeye.collect.success import DetectorConfig, close_lift_and_detect
from handeye.config import Config
from handeye.data.schema import EpisodeRecord
from handeye.geometry import FloatArray
from handeye.robot import Robot
from handeye.servo.servo import Policy


class AttemptConfig(Config):
    """One grasp attempt."""

    #: T: time steps (images I_1..I_T); the paper grew T from 2 to 10 during collection
    steps: int = Field(5, ge=2, le=50)
    #: the start pose's height as a fraction of the workspace height (low, high)
    start_height: tuple[float, float] = (0.5, 1.0)
    detector: DetectorConfig = DetectorConfig()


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


def run_attempt(
    robot: Robot,
    policy: Policy,
    rng: np.random.Generator,
    config: AttemptConfig | None = None,
    held_object: Callable[[], str | None] | None = None,
    on_step: Callable[[int, object], None] | None = None,
) -> dict[str, object]:
    """Run one attempt; returns the fields of an :class:`EpisodeRecord` that it measured.

    ``on_step(t, action_info)`` sees each decision (for visualisation).
    """
    cfg = config or AttemptConfig()
    started = time.time()
    robot.open_gripper()
    robot.move_out_of_view()
    first = robot.observe(depth=True)
    images, depths = [first.rgb], [_depth(first.depth)]
    poses: list[FloatArray] = []
    commanded: list[FloatArray] = []
    robot.move_to(start_pose(robot, rng, cfg.start_height))
    last = cfg.steps
    for t in range(1, cfg.steps + 1):
        obs = robot.observe(depth=True)
        images.append(obs.rgb)
        depths.append(_depth(obs.depth))
        poses.append(robot.pose())
        if t == last:
            commanded.append(poses[-1])  # close without moving
            break
        action = policy.act(robot, images[0], obs.rgb, t - 1, rng)
        if on_step is not None:
            on_step(t, action.info)
        target = np.asarray(action.target, dtype=np.float64)
        if action.close or t == last - 1:
            target = on_table(target, robot.table_height)
            last = t + 1
        commanded.append(target)
        robot.move_to(target)
    detection = close_lift_and_detect(robot, cfg.detector, held_object)
    return {
        "steps": len(poses),
        "images": images,
        "depths": depths,
        "poses": np.array(poses),
        "commanded": np.array(commanded),
        "label": int(detection.success),
        "gripper_opening": detection.opening,
        "drop_difference": detection.drop_difference,
        "lifted_truth": bool(detection.lifted_truth),
        "started_at": started,
        "finished_at": time.time(),
    }


def _depth(depth: np.ndarray | None) -> np.ndarray:
    if depth is None:
        raise ValueError("robot.observe(depth=True) returned no depth image")
    return depth


def make_record(
    measured: dict[str, object],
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
) -> EpisodeRecord:
    """Attach the bookkeeping to an attempt's measurements."""
    return EpisodeRecord(
        episode_id=episode_id,
        robot_id=robot_id,
        attempt=attempt,
        round=round,
        seed=seed,
        policy=policy,
        objects=objects,
        variation=variation,
        model_version=model_version,
        epsilon=epsilon,
        **measured,  # type: ignore[arg-type]
    )
