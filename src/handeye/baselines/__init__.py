"""handeye.baselines: the paper's comparison methods (App. C and §6.1)."""

from handeye.baselines.handeng import GraspObject, HandEngConfig, HandEngGrasp, plan_grasp

__all__ = ["GraspObject", "HandEngConfig", "HandEngGrasp", "plan_grasp"]
