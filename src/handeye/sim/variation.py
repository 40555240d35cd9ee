"""Per-robot variation (paper §5.1, Fig. 7): seeded by the robot id, recorded with data."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handeye.sim.config import CellConfig, Range

#: the most fixed-point iterations that invert a kinematic error's reading (each one
#: shrinks the remaining error by the field's slope, under 0.9: see
#: :class:`handeye.sim.config.VariationConfig`), and when they stop early (metres)
_INVERSE_ITERATIONS, _INVERSE_TOLERANCE = 200, 1e-7


@dataclass(frozen=True)
class KinematicError:
    """A robot's miscalibrated kinematics, which the arm cannot sense: the smooth field
    e(x, y) = ``amplitude`` * sin(k_i . (x, y) + phase_i) for i = x, y (metres). A gripper
    truly at x reads x - e(x); a move the arm believes ends at t truly ends at the x whose
    reading is t. The camera sees the true gripper."""

    amplitude: float
    waves: tuple[tuple[float, float], tuple[float, float]]  # k_x, k_y (rad/m)
    phases: tuple[float, float]

    def __call__(self, xy: ArrayLike) -> NDArray[np.float64]:
        """e at ``xy`` (..., >= 2): the reading's offset from the truth, (..., 2)."""
        p = np.asarray(xy, np.float64)[..., :2]
        out: NDArray[np.float64] = self.amplitude * np.sin(
            p @ np.asarray(self.waves).T + np.asarray(self.phases)
        )
        return out

    def reading(self, true_xy: ArrayLike) -> NDArray[np.float64]:
        """What the arm reads (2,) for a gripper truly at ``true_xy``."""
        p = np.asarray(true_xy, np.float64)[:2]
        return p - self(p)

    def truth_of(self, reading_xy: ArrayLike) -> NDArray[np.float64]:
        """Where the gripper truly is (2,) when the arm reads ``reading_xy``."""
        t = np.asarray(reading_xy, np.float64)[:2]
        x = t + self(t)
        for _ in range(_INVERSE_ITERATIONS if self.amplitude else 0):
            x, last = t + self(x), x
            if np.abs(x - last).max() < _INVERSE_TOLERANCE:
                break
        return x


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
    kinematic_error: KinematicError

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
        kinematic_error=_kinematic_error(rng, v.kinematic_error_xy, v.kinematic_wavelength),
    )


def _kinematic_error(
    rng: np.random.Generator, amplitude: float, wavelength: float
) -> KinematicError:
    """A field of ``amplitude`` and ``wavelength`` along a random direction per axis,
    random phases (drawn after every other variation, which stays as it was)."""
    angles, phases = rng.uniform(0, 2 * math.pi, 2), rng.uniform(0, 2 * math.pi, 2)
    k = 2 * math.pi / wavelength
    waves = [(k * math.cos(a), k * math.sin(a)) for a in angles]
    return KinematicError(
        amplitude=amplitude,
        waves=(waves[0], waves[1]),
        phases=(float(phases[0]), float(phases[1])),
    )
