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
    Action,
    EpsilonGreedy,
    GraspScorer,
    Policy,
    RandomPolicy,
    ServoConfig,
    ServoPolicy,
    ServoStep,
    servo_step,
)

__all__ = [
    "CLOSE_NOW",
    "Action",
    "CemConfig",
    "CemConstraintError",
    "CemResult",
    "EpsilonGreedy",
    "GraspScorer",
    "Policy",
    "RandomPolicy",
    "Region",
    "RegionBox",
    "ServoConfig",
    "ServoPolicy",
    "ServoStep",
    "cem",
    "servo_step",
]
