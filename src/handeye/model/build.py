"""One constructor for every grasp success network, chosen by its config."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from handeye.model.config import ModelConfig, with_inference_options
from handeye.model.network import GraspNet
from handeye.model.pointer import PointerGraspNet

GraspModel = GraspNet | PointerGraspNet


def network_class(config: ModelConfig) -> type[GraspNet] | type[PointerGraspNet]:
    """The class of the network ``config.architecture`` names (what its samples need:
    ``locates``)."""
    return PointerGraspNet if config.architecture == "pointer" else GraspNet


def build_model(config: ModelConfig) -> GraspModel:
    """The network ``config.architecture`` names, freshly initialised."""
    return network_class(config)(config)


def with_options(model: GraspModel, changes: Mapping[str, Any], where: str) -> GraspModel:
    """A copy of trained ``model`` with its inference options ``changes`` set and its
    weights kept (:func:`~handeye.model.config.with_inference_options`)."""
    rebuilt = build_model(with_inference_options(model.config, changes, where))
    rebuilt.load_state_dict(model.state_dict())  # the same layers: only options changed
    return rebuilt
