"""Per-robot variation (paper §5.1, Fig. 7): seeded by the robot id, recorded with data."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from handeye.sim.config import CellConfig, Range


@dataclass(frozen=True)
class RobotVariation:
    """What makes robot K's cell differ from the nominal one. All in the robot's frame."""

    robot_id: int
    camera_position: tuple[float, float, float]
    camera_target_offset: tuple[float, float, float]
    fov_deg: float
    bin_offset_xy: tuple[float, float]
    bin_yaw_deg: float
    light_direction: tuple[float, float, float]
    light_color: tuple[float, float, float]
    light_ambient: float
    shadow: bool
    finger_friction: float
    finger_tip_angle: float
    actuation_bias_xy: tuple[float, float]

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def sample_variation(robot_id: int, config: CellConfig) -> RobotVariation:
    """Draw robot ``robot_id``'s variation; the same id and config give the same cell."""
    if robot_id < 0:
        raise ValueError(f"robot_id: expected a non-negative integer, got {robot_id}")
    v = config.variation
    rng = np.random.default_rng([config.seed, robot_id, 0x5EED])
    cam = config.camera
    position = tuple(c + _u(rng, r) for c, r in zip(cam.position, v.camera_position, strict=True))
    target = tuple(c + _u(rng, r) for c, r in zip(cam.target_offset, v.camera_target, strict=True))
    elevation = math.radians(_u(rng, v.light_elevation_deg))
    azimuth = math.radians(_u(rng, v.light_azimuth_deg))
    light = (
        math.cos(elevation) * math.cos(azimuth),
        math.cos(elevation) * math.sin(azimuth),
        math.sin(elevation),
    )
    colour = tuple(_u(rng, v.light_color) for _ in range(3))
    bias = rng.normal(0.0, v.actuation_bias_xy, size=2) if v.actuation_bias_xy > 0 else np.zeros(2)
    return RobotVariation(
        robot_id=robot_id,
        camera_position=(position[0], position[1], position[2]),
        camera_target_offset=(target[0], target[1], target[2]),
        fov_deg=cam.fov_deg + _u(rng, v.fov_deg),
        bin_offset_xy=(_u(rng, v.bin_xy[0]), _u(rng, v.bin_xy[1])),
        bin_yaw_deg=_u(rng, v.bin_yaw_deg),
        light_direction=light,
        light_color=(colour[0], colour[1], colour[2]),
        light_ambient=_u(rng, v.light_ambient),
        shadow=bool(rng.uniform() < v.shadow_probability),
        finger_friction=_u(rng, v.finger_friction),
        finger_tip_angle=_u(rng, v.finger_tip_angle),
        actuation_bias_xy=(float(bias[0]), float(bias[1])),
    )
