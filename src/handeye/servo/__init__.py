"""handeye.servo: CEM over motor commands and the servoing mechanism (Algorithm 1)."""

from handeye.servo.cem import (
    CemConfig,
    CemConstraintError,
    CemResult,
    Region,
    RegionBox,
    cem,
)
from handeye.servo.servo import (
    CLOSE_NOW,
    GraspScorer,
    ServoConfig,
    ServoPolicy,
    ServoStep,
    servo_step,
)

__all__ = [
    "CLOSE_NOW",
    "CemConfig",
    "CemConstraintError",
    "CemResult",
    "GraspScorer",
    "Region",
    "RegionBox",
    "ServoConfig",
    "ServoPolicy",
    "ServoStep",
    "cem",
    "servo_step",
]
