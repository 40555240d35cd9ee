"""Grasp success detection as in the paper's App. B, through the Robot protocol only.

Two tests: the gripper's position reading after closing and lifting (the fingers did not
close fully: opening > 1 cm), and a drop test (arm lifted above the bin and out of view,
image the bin, open the gripper, image again; an object was held if the images differ).
Either one marks a success. The paper added the drop test because the first misses thin
objects.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from handeye.config import Config
from handeye.robot import Robot


class DetectorConfig(Config):
    """Thresholds of the success detector."""

    #: the fingers did not close fully: opening above this (metres)
    min_opening: float = Field(0.01, ge=0.0)
    #: drop test: a pixel changed when any channel differs by more than this
    pixel_threshold: int = Field(30, ge=1, le=255)
    #: ...and an object was dropped when at least this fraction of pixels changed
    changed_fraction: float = Field(0.0005, gt=0.0, lt=1.0)
    #: how far to lift straight up after closing, before moving out of view (metres)
    lift_height: float = Field(0.2, gt=0.0)
    #: how long to let disturbed objects come to rest before the first drop-test image
    settle_wait: float = Field(1.0, ge=0.0)
    #: the first drop-test image is retaken (this often, this far apart) until two agree:
    #: objects the attempt disturbed may still be sliding, which is not a drop
    still_checks: int = Field(3, ge=0)
    still_wait: float = Field(0.25, gt=0.0)
    #: how long to let a dropped object fall and settle (seconds)
    drop_wait: float = Field(0.8, gt=0.0)


@dataclass(frozen=True)
class Detection:
    """The detector's readings and verdict for one attempt."""

    success: bool
    opening: float  # metres, read while the lifted gripper is closed
    drop_difference: float  # fraction of pixels changed by the drop
    lifted_truth: bool | None = None  # ground truth from the simulator, if available
    held_name: str | None = None  # ...and which object was lifted


def image_difference(a: NDArray[np.uint8], b: NDArray[np.uint8], pixel_threshold: int) -> float:
    """Fraction of pixels whose largest channel difference exceeds ``pixel_threshold``.

    a, b: (H, W, 3) uint8 images of the same scene.
    """
    if a.shape != b.shape:
        raise ValueError(f"image_difference: shapes differ: {a.shape} vs {b.shape}")
    diff = np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=-1)
    return float(np.mean(diff > pixel_threshold))


def close_lift_and_detect(
    robot: Robot,
    config: DetectorConfig | None = None,
    held_object: Callable[[], str | None] | None = None,
) -> Detection:
    """Close the gripper, lift, and run both success tests. Leaves the arm out of view
    with the gripper open, ready to take the next attempt's I_0.

    ``held_object``: optional ground truth (the simulator's), recorded next to the
    detector's verdict and never used by it.
    """
    cfg = config or DetectorConfig()
    robot.close_gripper()
    robot.lift(cfg.lift_height)
    robot.move_out_of_view()
    opening = robot.gripper_opening()
    robot.wait(cfg.settle_wait)
    held = None if held_object is None else held_object()
    truth = None if held_object is None else held is not None
    before = robot.observe().rgb
    for _ in range(cfg.still_checks):
        robot.wait(cfg.still_wait)
        again = robot.observe().rgb
        if image_difference(before, again, cfg.pixel_threshold) < cfg.changed_fraction:
            break
        before = again
    robot.open_gripper()
    robot.wait(cfg.drop_wait)
    after = robot.observe().rgb
    diff = image_difference(before, after, cfg.pixel_threshold)
    success = opening > cfg.min_opening or diff >= cfg.changed_fraction
    return Detection(success, opening, diff, lifted_truth=truth, held_name=held)
