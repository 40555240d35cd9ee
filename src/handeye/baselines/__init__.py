"""handeye.baselines: the paper's comparison methods (App. C and §6.1), as policies."""

from handeye.baselines.handeng import GraspObject, HandEngConfig, HandEngGrasp, plan_grasp
from handeye.baselines.open_loop import (
    OpenLoopConfig,
    best_candidate,
    candidate_grasps,
    score_candidates,
)
from handeye.baselines.policies import (
    METHODS,
    NEEDS_NETWORK,
    BaselineStep,
    HandEngineeredPolicy,
    Method,
    OpenLoopPolicy,
    make_policy,
    object_goal,
    pregrasp_pose,
)

__all__ = [
    "METHODS",
    "NEEDS_NETWORK",
    "BaselineStep",
    "GraspObject",
    "HandEngConfig",
    "HandEngGrasp",
    "HandEngineeredPolicy",
    "Method",
    "OpenLoopConfig",
    "OpenLoopPolicy",
    "best_candidate",
    "candidate_grasps",
    "make_policy",
    "object_goal",
    "plan_grasp",
    "pregrasp_pose",
    "score_candidates",
]
