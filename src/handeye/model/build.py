"""One constructor for every grasp success network, chosen by its config."""

from __future__ import annotations

from handeye.model.config import ModelConfig
from handeye.model.network import GraspNet
from handeye.model.pointer import PointerGraspNet

GraspModel = GraspNet | PointerGraspNet


def build_model(config: ModelConfig) -> GraspModel:
    """The network ``config.architecture`` names, freshly initialised."""
    if config.architecture == "pointer":
        return PointerGraspNet(config)
    return GraspNet(config)
