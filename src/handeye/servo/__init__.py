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
    AttemptTrace,
    EpsilonGreedy,
    GraspScorer,
    Policy,
    RandomPolicy,
    ServoConfig,
    ServoPolicy,
    ServoStep,
    run_attempt,
    servo_step,
)

__all__ = [
    "CLOSE_NOW",
    "Action",
    "AttemptTrace",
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
    "run_attempt",
    "servo_step",
]
