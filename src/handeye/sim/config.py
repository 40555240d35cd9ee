"""Typed configuration of a simulated cell and of the per-robot variation.

The defaults are the ``cpu`` recipe's cell (64x64 images); a recipe sets its camera to its
network's image side (:mod:`handeye.pipelines.recipes`). Every range is ``(low, high)``
and is sampled per robot from a generator seeded by the robot id alone, so robot K looks
the same in every process.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, field_validator, model_validator

from handeye.config import CPU_IMAGE_SIZE, Config

Range = tuple[float, float]


def _check_range(name: str, r: Range) -> Range:
    if r[0] > r[1]:
        raise ValueError(f"{name}: expected (low, high) with low <= high, got {r}")
    return r


class CameraConfig(Config):
    """The over-the-shoulder camera. Poses are in the robot's frame (metres, degrees).

    The default 64x64 is what the ``cpu`` recipe's network takes; the ``paper`` recipe
    renders 512x512 (the paper's crop of its 640x512 camera).
    """

    width: int = Field(CPU_IMAGE_SIZE, ge=16, le=1024)
    height: int = Field(CPU_IMAGE_SIZE, ge=16, le=1024)
    #: camera position: behind and above the robot base, looking over its shoulder
    position: tuple[float, float, float] = (0.05, 0.55, 0.50)
    #: the point the camera looks at, relative to the bin centre
    target_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fov_deg: float = Field(32.0, gt=5.0, lt=120.0)
    near: float = 0.05
    far: float = 3.0


def square_camera(size: int) -> dict[str, int]:
    """The camera keys of ``size`` x ``size`` images: how a cell is made to render what a
    network of ``model.image_size`` = ``size`` takes."""
    return {"width": size, "height": size}


class VariationConfig(Config):
    """Per-robot differences (paper §5.1): each value drawn once per robot id.

    Offsets are added to the nominal values; a zero range disables that variation.
    """

    camera_position: tuple[Range, Range, Range] = ((-0.08, 0.08), (-0.10, 0.10), (-0.06, 0.06))
    camera_target: tuple[Range, Range, Range] = ((-0.04, 0.04), (-0.04, 0.04), (-0.02, 0.02))
    fov_deg: Range = (-4.0, 4.0)
    bin_xy: tuple[Range, Range] = ((-0.03, 0.03), (-0.03, 0.03))
    bin_yaw_deg: Range = (-6.0, 6.0)
    light_elevation_deg: Range = (35.0, 80.0)
    light_azimuth_deg: Range = (0.0, 360.0)
    light_color: Range = (0.75, 1.0)
    light_ambient: Range = (0.45, 0.75)
    shadow_probability: float = Field(0.7, ge=0.0, le=1.0)
    #: gripper wear: finger-pad friction and the finger-tip closing angle (radians)
    finger_friction: Range = (1.2, 1.8)
    finger_tip_angle: Range = (-0.05, 0.05)
    #: actuation error: a fixed per-robot bias (m, rad) plus fresh noise on every move
    actuation_bias_xy: float = Field(0.004, ge=0.0)
    actuation_noise_xy: float = Field(0.002, ge=0.0)
    actuation_noise_yaw: float = Field(0.02, ge=0.0)
    #: miscalibrated kinematics the arm cannot sense
    #: (:class:`~handeye.sim.variation.KinematicError`): the pose it reads is off by a
    #: smooth per-robot field of this amplitude (m) and wavelength (m), as a real arm's
    #: is, and its moves are exact in what it reads. The network sees the true gripper;
    #: the calibrated baselines miss by the field
    kinematic_error_xy: float = Field(0.02, ge=0.0)
    kinematic_wavelength: float = Field(0.3, gt=0.0)

    @field_validator("fov_deg", "bin_yaw_deg", "light_color", "light_ambient", "finger_friction")
    @classmethod
    def _ranges(cls, v: Range) -> Range:
        return _check_range("range", v)

    @model_validator(mode="after")
    def _one_to_one(self) -> VariationConfig:
        slope = 2 * math.pi * self.kinematic_error_xy / self.kinematic_wavelength
        if slope > 0.9:  # keeps every reading one true pose, found by fixed-point steps
            most = 0.9 * self.kinematic_wavelength / (2 * math.pi)
            raise ValueError(
                f"variation.kinematic_error_xy: at most 0.9 kinematic_wavelength / (2 pi) = "
                f"{most:.4g} m, so that a reading is one true pose; got {self.kinematic_error_xy}"
            )
        return self


class ObjectsConfig(Config):
    """Which objects go in the bin and how they are made household-like."""

    #: "train" (900 procedural objects), "novel" (the other 100), or URDF file paths
    set: Literal["train", "novel"] | list[str] = "train"
    per_bin: int = Field(5, ge=0, le=40)
    #: longest axis after scaling, metres (the paper's objects: 4-20 cm)
    longest_axis: Range = (0.05, 0.14)
    #: density (kg/m^3) applied to a fraction of the bounding-box volume
    density: Range = (250.0, 700.0)
    fill_fraction: float = Field(0.4, gt=0.0, le=1.0)
    mass_limits: Range = (0.02, 1.0)
    lateral_friction: Range = (0.6, 1.0)
    #: the cell replaces the bin's objects every K attempts (0 = never)
    swap_every: int = Field(20, ge=0)

    @field_validator("longest_axis")
    @classmethod
    def _longest(cls, v: Range) -> Range:
        _check_range("objects.longest_axis", v)
        if v[0] < 0.04 - 1e-9 or v[1] > 0.20 + 1e-9:
            raise ValueError(f"objects.longest_axis: expected within (0.04, 0.20) m, got {v}")
        return v


class ControlConfig(Config):
    """Physics and the task-space controller."""

    time_step: float = Field(1.0 / 120.0, gt=0.0, le=0.02)
    solver_iterations: int = Field(20, ge=1)
    #: friction as a cone (exact); False: Bullet's cheaper pyramid approximation
    cone_friction: bool = True
    #: Cartesian waypoint spacing and the physics steps spent per waypoint
    waypoint_spacing: float = Field(0.04, gt=0.0)
    steps_per_waypoint: int = Field(3, ge=1)
    #: IK iterations for a waypoint on the way (it need not be exact: the next one follows)
    #: and for the goal, which is then corrected by the pose the arm reached
    ik_iterations_path: int = Field(10, ge=1)
    ik_iterations_goal: int = Field(60, ge=1)
    #: moves with the gripper closed on an object (lifting, carrying out of view) go
    #: slower, through closer waypoints, so that the object does not slip out
    lift_spacing: float = Field(0.01, gt=0.0)
    #: after the last waypoint, step until the arm stops, at most this many steps
    settle_steps: int = Field(30, ge=0)
    position_gain: float = Field(0.6, gt=0.0, le=1.0)
    max_joint_velocity: float = Field(5.0, gt=0.0)
    #: the gripper's own yaw joint (light, unlimited) turns faster than the arm joints
    max_wrist_velocity: float = Field(8.0, gt=0.0)
    arm_force: float = Field(300.0, gt=0.0)
    #: finger motor torque (N m); stronger squeezes thin objects out of the pinch
    finger_force: float = Field(10.0, gt=0.0)
    #: torsional friction of finger pads and objects: a pinched object does not pivot
    contact_spinning_friction: float = Field(0.01, ge=0.0)
    #: the most physics steps closing may take (it ends when the fingers stop)
    close_steps: int = Field(60, ge=1)
    #: physics steps spent opening (the fingers go on opening after)
    open_steps: int = Field(10, ge=1)
    #: objects faster than this (m/s) mean the simulation blew up
    max_object_speed: float = Field(8.0, gt=0.0)


class CellConfig(Config):
    """A simulated robot cell: arm, bin, objects, camera and variation."""

    seed: int = 0
    camera: CameraConfig = CameraConfig()
    variation: VariationConfig = VariationConfig()
    objects: ObjectsConfig = ObjectsConfig()
    control: ControlConfig = ControlConfig()
    #: the arm's visual meshes: pybullet_data's ("original", 14,758 triangles) or those
    #: decimated to a tenth ("decimated", 1,465; scripts/make_arm_meshes.py), cheaper to
    #: render (TinyRenderer draws every triangle); the collision meshes are the same
    arm_meshes: Literal["original", "decimated"] = "decimated"
    #: workspace margin inside the bin floor's edges, and its height above the floor (m)
    workspace_margin: float = Field(0.02, ge=0.0)
    workspace_height: float = Field(0.30, gt=0.05)
    #: where the gripper waits out of the camera's view: height above the bin floor (m)
    out_of_view_height: float = Field(0.45, gt=0.2)
