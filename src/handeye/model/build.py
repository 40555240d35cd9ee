"""One constructor for every grasp success network, chosen by its config."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from handeye.model.config import ModelConfig, with_inference_options
from handeye.model.network import GraspNet
from handeye.model.pointer import PointerGraspNet

GraspModel = GraspNet | PointerGraspNet


def build_model(config: ModelConfig) -> GraspModel:
    """The network ``config.architecture`` names, freshly initialised."""
    if config.architecture == "pointer":
        return PointerGraspNet(config)
    return GraspNet(config)


def with_options(model: GraspModel, changes: Mapping[str, Any], where: str) -> GraspModel:
    """A copy of trained ``model`` with its inference options ``changes`` set and its
    weights kept (:func:`~handeye.model.config.with_inference_options`)."""
    rebuilt = build_model(with_inference_options(model.config, changes, where))
    rebuilt.load_state_dict(model.state_dict())  # the same layers: only options changed
    return rebuilt
